"""Tests of the ``versus-sac`` experiment's config and analysis."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from lazyrl.experiments import get_experiment
from lazyrl.experiments.preflight import check_agents
from lazyrl.experiments.versus_sac import steps_to_target


def _row(env: str, agent: str, seed: int, trial: int, length: int, **kw: Any) -> dict:
    return {"env": env, "agent": agent, "seed": seed, "trial": trial, "length": length,
            "wall_s": 0.5 * length, "failure": 0, **kw}


def test_steps_and_wall_time_count_every_trial_up_to_the_first_that_reaches_it() -> None:
    rows = [_row("CartPole-v0", "sac", 0, 1, 100, eval_score=0.2),
            _row("CartPole-v0", "sac", 0, 2, 300, eval_score=0.95),
            _row("CartPole-v0", "sac", 0, 3, 500, eval_score=0.99),
            _row("CartPole-v0", "sac", 1, 1, 50, eval_score=0.5),
            _row("CartPole-v0", "sac", 1, 2, 60, eval_score=None),
            _row("Pendulum-v1", "sac", 0, 1, 200, eval_return=-900.0),
            _row("Pendulum-v1", "sac", 0, 2, 200, eval_return=-150.0)]
    assert steps_to_target(rows, "CartPole-v0", "sac") == [(2.0, 400.0, 200.0),
                                                           (np.inf, np.inf, np.inf)]
    assert steps_to_target(rows, "Pendulum-v1", "sac") == [(2.0, 400.0, 200.0)]
    assert steps_to_target(rows, "CartPole-v0", "td3") == []


def test_the_config_names_lazyrl_sac_and_td3_on_six_envs() -> None:
    cfg = get_experiment("versus-sac")
    assert [a.agent for a in cfg.agents] == ["ps", "sac", "td3"]
    assert len(cfg.envs) == 6 and cfg.eval_every == 1


@pytest.mark.usefixtures("without_bench_extra")
def test_without_the_bench_extra_the_preflight_says_what_to_install() -> None:
    cfg = get_experiment("versus-sac")
    import gymnasium as gym

    specs = {str(e.label): gym.spec(e.id) for e in cfg.envs}
    with pytest.raises(ValueError, match=r"agent 'sac' \(sac\) cannot be built.*bench extra"):
        check_agents(cfg, specs)
