"""Every constructor parameter of every registered agent is checked, never coerced.

A bad value raises ``TypeError`` (wrong type) or ``ValueError`` (right type, out of range)
with a message of one form, ``"<name> must be <what it accepts>, got <value> (<type>)"``;
numpy integers, floats and bools stand in for Python ones. The parameters and their kinds
are read from the factories' signatures, so a new parameter is covered (or this test fails
asking for its kind) without editing the table below.
"""

from __future__ import annotations

import dataclasses
import inspect
import math
import re
from typing import Any

import gymnasium as gym
import numpy as np
import pytest

import lazyrl  # noqa: F401  (registers the lazyrl envs)
from lazyrl.agents import list_agents, make_agent
from lazyrl.agents.registry import agent_spec
from lazyrl.agents.settings import COMPONENTS, flat

CC_A = "lazyrl/CartCenteringSmall-v0"
TAILGATING = "lazyrl/Tailgating-v0"
ENV_OF = {"idm": TAILGATING, "time-gap": TAILGATING}
"""The env each agent is built on (cart-centering unless named here)."""

VALID_FOR_NONE_DEFAULT: dict[str, Any] = {
    "max_instances": 50,
    "ms_per_step": 5.0,
    "max_backups_per_step": 200,  # at least the plain names' 100 backups per step
    "plan_alpha": 0.5,
    "plan_inserts_per_step": 1,
    "act_horizon": 20,
    "act_hold": 2,
    "v0": 30.0,
    "s0": 2.0,
}
"""A valid value of each parameter whose default is None."""

OTHER_KINDS = {"obs_bounds", "structure"}
"""Parameters that are neither numbers, bools nor choices (tested on their own below)."""

BAD_INT = [2.7, True, "abc", 2.0, [3]]
BAD_FLOAT = ["0.5", [0.5], math.nan, math.inf, "fast", True]
BAD_BOOL = ["yes", 1, 0, None, 1.0]
BAD_CHOICE = ["no-such-choice", 3]


def _factory(name: str) -> Any:
    return agent_spec(name).load()


def _kind(annotation: str) -> str:
    base = annotation.replace(" | None", "").strip()
    return {"int": "int", "float": "float", "bool": "bool", "str": "choice"}.get(base, "other")


def _signature_rows(factory: Any) -> list[tuple[str, str, Any]]:
    """``(parameter, annotation, default)`` of a plain factory, or of a learning agent's
    settings: its own keywords and every flat name of its components' dataclasses."""
    rows = []
    for p in inspect.signature(factory).parameters.values():
        if p.name in ("env", "seed") or p.kind is p.VAR_KEYWORD:
            continue
        if p.name in getattr(factory, "COMPONENTS", ()):
            continue  # a whole component (a dataclass or mapping): its fields follow
        rows.append((p.name, str(p.annotation), p.default))
    for component in getattr(factory, "COMPONENTS", ()):
        for f in dataclasses.fields(COMPONENTS[component]):
            rows.append((flat(f.name, component), str(f.type), f.default))
    return rows


def _parameters() -> list[tuple[str, str, str, Any, bool]]:
    """``(agent, parameter, kind, default, optional)`` for every agent's every parameter
    (the presets, which only apply settings of these agents, are left out)."""
    rows = []
    for agent in list_agents():
        spec = agent_spec(agent)
        if agent.startswith("test-") or any(agent.startswith(f"{other}-")
                                            for other in list_agents()):
            continue  # registered by other tests, or a preset of another agent (ps-100)
        for name, annotation, default in _signature_rows(_factory(agent)):
            if name in spec.fixed:
                continue
            kind = _kind(annotation)
            assert kind != "other" or name in OTHER_KINDS, (
                f"{agent}: parameter {name} has annotation {annotation!r}; give it a kind")
            if kind != "other":
                rows.append((agent, name, kind, default, "None" in annotation))
    return rows


PARAMETERS = _parameters()
AGENTS = sorted({row[0] for row in PARAMETERS} | {"random"})


def _env(agent: str) -> gym.Env:
    return gym.make(ENV_OF.get(agent, CC_A))


def _bad_values(kind: str, optional: bool) -> list[Any]:
    bad = {"int": BAD_INT, "float": BAD_FLOAT, "bool": BAD_BOOL, "choice": BAD_CHOICE}[kind]
    return bad if optional or kind == "bool" else [*bad, None]


def _named(message: str, name: str, value: Any) -> bool:
    """Whether ``message`` has the one form, naming ``name`` and the value."""
    return bool(re.search(rf"(^|\W){re.escape(name)} must be .+, got ", message)) and (
        repr(value) in message)


def test_every_agent_has_its_parameters_listed():
    assert {"kr-q", "lwr-q", "nn-q", "ps", "dyna", "lookahead", "lqr", "idm",
            "time-gap"} <= {row[0] for row in PARAMETERS}
    assert len(PARAMETERS) > 150  # the model-based agents alone take ~55 each


@pytest.mark.parametrize(("agent", "name", "kind", "default", "optional"), PARAMETERS,
                         ids=[f"{r[0]}-{r[1]}" for r in PARAMETERS])
def test_bad_values_are_refused_naming_the_parameter(agent, name, kind, default, optional):
    env = _env(agent)
    for value in _bad_values(kind, optional):
        with pytest.raises((TypeError, ValueError)) as info:
            make_agent(agent, env, seed=0, **{name: value})
        assert _named(str(info.value), name, value), (value, str(info.value))
        wrong_kind = kind in ("int", "bool") or isinstance(value, (str, list, bool)) or (
            value is None)
        if kind != "choice" and wrong_kind:  # the wrong kind of value, not a bad number
            assert info.type is TypeError, (value, str(info.value))


@pytest.mark.parametrize(("agent", "name", "kind", "default", "optional"),
                         [r for r in PARAMETERS if r[2] != "choice"],
                         ids=[f"{r[0]}-{r[1]}" for r in PARAMETERS if r[2] != "choice"])
def test_numpy_scalars_stand_in_for_python_ones(agent, name, kind, default, optional):
    env = _env(agent)
    value = VALID_FOR_NONE_DEFAULT[name] if default is None else default
    as_numpy = {"int": np.int64, "float": np.float64, "bool": np.bool_}[kind](value)
    python = make_agent(agent, env, seed=0, **{name: value})
    numpy = make_agent(agent, env, seed=0, **{name: as_numpy})
    stored = [v for v in vars(numpy).values() if isinstance(v, (int, float, bool))]
    assert all(type(v) in (int, float, bool) for v in stored)  # numpy scalars are converted
    obs = np.zeros(env.observation_space.shape)
    np.testing.assert_array_equal(python.predict(obs), numpy.predict(obs))


@pytest.mark.parametrize("agent", AGENTS)
@pytest.mark.parametrize("seed", ["abc", 2.7, True, -1, [1, 2]])
def test_bad_seeds_are_refused_naming_the_seed(agent, seed):
    with pytest.raises((TypeError, ValueError)) as info:
        make_agent(agent, _env(agent), seed=seed)
    assert _named(str(info.value), "seed", seed), str(info.value)


@pytest.mark.parametrize("agent", AGENTS)
def test_numpy_seeds_equal_python_seeds(agent):
    env = _env(agent)
    obs = np.zeros(env.observation_space.shape)
    a = make_agent(agent, env, seed=np.int64(3))
    b = make_agent(agent, env, seed=3)
    np.testing.assert_array_equal(a.predict(obs, deterministic=False),
                                  b.predict(obs, deterministic=False))


@pytest.mark.parametrize("agent", ["kr-q", "nn-q", "ps"])
def test_obs_bounds_and_structure_are_checked(agent):
    env = _env(agent)
    with pytest.raises(ValueError, match="obs_bounds"):
        make_agent(agent, env, obs_bounds="abc")
    with pytest.raises(TypeError, match="obs_bounds high must hold real numbers"):
        make_agent(agent, env, obs_bounds=([0.0, 0.0], [1.0, "x"]))
    with pytest.raises(ValueError, match="obs_bounds low must have shape"):
        make_agent(agent, env, obs_bounds=([[0.0, 0.0]], [1.0, 1.0]))
    if agent == "ps":
        with pytest.raises(TypeError, match="structure"):
            make_agent(agent, env, structure="abc")


def test_the_issue_examples():
    env = _env("kr-q")
    for params, text in [
        ({"k": 2.7}, "k must be an integer >= 1, got 2.7 (float)"),
        ({"k": True}, "k must be an integer >= 1, got True (bool)"),
        ({"max_instances": 10.9}, "max_instances must be None or an integer >= 1, got 10.9"),
        ({"alpha": "0.5"}, "alpha must be a finite real number >= 0, got '0.5' (str)"),
        ({"k": "abc"}, "k must be an integer >= 1, got 'abc' (str)"),
        ({"tau": "fast"}, "tau must be a finite real number > 0, got 'fast' (str)"),
        ({"alpha": [0.5]}, "alpha must be a finite real number >= 0, got [0.5] (list)"),
        ({"seed": "abc"}, "seed must be None or an integer >= 0, got 'abc' (str)"),
    ]:
        with pytest.raises((TypeError, ValueError)) as info:
            make_agent("kr-q", env, **params)
        assert text in str(info.value)
    with pytest.raises(TypeError, match=r"fallback must be a bool \(True or False\), got 'yes'"):
        make_agent("ps", env, fallback="yes")
