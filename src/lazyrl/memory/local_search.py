"""The greedy action search evaluated over candidate sets (docs/design.md §3.14–§3.15).

Two pieces of :meth:`lazyrl.memory.InstanceQ.greedy_action`:

* the scalar-action refinement of :func:`lazyrl.action_search.greedy_actions` (``grad_steps``
  probe steps ``u ± h`` from the best candidate, a step kept when it improves, else ``h``
  halved) restated so that all its evaluations happen at once: every position the steps can
  reach, whatever the values turn out to be, is listed first (:func:`probe_positions`, the
  same float arithmetic, so the same positions bit for bit), evaluated in one batch, and the
  steps are then replayed on the values (:func:`replay_probes`). Three steps reach at most 12
  distinct positions; the sequential search needs three dependent evaluations of two.
* the dense evaluation of any smoother over batched state candidate sets (:class:`Cylinder`,
  :func:`dense_eval`), used for batches of states, vector actions and LWR.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from lazyrl.memory.index import IntArray
from lazyrl.memory.smoothers import dense_select
from lazyrl.types import FloatArray

TREE_MAX_STEPS = 4
"""Up to this many refinement steps are evaluated as one batch (3^steps branches)."""


def _probes(uu: float, hh: float) -> tuple[float, float]:
    # exactly the arithmetic of lazyrl.action_search._ascend_probes_scalar
    return min(max(uu + hh * 1.0, 0.0), 1.0), min(max(uu + hh * -1.0, 0.0), 1.0)


_MEMO: dict[tuple[float, float, int], tuple[list[float], FloatArray]] = {}


def probe_positions(u0: float, h: float, steps: int) -> list[float]:
    """Every position that ``steps`` probe steps from ``u0`` with first step ``h`` can
    evaluate, in unit-box coordinates, without duplicates (first-seen order)."""
    return _positions(u0, h, steps)[0]


def _positions(u0: float, h: float, steps: int) -> tuple[list[float], FloatArray]:
    key = (u0, h, steps)
    hit = _MEMO.get(key)
    if hit is not None:  # the best candidate is usually a grid point: the same tree again
        return hit
    seen: dict[float, None] = {}
    states = [(u0, h)]
    for level in range(steps):
        nxt: dict[tuple[float, float], None] = {}
        for uu, hh in states:
            p_plus, p_minus = _probes(uu, hh)
            seen[p_plus] = None
            seen[p_minus] = None
            if level < steps - 1:
                nxt[(p_plus, hh)] = None
                nxt[(p_minus, hh)] = None
                nxt[(uu, hh * 0.5)] = None
        states = list(nxt)
    pos = list(seen)
    if len(_MEMO) >= 1024:
        _MEMO.clear()
    _MEMO[key] = (pos, np.array(pos))
    return _MEMO[key]


def replay_probes(u0: float, v0: float, h: float, steps: int,
                  value: dict[float, float]) -> tuple[float, float]:
    """The probe steps of the sequential search, reading values from ``value`` (which holds
    every position :func:`probe_positions` lists). Returns the final position and value."""
    uu, hh, vv = u0, h, v0
    for _ in range(steps):
        p_plus, p_minus = _probes(uu, hh)
        q_plus, q_minus = value[p_plus], value[p_minus]
        if q_plus >= q_minus:
            qb, pb = q_plus, p_plus
        else:
            qb, pb = q_minus, p_minus
        if qb > vv:
            uu, vv = pb, qb
        else:
            hh *= 0.5
    return uu, vv


def search_scalar(
    evaluate: Callable[[FloatArray], FloatArray], u: FloatArray, n_grid: int, steps: int
) -> tuple[float, float]:
    """Best of the candidates ``u`` (unit-box scalar actions, first maximum wins), refined
    by ``steps`` probe steps of length ``0.5/(n_grid − 1)`` (halving on failure).

    ``evaluate(u (P,)) -> Q (P,)`` is called once for the candidates and once for all the
    probe positions (``steps ≤`` :data:`TREE_MAX_STEPS`; more steps are evaluated one step
    at a time). Equal to :func:`lazyrl.action_search.greedy_actions` on one observation.
    """
    vals = evaluate(u)
    b = int(np.argmax(vals))
    u0, v0 = float(u[b]), float(vals[b])
    h = 0.5 / max(n_grid - 1, 1)
    if steps <= 0:
        return u0, v0
    if steps <= TREE_MAX_STEPS:
        pos, arr = _positions(u0, h, steps)
        qv = evaluate(arr).tolist()
        return replay_probes(u0, v0, h, steps, dict(zip(pos, qv, strict=True)))
    uu, hh, vv = u0, h, v0
    for _ in range(steps):
        p_plus, p_minus = _probes(uu, hh)
        q_plus, q_minus = evaluate(np.array([p_plus, p_minus])).tolist()
        u_new, v_new = replay_probes(uu, vv, hh, 1, {p_plus: q_plus, p_minus: q_minus})
        if v_new > vv:
            uu, vv = u_new, v_new
        else:
            hh *= 0.5
    return uu, vv


class Cylinder:
    """State-candidate sets of ``n`` scaled states, one row each (batched searches).

    ``ids, ds2 (n, K)`` (−1 / ``inf`` padding), ``act (n, K, act_dim)``, and ``bound2 (n,)``:
    every instance whose state lies within ``sqrt(bound2)`` of row i's state is in row i.
    """

    __slots__ = ("act", "bound2", "ds2", "ids", "zs")

    def __init__(self, zs: FloatArray, ids: IntArray, ds2: FloatArray, act: FloatArray,
                 bound2: FloatArray) -> None:
        self.zs, self.ids, self.ds2, self.act, self.bound2 = zs, ids, ds2, act, bound2


Coefficients = Callable[[FloatArray, IntArray, FloatArray], FloatArray]
"""``coef(z (m, dim), ids (m, K), d2 (m, K)) -> g (m, K)``: the memory's smoother."""


def dense_eval(
    cyl: Cylinder, za: FloatArray, q: FloatArray, *, k: int, r2: float, q0: float,
    coefficients: Coefficients, want_coef: bool = False,
) -> tuple[FloatArray, NDArray[np.bool_], FloatArray, FloatArray | None]:
    """Q̂ ``(n, p)`` at the cylinder's states × scaled actions ``za (n, p, act_dim)``.

    Returns the predictions, which of them are exact (the caller redoes the others by the ψ
    query), the dense squared distances ``(n, p, K)`` (``inf`` off the neighbours) and, with
    ``want_coef``, the coefficients over the cylinder's ids.
    """
    n, p, act_dim = za.shape
    obs_dim = cyl.zs.shape[1]
    d2 = np.broadcast_to(cyl.ds2[:, None, :], (n, p, cyl.ds2.shape[1])).copy()
    for j in range(act_dim):  # the same sequential sum as sq_distances
        x = np.subtract(za[:, :, j, None], cyl.act[:, None, :, j])
        x *= x
        d2 += x
    d2, exact = dense_select(d2, k, r2, cyl.bound2[:, None])
    zq = np.concatenate([np.broadcast_to(cyl.zs[:, None, :], (n, p, obs_dim)), za],
                        axis=2).reshape(n * p, obs_dim + act_dim)
    idr = np.broadcast_to(cyl.ids[:, None, :], d2.shape).reshape(n * p, -1)
    g = coefficients(zq, idr, d2.reshape(n * p, -1)).reshape(d2.shape)
    pred = np.einsum("npk,nk->np", g, q[cyl.ids] - q0) + q0
    return pred, np.broadcast_to(exact, (n, p)), d2, (g if want_coef else None)


def neighbour_actions(cyl: Cylinder, m: int) -> FloatArray | None:
    """Scaled actions ``(n, m, act_dim)`` of the ``m`` nearest states of each row (by
    (distance, id)), NaN where there are fewer."""
    m = min(m, cyl.ids.shape[1])
    if m == 0:
        return None
    # by (distance, id), as the single-state search (ids of padding slots: −1 at distance inf)
    pos = np.lexsort((cyl.ids, cyl.ds2), axis=1)[:, :m]
    near = np.take_along_axis(cyl.ds2, pos, axis=1)
    act = np.take_along_axis(cyl.act, pos[..., None], 1)
    return np.where(np.isfinite(near)[..., None], act, np.nan)
