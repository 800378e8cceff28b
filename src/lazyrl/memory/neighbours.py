"""The memory's neighbour sets: the exact ψ-index query, and the cached sets of single ψ
queries kept exact across insertions.

SARSA asks for Q̂(s′, a′) (the target) and, one step later, updates at that same (s′, a′);
the neighbour set of the first answer serves the second. In between, new instances are
stored (usually the previous (s, a), right next to (s′, a′)). A cached set is the exact k
nearest among the instances stored when it was built, so the exact set after an insertion is
that one with the new point in place of the farthest (or added, while fewer than k lie
within the radius). Ties go to the smaller id, as in the index, so a new point at exactly the
k-th distance stays out. Kernel coefficients depend on distances
only (KR) or on the neighbours' coordinates (LWR), never on the values, so TD updates leave
an entry valid.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from lazyrl.memory.index import IntArray, sq_distances
from lazyrl.memory.smoothers import dense_select, smoother_coefficients
from lazyrl.types import FloatArray

if TYPE_CHECKING:
    from lazyrl.memory.qfunction import InstanceQ


class Neighbours:
    """The exact neighbours of one scaled ψ ``z``: ids, squared distances and coefficients.

    ``reach2`` is the k-th squared distance when the set is full, else the squared radius
    (new points within it enter the set); ``stamp`` the slot count the set is exact for.
    """

    __slots__ = ("all_nonzero", "d2", "g", "ids", "key", "nearest2", "reach2", "stamp", "z")

    def __init__(self, key: bytes, z: FloatArray, ids: IntArray, d2: FloatArray,
                 mem: InstanceQ, extent: tuple[float, float] | None = None) -> None:
        self.key, self.z, self.stamp = key, z, mem._psi.size
        self._set(ids, d2, mem, extent)

    def _set(self, ids: IntArray, d2: FloatArray, mem: InstanceQ,
             extent: tuple[float, float] | None = None) -> None:
        """Store the neighbours sorted by id and compute their coefficients in that order,
        so that a set gives the same numbers bit for bit whichever path found it (candidate
        set, ψ query, cache refresh). ``extent``: (nearest², farthest²) when known."""
        if ids.size > 1:
            by_id = np.argsort(ids)
            ids, d2 = ids[by_id], d2[by_id]
        if mem._kr_gaussian:
            w = np.exp(d2 * mem._neg_inv_tau2)
            g = w / max(float(w.sum()), 1e-300)
        else:
            g = mem._coefficients(self.z[None, :], ids[None, :], d2[None, :])[0]
        self.ids, self.d2, self.g = ids, d2, g
        if d2.size == 0:
            near, far = math.inf, 0.0
        elif extent is None:
            near, far = float(d2.min()), float(d2.max())
        else:
            near, far = extent
        self.reach2 = far if d2.size >= mem.k else mem._r2
        self.nearest2 = near
        self.all_nonzero = mem._positive_weights or bool(np.all(g != 0))


def refresh_neighbours(mem: InstanceQ, ent: Neighbours) -> None:
    """Take the instances stored since ``ent.stamp`` into ``ent`` (in place, new arrays).

    Only valid while no slot was reused (the memory drops its caches on eviction).
    """
    size = mem._psi.size
    if ent.stamp == size:
        return
    if size == ent.stamp + 1:  # one new instance (the usual case): in Python floats, with
        # the arithmetic of sq_distances (differences squared, summed left to right)
        diff = (mem._psi._pts[ent.stamp] - ent.z).tolist()
        d0 = diff[0] * diff[0]
        for x in diff[1:]:
            d0 += x * x
        dn_list, new_list = [d0], [ent.stamp]
    else:
        new = np.arange(ent.stamp, size)
        dn = sq_distances(mem._psi._pts[new], ent.z)
        dn_list, new_list = dn.tolist(), new.tolist()
    ent.stamp = size
    reach2 = ent.reach2
    hit = [j for j, d in enumerate(dn_list) if d <= reach2]
    if not hit:
        return
    ids, d2 = ent.ids, ent.d2
    for j in hit:  # in id order; usually one
        d, i = dn_list[j], new_list[j]
        if ids.size < mem.k:  # room left: every point within the radius enters
            ids, d2 = np.append(ids, i), np.append(d2, d)
            reach2 = float(d2.max()) if ids.size >= mem.k else mem._r2
        elif d < reach2:  # at d == reach2 the new point loses the tie (its id is larger)
            far = np.flatnonzero(d2 == d2.max())
            m = int(far[np.argmax(ids[far])])  # the last of the k by (distance, id)
            ids, d2 = ids.copy(), d2.copy()
            ids[m], d2[m] = i, d
            reach2 = float(d2.max())
    ent._set(ids, d2, mem)


def coefficients(mem: InstanceQ, zq: FloatArray, ids: IntArray, d2: FloatArray) -> FloatArray:
    """The memory's smoother coefficients ``g (m, K)`` at ``zq (m, dim)`` over neighbours
    ``ids`` with squared distances ``d2`` (``inf`` off the neighbours: weight 0)."""
    if mem.smoother == "kr" and mem.prior_weight == 0:
        if mem.kernel == "gaussian":
            w = np.exp(d2 * mem._neg_inv_tau2)
        else:
            w = mem._kfn(d2, mem.tau)
        return w / np.maximum(w.sum(axis=-1, keepdims=True), 1e-300)  # 0 rows stay 0
    return smoother_coefficients(mem.smoother, zq, mem._psi._pts[ids], d2, kernel=mem.kernel,
                                 tau=mem.tau, ridge=mem.ridge, prior_weight=mem.prior_weight)


def exact_smoother(mem: InstanceQ, z: FloatArray) -> tuple[IntArray, FloatArray, FloatArray]:
    """ψ-index k-nearest smoother at scaled points ``z (m, dim)``: ids, d2, g ``(m, K)``.

    Dense over the index's candidates (non-neighbours carry ``d2 = inf``, ``g = 0``); rows
    the fast selection cannot prove exact (ties, see
    :func:`~lazyrl.memory.smoothers.dense_select`) are redone by the sorted query.
    """
    reach = mem.radius * mem.tau
    ids, d2, bound2 = mem._psi._candidates(z, mem.k + 1, reach, mask_radius=False)
    d2, exact = dense_select(d2, mem.k, mem._r2, bound2)
    if not exact.all():
        bad = np.flatnonzero(~exact)
        ids_b, d2_b = mem._psi.query_knn(z[bad], mem.k, reach, squared=True)
        width = ids.shape[1]
        ids = ids.copy()
        ids[bad] = -1
        d2[bad] = np.inf
        ids[bad, : mem.k] = ids_b[:, :width]
        d2[bad, : mem.k] = d2_b[:, :width]
    return ids, d2, mem._coefficients(z, ids, d2)


def neighbours_of(mem: InstanceQ, z: FloatArray, store: bool = True) -> Neighbours:
    """The neighbour set of one scaled ψ ``z (dim,)``: cached, else from the candidate set
    of its state (when that state was searched, :mod:`lazyrl.memory.acting`), else by the ψ
    query; cached when ``store`` (an update does not store: SARSA updates where it predicted
    a step ago)."""
    from lazyrl.memory.acting import neighbours_from_candidates

    key = z.tobytes()
    for ent in mem._cache:
        if ent.key == key:
            refresh_neighbours(mem, ent)
            return ent
    found = neighbours_from_candidates(mem, z, key)
    if found is None:
        ids, d2, _ = exact_smoother(mem, z[None, :])
        fin = np.isfinite(d2[0])
        found = Neighbours(key, z, ids[0][fin], d2[0][fin], mem)
    if store:
        mem._cache = [*mem._cache[-1:], found]
    return found
