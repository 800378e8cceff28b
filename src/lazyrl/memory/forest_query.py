"""The query kernels of :class:`lazyrl.memory.forest.Forest`, callable from numba code.

Kernel arguments, ``fa = Forest.kernel_args()`` (valid until the forest next changes):

====  ===============  ===================  =============================================
 #    name             shape, dtype         holds
====  ===============  ===================  =============================================
 0    ``tree_points``  (E, dim) float64     tree entries' points, in tree order
 1    ``tree_ids``     (E,) int64           each entry's id; ``-1``: stale (moved/removed)
 2    ``node_lo``      (N, dim) float64     each node's box, low corner
 3    ``node_hi``      (N, dim) float64     ... and high corner
 4    ``node_int``     (N, 4) int64         entry start, entry end, left, right (−1: leaf)
 5    ``trees``        (T, 7) int64         per tree: root, nodes, node room, entry start,
                                            entries, entry room, stale entries
 6    ``buf_points``   (B, dim) float64     buffered points
 7    ``buf_ids``      (B,) int64           their ids
 8    ``dim_tag``      ``(0,) * dim``       the dimension, as a tuple's length
====  ===============  ===================  =============================================

Positions in ``node_int`` and ``trees`` are absolute indices into the arrays; the trees'
columns are :data:`lazyrl.memory.forest_build.TREE_COLUMNS`. A query reads only these arrays.
The last entry makes the dimension part of the arguments' *type*: numba compiles the kernels
once per dimension with the coordinate loops' length a constant (unrolled), which halves a
query's cost in 3-D against loops of run-time length; the kernels still take the query
``q`` as an array.

Exactness (docs/design.md §3.7: answers equal brute force). Distances are
``Σ_j (p_j − q_j)²`` summed in dimension order from ``0.0``, the arithmetic of
:func:`lazyrl.memory.distances.sq_distances` (``0 + x₀² = x₀²``), with fastmath off, so they
are bit-equal to numpy's. A subtree is skipped only when its box distance, computed the same
way with the query clamped to the box, exceeds the current k-th distance: rounding is
monotone, so a box distance never exceeds a contained point's distance, and an equal one is
still visited because a tie goes to the smaller id. Results are sorted by (squared distance,
id) and padded with (−1, inf), as :func:`~lazyrl.memory.distances.brute_force_knn` orders
them; a distance that overflows to ``inf`` never matches, as there.
"""

from __future__ import annotations

import numba
import numpy as np
from numpy.typing import NDArray

from lazyrl.types import FloatArray

IntArray = NDArray[np.int64]
_STACK = 128  # deeper than any tree the forest builds (median splits halve the points)

__all__ = ["ball_into", "knn_batch", "knn_into", "sort_by_id"]


@numba.njit(cache=True, nogil=True)
def _sq_dist(pts: FloatArray, p: int, q: FloatArray, tag: tuple) -> float:
    acc = 0.0  # from 0.0, in dimension order: sq_distances' sum, bit for bit
    for j in range(len(tag)):
        x = pts[p, j] - q[j]
        acc += x * x
    return acc


@numba.njit(cache=True, nogil=True)
def _sq_dist_upto(pts: FloatArray, p: int, q: FloatArray, w: float, tag: tuple) -> float:
    """:func:`_sq_dist`, or a partial sum ``> w`` once it passes ``w``: the remaining terms
    only add, so such a point loses to every candidate within ``w`` (halves the leaf work
    in 5-D)."""
    acc = 0.0
    for j in range(len(tag)):
        x = pts[p, j] - q[j]
        acc += x * x
        if len(tag) > 4 and acc > w:  # (a constant test: decided when compiled)
            return acc
    return acc


@numba.njit(cache=True, nogil=True)
def _box_sq_dist(lo: FloatArray, hi: FloatArray, node: int, q: FloatArray, tag: tuple) -> float:
    """Squared distance from ``q`` to node ``node``'s box, branch-free: per coordinate the
    larger of ``lo − q``, ``q − hi`` and 0 (at most one is positive), squared and summed in
    dimension order, so the values are those of the clamped query's distance."""
    acc = 0.0
    for j in range(len(tag)):
        x = max(lo[node, j] - q[j], q[j] - hi[node, j], 0.0)
        acc += x * x
    return acc


@numba.njit(cache=True, nogil=True)
def _offer(out_ids: IntArray, out_d2: FloatArray, k: int, c: int, r2: float, d2: float,
           i: int) -> int:
    """Insert ``(d2, i)`` into the sorted best list of ``c`` entries if it belongs there;
    return the new count."""
    if c < k:
        if not d2 <= r2 or d2 == np.inf:  # an overflowed distance never matches (brute force)
            return c
        j = c
        c += 1
    else:
        w = out_d2[k - 1]
        if d2 > w or (d2 == w and i > out_ids[k - 1]):
            return c
        j = k - 1
    while j > 0 and (out_d2[j - 1] > d2 or (out_d2[j - 1] == d2 and out_ids[j - 1] > i)):
        out_d2[j] = out_d2[j - 1]
        out_ids[j] = out_ids[j - 1]
        j -= 1
    out_d2[j] = d2
    out_ids[j] = i
    return c


@numba.njit(cache=True, nogil=True)
def _scan(pts: FloatArray, ids: IntArray, s: int, e: int, q: FloatArray, k: int, r2: float,
          out_ids: IntArray, out_d2: FloatArray, c: int, fa_tag: tuple) -> int:
    for p in range(s, e):
        i = ids[p]
        if i < 0:  # stale tree entries hold −1
            continue
        w = out_d2[k - 1] if c == k else r2
        d2 = _sq_dist_upto(pts, p, q, w, fa_tag)
        if d2 <= w:
            c = _offer(out_ids, out_d2, k, c, r2, d2, i)
    return c


@numba.njit(cache=True, nogil=True)
def _knn_tree(fa: tuple, t: int, q: FloatArray, k: int, r2: float, out_ids: IntArray,
              out_d2: FloatArray, c: int, stack: IntArray, stack_d2: FloatArray) -> int:
    """Best-first descent of tree ``t``: the nearer child first, a subtree skipped when its
    box lies beyond the current k-th distance (or the radius while fewer than k)."""
    tree_points, tree_ids, node_lo, node_hi, node_int = fa[0], fa[1], fa[2], fa[3], fa[4]
    root = fa[5][t, 0]
    stack[0], stack_d2[0], sp = root, _box_sq_dist(node_lo, node_hi, root, q, fa[8]), 1
    while sp > 0:
        sp -= 1
        node, bd = stack[sp], stack_d2[sp]
        bound = out_d2[k - 1] if c == k else r2
        if bd > bound or bd == np.inf:
            continue
        left = node_int[node, 2]
        if left < 0:
            c = _scan(tree_points, tree_ids, node_int[node, 0], node_int[node, 1], q, k, r2,
                      out_ids, out_d2, c, fa[8])
            continue
        right = node_int[node, 3]
        dl = _box_sq_dist(node_lo, node_hi, left, q, fa[8])
        dr = _box_sq_dist(node_lo, node_hi, right, q, fa[8])
        if dl <= dr:  # pushed last, popped first
            left, right, dl, dr = right, left, dr, dl
        stack[sp], stack_d2[sp] = left, dl
        stack[sp + 1], stack_d2[sp + 1] = right, dr
        sp += 2
    return c


@numba.njit(cache=True, nogil=True)
def knn_into(fa: tuple, q: FloatArray, k: int, r2: float, out_ids: IntArray,
             out_d2: FloatArray) -> int:
    """The ``k`` nearest live points of one query, written into ``out_ids``, ``out_d2``.

    Parameters
    ----------
    fa : tuple
        :meth:`Forest.kernel_args` (module docstring).
    q : (dim,) float64 array
    k : int
        Neighbours wanted; ``out_ids`` and ``out_d2`` hold at least ``k``.
    r2 : float
        Squared radius (inclusive, ``d2 <= r2``); ``inf`` for none.
    out_ids, out_d2 : (>= k,) int64 and float64 arrays
        Their first ``k`` entries receive the neighbours sorted by (squared distance, id),
        padded with (−1, inf).

    Returns
    -------
    int
        The number of neighbours found (``<= k``).

    Notes
    -----
    Allocates only a small traversal stack per call; callable from other ``njit`` code.
    """
    if k <= 0:
        return 0
    out_ids[:k] = -1
    out_d2[:k] = np.inf
    buf_points, buf_ids = fa[6], fa[7]
    c = _scan(buf_points, buf_ids, 0, buf_ids.shape[0], q, k, r2, out_ids, out_d2, 0, fa[8])
    stack = np.empty(_STACK, dtype=np.int64)
    stack_d2 = np.empty(_STACK, dtype=np.float64)
    for t in range(fa[5].shape[0]):
        if fa[5][t, 4] > 0:
            c = _knn_tree(fa, t, q, k, r2, out_ids, out_d2, c, stack, stack_d2)
    return c


@numba.njit(cache=True, nogil=True)
def knn_batch(fa: tuple, qs: FloatArray, k: int, r2: float, out_ids: IntArray,
              out_d2: FloatArray) -> None:
    """:func:`knn_into` for each row of ``qs (m, dim)`` into rows of ``out_* (m, k)``."""
    for r in range(qs.shape[0]):
        knn_into(fa, qs[r], k, r2, out_ids[r], out_d2[r])


@numba.njit(cache=True, nogil=True)
def _ball_put(out_ids: IntArray, out_d2: FloatArray, c: int, r2: float, d2: float,
              i: int) -> int:
    if d2 <= r2 and d2 < np.inf:
        if c < out_ids.shape[0]:
            out_ids[c] = i
            out_d2[c] = d2
        c += 1
    return c


@numba.njit(cache=True, nogil=True)
def ball_into(fa: tuple, q: FloatArray, r2: float, out_ids: IntArray,
              out_d2: FloatArray) -> int:
    """All live points with squared distance ``<= r2`` from ``q (dim,)``, unsorted.

    Writes the first ``len(out_ids)`` found into ``out_ids``, ``out_d2`` and returns how many
    there are in all: a caller whose arrays were too short calls again with longer ones.
    The order is the buffer's, then each tree's (deterministic for a given forest).
    """
    node_lo, node_hi, node_int, trees = fa[2], fa[3], fa[4], fa[5]
    pts, ids = fa[6], fa[7]
    c = 0
    for p in range(ids.shape[0]):
        c = _ball_put(out_ids, out_d2, c, r2, _sq_dist(pts, p, q, fa[8]), ids[p])
    pts, ids = fa[0], fa[1]
    stack = np.empty(_STACK, dtype=np.int64)
    for t in range(trees.shape[0]):
        if trees[t, 4] == 0:
            continue
        stack[0], sp = trees[t, 0], 1
        while sp > 0:
            sp -= 1
            node = stack[sp]
            if not _box_sq_dist(node_lo, node_hi, node, q, fa[8]) <= r2:
                continue
            if node_int[node, 2] >= 0:
                stack[sp], stack[sp + 1] = node_int[node, 3], node_int[node, 2]
                sp += 2
                continue
            for p in range(node_int[node, 0], node_int[node, 1]):
                if ids[p] >= 0:
                    d2 = _sq_dist_upto(pts, p, q, r2, fa[8])
                    c = _ball_put(out_ids, out_d2, c, r2, d2, ids[p])
    return c


@numba.njit(cache=True, nogil=True)
def sort_by_id(ids: IntArray, d2: FloatArray, count: int) -> None:
    """Sort the first ``count`` neighbours by id (the order the memory sums over them in),
    their squared distances alongside; insertion sort, as ``count`` is at most k."""
    for a in range(1, count):
        i, di = ids[a], d2[a]
        b = a
        while b > 0 and ids[b - 1] > i:
            ids[b], d2[b] = ids[b - 1], d2[b - 1]
            b -= 1
        ids[b], d2[b] = i, di
