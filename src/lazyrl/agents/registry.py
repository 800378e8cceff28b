"""Agents by name: :func:`make_agent` and :func:`list_agents` (SB3-style factory).

A registered name is a factory (a class or function, given as ``"module:callable"`` and
imported only when made, so ``import lazyrl`` stays light) plus, for a *preset*, the settings
it applies (``ps-100`` is the ``ps`` agent with Figure 3's large budget) and the settings it
fixes (``kr-q`` fixes the smoother). The built-in agents and presets are in
:mod:`lazyrl.agents.presets`.
"""

from __future__ import annotations

import importlib
import inspect
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym

from lazyrl._validation import check_seed
from lazyrl.types import Agent


@dataclass(frozen=True)
class AgentSpec:
    """One registered agent."""

    name: str
    """The name passed to :func:`make_agent`."""
    factory: str | Callable[..., Agent]
    """``"module:callable"`` or a callable ``(env, seed=None, **params) -> Agent``."""
    summary: str
    """One line for ``lazyrl list``."""
    learns: bool = True
    """``False`` for reference controllers whose ``learn`` does nothing."""
    defaults: Mapping[str, Any] = field(default_factory=dict)
    """Settings the name applies before the user's (flat names or nested components,
    :mod:`lazyrl.agents.settings`)."""
    fixed: tuple[str, ...] = ()
    """Flat names of settings the name defines, which a user may not override."""

    def load(self) -> Callable[..., Agent]:
        """Import and return the factory."""
        if callable(self.factory):
            return self.factory
        module, _, attr = self.factory.partition(":")
        return getattr(importlib.import_module(module), attr)


_REGISTRY: dict[str, AgentSpec] = {}


def register_agent(
    name: str, factory: str | Callable[..., Agent], summary: str, *, learns: bool = True,
    defaults: Mapping[str, Any] | None = None, fixed: tuple[str, ...] = (),
) -> None:
    """Register an agent factory (or a preset of one) under ``name``, replacing any earlier
    one; see :class:`AgentSpec`."""
    if not name or not isinstance(name, str):
        raise ValueError(f"agent name must be a non-empty string, got {name!r}")
    _REGISTRY[name] = AgentSpec(name, factory, summary, learns, dict(defaults or {}),
                                tuple(fixed))


def register_spec(spec: AgentSpec) -> None:
    """Register a whole :class:`AgentSpec` (a worker process re-registering what its parent's
    registry held, presets' settings included)."""
    _REGISTRY[spec.name] = spec


def list_agents() -> list[str]:
    """Names of every registered agent, sorted."""
    return sorted(_REGISTRY)


def agent_spec(name: str) -> AgentSpec:
    """The :class:`AgentSpec` of ``name``; ``ValueError`` naming the known agents if none."""
    try:
        return _REGISTRY[name]
    except KeyError:
        raise ValueError(
            f"unknown agent {name!r}; known agents: {', '.join(list_agents())}"
        ) from None


def make_agent(name: str, env: gym.Env | str, seed: int | None = None, **params: Any) -> Agent:
    """Build the agent registered as ``name`` for ``env``.

    Parameters
    ----------
    name : str
        A name from :func:`list_agents`.
    env : gymnasium.Env or str
        The env (or a registered env id, made with :func:`gymnasium.make`).
    seed : int or None
        Seeds the agent's random streams (an integer >= 0).
    **params
        The agent's constructor parameters; each is checked by the agent, none is
        coerced (``k=2.7`` or ``alpha="0.5"`` is refused, naming the parameter).

    Raises
    ------
    ValueError
        On an unknown agent or a parameter the agent does not take (the message lists
        the ones it does).
    TypeError, ValueError
        On a bad seed or parameter value, naming it, its value and what it accepts.
    """
    seed = check_seed(seed)
    spec = agent_spec(name)
    factory = spec.load()
    if isinstance(env, str):
        env = gym.make(env)
    settings = settings_of(spec, params)
    agent = factory(env, seed=seed, **settings)
    # what the agent was made as, for its checkpoints' metadata (docs/checkpoints.md)
    setattr(agent, "make_name_", name)  # noqa: B010 (Agent is a Protocol)
    setattr(agent, "make_params_", dict(params))  # noqa: B010
    spec_of_env = getattr(env, "spec", None)
    setattr(agent, "make_env_", getattr(spec_of_env, "id", None))  # noqa: B010
    return agent


def settings_of(spec: AgentSpec, params: Mapping[str, Any]) -> dict[str, Any]:
    """The keyword arguments :func:`make_agent` passes ``spec``'s factory: the preset's
    settings with the user's ``params`` on top, nested by component for a learning agent.

    Raises
    ------
    ValueError
        On a parameter the agent does not take (the message lists the ones it does) or one
        the preset fixes.
    """
    from lazyrl.agents.settings import flat, merged, nest

    factory = spec.load()
    components = getattr(factory, "COMPONENTS", None)
    if components is None:  # a plain factory: its signature says what it takes
        _check_signature(spec.name, factory, params)
        return {**spec.defaults, **params}
    top = tuple(getattr(factory, "TOP", ()))
    try:
        user = nest(params, components, top)
    except ValueError as exc:
        raise ValueError(f"agent {spec.name!r} has {exc}") from None
    touched = set(params) | {flat(f, c) for c in components
                             for f in (user.get(c) or {}) if isinstance(user.get(c), dict)}
    clash = sorted(touched & set(spec.fixed))
    if clash:
        raise ValueError(f"the {spec.name} agent fixes {clash}; choose another agent name "
                         f"for other values (lazyrl list)")
    return merged(nest(spec.defaults, components, top), user)


def check_params(name: str, params: Mapping[str, Any]) -> None:
    """Refuse the parameters the agent registered as ``name`` does not take, or that it
    fixes (the runner's preflight check; :func:`make_agent` makes the same check).

    Raises
    ------
    ValueError
        Naming the parameter and listing the ones the agent takes.
    """
    settings_of(agent_spec(name), params)


def _check_signature(name: str, factory: Callable[..., Any], params: Mapping[str, Any]) -> None:
    try:
        signature = inspect.signature(factory)
    except (TypeError, ValueError):  # builtins without a signature: let the call decide
        return
    accepted = [
        p.name
        for p in signature.parameters.values()
        if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY) and p.name not in ("env", "seed")
    ]
    if any(p.kind is p.VAR_KEYWORD for p in signature.parameters.values()):
        return
    unknown = sorted(set(params) - set(accepted))
    if unknown:
        raise ValueError(
            f"agent {name!r} has no parameter(s) {unknown}; it takes: "
            f"{', '.join(accepted) or '(none)'}"
        )
