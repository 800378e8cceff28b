"""Agents by name: :func:`make_agent` and :func:`list_agents` (SB3-style factory).

Built-in agents are registered as ``"module:callable"`` strings and imported only
when made, so ``import lazyrl`` stays light.
"""

from __future__ import annotations

import importlib
import inspect
from collections.abc import Callable
from dataclasses import dataclass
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

    def load(self) -> Callable[..., Agent]:
        """Import and return the factory."""
        if callable(self.factory):
            return self.factory
        module, _, attr = self.factory.partition(":")
        return getattr(importlib.import_module(module), attr)


_REGISTRY: dict[str, AgentSpec] = {}


def register_agent(
    name: str, factory: str | Callable[..., Agent], summary: str, *, learns: bool = True
) -> None:
    """Register an agent factory under ``name`` (replacing any earlier one)."""
    if not name or not isinstance(name, str):
        raise ValueError(f"agent name must be a non-empty string, got {name!r}")
    _REGISTRY[name] = AgentSpec(name, factory, summary, learns)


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
    factory = agent_spec(name).load()
    if isinstance(env, str):
        env = gym.make(env)
    _check_params(name, factory, params)
    agent = factory(env, seed=seed, **params)
    # what the agent was made with, for its checkpoints' metadata (docs/checkpoints.md)
    setattr(agent, "make_params_", dict(params))  # noqa: B010 (Agent is a Protocol)
    return agent


def _check_params(name: str, factory: Callable[..., Any], params: dict[str, Any]) -> None:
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


def _register_builtins() -> None:
    register_agent(
        "random",
        "lazyrl.agents.reference:RandomAgent",
        "uniform random actions (any Box env)",
        learns=False,
    )
    register_agent(
        "lqr",
        "lazyrl.agents.reference:LQRAgent",
        "LQR reference: cart-centering, cart-pole (about upright), lane following "
        "(plus curvature feed-forward)",
        learns=False,
    )
    register_agent(
        "idm",
        "lazyrl.agents.reference:IDMAgent",
        "Intelligent Driver Model reference for tailgating",
        learns=False,
    )
    register_agent(
        "time-gap",
        "lazyrl.agents.reference:TimeGapAgent",
        "constant-time-gap ACC law reference for tailgating",
        learns=False,
    )
    register_agent(
        "kr-q",
        "lazyrl.agents.instance_sarsa:make_kr_q",
        "instance-based SARSA, kernel-regression Q-function (§2)",
    )
    register_agent(
        "lwr-q",
        "lazyrl.agents.instance_sarsa:make_lwr_q",
        "instance-based SARSA, locally-weighted-regression Q-function (§2)",
    )
    register_agent(
        "nn-q",
        "lazyrl.agents.neural_q:NeuralQ",
        "SARSA with a one-hidden-layer tanh network, the Figure 1 baseline (§2)",
    )
    register_agent(
        "ps",
        "lazyrl.agents.model_based:make_ps",
        "model-based SARSA with a DPN model and continuous prioritized sweeping (§4)",
    )
    register_agent(
        "dyna",
        "lazyrl.agents.model_based:make_dyna",
        "model-based SARSA with a DPN model and random (Dyna) planning backups (§4)",
    )
    register_agent(
        "lookahead",
        "lazyrl.agents.model_based:make_lookahead",
        "model-based SARSA with a DPN model and N-step lookahead backups (§4)",
    )


_register_builtins()
