"""``partial_fit`` of one transition in one compiled call (paper §3.1; docs/design.md §4.3–§4.4).

A model-based agent updates its DPN once per real step with a single transition. The
general path (:meth:`~lazyrl.model.fitting.NodeFits.partial_fit` on a batch) pays about a
microsecond per numpy call — input checks, one call per feature instruction, one per row
entry. :class:`OneStep` does the same work in one numba call, :func:`fit_one`: it checks
the transition (finite values, ``terminated`` 0/1), evaluates the feature program on it
with :func:`~lazyrl.model.interpreter.exec_code`, checks every feature, then absorbs the
Gaussian nodes' rows into their factors and solves for θ and the variances — the same
kernels (:mod:`lazyrl.model.estimators`) and the same arithmetic as the batch path, so the
coefficients are identical bit for bit. The Bernoulli node's Laplace update follows, one
more compiled call (``LogisticNode.update``).

When the inputs are not a single transition of the expected shapes, or a check fails, the
fast path declines and the general path runs: it raises the same ``ValueError`` naming the
problem as before, and nothing is learned.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from lazyrl.model.estimators import SCALE_FLOOR, absorb_row, solve_factor_into
from lazyrl.model.interpreter import exec_code
from lazyrl.model.structure import REWARD, TERMINATED
from lazyrl.types import FloatArray

if TYPE_CHECKING:
    from lazyrl.model.fitting import NodeFits

BAD_INPUT, BAD_FEATURE, DONE = -1, -2, -3
""":func:`fit_one`'s results besides a foreign row: nothing was learned, or it was."""


@numba.njit(cache=True, nogil=True)
def _load(vals: FloatArray, obs: FloatArray, act: FloatArray, nxt: FloatArray, r: float,
          t: float, load: NDArray[np.int64]) -> bool:
    """Write one transition into the store's column 0; false if a value is not finite or
    ``t`` is not 0/1 (then the general path says which)."""
    ok = np.isfinite(r) and (t == 0.0 or t == 1.0)
    for v in obs:
        ok &= np.isfinite(v)
    for v in act:
        ok &= np.isfinite(v)
    for v in nxt:
        ok &= np.isfinite(v)
    if not ok:
        return False
    n_obs = obs.shape[0]
    for j in range(n_obs):
        vals[j, 0] = obs[j]
        vals[load[j], 0] = nxt[j]
    for j in range(act.shape[0]):
        vals[n_obs + j, 0] = act[j]
    vals[load[n_obs], 0] = r
    vals[load[n_obs + 1], 0] = t
    return True


@numba.njit(cache=True, nogil=True)
def _variances(rss: FloatArray, ymin: FloatArray, ymax: FloatArray, sizes: NDArray[np.int64],
               n_seen: int, var_floor: float, two: float, prior: FloatArray,
               var: FloatArray) -> None:
    """``NodeFits._update_variances`` in place on ``var``, operation for operation (``two``
    is 2.0 passed at run time, so that ``spread ** two`` stays libm's ``pow``, which
    numpy's float64 scalar power calls, instead of being folded into ``spread²``)."""
    for i in range(rss.shape[0]):
        p = sizes[i]
        if n_seen <= p:
            continue
        floor = var_floor * (ymax[i] - ymin[i]) ** two
        v = rss[i] / (n_seen - p)
        if floor > v:  # Python's max(v, floor) keeps v on a tie
            v = floor
        var[i] = v if v > 0 else prior[i]


@numba.njit(cache=True, nogil=True, error_model="numpy")
def fit_one(code: NDArray[np.int64], consts: FloatArray, vals: FloatArray, pc: int,
            obs: FloatArray, act: FloatArray, nxt: FloatArray, r: float, t: float,
            load: NDArray[np.int64], grow: NDArray[np.int64], bgather: NDArray[np.int64],
            bphi: FloatArray, fac: FloatArray, ymin: FloatArray, ymax: FloatArray,
            sizes: NDArray[np.int64], hyper: FloatArray, n_rows: int, n_seen: int,
            theta: FloatArray, rss: FloatArray, prior: FloatArray, var: FloatArray) -> int:
    """Learn one transition; return a foreign row of ``code`` to finish in numpy (then
    call again from the next row), :data:`BAD_INPUT`, :data:`BAD_FEATURE` or :data:`DONE`.

    ``grow (k, q)`` and ``bgather (b, p_b)`` are the store rows of each Gaussian node's
    ``[1, φ, 0…, y]`` and each Bernoulli node's ``[1, φ, 0…]``; ``hyper`` holds
    ``(ridge, var_floor, 2.0, learn_variance)``; ``n_rows`` counts the factors' rows and
    ``n_seen`` the model's transitions, this one included. Only after every check passed are
    ``fac``, ``ymin``/``ymax``, ``theta``, ``rss``, ``var`` and ``bphi`` written.
    """
    if pc == 0 and not _load(vals, obs, act, nxt, r, t, load):
        return BAD_INPUT
    pc = exec_code(code, consts, vals, pc)
    if pc < code.shape[0]:
        return pc
    k, q = grow.shape
    for i in range(k):
        for j in range(q):
            if not np.isfinite(vals[grow[i, j], 0]):
                return BAD_FEATURE
    for i in range(bgather.shape[0]):
        for j in range(bgather.shape[1]):
            if not np.isfinite(vals[bgather[i, j], 0]):
                return BAD_FEATURE
    for i in range(bgather.shape[0]):
        for j in range(bgather.shape[1]):
            bphi[i, j] = vals[bgather[i, j], 0]
    row = np.empty(q)
    for i in range(k):
        for j in range(q):
            row[j] = vals[grow[i, j], 0]
        y = row[q - 1]
        if not ymin[i] < y:  # np.minimum / np.maximum of finite values
            ymin[i] = y
        if not ymax[i] > y:
            ymax[i] = y
        absorb_row(fac[i], row)
    if k:
        solve_factor_into(fac, hyper[0], n_rows, SCALE_FLOOR, theta, rss)
        if hyper[3] != 0.0:
            _variances(rss, ymin, ymax, sizes, n_seen, hyper[1], hyper[2], prior, var)
    return DONE


def _index(rows: list[list[int]], width: int, pad: int, n_slots: int) -> NDArray[np.int64]:
    out = np.full((len(rows), width), pad, dtype=np.int64)
    for i, r in enumerate(rows):
        out[i, : len(r)] = r
    if out.size and not (out.min() >= 0 and out.max() < n_slots):
        raise ValueError("a node's feature slots lie outside the feature program")
    return out


class OneStep:
    """The buffers and store-row indexes of :func:`fit_one` for one model.

    Built from a :class:`~lazyrl.model.fitting.NodeFits` (and rebuilt after it is loaded:
    it is never saved); every index is checked against the store and the factors' shape.

    Parameters
    ----------
    fits : NodeFits
    """

    def __init__(self, fits: NodeFits) -> None:
        g, st, bank = fits._g, fits.structure, fits._bank
        comp = g.compiled
        self.vals = comp.new_store(1)
        q = bank.width + 1
        if bank._r.shape != (len(fits._gauss), q, q) or bank._r.dtype != np.float64:
            raise ValueError("the Gaussian nodes' factors do not match the structure")
        for arr in (fits._y_min, fits._y_max):
            if arr.shape != (len(fits._gauss),):
                raise ValueError("the Gaussian nodes' target ranges do not match the structure")
        self.load = _index([[g.var_slot[m] for m in st.next_state_nodes]
                            + [g.var_slot[REWARD], g.var_slot[TERMINATED]]],
                           len(st.next_state_nodes) + 2, comp.zero, comp.n_slots)[0]
        self.grow = _index([[comp.one, *g.slots[m]] + [comp.zero] * (q - 1 - g.size[m])
                            + [g.var_slot[m]] for m in fits._gauss], q, comp.zero, comp.n_slots)
        pb = max((g.size[m] for m in fits._bern), default=0)
        self.bgather = _index([[comp.one, *g.slots[m]] for m in fits._bern], pb, comp.zero,
                              comp.n_slots)
        self.sizes = np.array([g.size[m] for m in fits._gauss], dtype=np.int64)
        self.hyper = np.array([fits.ridge, fits.var_floor, 2.0, float(fits.learn_variance)])
        self.prior = np.array([fits._prior_var[m] for m in fits._gauss], dtype=np.float64)
        self.n_obs, self.n_act = g.n_obs, g.n_act
        self.blocks = [g.weights[g.level_of[m][0]][g.level_of[m][1], g.rows[m]]
                       for m in st.order]
        """Each node's entries of its level's block matrix, as views (``set_coef``'s)."""

    def fit(self, fits: NodeFits, obs: ArrayLike, action: ArrayLike, reward: ArrayLike,
            next_obs: ArrayLike, terminated: ArrayLike) -> dict[str, FloatArray] | None:
        """Learn one transition as :meth:`NodeFits.partial_fit` does and return Δθ per
        node; ``None`` (nothing learned) when the general path must run instead."""
        args = self._single(obs, action, reward, next_obs, terminated)
        if args is None:
            return None
        o, a, nxt, r, t = args
        g, bank = fits._g, fits._bank
        code = g.all_code
        k = len(fits._gauss)
        theta, rss = np.empty((k, bank.width)), np.empty(k)
        var = np.array([fits.noise_var_[m] for m in fits._gauss], dtype=np.float64)
        bphi = np.empty(self.bgather.shape)
        pc = 0
        while True:
            pc = fit_one(code.rows, g.compiled.consts, self.vals, pc, o, a, nxt, r, t,
                         self.load, self.grow, self.bgather, bphi, bank._r, fits._y_min,
                         fits._y_max, self.sizes, self.hyper, bank.n_ + 1,
                         fits.n_updates_ + 1, theta, rss,
                         self.prior, var)
            if pc < 0:
                break
            pc = code.finish(self.vals, pc)
        if pc != DONE:
            return None
        return self._commit(fits, theta, rss, var, bphi, t)

    def _single(self, obs: ArrayLike, action: ArrayLike, reward: ArrayLike,
                next_obs: ArrayLike, terminated: ArrayLike) -> tuple[Any, ...] | None:
        """The transition as float64 arrays and floats, or ``None`` if it is not exactly
        one transition of the expected shapes (the general path then decides)."""
        o = np.asarray(obs, dtype=np.float64)
        a = np.asarray(action, dtype=np.float64)
        nxt = np.asarray(next_obs, dtype=np.float64)
        if o.shape != (self.n_obs,) or nxt.shape != (self.n_obs,):
            return None
        if a.shape != (self.n_act,):
            if a.ndim != 0 or self.n_act != 1:
                return None
            a = a.reshape(1)
        r, t = _scalar(reward), _scalar(terminated)
        if r is None or t is None:
            return None
        return o, a, nxt, r, t

    def _commit(self, fits: NodeFits, theta: FloatArray, rss: FloatArray, var: FloatArray,
                bphi: FloatArray, t: float) -> dict[str, FloatArray]:
        """Hand the kernel's results to the estimators and the model (as ``_learn``)."""
        bank = fits._bank
        bank.n_ += 1
        d = theta - bank.coef_
        bank.coef_, bank.rss_ = theta, rss
        coef = theta.copy()  # the model's θ_i: views of one fresh array, not of the bank's
        delta: dict[str, FloatArray] = {}
        for i, (name, p) in enumerate(zip(fits._gauss, self.sizes.tolist(), strict=True)):
            delta[name] = d[i, :p]
            fits.coef_[name] = coef[i, :p]
        if fits.learn_variance:
            fits.noise_var_.update(zip(fits._gauss, var.tolist(), strict=True))
        label = np.array([t])
        for b, name in enumerate(fits._bern):
            node = fits._logit[name]
            delta[name] = node.update(bphi[b : b + 1, : node.size], label)
            fits.coef_[name] = node.coef_.copy()
        fits.n_updates_ += 1
        for name, block in zip(fits.structure.order, self.blocks, strict=True):
            block[:] = fits.coef_[name]
        return {name: delta[name] for name in fits.structure.order}


def _scalar(value: ArrayLike) -> float | None:
    """One number as a float (as ``as_column`` reads it), else ``None``."""
    if isinstance(value, (float, bool, np.bool_)):
        return float(value)
    arr = np.asarray(value, dtype=np.float64)
    return float(arr.reshape(-1)[0]) if arr.size == 1 and arr.ndim <= 1 else None


__all__ = ["BAD_FEATURE", "BAD_INPUT", "DONE", "OneStep", "fit_one"]
