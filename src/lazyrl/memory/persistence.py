"""Saving, restoring and bulk-loading an instance memory, as pure functions of its parts.

A memory is its configuration plus the scaled points and values of its live instances
(:meth:`InstanceQ.state_dict <lazyrl.memory.InstanceQ.state_dict>`); the indexes and caches
are rebuilt from those (``docs/design.md §3.13``). A checkpoint keeps the ids: it holds the
memory's attributes in one flat layout (:func:`checkpoint_layout`), the same whether the
instances live in an :class:`~lazyrl.memory.store.InstanceStore` or, as in earlier versions,
in attributes of the memory itself, so a checkpoint of either loads in the other; the trees
are rebuilt on load and the caches dropped.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from lazyrl._validation import describe
from lazyrl.memory.scaling import UnitBoxScaler
from lazyrl.memory.store import InstanceStore
from lazyrl.types import FloatArray

PARTS = ("store", "smoothing", "rule", "search")
"""The attributes of a memory that a checkpoint holds in the flat layout instead."""
_SEARCH_KEYS = ("_reach2", "_kc", "_calm", "n_local_", "n_fallback_")


def config_dict(obs_scaler: UnitBoxScaler, act_scaler: UnitBoxScaler,
                config: Any) -> dict[str, Any]:
    """Constructor arguments (bounds included) that rebuild an empty twin of a memory."""
    return {
        "obs_low": obs_scaler.low.tolist(), "obs_high": obs_scaler.high.tolist(),
        "act_low": act_scaler.low.tolist(), "act_high": act_scaler.high.tolist(),
        **dataclasses.asdict(config),
    }


def checkpoint_layout(attrs: dict[str, Any], store: InstanceStore,
                      search_state: dict[str, Any]) -> dict[str, Any]:
    """The memory's attributes ``attrs`` (without :data:`PARTS`) in a checkpoint's layout:
    the store as ``_psi``, ``_state`` and ``_q``, the search's sizes and counters by name,
    and an empty ball cache (``_cands``)."""
    state = {k: v for k, v in attrs.items() if k not in PARTS}
    state.update(_psi=store.psi, _state=store.state, _q=store.values, _cands=[],
                 **search_state)
    return state


def from_checkpoint_layout(
    state: dict[str, Any],
) -> tuple[dict[str, Any], InstanceStore, dict[str, Any]]:
    """:func:`checkpoint_layout` read back: the plain attributes, the store and the search
    state. The layouts of earlier versions hold the same keys (and a ``_cache``, dropped)."""
    attrs = dict(state)
    store = InstanceStore.from_parts(attrs.pop("_psi"), attrs.pop("_state"), attrs.pop("_q"))
    search = {k: attrs.pop(k) for k in _SEARCH_KEYS}
    attrs.pop("_cands", None)
    attrs.pop("_cache", None)  # held by memories saved before the compiled index
    return attrs, store, search


def check_rows(x: ArrayLike, dim: int, name: str) -> FloatArray:
    """``x`` as finite float rows ``(n, dim)`` (one row from ``(dim,)``), else ValueError."""
    a = np.asarray(x, dtype=np.float64)
    if a.ndim <= 1:
        a = a.reshape(1, -1)
    if a.ndim != 2 or a.shape[1] != dim:
        raise ValueError(f"{name} must be ({dim},) or (n, {dim}), got shape {a.shape}")
    if not np.isfinite(a).all():
        raise ValueError(f"{name} must be finite")
    return a


def constructor_args(state: Any) -> tuple[tuple[Any, ...], dict[str, Any]]:
    """The bounds and settings of a memory's state dict (``InstanceQ.state_dict``), for the
    constructor (which checks them); ``ValueError`` naming what is missing."""
    if not isinstance(state, dict) or not {"config", "points", "values"} <= set(state):
        raise ValueError("state must be a dict with 'config', 'points' and 'values' (from "
                         f"InstanceQ.state_dict), got {describe(state)}")
    cfg = dict(state["config"])
    bounds = ("obs_low", "obs_high", "act_low", "act_high")
    missing = [k for k in bounds if k not in cfg]
    if missing:
        raise ValueError(f"state['config'] lacks {missing}")
    return tuple(cfg.pop(k) for k in bounds), cfg


def check_batch(p: FloatArray, values: ArrayLike, n: int, cap: int | None) -> FloatArray:
    """The values of a bulk load of the validated points ``p (m, dim)`` into a memory
    holding ``n`` instances with cap ``cap``, checked; ``(m,)``.

    A capped memory refuses a batch that would take it past its cap, before storing
    anything. Evicting instead, by the memory's rule, would silently drop instances the
    caller has just handed over — which ones depending on the batch order and the random
    stream — and a state dict of a capped memory never holds more than its cap, so a larger
    one is an edited or foreign file.

    Raises
    ------
    ValueError
        On a shape mismatch, a non-finite value, or a batch past the cap (the message gives
        the cap and the counts).
    """
    try:
        v = np.asarray(values, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise ValueError(f"values must be {p.shape[0]} finite numbers, got {describe(values)}"
                         ) from None
    if v.size != p.shape[0] or not np.isfinite(v).all():
        raise ValueError(f"values must be {p.shape[0]} finite numbers, got {v.size}")
    if cap is not None and n + p.shape[0] > cap:
        raise ValueError(
            f"adding {p.shape[0]} instances to a memory holding {n} would "
            f"exceed its cap max_instances={cap}; add at most {cap - n}, or "
            "build the memory with a larger max_instances"
        )
    return v
