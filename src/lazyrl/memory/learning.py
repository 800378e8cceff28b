"""Learning in an :class:`~lazyrl.memory.InstanceQ`: the TD update, novelty insertion, batches.

Paper §2: ``δ = target − Q̂(s, a)``; every neighbour moves by ``ΔQ_i = α δ g_i`` (``g`` the
smoother's coefficients, the TD gradient ``∂Q̂/∂Q_i``); then (s, a) is stored with value
``target`` when the memory could not already predict it (``|δ| > ε``) or has no neighbour
within ``min_distance · τ`` (docs/design.md §3.9–§3.10). Batches use simultaneous
semantics (docs/design.md §3.11). A capped memory evicts first
(:mod:`lazyrl.memory.eviction`).

The functions take the memory as its parts (:class:`Learner`: the store, the smoother and
the :class:`UpdateRule`), which an :class:`~lazyrl.memory.InstanceQ` is composed of; they
change the store only through its methods.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from lazyrl.memory.eviction import eviction_victim
from lazyrl.memory.index import IntArray
from lazyrl.memory.neighbours import Smoother
from lazyrl.memory.smoothers import predict_linear
from lazyrl.memory.store import InstanceStore
from lazyrl.types import FloatArray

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


class UpdateRule:
    """The learning settings of a memory (paper §2; docs/design.md §3.9–§3.12).

    Parameters
    ----------
    settings : MemoryConfig or InstanceQ
        Only ``alpha``, ``epsilon``, ``min_distance``, ``tau``, ``batch_update`` and
        ``max_instances`` are read.
    rng : numpy.random.Generator
        The memory's stream, which eviction samples from.
    """

    def __init__(self, settings: Any, rng: np.random.Generator) -> None:
        self.alpha, self.epsilon = settings.alpha, settings.epsilon
        self.min_d2 = (settings.min_distance * settings.tau) ** 2
        self.batch_update, self.max_instances = settings.batch_update, settings.max_instances
        self.rng = rng


class RuleSetting:
    """A memory's attribute that its :class:`UpdateRule` mirrors: setting it on the memory
    sets the rule's too. The value stays in the memory's ``__dict__``, where a checkpoint
    holds it; ``default`` serves memories saved before the attribute existed."""

    def __init__(self, default: Any = None) -> None:
        self.default = default

    def __set_name__(self, owner: type, name: str) -> None:
        self.name = name

    def __get__(self, obj: Any, owner: type | None = None) -> Any:
        return self if obj is None else obj.__dict__.get(self.name, self.default)

    def __set__(self, obj: Any, value: Any) -> None:
        obj.__dict__[self.name] = value
        rule = obj.__dict__.get("rule")
        if rule is not None:
            setattr(rule, self.name, value)


class Learner(Protocol):
    """What the learning functions read of a memory: its parts."""

    store: InstanceStore
    smoothing: Smoother
    rule: UpdateRule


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


def td_update(mem: Learner, z: FloatArray, t: float, insert: str) -> UpdateResult:
    """:meth:`InstanceQ.update` at the scaled ψ ``z (dim,)`` with a validated target and mode."""
    st, sm, rule = mem.store, mem.smoothing, mem.rule
    ent = sm.neighbours(st, z)
    ids, g = ent.ids, ent.g
    values = st.values
    q_old = values[ids]
    pred = float(g @ (q_old - sm.q0)) + sm.q0
    td = t - pred
    dq = (rule.alpha * td) * g
    values[ids] = q_old + dq
    if ent.all_nonzero:
        ids_c, dq_c = ids, dq
    else:
        nz = g != 0
        ids_c, dq_c = ids[nz], dq[nz]
    if insert == "novelty":
        wants = abs(td) > rule.epsilon or _far(rule, ent.nearest2)
    elif insert == "if_no_neighbour":
        wants = _far(rule, ent.nearest2)
    else:
        wants = insert == "always"
    if not wants:
        return UpdateResult(pred, td, ids_c, dq_c, False)
    pred_after = pred + float(g @ dq)
    new, evicted = store(mem, z, t, protect=ids_c)
    return UpdateResult(pred, td, np.concatenate((ids_c, (new,))),
                        np.concatenate((dq_c, (t - pred_after,))), True, new, evicted)


def update_batch(
    mem: Learner, z: FloatArray, tg: FloatArray, insert: str, alpha: float | None = None,
    neighbours: tuple[IntArray, FloatArray, FloatArray] | None = None,
    max_inserts: int | None = None,
) -> BatchUpdateResult:
    """TD updates of many scaled ψ ``z (b, dim)`` toward targets ``tg (b,)`` (both
    validated) with *simultaneous* semantics.

    All predictions and TD errors use the memory as it was before the batch; the
    neighbours' changes ``α δ_r g_r`` of all rows are combined (``rule.batch_update``:
    ``"sum"`` adds them as they are; ``"mean"`` divides an instance's summed change by
    ``max(1, Σ_r |g_ri|)``; ``"averager"`` does the same with the changes
    ``α g_ri (y_r − Q_i)``); then the rows that pass the
    ``insert`` rule (against the pre-batch memory) are stored. With
    ``"if_no_neighbour"`` a row is also skipped when an earlier stored row of the same
    batch lies within ``min_distance · τ``. Equal to a loop of :meth:`InstanceQ.update` when no two
    rows share a neighbour and nothing is inserted. ``max_inserts`` stores at most that many
    of the rows that pass, the first in batch order.
    """
    st, sm, rule = mem.store, mem.smoothing, mem.rule
    if neighbours is None:
        ids, d2, g = sm.exact(st, z)
    else:
        ids = np.asarray(neighbours[0], dtype=np.int64)
        d2 = np.asarray(neighbours[1], dtype=np.float64)
        g = np.asarray(neighbours[2], dtype=np.float64)
        if not (ids.shape == d2.shape == g.shape and ids.ndim == 2 and ids.shape[0] == tg.size):
            raise ValueError(f"neighbours must be three (rows, K) arrays for {tg.size} rows, "
                             f"got shapes {ids.shape}, {d2.shape}, {g.shape}")
    step = rule.alpha if alpha is None else float(alpha)
    values = st.values
    preds = predict_linear(g, values[ids], sm.q0)
    td = tg - preds
    if rule.batch_update == "averager":  # each instance moves toward the rows' targets
        dq = (step * g) * (tg[:, None] - values[ids])
    else:
        dq = (step * td)[:, None] * g
    valid = (ids >= 0) & (g != 0)
    uniq, inv = np.unique(ids[valid], return_inverse=True)
    dq_sum = np.bincount(inv, weights=dq[valid], minlength=uniq.size).astype(np.float64)
    if rule.batch_update == "sum":
        np.add.at(values, ids[valid], dq[valid])
    else:
        # an instance reached by rows whose weights on it sum past 1 moves by the
        # weight-averaged change instead of the sum (which overshoots every target)
        reach = np.bincount(inv, weights=np.abs(g[valid]), minlength=uniq.size)
        dq_sum = dq_sum / np.maximum(reach, 1.0)
        values[uniq] += dq_sum
    return insert_rows(mem, z, tg, preds, td, ids, g, np.min(d2, axis=1, initial=np.inf),
                       uniq, dq_sum, insert, max_inserts)


def insert_rows(
    mem: Learner, z: FloatArray, tg: FloatArray, preds: FloatArray, td: FloatArray,
    ids: IntArray, g: FloatArray, nearest2: FloatArray, uniq: IntArray, dq_sum: FloatArray,
    insert: str, max_inserts: int | None,
) -> BatchUpdateResult:
    """The insertion tail of :func:`update_batch`, after its TD updates were applied: store
    the rows of scaled ψ ``z (b, dim)`` that ``insert`` wants (judged on the pre-batch
    ``td`` and ``nearest2``), at most ``max_inserts``, and return the batch's result with the
    new instances appended to the changed ``uniq`` / ``dq_sum``."""
    rule = mem.rule
    wants = wants_insert(rule, insert, td, nearest2)
    rows = np.flatnonzero(wants)
    if insert == "if_no_neighbour" and rows.size > 1:
        keep: list[int] = []
        for r in rows:  # pairwise among this batch's new points only
            if all(np.sum((z[r] - z[j]) ** 2) > rule.min_d2 for j in keep):
                keep.append(int(r))
        rows = np.asarray(keep, dtype=np.int64)
    if max_inserts is not None:
        rows = rows[: int(max_inserts)]
    inserted = np.zeros(tg.size, dtype=bool)
    new_ids = np.full(tg.size, -1, dtype=np.int64)
    if rows.size:
        # what the memory predicts at the new points after this batch's TD updates
        after = predict_linear(g[rows], mem.store.values[ids[rows]], mem.smoothing.q0)
        protect = uniq
        for r in rows:
            new_ids[r], _ = store(mem, z[r], float(tg[r]), protect=protect)
        inserted[rows] = True
        uniq = np.concatenate([uniq, new_ids[rows]])
        dq_sum = np.concatenate([dq_sum, tg[rows] - after])
    return BatchUpdateResult(preds, td, uniq, dq_sum, inserted, new_ids)


def store(mem: Learner, z: FloatArray, value: float, protect: IntArray) -> tuple[int, int]:
    """Store scaled ψ ``z (dim,)`` with ``value``; evict first when at the cap
    (:mod:`lazyrl.memory.eviction`). Returns the id and the evicted one (−1 if none)."""
    st, sm, rule = mem.store, mem.smoothing, mem.rule
    if rule.max_instances is not None and st.n >= rule.max_instances:
        victim = eviction_victim(
            st.psi, st.values, protect, rule.rng, k=sm.k, reach=sm.radius * sm.tau, q0=sm.q0,
            coefficients=lambda zq, ids, d2: sm.coefficients(st, zq, ids, d2))
        st.replace(victim, z, value)
        return victim, victim
    return st.append(z, value), -1


def _far(rule: UpdateRule, nearest2: float) -> bool:
    return nearest2 > rule.min_d2 if rule.min_d2 > 0 else math.isinf(nearest2)


def wants_insert(
    rule: UpdateRule, mode: str, td: FloatArray, nearest2: FloatArray
) -> NDArray[np.bool_]:
    """Which rows the ``mode`` stores, from their TD errors and nearest squared distances."""
    # min_distance = 0: only a query with no neighbour at all within the radius counts
    far = nearest2 > rule.min_d2 if rule.min_d2 > 0 else np.isinf(nearest2)
    if mode == "novelty":
        return far | (np.abs(td) > rule.epsilon)
    if mode == "if_no_neighbour":
        return far
    if mode == "always":
        return np.ones_like(far)
    if mode == "never":
        return np.zeros_like(far)
    raise ValueError(f"insert must be one of {INSERT_MODES}, got {mode!r}")
