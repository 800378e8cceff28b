"""Which instance a capped memory drops (``InstanceQ(max_instances=...)``; beyond the paper).

The rule mirrors the paper's novelty test (paper §2: do not store what the memory already predicts
within ε): among ``n_sample`` instances drawn at random, drop the one whose value its other
neighbours reproduce best, ``argmin_j |Q_j − Q̂_{−j}(ψ_j)|`` (leave-one-out). Unlike "oldest
first" it keeps rarely visited regions (the paper's point against forgetting); isolated
instances (no other neighbour) are never chosen while another candidate exists. Cost: one
batched ψ query of ``n_sample`` points per eviction.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from lazyrl.memory.index import IntArray, NeighbourIndex
from lazyrl.memory.smoothers import predict_linear
from lazyrl.types import FloatArray

Coefficients = Callable[[FloatArray, IntArray, FloatArray], FloatArray]


def eviction_victim(
    index: NeighbourIndex, values: FloatArray, protect: IntArray, rng: np.random.Generator,
    *, k: int, reach: float, q0: float, coefficients: Coefficients, n_sample: int = 32,
) -> int:
    """The id to evict from the ψ ``index`` (values by id in ``values``).

    Parameters
    ----------
    protect : int array
        Ids that must stay (the neighbours an update has just changed) unless every sampled
        candidate is protected.
    k, reach : int, float
        The memory's neighbour count and radius ``radius · τ``.
    coefficients : callable
        ``coefficients(z, ids, d2) -> g``, the memory's smoother.
    """
    live = np.flatnonzero(index.alive)
    cand = rng.choice(live, size=min(n_sample, live.size), replace=False)
    pts = index.points[cand]
    ids, d2 = index.query_knn(pts, k + 1, reach, squared=True)
    d2 = np.where(ids == cand[:, None], np.inf, d2)
    g = coefficients(pts, ids, d2)
    loo = predict_linear(g, values[ids], q0)
    err = np.abs(values[cand] - loo)
    err[g.sum(axis=1) == 0] = np.inf
    err[np.isin(cand, protect)] = np.inf
    if np.all(np.isinf(err)):
        err = np.where(np.isin(cand, protect), np.inf, 0.0)
    return int(cand[int(np.argmin(err))])
