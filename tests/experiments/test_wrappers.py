"""StartSchedule: order, cycling, explicit options, and survival across learn calls."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from lazyrl_testkit import DRIFT_ID, Drift, install

from lazyrl import make_agent
from lazyrl.experiments import StartSchedule


@pytest.fixture(autouse=True)
def _kit():
    install()
    Drift.resets.clear()


def test_resets_follow_the_schedule_and_cycle():
    env = StartSchedule(gym.make(DRIFT_ID), [(0.1,), (0.2,), (0.3,)])
    seen = [float(env.reset(seed=i)[0][0]) for i in range(7)]
    assert seen == pytest.approx([0.1, 0.2, 0.3, 0.1, 0.2, 0.3, 0.1], abs=1e-7)
    assert env.position == 7
    assert env.next_start.tolist() == pytest.approx([0.2])


def test_explicit_options_win_and_do_not_advance():
    env = StartSchedule(gym.make(DRIFT_ID), [(0.1,), (0.2,)])
    env.reset()
    obs, _ = env.reset(options={"state": (0.9,)})
    assert obs[0] == pytest.approx(0.9)
    assert env.position == 1
    assert env.reset()[0][0] == pytest.approx(0.2)


def test_position_survives_repeated_learn_calls():
    env = StartSchedule(gym.make(DRIFT_ID), [(0.1,), (-0.2,), (0.3,)])
    agent = make_agent("steady", env, seed=0)
    agent.learn(env, trials=2)
    agent.learn(env, trials=3)
    assert Drift.resets == pytest.approx([0.1, -0.2, 0.3, 0.1, -0.2])
    assert env.position == 5


def test_without_schedule_the_starts_differ():
    # the control for the tests above: the env's own starts are random
    env = gym.make(DRIFT_ID)
    make_agent("steady", env, seed=0).learn(env, trials=3)
    assert len(set(np.round(Drift.resets, 6))) == 3


def test_bad_schedules_are_refused():
    with pytest.raises(ValueError, match="non-empty"):
        StartSchedule(gym.make(DRIFT_ID), [])
    with pytest.raises(ValueError, match=r"starts\[1\]"):
        StartSchedule(gym.make(DRIFT_ID), [(0.1,), (0.1, 0.2)])
    with pytest.raises(ValueError, match="finite"):
        StartSchedule(gym.make(DRIFT_ID), [(float("inf"),)])
