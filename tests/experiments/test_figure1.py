"""fig1-forgetting: its config, and its claims computed from the run files."""

from __future__ import annotations

import dataclasses

import numpy as np

from lazyrl.experiments.catalog import get_experiment
from lazyrl.experiments.figure1 import FINE_ENV, MAIN_ENV, analyze
from lazyrl.experiments.results import load_run, matrix
from lazyrl.experiments.runner import run_experiment


def test_config_is_figure1():
    cfg = get_experiment("fig1-forgetting")
    assert cfg.trials == 100 and cfg.seeds == 10
    main = cfg.env(MAIN_ENV)
    assert len(main.start_states) == 50 and main.start_states[:2] == ((1.0, 0.0), (-1.0, 0.0))
    assert main.start_states[20][0] == 0.5 and main.start_states[49][0] == -0.125
    assert cfg.env(FINE_ENV).kwargs == {"dt": 0.05, "max_episode_steps": 200}
    assert [a.label for a in cfg.agents_for(MAIN_ENV)] == ["nn-q", "kr-q", "lwr-q"]
    assert [a.label for a in cfg.agents_for(FINE_ENV)] == ["kr-q@dt0.05", "lwr-q@dt0.05"]


def test_claims_are_computed_from_the_files(tmp_path):
    cfg = get_experiment("fig1-forgetting")
    # the schedule and the LQR line as in the experiment, cheap stand-ins for the learners
    agents = tuple(dataclasses.replace(a, agent="random", params={}) for a in cfg.agents)
    cfg = dataclasses.replace(cfg, agents=agents, seeds=2, eval_every=None)
    run_dir = run_experiment(cfg, out=tmp_path / "run", jobs=1, progress=False)
    analysis = analyze(run_dir)
    run = load_run(run_dir)

    lqr = np.asarray(run.summary["envs"][MAIN_ENV]["reference_lines"]["lqr"]["return_per_trial"])
    np.testing.assert_allclose(lqr[:2], [-1.5177, -1.5177], atol=1e-3)
    np.testing.assert_allclose(lqr[20], -1.5177 * 0.25, atol=1e-3)
    _, returns = matrix(run.rows, MAIN_ENV, "nn-q")
    gaps = lqr[None, :] - returns
    forgetting = np.mean(gaps[:, 50:60].mean(axis=1) - gaps[:, 10:20].mean(axis=1))
    claim = analysis.claims[0]
    assert claim["claim"].startswith("(a) the neural network forgets")
    assert f"nn-q {forgetting:.4g}"[:8] in claim["measured"]
    assert {c["claim"][:3] for c in analysis.claims} == {"(a)", "(b)"}
    assert "Ablation" in analysis.markdown and "0.05 s" in analysis.markdown
