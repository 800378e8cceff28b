"""Agents: reference controllers and learners behind one interface (``make_agent``)."""

from lazyrl.agents.base import BaseAgent
from lazyrl.agents.presets import register_builtins as _register_builtins
from lazyrl.agents.reference import RandomAgent, ReferenceAgent, make_lqr
from lazyrl.agents.registry import AgentSpec, agent_spec, list_agents, make_agent, register_agent

_register_builtins()  # the built-in agents and presets (lazyrl.agents.presets)

_LAZY = {
    "InstanceSarsa": "lazyrl.agents.instance_sarsa",
    "ModelBasedAgent": "lazyrl.agents.model_based",
    "NeuralQ": "lazyrl.agents.neural_q",
    "SarsaAgent": "lazyrl.agents.sarsa",
    "LQRAgent": "lazyrl.agents.reference",
    "IDMAgent": "lazyrl.agents.reference",
    "TimeGapAgent": "lazyrl.agents.reference",
}
"""The agent classes, imported when first asked for (``from lazyrl.agents import
ModelBasedAgent``): the learners pull in the compiled memory, the model and the planners,
which ``import lazyrl`` alone need not load."""


def __getattr__(name: str) -> object:
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'lazyrl.agents' has no attribute {name!r}")

__all__ = [
    "AgentSpec",
    "BaseAgent",
    "IDMAgent",
    "InstanceSarsa",
    "LQRAgent",
    "ModelBasedAgent",
    "NeuralQ",
    "RandomAgent",
    "ReferenceAgent",
    "SarsaAgent",
    "TimeGapAgent",
    "agent_spec",
    "list_agents",
    "make_agent",
    "make_lqr",
    "register_agent",
]
