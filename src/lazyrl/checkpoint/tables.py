"""What a checkpoint may name: the fixed tables of classes and functions (``docs/checkpoints.md``).

A checkpoint names objects' classes and a few functions as text; these tables, written in
code, are the only things such a name can resolve to — never an import of a name read from a
file. :func:`class_table` holds lazyrl's own agents, memories, models, planners and settings
and ``gymnasium.spaces.Box`` (plus a user's classes from :func:`register_checkpoint_class`);
:func:`function_table` the operators and functions of feature expressions and the kernels.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from typing import Any

import numpy as np

__all__ = ["ALLOWED_DTYPE_KINDS", "BIT_GENERATORS", "check_dtype", "class_name", "class_table",
           "defines", "function_table", "register_checkpoint_class"]

ALLOWED_DTYPE_KINDS = frozenset("biuf")
"""numpy dtype kinds an array or scalar may have: boolean, signed, unsigned, floating."""

# Classes lazyrl saves, as "module:qualname" resolved in code (never from a file's text).
_BUILTIN_CLASSES = (
    "lazyrl.agents.instance_sarsa:InstanceSarsa",
    "lazyrl.agents.model_based:ModelBasedAgent",
    "lazyrl.agents.neural_q:NeuralQ",
    "lazyrl.agents.neural_q:MLPParams",
    "lazyrl.agents.reference:RandomAgent",
    "lazyrl.agents.exploration:GaussianExploration",
    "lazyrl.agents.instance_sarsa:InstanceLearner",
    "lazyrl.agents.neural_q:NeuralQFunction",
    "lazyrl.agents.settings:ExplorationConfig",
    "lazyrl.agents.settings:NetworkConfig",
    "lazyrl.agents.settings:ModelConfig",
    "lazyrl.agents.settings:PlannerConfig",
    "lazyrl.memory.config:MemoryConfig",
    "lazyrl.agents.reference:LQRAgent",
    "lazyrl.agents.reference:IDMAgent",
    "lazyrl.agents.reference:TimeGapAgent",
    "lazyrl.envs.control:LinearFeedback",
    "lazyrl.envs.lane_following.control:LaneKeepingLaw",
    "lazyrl.envs.tailgating.control:IDMLaw",
    "lazyrl.envs.tailgating.control:TimeGapLaw",
    "lazyrl.memory.qfunction:InstanceQ",
    "lazyrl.memory.index:NeighbourIndex",
    "lazyrl.memory.scaling:UnitBoxScaler",
    "lazyrl.model.dpn:DPN",
    "lazyrl.model.dpn:MeanNext",
    "lazyrl.model.estimators:GaussianBank",
    "lazyrl.model.estimators:LogisticNode",
    "lazyrl.model.features:FeatureProgram",
    "lazyrl.model.graph:CompiledGraph",
    "lazyrl.model.structure:Node",
    "lazyrl.model.structure:Structure",
    "lazyrl.planning.predecessors:Predecessors",
    "lazyrl.planning.predecessors:PredecessorSampler",
    "lazyrl.planning.candidates:RandomCandidates",
    "lazyrl.planning.candidates:RunningGaussian",
    "lazyrl.planning.base:Budget",
    "lazyrl.planning.base:PlanStats",
    "lazyrl.planning.planners:RandomPlanner",
    "lazyrl.planning.planners:LookaheadPlanner",
    "lazyrl.planning.queue:CellQueue",
    "lazyrl.planning.sweeping:PrioritizedPlanner",
    "lazyrl.planning.batches:PendingChanges",
    "gymnasium.spaces.box:Box",
)

BIT_GENERATORS: dict[str, type[np.random.BitGenerator]] = {
    "PCG64": np.random.PCG64,
    "PCG64DXSM": np.random.PCG64DXSM,
    "MT19937": np.random.MT19937,
    "Philox": np.random.Philox,
    "SFC64": np.random.SFC64,
}

LEGACY_CLASSES: dict[str, str] = {
    "lazyrl.memory.trees:TreeSet": "lazyrl.memory.index:LegacyTreeSet",
}
"""Names older checkpoints hold for classes that are gone, and what reads them now (the
scipy trees of lazyrl ≤ 0.2's index: dropped, the index rebuilds its trees from its points)."""

_classes: dict[str, type] | None = None
_user_classes: dict[str, type] = {}
_functions: dict[str, Callable[..., Any]] | None = None


def class_name(cls: type) -> str:
    """The name a class is saved under: ``"module:qualname"``."""
    return f"{cls.__module__}:{cls.__qualname__}"


def _resolve(spec: str) -> type:
    module, _, attr = spec.partition(":")
    obj: Any = importlib.import_module(module)
    for part in attr.split("."):
        obj = getattr(obj, part)
    return obj


def class_table() -> dict[str, type]:
    """The classes a checkpoint may hold, by :func:`class_name` (lazyrl's own, then the
    user's from :func:`register_checkpoint_class`)."""
    global _classes
    if _classes is None:
        table = {}
        for spec in _BUILTIN_CLASSES:
            cls = _resolve(spec)
            table[class_name(cls)] = cls
        for old_name, spec in LEGACY_CLASSES.items():
            table[old_name] = _resolve(spec)
        _classes = table
    return {**_classes, **_user_classes}


def register_checkpoint_class(cls: type) -> type:
    """Allow objects of ``cls`` (a user's agent or component) in checkpoints.

    They are saved and restored like lazyrl's own: their ``__dict__`` (or
    ``__getstate__``/``__setstate__`` when the class defines them), which must hold only
    what :mod:`lazyrl.checkpoint.state` can encode. Call it, in code, before saving or
    loading; usable as a class decorator.
    """
    if not isinstance(cls, type):
        raise TypeError(f"register_checkpoint_class takes a class, got {cls!r}")
    _user_classes[class_name(cls)] = cls
    return cls


def function_table() -> dict[str, Callable[..., Any]]:
    """The functions a checkpoint may refer to, by name: the operators, comparisons and
    functions of feature expressions (:mod:`lazyrl.model.features`) and the kernels
    (:mod:`lazyrl.memory.kernels`)."""
    global _functions
    if _functions is None:
        from lazyrl.memory import kernels
        from lazyrl.model import features

        table: dict[str, Callable[..., Any]] = {}
        for kind, ops in (("binary", features._BINARY), ("unary", features._UNARY),
                          ("compare", features._COMPARE)):
            for op, op_fn in ops.items():
                table[f"{kind}:{op.__name__}"] = op_fn
        for name, (fn, _, _) in features.FUNCTIONS.items():
            table[f"feature:{name}"] = fn
        for name, fn in kernels.KERNELS.items():
            table[f"kernel:{name}"] = fn
        for name, fn in kernels.KERNELS_SQ.items():
            table[f"kernel_sq:{name}"] = fn
        _functions = table
    return _functions


def defines(cls: type, name: str) -> bool:
    """Whether ``cls`` overrides ``object``'s ``name`` (``__getstate__``/``__setstate__``)."""
    return getattr(cls, name, None) not in (None, getattr(object, name, None))


def check_dtype(dtype: np.dtype[Any], where: str) -> None:
    if dtype.kind not in ALLOWED_DTYPE_KINDS or dtype.fields is not None or dtype.subdtype:
        raise TypeError(f"{where}: dtype {dtype} cannot be saved (only bool, int, float)")
