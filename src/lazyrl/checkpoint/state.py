"""An agent's object graph as JSON plus arrays: the checkpoint's data model, with no pickle.

:func:`encode` walks an object and returns a JSON-ready tree and the list of numpy arrays
it refers to; :func:`decode` rebuilds the object from the two. What the tree may hold is
closed (``docs/checkpoints.md`` lists it):

* JSON scalars (``null``, booleans, integers, strings, finite floats) as themselves, and
  ``{"$": "float", "v": "nan" | "inf" | "-inf"}``;
* containers — ``list``, ``tuple``, ``set``, ``frozenset``, ``dict`` (any encodable keys,
  insertion order kept) — and numpy arrays (``{"$": "array", "i": k}``: the ``k``-th array,
  written as ``.npy`` and read with ``allow_pickle=False``; only boolean, integer and
  floating dtypes), numpy scalars and dtypes, ``slice``;
* random streams: ``numpy.random.Generator`` as its bit generator's name and state (JSON),
  ``numpy.random.SeedSequence`` as its entropy and spawn key;
* functions from a fixed table (:func:`~lazyrl.checkpoint.tables.function_table`: the
  operators and functions a feature expression may use, the kernels) — never a callable
  named by the file;
* objects of the classes in a fixed table (:func:`~lazyrl.checkpoint.tables.class_table`:
  lazyrl's own agents,
  memories, models and planners, and ``gymnasium.spaces.Box``), rebuilt with
  ``cls.__new__(cls)`` and their saved ``__dict__`` (or their ``__setstate__``) — never
  ``__init__``, ``__reduce__`` or an import of a name read from the file.

Objects referenced from two places are written once and referenced by number
(``{"$": "ref", "#": n}``), so shared state (the planner and the agent holding one memory)
stays shared after loading, as it was before saving.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from typing import Any, ClassVar

import numpy as np

from lazyrl.checkpoint.tables import (
    BIT_GENERATORS,
    check_dtype,
    class_table,
    defines,
    function_table,
)
from lazyrl.types import FloatArray

__all__ = ["arrays_equal", "decode", "encode"]


# -- encoding -------------------------------------------------------------------------


class _Encoder:
    def __init__(self) -> None:
        self.arrays: list[np.ndarray] = []
        self.memo: dict[int, int] = {}
        self.keep: list[Any] = []  # keeps encoded objects alive, so ids are not reused
        self.classes = {cls: name for name, cls in class_table().items()}
        self.functions = {id(fn): name for name, fn in function_table().items()}

    def _node(self, obj: Any, tag: str) -> dict[str, Any]:
        n = len(self.memo)
        self.memo[id(obj)] = n
        self.keep.append(obj)
        return {"$": tag, "#": n}

    def enc(self, obj: Any, where: str) -> Any:
        if obj is None or isinstance(obj, (bool, str)):
            return obj
        t = type(obj)
        if t is int:
            return obj
        if t is float:
            return obj if math.isfinite(obj) else {"$": "float", "v": repr(obj)}
        ref = self.memo.get(id(obj))
        if ref is not None:
            return {"$": "ref", "#": ref}
        if t is list:
            node = self._node(obj, "list")
            node["items"] = [self.enc(v, f"{where}[{i}]") for i, v in enumerate(obj)]
            return node
        if t is tuple:
            node = self._node(obj, "tuple")
            node["items"] = [self.enc(v, f"{where}[{i}]") for i, v in enumerate(obj)]
            return node
        if t is dict:
            node = self._node(obj, "dict")
            node["items"] = [[self.enc(k, f"{where} key"), self.enc(v, f"{where}[{k!r}]")]
                             for k, v in obj.items()]
            return node
        if t in (set, frozenset):
            node = self._node(obj, t.__name__)
            node["items"] = [self.enc(v, f"{where} item") for v in obj]
            return node
        if t is np.ndarray:
            check_dtype(obj.dtype, where)
            node = self._node(obj, "array")
            node["i"] = len(self.arrays)
            self.arrays.append(obj)
            return node
        if isinstance(obj, np.generic):
            check_dtype(obj.dtype, where)
            return {"$": "scalar", "dtype": obj.dtype.str, "v": self.enc(obj.item(), where)}
        if isinstance(obj, np.dtype):
            check_dtype(obj, where)
            return {"$": "dtype", "v": obj.str}
        if t is slice:
            return {"$": "slice", "v": [self.enc(x, where) for x in (obj.start, obj.stop,
                                                                     obj.step)]}
        if t is np.random.Generator:
            return self._generator(obj, where)
        if t is np.random.SeedSequence:
            node = self._node(obj, "seedseq")
            node["entropy"] = self.enc(obj.entropy, where)
            node["spawn_key"] = [int(k) for k in obj.spawn_key]
            node["pool_size"] = int(obj.pool_size)
            node["n_children_spawned"] = int(obj.n_children_spawned)
            return node
        fname = self.functions.get(id(obj))
        if fname is not None:
            return {"$": "fn", "name": fname}
        name = self.classes.get(t)
        if name is not None:
            return self._object(obj, name, where)
        what = getattr(obj, "__qualname__", None) or t.__qualname__
        hint = (" (a feature given as a Python callable cannot be saved: write it as an "
                "expression string)" if callable(obj) else "")
        raise TypeError(f"cannot save {where}: {what} ({t.__module__}.{t.__qualname__}) is "
                        f"not part of the checkpoint format{hint}")

    def _generator(self, gen: np.random.Generator, where: str) -> dict[str, Any]:
        bg = gen.bit_generator
        bg_name = type(bg).__name__
        if BIT_GENERATORS.get(bg_name) is not type(bg):
            raise TypeError(f"cannot save {where}: bit generator {bg_name} is not supported")
        node = self._node(gen, "generator")
        node["bit_generator"] = bg_name
        node["state"] = self.enc(bg.state, f"{where}.state")
        seq = getattr(bg, "seed_seq", None)
        node["seed_seq"] = self.enc(seq if isinstance(seq, np.random.SeedSequence) else None,
                                    f"{where}.seed_seq")
        return node

    def _object(self, obj: Any, name: str, where: str) -> dict[str, Any]:
        node = self._node(obj, "obj")
        node["cls"] = name
        if isinstance(obj, tuple):  # a NamedTuple
            node["fields"] = [self.enc(v, f"{where}[{i}]") for i, v in enumerate(obj)]
            return node
        cls = type(obj)
        state = obj.__getstate__() if defines(cls, "__getstate__") else obj.__dict__
        if not isinstance(state, dict) or not all(isinstance(k, str) for k in state):
            raise TypeError(f"cannot save {where}: {name}'s state is not a dict of names")
        node["state"] = {k: self.enc(v, f"{where}.{k}") for k, v in state.items()}
        return node


def encode(obj: Any, where: str = "agent") -> tuple[Any, list[np.ndarray]]:
    """Encode ``obj`` into a JSON-ready tree and the arrays it refers to.

    Raises
    ------
    TypeError
        Naming the attribute path (``agent.model.structure...``) of the first value the
        format cannot hold (a Python callable, an object of a class not in
        :func:`class_table`, an object array).
    """
    encoder = _Encoder()
    tree = encoder.enc(obj, where)
    return tree, encoder.arrays


# -- decoding -------------------------------------------------------------------------


class _Decoder:
    def __init__(self, arrays: list[np.ndarray]) -> None:
        self.arrays = arrays
        self.memo: dict[int, Any] = {}
        self.classes = class_table()
        self.functions = function_table()
        self.used: set[int] = set()

    def _remember(self, node: dict[str, Any], obj: Any) -> Any:
        n = node["#"]
        if type(n) is not int or n in self.memo:
            raise ValueError(f"object number {n!r} is invalid or repeated")
        self.memo[n] = obj
        return obj

    def dec(self, node: Any) -> Any:
        if node is None or isinstance(node, (bool, int, str)):
            return node
        if type(node) is float:
            return node
        if type(node) is list:
            raise ValueError("a bare JSON list in the state tree")
        if type(node) is not dict:
            raise ValueError(f"unexpected {type(node).__name__} in the state tree")
        tag = node.get("$")
        handler = self._HANDLERS.get(tag) if isinstance(tag, str) else None
        if handler is None:
            raise ValueError(f"unknown node type {tag!r} in the state tree")
        return handler(self, node)

    def _float(self, node: dict[str, Any]) -> float:
        v = node["v"]
        if v not in ("nan", "inf", "-inf"):
            raise ValueError(f"bad special float {v!r}")
        return float(v)

    def _ref(self, node: dict[str, Any]) -> Any:
        n = node["#"]
        if type(n) is not int or n not in self.memo:
            raise ValueError(f"reference to unknown object number {n!r}")
        return self.memo[n]

    def _items(self, node: dict[str, Any]) -> list[Any]:
        items = node["items"]
        if type(items) is not list:
            raise ValueError("container items must be a list")
        return items

    def _list(self, node: dict[str, Any]) -> list[Any]:
        out: list[Any] = self._remember(node, [])
        out.extend(self.dec(v) for v in self._items(node))
        return out

    def _tuple(self, node: dict[str, Any]) -> tuple[Any, ...]:
        return self._remember(node, tuple(self.dec(v) for v in self._items(node)))

    def _dict(self, node: dict[str, Any]) -> dict[Any, Any]:
        out: dict[Any, Any] = self._remember(node, {})
        for pair in self._items(node):
            if type(pair) is not list or len(pair) != 2:
                raise ValueError("dict items must be [key, value] pairs")
            out[self.dec(pair[0])] = self.dec(pair[1])
        return out

    def _set(self, node: dict[str, Any]) -> set[Any]:
        return self._remember(node, {self.dec(v) for v in self._items(node)})

    def _frozenset(self, node: dict[str, Any]) -> frozenset[Any]:
        return self._remember(node, frozenset(self.dec(v) for v in self._items(node)))

    def _array(self, node: dict[str, Any]) -> np.ndarray:
        i = node["i"]
        if type(i) is not int or not 0 <= i < len(self.arrays) or i in self.used:
            raise ValueError(f"array number {i!r} is invalid or used twice")
        self.used.add(i)
        arr = self.arrays[i]
        check_dtype(arr.dtype, f"array {i}")
        return self._remember(node, arr)

    def _dtype(self, node: dict[str, Any]) -> np.dtype[Any]:
        text = node["v"]
        if type(text) is not str or len(text) > 8:
            raise ValueError(f"bad dtype {text!r}")
        dtype = np.dtype(text)
        check_dtype(dtype, "a dtype")
        return dtype

    def _scalar(self, node: dict[str, Any]) -> np.generic:
        dtype = self._dtype({"v": node["dtype"]})
        value = self.dec(node["v"])
        if type(value) not in (bool, int, float):
            raise ValueError(f"bad numpy scalar value {value!r}")
        return dtype.type(value)

    def _slice(self, node: dict[str, Any]) -> slice:
        parts = node["v"]
        if type(parts) is not list or len(parts) != 3 or not all(
                p is None or type(p) is int for p in parts):
            raise ValueError(f"bad slice {parts!r}")
        return slice(*parts)

    def _fn(self, node: dict[str, Any]) -> Callable[..., Any]:
        name = node["name"]
        if not isinstance(name, str) or name not in self.functions:
            raise ValueError(f"unknown function {name!r} (only lazyrl's own are loaded)")
        return self.functions[name]

    def _seedseq(self, node: dict[str, Any]) -> np.random.SeedSequence:
        entropy = self.dec(node["entropy"])
        spawn_key = node["spawn_key"]
        if entropy is not None and type(entropy) is not int and not (
                isinstance(entropy, (list, tuple, np.ndarray))):
            raise ValueError(f"bad seed entropy {entropy!r}")
        if type(spawn_key) is not list or not all(type(k) is int for k in spawn_key):
            raise ValueError(f"bad spawn key {spawn_key!r}")
        seq = np.random.SeedSequence(
            entropy, spawn_key=tuple(spawn_key), pool_size=int(node["pool_size"]),
            n_children_spawned=int(node["n_children_spawned"]))
        return self._remember(node, seq)

    def _generator(self, node: dict[str, Any]) -> np.random.Generator:
        cls = BIT_GENERATORS.get(node["bit_generator"])
        if cls is None:
            raise ValueError(f"unknown bit generator {node['bit_generator']!r}")
        n = node["#"]
        seq = self.dec(node["seed_seq"])
        if seq is not None and not isinstance(seq, np.random.SeedSequence):
            raise ValueError("a generator's seed sequence must be a SeedSequence")
        bg = cls(seq if seq is not None else 0)
        state = self.dec(node["state"])
        if not isinstance(state, dict) or state.get("bit_generator") != node["bit_generator"]:
            raise ValueError("a generator's state does not match its bit generator")
        bg.state = state
        return self._remember({"#": n}, np.random.Generator(bg))

    def _obj(self, node: dict[str, Any]) -> Any:
        name = node["cls"]
        cls = self.classes.get(name) if isinstance(name, str) else None
        if cls is None:
            raise ValueError(f"objects of class {name!r} are not loaded (not lazyrl's own, "
                             "nor registered with register_checkpoint_class)")
        if issubclass(cls, tuple):
            fields = node["fields"]
            if type(fields) is not list:
                raise ValueError(f"{name}: fields must be a list")
            return self._remember(node, cls(*[self.dec(v) for v in fields]))
        obj = cls.__new__(cls)
        self._remember(node, obj)
        raw = node["state"]
        if type(raw) is not dict:
            raise ValueError(f"{name}: state must be an object")
        state = {k: self.dec(v) for k, v in raw.items()}
        if defines(cls, "__setstate__"):
            obj.__setstate__(state)  # type: ignore[attr-defined]
        else:
            obj.__dict__.update(state)
        return obj

    _HANDLERS: ClassVar[dict[str, Callable[[_Decoder, dict[str, Any]], Any]]] = {
        "float": _float, "ref": _ref, "list": _list, "tuple": _tuple, "dict": _dict,
        "set": _set, "frozenset": _frozenset, "array": _array, "dtype": _dtype,
        "scalar": _scalar, "slice": _slice, "fn": _fn, "seedseq": _seedseq,
        "generator": _generator, "obj": _obj,
    }


def decode(tree: Any, arrays: Iterable[np.ndarray]) -> Any:
    """Rebuild the object :func:`encode` encoded.

    Raises
    ------
    ValueError
        On anything the format does not allow (an unknown node, class or function, an
        array used twice or not at all, a dangling reference); a corrupt file fails here or
        when its members are read.
    """
    arrays = list(arrays)
    decoder = _Decoder(arrays)
    try:
        obj = decoder.dec(tree)
    except (KeyError, TypeError, IndexError, AttributeError, OverflowError) as exc:
        raise ValueError(f"malformed state tree ({type(exc).__name__}: {exc})") from exc
    if len(decoder.used) != len(arrays):
        raise ValueError(f"{len(arrays) - len(decoder.used)} array(s) are not referred to")
    return obj


def arrays_equal(a: list[FloatArray], b: list[FloatArray]) -> bool:
    """Whether two array lists are identical in dtype, shape and every bit."""
    return len(a) == len(b) and all(
        x.dtype == y.dtype and x.shape == y.shape and x.tobytes() == y.tobytes()
        for x, y in zip(a, b, strict=True))
