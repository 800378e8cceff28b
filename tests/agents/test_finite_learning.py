"""Everything stays finite: every learner, driven by random transitions with extreme but
finite observations (inside the scale bounds, beyond them, up to ±1.8e308), random
terminations and rewards up to ±1e6, keeps every stored number finite — memory values and
points, DPN coefficients and statistics, network weights, queue priorities, planner and
exploration state — and any input it refuses leaves it exactly as it was.

The transitions reach the agents as an env would give them (:class:`ScriptedEnv` through
``learn``, so the model-based agents also learn their model and plan), and then through
the public ``update``.
"""

from __future__ import annotations

import math
import pickle
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scripted_env import ScriptedEnv

import lazyrl  # noqa: F401  (registers the lazyrl envs)
from lazyrl.agents import make_agent
from lazyrl.envs import structure_for

CONFIGS: dict[str, tuple[str, dict[str, Any]]] = {
    **{name: (name, {}) for name in ("kr-q", "lwr-q", "nn-q", "ps", "dyna", "lookahead")},
    "ps-mcmc": ("ps", {"predecessors": "mcmc", "mcmc_chains": 2}),
    "ps-lwr-mean": ("ps", {"smoother": "lwr", "batch_update": "mean"}),
    "lookahead-cc-structure": ("lookahead", {"structure": "cart-centering"}),
}
"""Each learner, plus the planners' other predecessor sampler, batch rule and a shipped
expert structure (cart-centering's: its variables line up with the script's 2 + 1)."""
BOUNDS = ([-1.0, -1.0], [1.0, 1.0])
BIG = float(np.finfo(np.float64).max)

NOT_STATE = ("agent.observation_space", "agent.history_", "agent.memory.search._cands",
             "agent.memory.store.psi._pts", "agent.memory.store.state._pts")
"""Paths that hold no learned state or hold infinities by design: the space's own bounds
(the env's, infinite here), the trial records (NaN marks a statistic with no sample), the
memory's caches and the indexes' unused buffer rows (the live ones are checked through
``memory.points_``)."""
LEGIT_INF = ("agent.planner.last_change_", "agent.memory.search._reach2", "agent.model._y_min",
             "agent.model._y_max")
"""Scalars that are infinite by definition before their first use (checked finite after)."""

coordinate = st.one_of(
    st.floats(-1.0, 1.0),  # inside the scale bounds
    st.floats(-50.0, 50.0),  # beyond them
    st.floats(-1e6, 1e6),
    st.sampled_from([1e6, -1e6, 1e100, -1e300, 1e308, BIG, -BIG]),  # far beyond
)
observation = st.lists(coordinate, min_size=2, max_size=2)
reward = st.one_of(st.floats(-1e6, 1e6), st.sampled_from([1e6, -1e6, 0.0]))
step = st.tuples(observation, reward, st.booleans(), st.just(False))
script = st.lists(step, min_size=1, max_size=10)


def _agent(config: str, env: ScriptedEnv) -> Any:
    name, extra = CONFIGS[config]
    params: dict[str, Any] = {"obs_bounds": BOUNDS, **extra}
    if name in ("ps", "dyna", "lookahead"):
        params.update(plan_after=1, backups_per_step=5)  # plan from the first step on
    if params.get("structure") == "cart-centering":
        params["structure"] = structure_for("lazyrl/CartCenteringSmall-v0")
    return make_agent(name, env, seed=0, **params)


def _non_finite(obj: Any, path: str, seen: set[int], out: list[str]) -> None:
    """Paths of every non-finite float reachable from ``obj`` (outside :data:`NOT_STATE`)."""
    if path.startswith(NOT_STATE) or id(obj) in seen:
        return
    if isinstance(obj, (float, np.floating)):
        if not math.isfinite(obj) and path not in LEGIT_INF:
            out.append(f"{path} = {obj}")
        return
    if isinstance(obj, np.ndarray):
        if obj.dtype.kind == "f" and not np.all(np.isfinite(obj)):
            out.append(f"{path} {obj.shape}")
        return
    if isinstance(obj, (str, bytes, int, bool, type(None), np.random.Generator)):
        return
    seen.add(id(obj))
    if isinstance(obj, dict):
        for k, v in obj.items():
            _non_finite(v, f"{path}[{k!r}]", seen, out)
    elif isinstance(obj, (list, tuple, set, frozenset)):
        for i, v in enumerate(obj):
            _non_finite(v, f"{path}[{i}]", seen, out)
    elif hasattr(obj, "__dict__"):
        for k, v in vars(obj).items():
            _non_finite(v, f"{path}.{k}", seen, out)


def _assert_finite(agent: Any) -> None:
    bad: list[str] = []
    _non_finite(agent, "agent", set(), bad)
    assert bad == []
    if hasattr(agent, "memory"):
        assert np.all(np.isfinite(agent.memory.points_))
        assert np.all(np.isfinite(agent.memory.values_))
    if hasattr(agent, "planner") and hasattr(agent.planner, "queue"):
        queue = agent.planner.queue
        assert np.all(np.isfinite([entry[0] for entry in queue._entries.values()]))
        assert math.isfinite(queue.total_priority)


def _refused(agent: Any) -> None:
    """Bad inputs to every public entry point: refused, the agent byte for byte unchanged."""
    before = pickle.dumps(agent)
    obs, act = np.zeros(2), np.zeros(1)
    for args in [
        (obs, act, math.nan, obs, False, act),
        (obs, act, math.inf, obs, True, None),
        (obs, act, "1", obs, False, act),
        ([[0.0, 0.0]], act, 0.0, obs, False, act),
        (obs, act, 0.0, [0.0, math.nan], False, act),
        (obs, [5.0], 0.0, obs, False, act),
        (obs, act, 0.0, obs, "no", act),
    ]:
        with pytest.raises((TypeError, ValueError)):
            agent.update(*args)
    for bad_obs in ([[0.0, 0.0]], [0.0, math.nan], ["a", "b"], [True, False]):
        with pytest.raises((TypeError, ValueError)):
            agent.predict(bad_obs)
    assert pickle.dumps(agent) == before


@pytest.mark.parametrize("config", list(CONFIGS))
@settings(max_examples=25, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(steps=script, updates=st.lists(step, min_size=1, max_size=5))
def test_everything_stays_finite(config, steps, updates):
    env = ScriptedEnv([0.0, 0.0], steps)
    agent = _agent(config, env)
    agent.learn(env, trials=2)
    _assert_finite(agent)
    for next_obs, r, terminated, _ in updates:  # the public update, after learning
        obs = agent._check_obs(next_obs)
        act = agent.predict(obs, deterministic=False)
        agent.update(next_obs, act, r, obs, terminated, None if terminated else act)
        assert np.all(np.isfinite(agent.predict(next_obs)))
    _assert_finite(agent)
    _refused(agent)
