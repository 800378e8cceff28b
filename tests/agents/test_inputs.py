"""What the agents take as observations, rewards and transitions, and what they refuse.

* ``predict`` takes exactly one observation of real numbers: batches, columns, strings,
  complex numbers and bools are refused, never reshaped or cast;
* huge but finite observations give finite actions (they are clipped into the
  observation box; ``nn-q.predict([1e308, 1e308])`` overflowed to −1);
* a NaN or infinite reward — given to ``update`` or coming from the env during ``learn`` —
  is refused naming the reward, before anything in the agent changes (it used to turn all
  101 weights of ``nn-q`` into NaN).
"""

from __future__ import annotations

import importlib.util
import math

import gymnasium as gym
import numpy as np
import pytest
from scripted_env import ScriptedEnv

import lazyrl  # noqa: F401  (registers the lazyrl envs)
from lazyrl.agents import list_agents, make_agent

CC_A = "lazyrl/CartCenteringSmall-v0"
LEARNERS = ["kr-q", "lwr-q", "nn-q", "ps", "dyna", "lookahead"]
PEERS = ("sac", "td3")  # the bench extra's; tested here only where it is installed
BUILT_IN = [a for a in list_agents() if not a.startswith("test-") and a not in ("idm",
            "time-gap") and (a not in PEERS or importlib.util.find_spec("stable_baselines3"))]
BOUNDS = ([-1.0, -1.0], [1.0, 1.0])


def _learner(name: str, env: gym.Env, **params) -> object:
    if name in ("ps", "dyna", "lookahead"):
        params.setdefault("plan_after", 1)
    return make_agent(name, env, seed=0, **params)


def _state(agent) -> dict[str, object]:
    """Everything a learner learns or draws from, flattened to arrays and strings."""
    out: dict[str, object] = {"rng": str(agent.rng.bit_generator.state),
                              "updates": agent.n_updates_}
    if hasattr(agent, "params_"):
        out.update({f"weights{i}": p.copy() for i, p in enumerate(agent.params_)})
    if hasattr(agent, "memory"):
        out["points"] = agent.memory.points_.copy()
        out["values"] = agent.memory.values_.copy()
    if hasattr(agent, "model"):
        out.update({f"coef {k}": v.copy() for k, v in agent.model.coef_.items()})
        out["model updates"] = agent.model.n_updates_
        out["states seen"] = agent.candidates.states.n_
        out["states mean"] = agent.candidates.states.mean
        out["planner rng"] = str(agent.planner.rng.bit_generator.state)
    return out


def _assert_same(a: dict[str, object], b: dict[str, object]) -> None:
    assert a.keys() == b.keys()
    for key in a:
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)


# -- predict -----------------------------------------------------------------------------


@pytest.mark.parametrize("agent", BUILT_IN)
def test_predict_refuses_what_is_not_one_observation(agent):
    a = make_agent(agent, CC_A, seed=0)
    for obs, error, match in [
        ([[0.1, 0.2]], ValueError, r"observation must have shape \(2,\), got shape \(1, 2\)"),
        ([[0.1], [0.2]], ValueError, r"observation must have shape \(2,\), got shape \(2, 1\)"),
        ([0.1], ValueError, r"observation must have shape \(2,\), got shape \(1,\)"),
        (0.1, ValueError, r"observation must have shape \(2,\), got shape \(\)"),
        (["0.1", "0.2"], TypeError, "observation must hold real numbers"),
        ([1 + 0j, 0.0], TypeError, "observation must hold real numbers"),
        ([True, False], TypeError, "observation must hold real numbers"),
        ([0.1, None], TypeError, "observation must hold real numbers"),
        ([0.1, math.nan], ValueError, "observation must be finite"),
        ([0.1, -math.inf], ValueError, "observation must be finite"),
    ]:
        with pytest.raises(error, match=match):
            a.predict(obs)
    with pytest.raises(TypeError, match="deterministic must be a bool"):
        a.predict([0.1, 0.2], deterministic="yes")
    # what is one observation is taken in any real layout: list, tuple, float32, ints
    want = make_agent(agent, CC_A, seed=0).predict(np.array([0.0, 1.0]))
    for obs in ([0, 1], (0.0, 1.0), np.float32([0, 1]), np.array([0, 1], dtype=np.int8)):
        np.testing.assert_array_equal(make_agent(agent, CC_A, seed=0).predict(obs), want)


@pytest.mark.parametrize("agent", BUILT_IN)
@pytest.mark.parametrize("obs", [[1e308, 1e308], [-1e308, 1e308], [1e300, -5.0],
                                 [np.finfo(float).max, np.finfo(float).min]])
def test_huge_finite_observations_give_finite_actions(agent, obs):
    a = make_agent(agent, CC_A, seed=0)
    space = gym.make(CC_A).observation_space
    corner = np.clip(obs, space.low, space.high)
    for deterministic in (True, False):
        action = a.predict(obs, deterministic=deterministic)
        assert action.shape == (1,) and np.all(np.isfinite(action))
        assert -1.0 <= action[0] <= 1.0
    # documented: the action of the clipped observation (the corner of the space)
    np.testing.assert_array_equal(make_agent(agent, CC_A, seed=0).predict(obs),
                                  make_agent(agent, CC_A, seed=0).predict(corner))


def test_nn_q_predict_of_the_issue():
    """``nn-q.predict([1e308, 1e308])`` returned −1 from an overflow to inf in the network."""
    a = make_agent("nn-q", CC_A, seed=0)
    with np.errstate(all="raise"):  # no overflow anywhere on the way
        action = a.predict([1e308, 1e308])
    high = gym.make(CC_A).observation_space.high
    np.testing.assert_array_equal(action, make_agent("nn-q", CC_A, seed=0).predict(high))


@pytest.mark.parametrize("agent", LEARNERS)
def test_unbounded_spaces_clip_at_the_widened_scale_box(agent):
    """On an unbounded observation space the box is the scale bounds widened by 1000
    widths on each side: inside it nothing changes, beyond it every point is its edge."""
    from lazyrl.agents.exploration import OBS_CLIP_WIDTHS

    assert OBS_CLIP_WIDTHS == 1000.0
    env = ScriptedEnv([0.0, 0.0], [])
    a = _learner(agent, env, obs_bounds=BOUNDS)
    edge = 1.0 + 2.0 * 1000.0  # the bounds (-1, 1) widened by 1000 widths of 2
    np.testing.assert_array_equal(a._check_obs([1e308, -1e308]), [edge, -edge])
    np.testing.assert_array_equal(a._check_obs([500.0, -3.5]), [500.0, -3.5])
    with np.errstate(all="raise"):
        for obs in ([1e308, 1e308], [-1e300, 1e300], [edge, edge]):
            assert np.all(np.isfinite(a.predict(obs)))


# -- rewards and transitions ---------------------------------------------------------------


@pytest.mark.parametrize("agent", LEARNERS)
@pytest.mark.parametrize("reward", [math.nan, math.inf, -math.inf, "1.0", None, True])
def test_update_refuses_a_bad_reward_and_changes_nothing(agent, reward):
    a = _learner(agent, gym.make(CC_A))
    obs, act = np.array([0.1, 0.2]), np.array([0.3])
    a.update(obs, act, -1.0, obs, False, act)  # something learned already
    before = _state(a)
    with pytest.raises((TypeError, ValueError), match=r"^reward must be a finite real number"):
        a.update(obs, act, reward, obs, False, act)
    _assert_same(_state(a), before)


@pytest.mark.parametrize("agent", LEARNERS)
def test_update_refuses_bad_transitions_and_changes_nothing(agent):
    a = _learner(agent, gym.make(CC_A))
    obs, act = np.array([0.1, 0.2]), np.array([0.3])
    before = _state(a)
    for args, match in [
        (([[0.1, 0.2]], act, 0.0, obs, False, act), r"obs must have shape \(2,\)"),
        ((obs, [[0.3]], 0.0, obs, False, act), r"action must have shape \(1,\)"),
        ((obs, act, 0.0, [0.1, math.nan], False, act), "next_obs must be finite"),
        ((obs, act, 0.0, obs, 1, act), r"terminated must be a bool"),
        ((obs, act, 0.0, obs, False, [2.0]), r"next_action \[2.0\] lies outside its box"),
        ((obs, ["a"], 0.0, obs, False, act), "action must hold real numbers"),
    ]:
        with pytest.raises((TypeError, ValueError), match=match):
            a.update(*args)
    _assert_same(_state(a), before)


def test_nn_q_nan_reward_of_the_issue():
    """All 101 weights of nn-q became NaN after one NaN reward (and saved without a word)."""
    a = make_agent("nn-q", CC_A, seed=0)
    weights = [p.copy() for p in a.params_]
    assert sum(p.size for p in weights) == 101
    obs, act = np.zeros(2), np.zeros(1)
    for bad in (math.nan, math.inf):
        with pytest.raises(ValueError, match="reward must be a finite real number, got "):
            a.update(obs, act, bad, obs, False, act)
    for p, q in zip(a.params_, weights, strict=True):
        np.testing.assert_array_equal(p, q)


GOOD = [([0.1 * k, -0.1 * k], -0.5 * k, False, False) for k in range(1, 4)]


@pytest.mark.parametrize("agent", LEARNERS)
@pytest.mark.parametrize(("bad_step", "match"), [
    (([0.5, 0.5], math.nan, False, False), "reward from env.step must be a finite"),
    (([0.5, 0.5], math.inf, True, False), "reward from env.step must be a finite"),
    (([0.5, math.nan], -1.0, False, False), "observation from env.step must be finite"),
    (([[0.5, 0.5]], -1.0, False, False), r"observation from env.step must have shape \(2,\)"),
    (([0.5, 0.5], -1.0, 0, False), "terminated from env.step must be a bool"),
])
def test_learn_stops_at_a_bad_step_as_the_step_before_left_it(agent, bad_step, match):
    """The refused step changes nothing: the agent equals a twin whose episode was cut
    (truncated) just before it, in everything it learned and drew."""
    env = ScriptedEnv([0.0, 0.0], [*GOOD, bad_step], low=-1.0, high=1.0)
    a = _learner(agent, env)
    with pytest.raises((TypeError, ValueError), match=match):
        a.learn(env, trials=1)
    cut = (*GOOD[-1][:3], True)  # the last good step, truncated
    twin_env = ScriptedEnv([0.0, 0.0], [*GOOD[:-1], cut], low=-1.0, high=1.0)
    twin = _learner(agent, twin_env)
    twin.learn(twin_env, trials=1)
    _assert_same(_state(a), _state(twin))
    assert a.history_ == []  # the interrupted trial is not recorded
