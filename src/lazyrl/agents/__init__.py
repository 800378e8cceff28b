"""Agents: reference controllers and learners behind one interface (``make_agent``)."""

from lazyrl.agents.base import BaseAgent
from lazyrl.agents.presets import register_builtins as _register_builtins
from lazyrl.agents.reference import RandomAgent, ReferenceAgent, make_lqr
from lazyrl.agents.registry import AgentSpec, agent_spec, list_agents, make_agent, register_agent

_register_builtins()  # the built-in agents and presets (lazyrl.agents.presets)

__all__ = [
    "AgentSpec",
    "BaseAgent",
    "RandomAgent",
    "ReferenceAgent",
    "agent_spec",
    "list_agents",
    "make_agent",
    "make_lqr",
    "register_agent",
]
