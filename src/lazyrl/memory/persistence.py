"""Saving, restoring and bulk-loading an :class:`~lazyrl.memory.InstanceQ`.

A memory is its configuration plus the scaled points and values of its live instances
(:func:`state_dict`); the indexes and caches are rebuilt from those (``docs/design.md §3.13``).
A checkpoint keeps the ids (the trees are rebuilt on load, the caches dropped).
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike

from lazyrl._validation import describe
from lazyrl.memory.index import IntArray

if TYPE_CHECKING:
    from lazyrl.memory.qfunction import InstanceQ


def config(mem: InstanceQ) -> dict[str, Any]:
    """Constructor arguments (bounds included) that rebuild an empty twin of ``mem``."""
    return {
        "obs_low": mem._obs_scaler.low.tolist(), "obs_high": mem._obs_scaler.high.tolist(),
        "act_low": mem._act_scaler.low.tolist(), "act_high": mem._act_scaler.high.tolist(),
        **dataclasses.asdict(mem.config),
    }


def state_dict(mem: InstanceQ) -> dict[str, Any]:
    """``{"config": ..., "points": (n, dim) scaled ψ, "values": (n,)}`` (copies)."""
    live = np.flatnonzero(mem._psi.alive)
    return {"config": config(mem), "points": mem._psi.points[live].copy(),
            "values": mem._q[live].copy()}


def add_instances(mem: InstanceQ, psi: ArrayLike, values: ArrayLike, scaled: bool) -> IntArray:
    """Store many instances at once (no novelty test); returns their ids.

    ``psi (n, obs_dim + act_dim)`` in original units (unit-box units when ``scaled``). A
    batch larger than the insert buffer becomes one new tree in each index.

    A capped memory (``max_instances``) refuses a batch that would take it past its cap,
    before storing anything. Evicting instead, by the memory's rule, would silently drop
    instances the caller has just handed over — which ones depending on the batch order
    and the random stream — and a :meth:`~lazyrl.memory.InstanceQ.state_dict` of a capped
    memory never holds more than its cap, so a larger one is an edited or foreign file.

    Raises
    ------
    ValueError
        On a shape mismatch, a non-finite point or value, or a batch past the cap (the
        message gives the cap and the counts).
    """
    p = mem._rows(psi, mem.dim, "psi")
    try:
        v = np.asarray(values, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise ValueError(f"values must be {p.shape[0]} finite numbers, got {describe(values)}"
                         ) from None
    if v.size != p.shape[0] or not np.isfinite(v).all():
        raise ValueError(f"values must be {p.shape[0]} finite numbers, got {v.size}")
    cap = mem.max_instances
    if cap is not None and mem.n_instances + p.shape[0] > cap:
        raise ValueError(
            f"adding {p.shape[0]} instances to a memory holding {mem.n_instances} would "
            f"exceed its cap max_instances={cap}; add at most {cap - mem.n_instances}, or "
            "build the memory with a larger max_instances"
        )
    z = p if scaled else mem.scaler.transform(p)
    ids = mem._psi.add_batch(z)
    mem._state.add_batch(z[:, : mem.obs_dim])
    need = mem._psi.size + 1
    if need > mem._q.size:
        grown = np.zeros(max(need, 2 * mem._q.size))
        grown[: mem._q.size - 1] = mem._q[:-1]
        mem._q = grown
    mem._q[ids] = v
    mem._drop_caches()
    mem._reach2 = None
    return ids
