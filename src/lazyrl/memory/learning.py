"""Learning in an :class:`~lazyrl.memory.InstanceQ`: the TD update, novelty insertion, batches.

Paper §2: ``δ = target − Q̂(s, a)``; every neighbour moves by ``ΔQ_i = α δ g_i`` (``g`` the
smoother's coefficients, the TD gradient ``∂Q̂/∂Q_i``); then (s, a) is stored with value
``target`` when the memory could not already predict it (``|δ| > ε``) or has no neighbour
within ``min_distance · τ`` (docs/design.md §3.9–§3.10). Batches use simultaneous
semantics (docs/design.md §3.11). A capped memory evicts first
(:mod:`lazyrl.memory.eviction`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray

from lazyrl.memory.eviction import eviction_victim
from lazyrl.memory.index import IntArray
from lazyrl.memory.smoothers import predict_linear
from lazyrl.types import FloatArray

if TYPE_CHECKING:
    from lazyrl.memory.qfunction import InstanceQ

INSERT_MODES = ("novelty", "if_no_neighbour", "never", "always")
BATCH_UPDATES = ("sum", "mean", "averager")
"""How :func:`update_batch` combines rows that share a neighbour (``InstanceQ(batch_update=)``)."""


def check_batch_update(mode: str, smoother: str) -> str:
    """``mode`` if it is one of :data:`BATCH_UPDATES` and fits ``smoother``, else ValueError."""
    if mode not in BATCH_UPDATES:
        raise ValueError(f"batch_update must be one of {BATCH_UPDATES}, got {mode!r}")
    if mode == "averager" and smoother != "kr":
        raise ValueError("batch_update='averager' needs smoother='kr' (LWR's weights "
                         "can be negative, so it averages nothing)")
    return mode


@dataclass(frozen=True)
class UpdateResult:
    """What one TD update changed (docs/design.md §3.9).

    Attributes
    ----------
    prediction : float
        Q̂(s, a) before the update.
    td_error : float
        δ = target − prediction.
    indices : (c,) int array
        Changed instances: the neighbours (``g ≠ 0``), then the new instance if any.
    delta_q : (c,) array
        Their changes ``α δ g_i``; for the new instance, its value minus what the memory
        predicted at its ψ just before it was inserted (after the TD update).
    inserted : bool
    new_index : int
        Id of the new instance, −1 if none.
    evicted_index : int
        Id whose old instance was evicted to make room (the new one reuses it), −1 if none.
    """

    prediction: float
    td_error: float
    indices: IntArray
    delta_q: FloatArray
    inserted: bool
    new_index: int = -1
    evicted_index: int = -1


@dataclass(frozen=True)
class BatchUpdateResult:
    """What :meth:`InstanceQ.update_batch` changed: per-row predictions, TD errors and
    insertions, and the summed ``delta_q`` per changed id (new instances included)."""

    predictions: FloatArray
    td_errors: FloatArray
    indices: IntArray
    delta_q: FloatArray
    inserted: NDArray[np.bool_]
    new_indices: IntArray


def td_update(mem: InstanceQ, z: FloatArray, t: float, insert: str) -> UpdateResult:
    """:meth:`InstanceQ.update` at the scaled ψ ``z (dim,)`` with a validated target and mode."""
    ent = mem._neighbours(z)
    ids, g = ent.ids, ent.g
    q_old = mem._q[ids]
    pred = float(g @ (q_old - mem.q0)) + mem.q0
    td = t - pred
    dq = (mem.alpha * td) * g
    mem._q[ids] = q_old + dq
    if ent.all_nonzero:
        ids_c, dq_c = ids, dq
    else:
        nz = g != 0
        ids_c, dq_c = ids[nz], dq[nz]
    if insert == "novelty":
        wants = abs(td) > mem.epsilon or _far(mem, ent.nearest2)
    elif insert == "if_no_neighbour":
        wants = _far(mem, ent.nearest2)
    else:
        wants = insert == "always"
    if not wants:
        return UpdateResult(pred, td, ids_c, dq_c, False)
    pred_after = pred + float(g @ dq)
    new, evicted = store(mem, z, t, protect=ids_c)
    return UpdateResult(pred, td, np.concatenate((ids_c, (new,))),
                        np.concatenate((dq_c, (t - pred_after,))), True, new, evicted)


def update_batch(
    mem: InstanceQ, obs: ArrayLike, actions: ArrayLike, targets: ArrayLike, insert: str,
    alpha: float | None = None,
    neighbours: tuple[IntArray, FloatArray, FloatArray] | None = None,
    max_inserts: int | None = None,
) -> BatchUpdateResult:
    """TD updates of many (s, a) pairs with *simultaneous* semantics.

    All predictions and TD errors use the memory as it was before the batch; the
    neighbours' changes ``α δ_r g_r`` of all rows are combined (``mem.batch_update``:
    ``"sum"`` adds them as they are; ``"mean"`` divides an instance's summed change by
    ``max(1, Σ_r |g_ri|)``; ``"averager"`` does the same with the changes
    ``α g_ri (y_r − Q_i)``); then the rows that pass the
    ``insert`` rule (against the pre-batch memory) are stored. With
    ``"if_no_neighbour"`` a row is also skipped when an earlier stored row of the same
    batch lies within ``min_distance · τ``. Equal to a loop of :meth:`InstanceQ.update` when no two
    rows share a neighbour and nothing is inserted. ``max_inserts`` stores at most that many
    of the rows that pass, the first in batch order.
    """
    if max_inserts is not None and int(max_inserts) < 0:
        raise ValueError(f"max_inserts must be None or >= 0, got {max_inserts!r}")
    zs, za = mem._scale(obs, actions)
    tg = np.asarray(targets, dtype=np.float64).reshape(-1)
    if zs.shape[0] != za.shape[0] or tg.size != za.shape[0] or not np.isfinite(tg).all():
        raise ValueError(f"need matching rows of obs, actions and finite targets, got "
                         f"{zs.shape[0]}, {za.shape[0]}, {tg.size}")
    z = np.concatenate([zs, za], axis=1)
    if neighbours is None:
        ids, d2, g = mem._exact(z)
    else:
        ids = np.asarray(neighbours[0], dtype=np.int64)
        d2 = np.asarray(neighbours[1], dtype=np.float64)
        g = np.asarray(neighbours[2], dtype=np.float64)
        if not (ids.shape == d2.shape == g.shape and ids.ndim == 2 and ids.shape[0] == tg.size):
            raise ValueError(f"neighbours must be three (rows, K) arrays for {tg.size} rows, "
                             f"got shapes {ids.shape}, {d2.shape}, {g.shape}")
    step = mem.alpha if alpha is None else float(alpha)
    preds = predict_linear(g, mem._q[ids], mem.q0)
    td = tg - preds
    if mem.batch_update == "averager":  # each instance moves toward the rows' targets
        dq = (step * g) * (tg[:, None] - mem._q[ids])
    else:
        dq = (step * td)[:, None] * g
    valid = (ids >= 0) & (g != 0)
    uniq, inv = np.unique(ids[valid], return_inverse=True)
    dq_sum = np.bincount(inv, weights=dq[valid], minlength=uniq.size).astype(np.float64)
    if mem.batch_update == "sum":
        np.add.at(mem._q, ids[valid], dq[valid])
    else:
        # an instance reached by rows whose weights on it sum past 1 moves by the
        # weight-averaged change instead of the sum (which overshoots every target)
        reach = np.bincount(inv, weights=np.abs(g[valid]), minlength=uniq.size)
        dq_sum = dq_sum / np.maximum(reach, 1.0)
        mem._q[uniq] += dq_sum
    return insert_rows(mem, z, tg, preds, td, ids, g, np.min(d2, axis=1, initial=np.inf),
                       uniq, dq_sum, insert, max_inserts)


def insert_rows(
    mem: InstanceQ, z: FloatArray, tg: FloatArray, preds: FloatArray, td: FloatArray,
    ids: IntArray, g: FloatArray, nearest2: FloatArray, uniq: IntArray, dq_sum: FloatArray,
    insert: str, max_inserts: int | None,
) -> BatchUpdateResult:
    """The insertion tail of :func:`update_batch`, after its TD updates were applied: store
    the rows of scaled ψ ``z (b, dim)`` that ``insert`` wants (judged on the pre-batch
    ``td`` and ``nearest2``), at most ``max_inserts``, and return the batch's result with the
    new instances appended to the changed ``uniq`` / ``dq_sum``."""
    wants = wants_insert(mem, insert, td, nearest2)
    rows = np.flatnonzero(wants)
    if insert == "if_no_neighbour" and rows.size > 1:
        keep: list[int] = []
        for r in rows:  # pairwise among this batch's new points only
            if all(np.sum((z[r] - z[j]) ** 2) > mem._min_d2 for j in keep):
                keep.append(int(r))
        rows = np.asarray(keep, dtype=np.int64)
    if max_inserts is not None:
        rows = rows[: int(max_inserts)]
    inserted = np.zeros(tg.size, dtype=bool)
    new_ids = np.full(tg.size, -1, dtype=np.int64)
    if rows.size:
        # what the memory predicts at the new points after this batch's TD updates
        after = predict_linear(g[rows], mem._q[ids[rows]], mem.q0)
        protect = uniq
        for r in rows:
            new_ids[r], _ = store(mem, z[r], float(tg[r]), protect=protect)
        inserted[rows] = True
        uniq = np.concatenate([uniq, new_ids[rows]])
        dq_sum = np.concatenate([dq_sum, tg[rows] - after])
    return BatchUpdateResult(preds, td, uniq, dq_sum, inserted, new_ids)


def store(mem: InstanceQ, z: FloatArray, value: float, protect: IntArray) -> tuple[int, int]:
    """Store scaled ψ ``z (dim,)`` with ``value``; evict first when at the cap.

    The caches take the new instance in when next read (they remember the slot count);
    an eviction reuses a slot, so it drops them.
    """
    if mem.max_instances is not None and mem._psi.n >= mem.max_instances:
        victim = eviction_victim(mem._psi, mem._q, protect, mem.rng, k=mem.k,
                                 reach=mem.radius * mem.tau, q0=mem.q0,
                                 coefficients=mem._coefficients)
        mem._psi.replace(victim, z)
        mem._state.replace(victim, z[: mem.obs_dim])
        mem._q[victim] = value
        mem._drop_caches()
        return victim, victim
    new = mem._psi._add_one(z)
    mem._state._add_one(z[: mem.obs_dim])
    if new + 1 >= mem._q.size:
        grown = np.zeros(2 * mem._q.size)
        grown[: mem._q.size - 1] = mem._q[:-1]
        mem._q = grown
    mem._q[new] = value
    return new, -1


def _far(mem: InstanceQ, nearest2: float) -> bool:
    return nearest2 > mem._min_d2 if mem._min_d2 > 0 else math.isinf(nearest2)

def wants_insert(
    mem: InstanceQ, mode: str, td: FloatArray, nearest2: FloatArray
) -> NDArray[np.bool_]:
    """Which rows the ``mode`` stores, from their TD errors and nearest squared distances."""
    # min_distance = 0: only a query with no neighbour at all within the radius counts
    far = nearest2 > mem._min_d2 if mem._min_d2 > 0 else np.isinf(nearest2)
    if mode == "novelty":
        return far | (np.abs(td) > mem.epsilon)
    if mode == "if_no_neighbour":
        return far
    if mode == "always":
        return np.ones_like(far)
    if mode == "never":
        return np.zeros_like(far)
    raise ValueError(f"insert must be one of {INSERT_MODES}, got {mode!r}")
