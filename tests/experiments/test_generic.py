"""The ``generic-pendulum`` experiment: Pendulum-v1 with the generic structure."""

from __future__ import annotations

import dataclasses
from pathlib import Path

from lazyrl.experiments import get_experiment, run_experiment
from lazyrl.experiments.generic import analyze


def test_a_short_run_is_analysed_from_its_files(tmp_path: Path) -> None:
    cfg = get_experiment("generic-pendulum")
    env = dataclasses.replace(cfg.envs[0], trials=2, evaluation=dataclasses.replace(
        cfg.envs[0].evaluation, seeds=(1000, 1001)))
    small = dataclasses.replace(cfg, envs=(env,), trials=2, seeds=1, eval_every=1)
    run = run_experiment(small, out=tmp_path / "run", jobs=1, progress=False)
    out = analyze(run)
    assert [c["expected"] for c in out.claims] == [">= -200"]
    assert isinstance(out.claims[0]["holds"], bool)
    for agent in ("kr-q", "ps-10", "ps"):
        assert f"| {agent} | 1 |" in out.markdown
