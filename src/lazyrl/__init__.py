"""lazyrl — sample-efficient reinforcement learning in continuous spaces.

The system of Forbes & Andre, "Practical reinforcement learning in continuous domains":
instance-based Q-functions, learned dynamic probabilistic network models and
prioritized sweeping. Importing the package registers its Gymnasium environments.
"""

from lazyrl import envs as envs
from lazyrl._version import __version__
from lazyrl.agents import list_agents, make_agent, register_agent
from lazyrl.checkpoint import load_agent
from lazyrl.envs import ENV_IDS

__all__ = [
    "ENV_IDS",
    "__version__",
    "list_agents",
    "load_agent",
    "make_agent",
    "register_agent",
    "run_experiment",
]


def __getattr__(name: str) -> object:
    # run_experiment pulls in joblib, matplotlib and the runner: import it on first use.
    if name == "run_experiment":
        from lazyrl.experiments.runner import run_experiment

        return run_experiment
    raise AttributeError(f"module 'lazyrl' has no attribute {name!r}")
