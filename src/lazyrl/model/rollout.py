"""Mean rollouts of action sequences through the DPN, in one compiled call (docs/design.md §5.6).

The model-predictive action choice (:mod:`lazyrl.planning.shooting`) scores a few hundred
action sequences of tens of steps for every real action. Through :meth:`DPN.mean_next
<lazyrl.model.dpn.DPN.mean_next>` that is one batched call per step, about 30 µs each plus
the loop's numpy calls: several milliseconds per real step. :func:`mean_rollout` runs the
whole horizon in one numba call instead: per step, each level's feature code (the
interpreter's :func:`~lazyrl.model.interpreter.exec_code`), its block coefficients, the
logistic of a Bernoulli node, and the discounted, survival-weighted reward

.. math:: G = \\sum_{t<H} \\gamma^t S_t \\hat r_t, \\qquad S_{t+1} = S_t (1 - \\hat p_t).

It runs the interpreter's *loose* code, in which ``tan exp log tanh`` are compiled too (their
last bit may differ from numpy's); a structure with a feature still foreign to it (a general
power, ``clip``, a Python callable) takes the same loop over ``mean_next``, which is also the
oracle of the tests. The two agree to rounding (the matrix products and the logistic are
summed in another order, and the loose functions may differ by an ulp).
"""

from __future__ import annotations

import math
import weakref
from typing import Any, NamedTuple

import numba
import numpy as np
from numpy.typing import NDArray

from lazyrl.model.interpreter import exec_code
from lazyrl.model.structure import REWARD, TERMINATED
from lazyrl.types import FloatArray

__all__ = ["Rollout", "RolloutPlan", "mean_rollout"]


class Rollout(NamedTuple):
    """What :func:`mean_rollout` returns for ``n`` sequences.

    Attributes
    ----------
    returns : (n,) array
        ``Σ γ^t S_t r̂_t`` (``-inf`` where the model's prediction stopped being finite).
    weight : (n,) array
        ``γ^H S_H``, the weight of a value at the last state.
    final_obs : (n, obs_dim) array
        The mean state after the last step.
    """

    returns: FloatArray
    weight: FloatArray
    final_obs: FloatArray


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _rollout(codes: NDArray[np.int64], code_off: NDArray[np.int64], consts: FloatArray,
             gath: NDArray[np.int64], gath_off: NDArray[np.int64], weights: FloatArray,
             w_off: NDArray[np.int64], node_slot: NDArray[np.int64],
             node_off: NDArray[np.int64], bern: NDArray[np.bool_],
             next_rows: NDArray[np.int64], r_slot: int, t_slot: int, n_slots: int,
             obs: FloatArray, seqs: FloatArray, gamma: float, lo: FloatArray, hi: FloatArray,
             clip: bool, ret: FloatArray, weight: FloatArray, state: FloatArray) -> None:
    n, horizon, n_act = seqs.shape
    n_obs = obs.shape[0]
    vals = np.zeros((n_slots, n))
    for i in range(n):
        for j in range(n_obs):
            state[i, j] = obs[j]
        ret[i] = 0.0
        weight[i] = 1.0  # S_t γ^t
    ok = np.ones(n, dtype=np.bool_)
    for t in range(horizon):
        for i in range(n):
            for j in range(n_obs):
                vals[j, i] = state[i, j]
            for j in range(n_act):
                vals[n_obs + j, i] = seqs[i, t, j]
        for k in range(code_off.shape[0] - 1):
            exec_code(codes[code_off[k]:code_off[k + 1]], consts, vals, 0)
            g0, g1 = gath_off[k], gath_off[k + 1]
            width = g1 - g0
            for jn in range(node_off[k], node_off[k + 1]):
                w0 = w_off[jn]
                slot = node_slot[jn]
                for i in range(n):
                    acc = 0.0
                    for g in range(width):
                        acc += weights[w0 + g] * vals[gath[g0 + g], i]
                    if bern[jn]:
                        acc = 1.0 / (1.0 + math.exp(-acc))
                    vals[slot, i] = acc
        for i in range(n):
            p = vals[t_slot, i]
            p = 0.0 if p < 0.0 else (1.0 if p > 1.0 else p)
            ret[i] += weight[i] * vals[r_slot, i]
            weight[i] *= gamma * (1.0 - p)
            for j in range(n_obs):
                v = vals[next_rows[j], i]
                if clip:
                    v = lo[j] if v < lo[j] else (hi[j] if v > hi[j] else v)
                if not np.isfinite(v):
                    ok[i] = False
                    v = obs[j]
                state[i, j] = v
            if not np.isfinite(ret[i]):
                ok[i] = False
    for i in range(n):
        if not ok[i]:
            ret[i] = -np.inf


class RolloutPlan:
    """A DPN's levels packed as flat arrays for :func:`_rollout` (rebuilt per call: the
    coefficients change with every update, the rest with nothing)."""

    def __init__(self, model: Any) -> None:
        g = model._g
        codes = [g.compiled.code(order, constants=k == 0, loose=True)
                 for k, order in enumerate(g.level_order)]
        self.native = all(not code.foreign for code in codes)
        self.codes = np.concatenate([code.rows for code in codes]).astype(np.int64)
        self.code_off = np.cumsum([0] + [code.rows.shape[0] for code in codes])
        self.gath = np.concatenate(g.level_gather).astype(np.int64)
        self.gath_off = np.cumsum([0] + [len(x) for x in g.level_gather])
        self.node_slot = np.array([g.var_slot[n] for nodes in g.levels for n in nodes],
                                  dtype=np.int64)
        self.node_off = np.cumsum([0] + [len(nodes) for nodes in g.levels])
        self.bern = np.array([n in model._logit for nodes in g.levels for n in nodes],
                             dtype=np.bool_)
        widths = [w.shape[1] for w, nodes in zip(g.weights, g.levels, strict=True)
                  for _ in nodes]
        self.w_off = np.cumsum([0, *widths])[:-1].astype(np.int64)
        self.next_rows = np.asarray(g.next_rows, dtype=np.int64)
        self.r_slot, self.t_slot = g.var_slot[REWARD], g.var_slot[TERMINATED]
        self.n_slots = g.compiled.n_slots
        self.consts = g.compiled.consts

    @staticmethod
    def weights(model: Any) -> FloatArray:
        """The block coefficient matrices' rows, flat, in :attr:`w_off` order."""
        return np.concatenate([w.reshape(-1) for w in model._g.weights])


_PLANS: weakref.WeakKeyDictionary[Any, RolloutPlan] = weakref.WeakKeyDictionary()
"""Each compiled graph's plan (a loaded model's graph is a new object, with its own)."""


def _looped(model: Any, obs: FloatArray, seqs: FloatArray, gamma: float,
            obs_box: tuple[FloatArray, FloatArray] | None) -> Rollout:
    """The same rollout as a loop over ``mean_next`` (any model with it; the oracle)."""
    n, horizon, _ = seqs.shape
    s = np.repeat(obs[None, :], n, axis=0)
    ret, weight = np.zeros(n), np.ones(n)
    ok = np.ones(n, dtype=bool)
    for t in range(horizon):
        with np.errstate(over="ignore", invalid="ignore"):  # a diverging model: -inf below
            out = model.mean_next(s, seqs[:, t])
        p = np.clip(np.asarray(out.p_terminated, dtype=np.float64), 0.0, 1.0)
        with np.errstate(invalid="ignore"):
            ret = ret + weight * np.asarray(out.reward, dtype=np.float64)
        weight = weight * gamma * (1.0 - p)
        s = np.array(out.next_obs, dtype=np.float64).reshape(n, -1)
        if obs_box is not None:
            s = np.clip(s, *obs_box)
        bad = ~np.all(np.isfinite(s), axis=1)
        if bad.any():
            ok &= ~bad
            s[bad] = obs
        ok &= np.isfinite(ret)
    return Rollout(np.where(ok, ret, -np.inf), weight, s)


def mean_rollout(model: Any, obs: FloatArray, seqs: FloatArray, gamma: float,
                 obs_box: tuple[FloatArray, FloatArray] | None = None,
                 compiled: bool = True) -> Rollout:
    """Roll ``n`` action sequences out from ``obs`` through the model's means.

    Parameters
    ----------
    model : DPN
        Or anything with a batched ``mean_next`` (then the looped path runs).
    obs : (obs_dim,) array
    seqs : (n, horizon, act_dim) array
    gamma : float
    obs_box : (low, high), optional
        Each predicted state is clipped into it, as the agent clips what it observes.
    compiled : bool
        Use the compiled kernel where the structure allows it (False: the loop).

    Returns
    -------
    Rollout
    """
    obs = np.asarray(obs, dtype=np.float64).reshape(-1)
    seqs = np.ascontiguousarray(seqs, dtype=np.float64)
    if compiled and hasattr(model, "_g"):
        plan = _PLANS.get(model._g)
        if plan is None:
            plan = _PLANS[model._g] = RolloutPlan(model)
        if plan.native:
            n = seqs.shape[0]
            ret, weight, state = np.empty(n), np.empty(n), np.empty((n, obs.size))
            lo, hi = (np.zeros(obs.size), np.zeros(obs.size)) if obs_box is None else (
                np.asarray(obs_box[0], dtype=np.float64), np.asarray(obs_box[1],
                                                                     dtype=np.float64))
            _rollout(plan.codes, plan.code_off, plan.consts, plan.gath, plan.gath_off,
                     plan.weights(model), plan.w_off, plan.node_slot, plan.node_off,
                     plan.bern, plan.next_rows, plan.r_slot, plan.t_slot, plan.n_slots, obs,
                     seqs, float(gamma), lo, hi, obs_box is not None, ret, weight, state)
            return Rollout(ret, weight, state)
    return _looped(model, obs, seqs, gamma, obs_box)
