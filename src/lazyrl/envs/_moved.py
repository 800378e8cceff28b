"""Old names of the reference agents, which lived in the domain modules before the agents
moved to :mod:`lazyrl.agents.reference` (transitional: remove once no caller uses them).

A domain package sets ``__getattr__ = moved_agents(__name__, {...})``: the agent module is
imported only when an old name is asked for, so loading :mod:`lazyrl.envs` never imports
:mod:`lazyrl.agents`.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping
from typing import Any


def moved_agents(module: str, names: Mapping[str, str]) -> Callable[[str], Any]:
    """A module ``__getattr__`` resolving each old name in ``names`` to its new name in
    :mod:`lazyrl.agents.reference`."""

    def __getattr__(name: str) -> Any:
        if name in names:
            return getattr(importlib.import_module("lazyrl.agents.reference"), names[name])
        raise AttributeError(f"module {module!r} has no attribute {name!r}")

    return __getattr__
