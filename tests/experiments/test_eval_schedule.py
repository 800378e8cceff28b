"""When greedy evaluations run: every k-th trial, the first N trials, always the last."""

from __future__ import annotations

import pytest

from lazyrl.experiments.config import AgentConfig, EnvConfig, ExperimentConfig
from lazyrl.experiments.tasks import eval_points


def testeval_points():
    assert eval_points(10, None) == [10]
    assert eval_points(10, 4) == [4, 8, 10]
    assert eval_points(10, 5, first=3) == [1, 2, 3, 5, 10]
    assert eval_points(3, 10, first=5) == [1, 2, 3]


def test_eval_first_round_trips_and_is_validated():
    base = dict(name="x", envs=(EnvConfig("Pendulum-v1"),), agents=(AgentConfig("r", "random"),))
    cfg = ExperimentConfig(**base, eval_every=5, eval_first=3)
    assert ExperimentConfig.from_dict(cfg.to_dict()) == cfg
    with pytest.raises(ValueError, match="eval_first"):
        ExperimentConfig(**base, eval_first=-1)
