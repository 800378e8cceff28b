"""Tests of the tailgating env, its pure dynamics and the IDM / time-gap references
(docs/domains.md §5)."""

from __future__ import annotations

import inspect
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import lazyrl
from lazyrl.agents.reference import IDMAgent, TimeGapAgent
from lazyrl.envs.tailgating import (
    IDMLaw,
    TailgatingConstants,
    TailgatingEnv,
    TimeGapLaw,
    idm_acceleration,
    idm_controller,
    lead_acceleration,
    reward,
    safe_distance,
    terminal,
    time_gap_controller,
    transition,
)

ENV_ID = "lazyrl/Tailgating-v0"
# The physical action box [-6, 2] m/s² is not normalised; check_env flags it (the one
# expected warning, as in test_registry), and nothing else may warn.
EXPECTED_WARNINGS = ("symmetric and normalized",)


def test_check_env_without_unexpected_warnings() -> None:
    env = gym.make(ENV_ID)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped)
    messages = [str(w.message) for w in caught]
    assert [m for m in messages if not any(e in m for e in EXPECTED_WARNINGS)] == []
    for expected in EXPECTED_WARNINGS:
        assert any(expected in m for m in messages)


@pytest.mark.parametrize("braking_rate", [0.02, 0.5])
def test_same_seed_same_rollout_including_lead_braking(braking_rate: float) -> None:
    env1 = gym.make(ENV_ID, braking_rate=braking_rate)
    env2 = gym.make(ENV_ID, braking_rate=braking_rate)
    # a time-gap driver with a random perturbation keeps the episode alive
    agent = TimeGapAgent(env1)
    noise = np.random.default_rng(0).normal(0, 0.3, size=1200)
    for seed in (0, 3):  # seeds whose default-rate episodes hold braking events
        runs = []
        for env in (env1, env2):
            obs, info = env.reset(seed=seed)
            run = [(obs, 0.0, False, info)]
            for eps in noise:
                obs, r, term, trunc, info = env.step(agent.predict(obs) + eps)
                assert env.observation_space.contains(obs)
                run.append((obs, r, term, info))
                if term or trunc:
                    break
            runs.append(run)
        assert len(runs[0]) == len(runs[1])
        for (o1, r1, t1, i1), (o2, r2, t2, i2) in zip(*runs, strict=True):
            np.testing.assert_array_equal(o1, o2)
            assert (r1, t1, i1) == (r2, t2, i2)
        braking_steps = sum(i["lead_braking"] for *_, i in runs[0])
        desired = {i["lead_desired_speed"] for *_, i in runs[0]}
        assert braking_steps > 0 and len(desired) > 1  # the lead's randomness was exercised


def test_collision_exactly_when_gap_reaches_zero() -> None:
    env = gym.make(ENV_ID, braking_rate=0.0)
    obs, info = env.reset(seed=0, options={"state": (12.0, 30.0, -10.0)})
    gaps, steps = [float(obs[0])], 0
    while True:
        state = env.unwrapped._x.copy()
        obs, r, term, trunc, info = env.step(np.array([2.0]))
        steps += 1
        expected = transition(state, np.array([2.0]), info["lead_acceleration"])
        assert env.unwrapped._x[0] == pytest.approx(expected[0], abs=1e-12)
        hit = bool(expected[0] <= 0)
        assert info["collision"] == term == hit
        assert r == pytest.approx(reward(state, hit))
        gaps.append(float(obs[0]))
        if term or trunc:
            break
    assert term and not trunc and steps > 1
    assert all(g > 0 for g in gaps[:-1]) and gaps[-1] <= 0
    assert r < -99


def test_events_in_info_every_step_and_tailgating_flag() -> None:
    env = gym.make(ENV_ID, braking_rate=0.3)
    obs, info = env.reset(seed=2)
    assert {k: info[k] for k in TailgatingEnv.events} == dict.fromkeys(TailgatingEnv.events, False)
    seen = dict.fromkeys(TailgatingEnv.events, False)
    for _ in range(1200):
        before = env.unwrapped._x.copy()
        obs, _, term, trunc, info = env.step(np.array([0.5]))
        for name in TailgatingEnv.events:
            assert isinstance(info[name], bool)
            seen[name] |= info[name]
        assert info["tailgating"] == bool(before[0] < safe_distance(before[1]))
        assert info["headway"] == pytest.approx(obs[0] / max(obs[1], 0.1), rel=1e-6)
        assert term == info["collision"] and env.observation_space.contains(obs)
        if term or trunc:
            break
    assert all(seen.values())  # a mild acceleration tailgates and eventually collides


def test_braking_events_never_overlap_and_last_one_to_three_seconds() -> None:
    env = TailgatingEnv(braking_rate=2.0)
    obs, info = env.reset(seed=4, options={"state": (500.0, 20.0, 10.0)})
    prev_left, starts = 0.0, 0
    for _ in range(1000):
        obs, _, term, _, info = env.step(np.array([-0.5]))
        left = info["lead_braking_left"]
        if prev_left > 0:  # an event is running: it continues, it never restarts
            assert info["lead_braking"] and left == pytest.approx(max(0.0, prev_left - 0.1))
        elif info["lead_braking"]:
            starts += 1
            assert 0.9 - 1e-12 <= left <= 2.9 + 1e-12
        else:
            assert left == 0.0
        if info["lead_braking"]:
            assert info["lead_acceleration"] == -6.0 or obs[1] + obs[2] == 0.0
        prev_left = left
        assert not term
    assert starts >= 10


def test_pure_functions() -> None:
    np.testing.assert_allclose(safe_distance([0.0, 10.0], 2.0, 2.0), [2.0, 22.0])
    assert lead_acceleration(20.0, 20.0, False) == 0.0
    assert lead_acceleration(20.0, 20.0, True) == -6.0
    assert lead_acceleration(0.0, 30.0, False) == 0.73
    assert lead_acceleration(33.0, 15.0, False) == -4.0
    # unclipped: the textbook kinematics
    nxt = transition([20.0, 25.0, -1.0], [1.0], -2.0)
    np.testing.assert_allclose(nxt, [20.0 - 0.1 + 0.5 * (-3.0) * 0.01, 25.1, -1.3], rtol=1e-12)
    # clipped at zero: no reversing, the braking distance v²/(2|a|)
    nxt = transition([10.0, 0.3, 0.0], [-6.0], -6.0)
    np.testing.assert_allclose(nxt, [10.0, 0.0, 0.0], atol=1e-15)
    nxt = transition([10.0, 0.3, 1.0], [-6.0], 0.0)
    assert nxt[0] == pytest.approx(10.0 + 1.3 * 0.1 - 0.3**2 / 12)
    # clipped at v_max
    nxt = transition([10.0, 33.2, 0.0], [2.0], 0.0, TailgatingConstants(v_max=33.3))
    ego = 33.2 * 0.05 + 0.5 * 2.0 * 0.05**2 + 33.3 * 0.05  # ramp to v_max at t = 0.05 s
    assert nxt[1] == 33.3 and nxt[0] == pytest.approx(10.0 + 33.2 * 0.1 - ego)
    assert terminal([0.0, 1.0, 0.0]) and not terminal([1e-9, 1.0, 0.0])
    assert reward([22.0, 10.0, 0.0], False) == pytest.approx(10 / 33.3)
    assert reward([11.0, 10.0, 0.0], True) == pytest.approx(10 / 33.3 - 2.5 - 100)


def test_env_constants_are_its_arguments_and_default_to_the_domains() -> None:
    assert TailgatingEnv().constants == TailgatingConstants()
    env = TailgatingEnv(dt=0.2, v_max=30.0, h_safe=1.5, lead_accel_limits=(-3.0, 1.0))
    assert env.constants == TailgatingConstants(
        dt=0.2, v_max=30.0, h_safe=1.5, lead_accel_limits=(-3.0, 1.0)
    )
    law, env = IDMLaw(), TailgatingEnv()
    assert (law.v0, law.s0) == (env.v_max, env.s0)  # the IDM defaults follow the domain's


def test_transition_batched_equals_looped() -> None:
    rng = np.random.default_rng(3)
    states = np.column_stack(
        [rng.uniform(0, 80, 50), rng.uniform(0, 33.3, 50), rng.uniform(-10, 10, 50)]
    )
    states[:, 2] = np.clip(states[:, 2], -states[:, 1], 33.3 - states[:, 1])
    actions, lead = rng.uniform(-6, 2, (50, 1)), rng.uniform(-6, 1.5, 50)
    batch = transition(states, actions, lead)
    for i in range(50):
        np.testing.assert_allclose(batch[i], transition(states[i], actions[i], lead[i]))
    assert np.all((batch[:, 1] >= 0) & (batch[:, 1] <= 33.3))
    assert np.all((batch[:, 1] + batch[:, 2] >= -1e-12) & (batch[:, 1] + batch[:, 2] <= 33.3))
    a = idm_acceleration(states)
    np.testing.assert_allclose(a, [idm_acceleration(s) for s in states])


def test_start_distribution() -> None:
    env = TailgatingEnv()
    starts = np.array([env.reset(seed=s)[0] for s in range(200)], dtype=np.float64)
    g, v, dv = starts.T
    assert np.all((v >= 20) & (v <= 28)) and np.all(dv == 0)
    ratio = g / safe_distance(v)
    assert np.all((ratio >= 1 - 1e-6) & (ratio <= 2 + 1e-6)) and ratio.std() > 0.2


def test_options_set_the_state_and_lead_speed() -> None:
    env = TailgatingEnv(braking_rate=0.0)
    obs, info = env.reset(seed=0, options={"state": (30.0, 20.0, 5.0)})
    np.testing.assert_array_equal(obs, np.float32([30.0, 20.0, 5.0]))
    assert info["lead_speed"] == 25.0


@pytest.mark.parametrize(
    "options",
    [
        {"state": (0.0, 20.0, 0.0)},  # already collided
        {"state": (10.0, 40.0, 0.0)},  # faster than v_max
        {"state": (10.0, 5.0, -6.0)},  # the lead would reverse
        {"state": (10.0, 20.0)},  # too few values
        {"state": (10.0, np.nan, 0.0)},
        {"state": (2e4, 20.0, 0.0)},  # beyond the gap sensor's range
        {"gap": 10.0},  # unknown key
    ],
)
def test_bad_options_raise(options: dict) -> None:
    with pytest.raises(ValueError):
        gym.make(ENV_ID).reset(seed=0, options=options)


def test_action_validation_and_clipping() -> None:
    env = TailgatingEnv()
    env.reset(seed=0)
    for bad in ([np.nan], [-np.inf], [1.0, 1.0]):
        with pytest.raises(ValueError):
            env.step(np.array(bad))
    a, b = TailgatingEnv(), TailgatingEnv()
    a.reset(seed=1)
    b.reset(seed=1)
    np.testing.assert_array_equal(a.step(np.array([-50.0]))[0], b.step(np.array([-6.0]))[0])
    for kwargs in ({"a_min": 1.0}, {"h_safe": -1.0}, {"lead_speed_range": (15.0, 40.0)}):
        with pytest.raises(ValueError):
            TailgatingEnv(**kwargs)


@pytest.mark.parametrize("name", ["idm", "time-gap"])
def test_reference_controllers_never_collide(name: str) -> None:
    env = gym.make(ENV_ID)
    agent = lazyrl.make_agent(name, env, seed=0)
    assert isinstance(agent, IDMAgent if name == "idm" else TimeGapAgent)
    agent.learn(env, trials=5)
    assert [h["failure"] for h in agent.history_] == [0] * 5
    assert [h["collision"] for h in agent.history_] == [0] * 5
    assert [h["length"] for h in agent.history_] == [1200] * 5
    assert sum(h["lead_braking"] for h in agent.history_) > 0  # tested against hard braking


def test_controllers_follow_their_laws() -> None:
    env = TailgatingEnv()
    tg = TimeGapAgent(env)
    assert isinstance(tg.law, TimeGapLaw)
    assert tg.predict([30.0, 10.0, 1.0])[0] == pytest.approx(0.1 * (30 - 22) + 0.5)
    assert tg.predict([0.5, 30.0, -10.0])[0] == pytest.approx(-6.0, abs=1e-6)
    idm = IDMAgent(env)
    assert isinstance(idm.law, IDMLaw) and (idm.law.v0, idm.law.s0) == (env.v_max, env.s0)
    # free road far behind: IDM's free acceleration toward v0 = v_max
    assert idm.predict([1e6, 0.0, 0.0])[0] == pytest.approx(1.5)
    # at the IDM equilibrium gap s* = s0 + vT (Δv = 0) the interaction cancels the target
    v = 20.0
    a = idm.predict([2.0 + 2.0 * v, v, 0.0])[0]
    assert a == pytest.approx(1.5 * (1 - (v / 33.3) ** 4 - 1.0))
    for controller in (idm_controller, time_gap_controller):
        with pytest.raises(TypeError, match="TailgatingEnv"):
            controller(gym.make("lazyrl/LaneFollowing-v0"))
    with pytest.raises(TypeError, match="TailgatingEnv"):
        IDMAgent(gym.make("lazyrl/LaneFollowing-v0"))


def test_the_agents_take_their_controllers_parameters() -> None:
    env = TailgatingEnv()
    idm = lazyrl.make_agent("idm", env, T=1.5, v0=30.0)
    assert (idm.law.T, idm.law.v0, idm.law.a_max) == (1.5, 30.0, 1.5)
    assert lazyrl.make_agent("time-gap", env, k2=0.25).law.k2 == 0.25
    assert list(inspect.signature(IDMAgent).parameters) == [
        "env", "seed", "T", "a_max", "b", "delta", "v0", "s0"]
    with pytest.raises(ValueError, match=r"no parameter\(s\) \['k3'\]"):
        lazyrl.make_agent("time-gap", env, k3=1.0)
    with pytest.raises(ValueError, match="k1"):
        TimeGapAgent(env, k1=-1.0)


def test_render_frame() -> None:
    env = gym.make(ENV_ID, render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert isinstance(frame, np.ndarray) and frame.dtype == np.uint8 and frame.shape[2] == 3
    assert len(np.unique(frame.reshape(-1, 3), axis=0)) == 4  # road, ego, lead, d_safe mark
