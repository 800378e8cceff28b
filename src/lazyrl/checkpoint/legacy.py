"""Reading a lazyrl 0.1 pickle checkpoint, once, to convert it (``lazyrl convert --trust``).

Only :func:`lazyrl.checkpoint.convert_pickle_checkpoint` calls this, and only when the
user has said they trust the file. Even so the unpickler is restricted: it resolves the
classes and functions of the checkpoint tables (:mod:`lazyrl.checkpoint.state`) and the
numpy and builtin constructors that lazyrl 0.1 checkpoints contain, and refuses every other
global before it could be called — ``os.system``, ``builtins.eval``, an import.
"""

from __future__ import annotations

import pickle
from pathlib import Path
from typing import Any

import numpy as np

from lazyrl.checkpoint.tables import class_table, function_table

_OLD_MAGIC = "lazyrl-agent-checkpoint"
_OLD_VERSION = 1

# numpy's and Python's own constructors of arrays, scalars, dtypes and random streams, and the
# builtins a lazyrl 0.1 checkpoint holds; numpy's core module is "numpy.core" in numpy 1 and
# "numpy._core" in numpy 2, and a pickle names the one it was written with
_CORE = {"multiarray": ("_reconstruct", "scalar"), "numeric": ("_frombuffer",)}
_CONSTRUCTORS = {
    ("builtins", "slice"), ("builtins", "set"), ("builtins", "frozenset"),
    ("numpy", "dtype"), ("numpy", "ndarray"),
    ("numpy.random._pickle", "__bit_generator_ctor"),
    ("numpy.random._pickle", "__generator_ctor"),
    ("numpy.random.bit_generator", "SeedSequence"),
    ("numpy.random.bit_generator", "__pyx_unpickle_SeedSequence"),
    ("numpy.random._pcg64", "PCG64"), ("numpy.random._pcg64", "PCG64DXSM"),
    ("numpy.random._mt19937", "MT19937"), ("numpy.random._philox", "Philox"),
    ("numpy.random._sfc64", "SFC64"),
}


def _allowed() -> dict[tuple[str, str], Any]:
    import importlib

    table: dict[tuple[str, str], Any] = {}
    for cls in class_table().values():
        table[(cls.__module__, cls.__qualname__)] = cls
    for fn in function_table().values():
        module = getattr(fn, "__module__", None) or "numpy"  # ufuncs have no __module__
        table[(module, getattr(fn, "__qualname__", fn.__name__))] = fn
        if module == "lazyrl.model.expressions":  # where lazyrl 0.1 defined them
            table[("lazyrl.model.features", fn.__name__)] = fn
        if module.startswith("numpy"):
            table[("numpy", fn.__name__)] = fn
        if module == "_operator":
            table[("operator", fn.__name__)] = fn
    for module, name in _CONSTRUCTORS:
        table[(module, name)] = getattr(importlib.import_module(module), name)
    core = "numpy._core" if np.lib.NumpyVersion(np.__version__) >= "2.0.0" else "numpy.core"
    for sub, names in _CORE.items():
        installed = importlib.import_module(f"{core}.{sub}")
        for name in names:
            for prefix in ("numpy.core", "numpy._core"):
                table[(f"{prefix}.{sub}", name)] = getattr(installed, name)
    return table


class _RestrictedUnpickler(pickle.Unpickler):
    def __init__(self, fh: Any) -> None:
        super().__init__(fh)
        self._table = _allowed()

    def find_class(self, module: str, name: str) -> Any:
        try:
            return self._table[(module, name)]
        except KeyError:
            raise pickle.UnpicklingError(
                f"the pickle names {module}.{name}, which is not part of a lazyrl checkpoint"
            ) from None


def read_pickle_checkpoint(path: Path) -> Any:
    """The agent in a lazyrl 0.1 pickle checkpoint, read by the restricted unpickler.

    Raises
    ------
    ValueError
        Naming the file, when the pickle names a global outside the tables, is not a lazyrl
        0.1 checkpoint, or is damaged.
    """
    try:
        with path.open("rb") as fh:
            payload = _RestrictedUnpickler(fh).load()
    except FileNotFoundError:
        raise
    except Exception as exc:
        raise ValueError(f"{path} cannot be converted: {exc}") from exc
    if not isinstance(payload, dict) or payload.get("magic") != _OLD_MAGIC:
        raise ValueError(f"{path} is not a lazyrl 0.1 checkpoint")
    if payload.get("version") != _OLD_VERSION:
        raise ValueError(f"{path} has pickle checkpoint version {payload.get('version')!r}; "
                         f"only version {_OLD_VERSION} is converted")
    agent = payload.get("agent")
    if not hasattr(agent, "checkpoint_name"):
        raise ValueError(f"{path} holds a {type(agent).__qualname__}, not an agent")
    return agent
