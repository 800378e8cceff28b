"""State balls: the instances whose state lies near one state, and exact kernel regression
over them (pure numpy; formerly ``candidates.py``).

A ψ-distance is at least its state part, ``‖ψ − ψ_i‖² = ‖s − s_i‖² + ‖a − a_i‖²``. So the
instances whose *state* lies within ``R`` of s, gathered by one ball query of the state index,
hold the exact k-nearest ψ-neighbours of (s, a) for every action a whose k-th neighbour lies
within ``R`` (or, when fewer than k lie within the kernel radius, when ``R`` is that radius).
A whole greedy search at s (grid, neighbours' actions, refinement) and the Q̂(s, a′) the agent
asks for next are then numpy over this one set, with no further index query (docs/design.md
§3.15; paper §2).

For scalar actions the set is kept sorted by action, and each evaluated action a only looks at
the window ``|a − a_i| ≤ R`` of it (one ``searchsorted``): the instances outside the window
are farther than ``R`` from (s, a), so when the row is exact they are not neighbours. A row
is *exact* when its reach ``min(d_k², r²)`` lies inside ``R²`` and no tie straddles the k-th
place (the ψ index breaks those by id); callers redo the other rows by the ψ query, so every
answer equals the exact k-nearest smoother.

Shapes: ``K`` instances in the set, ``P`` evaluated actions, ``W`` window width.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from lazyrl.memory.index import IntArray, NeighbourIndex, sq_distances
from lazyrl.types import FloatArray

Kernel = Callable[[FloatArray, float], FloatArray]
_REL = 1e-9
PAD = 64
"""Padding beyond a set: the windowed path needs ``k + 1 <= PAD`` (the memory checks)."""
_COLS = np.arange(4096)


class StateBall:
    """The ball of one scaled state ``zs``: the instances whose state lies within
    ``sqrt(r2)`` of it.

    Attributes
    ----------
    zs : (obs_dim,) array
    r2 : float
        Completeness bound: every instance with ``‖s_i − zs‖² ≤ r2`` is in the set.
    ids, ds2 : (K,) arrays
        Instance ids and squared state distances, sorted by the first action coordinate.
    act : (K, act_dim) array
        Their scaled actions.
    a_pad, ds2_pad, q_pad : (K + max(K, PAD) + 1,) arrays
        The first action coordinate, ``ds2`` and a buffer for the values, padded with
        ``inf`` (``0`` for the values) so that window gathers never index out of range.
    stamp : int
        The memory's slot count when the set was gathered (a search reuses the set only
        while nothing has been stored since).
    """

    __slots__ = ("a_pad", "act", "ds2", "ds2_pad", "half", "ids", "q_pad", "r2", "stamp", "zs")

    def __init__(self, zs: FloatArray, r2: float, ids: IntArray, ds2: FloatArray,
                 act: FloatArray, stamp: int) -> None:
        """``ids`` ascending (then the order by (action, id) is canonical: the same
        instances give the same set, bit for bit, however they were gathered)."""
        self.zs, self.r2, self.stamp = zs, r2, stamp
        self.half = math.sqrt(r2) * (1 + _REL) + 1e-300  # window half-width
        order = np.argsort(act[:, 0], kind="stable")
        self.ids, self.ds2 = ids[order], ds2[order]
        self.act = act[order]
        n = max(ids.size, PAD) + 1
        if n > _INF.size:
            _grow_inf(n)
        self.a_pad = np.concatenate((self.act[:, 0], _INF[:n]))
        self.ds2_pad = np.concatenate((self.ds2, _INF[:n]))
        self.q_pad = np.zeros(self.a_pad.size)

    @property
    def size(self) -> int:
        """Number of instances in the set."""
        return int(self.ids.size)


_INF = np.full(4096, np.inf)


def _grow_inf(n: int) -> None:
    global _INF
    _INF = np.full(2 * n, np.inf)


def gather(state_index: NeighbourIndex, psi_points: FloatArray, zs: FloatArray, r2: float,
           obs_dim: int) -> StateBall:
    """One ball query of the state index: the ball of ``zs``, complete within ``r2``
    (it may also hold a few instances up to ``r2 · (1 + 2e-9)``)."""
    ids = np.sort(state_index.ball_superset(zs, math.sqrt(r2)))
    rows = psi_points[ids]  # one gather for the state and action parts (the same values as
    # the state index holds, so the same squared distances bit for bit)
    return StateBall(zs, r2, ids, sq_distances(rows[:, :obs_dim], zs), rows[:, obs_dim:],
                           state_index.size)


def nearest_states(ds2: FloatArray, ids: IntArray, m: int) -> IntArray:
    """Positions of the ``m`` smallest ``ds2`` by (distance, id), in that order."""
    if ds2.size > m:
        pos = np.argpartition(ds2, m - 1)[:m]
        if int((ds2 == ds2[pos].max()).sum()) > 1:  # a tie at the m-th place: by id
            pos = np.lexsort((ids, ds2))[:m]
    else:
        pos = np.arange(ds2.size)
    return pos[np.lexsort((ids[pos], ds2[pos]))]


def windows(cand: StateBall, u: FloatArray) -> tuple[IntArray, IntArray]:
    """``[lo, hi)`` positions of the instances with ``|a_i − u_j| ≤ R`` (scalar actions)."""
    h = cand.half
    edges = cand.a_pad[: cand.ids.size].searchsorted(np.concatenate((u - h, u + h)))
    return edges[: u.size], edges[u.size :]


def kr_rows(
    cand: StateBall, u: FloatArray, *, k: int, r2: float, tau: float,
    kernel: Kernel | None, prior_weight: float, q0: float,
) -> tuple[FloatArray, NDArray[np.bool_] | None, FloatArray]:
    """Kernel-regression predictions ``Q̂(zs, u_j)`` at scaled scalar actions ``u (P,)``.

    ``cand.q_pad[:K]`` must hold the set's values minus ``q0`` (:func:`load_values`);
    ``kernel`` None means the Gaussian ``exp(−d²/τ²)``. Returns the predictions, the rows
    that are not exact (None when all are) and each row's reach² ``min(d_k², r²)``.

    Each row looks at its window of the set (a shared slice when the windows overlap
    mostly); its k-th and (k+1)-th squared distances come from one ``np.sort`` of the rows
    (SIMD, faster here than ``np.partition``); for the Gaussian the entries past a row's
    reach get the exponent −700 (a weight of 1e-304, which vanishes in every sum next to a
    neighbour's weight ≥ e⁻⁹; rows with no neighbour at all predict Q₀ exactly).
    """
    lo, hi = windows(cand, u)
    width = max(int((hi - lo).max()), k + 1)
    s0 = int(lo.min())
    span = max(int(hi.max()) - s0, k + 1)
    if span * 4 <= width * 5:  # one shared slice
        d2 = np.subtract.outer(u, cand.a_pad[s0 : s0 + span])
        d2 *= d2
        d2 += cand.ds2_pad[s0 : s0 + span]
        qv = cand.q_pad[s0 : s0 + span]
    else:  # per-row windows
        idx = lo[:, None] + (_COLS[:width] if width <= _COLS.size else np.arange(width))
        d2 = u[:, None] - cand.a_pad[idx]
        d2 *= d2
        d2 += cand.ds2_pad[idx]
        qv = cand.q_pad[idx]
    srt = np.sort(d2, axis=1)
    reach = np.minimum(srt[:, k - 1], r2)
    bad: NDArray[np.bool_] | None = None
    if float(reach.max()) > cand.r2 or bool((srt[:, k] <= reach).any()):
        bad = (reach > cand.r2) | (srt[:, k] <= reach)
    if kernel is None:
        ninv = -1.0 / (tau * tau)
        w = np.where(d2 <= reach[:, None], d2, -700.0 / ninv)
        w *= ninv
        np.exp(w, out=w)
    else:
        keep = d2 <= reach[:, None]
        w = np.where(keep, kernel(np.where(keep, d2, 0.0), tau), 0.0)
    num = w @ qv if qv.ndim == 1 else np.einsum("pw,pw->p", w, qv)
    den = w.sum(axis=1)
    if prior_weight:
        den += prior_weight
    elif kernel is not None:  # compact kernels: rows whose neighbours all weigh 0
        np.maximum(den, 1e-300, out=den)
    num /= den
    num += q0
    if float(srt[:, 0].max()) > r2:  # rows without a neighbour predict the prior
        num[srt[:, 0] > r2] = q0
    return num, bad, reach


def load_values(cand: StateBall, values: FloatArray, q0: float) -> None:
    """Put ``values[ids] − q0`` of the set's instances into ``cand.q_pad`` (once per search:
    the values change with every update, the set's ids do not)."""
    np.subtract(values[cand.ids], q0, out=cand.q_pad[: cand.ids.size])
