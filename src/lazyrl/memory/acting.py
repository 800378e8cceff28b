"""The greedy action search and the paper's cheap action over an instance store.

:class:`GreedySearch` holds what a memory's searches share: the action box and its grid, the
search settings, and the cache of the last two states' balls (:mod:`lazyrl.memory.
state_balls`) with the sizes the last searches needed. It reads the store and the smoother
(:class:`~lazyrl.memory.neighbours.Smoother`) and changes neither.

The greedy search at one state s (paper §2; docs/design.md §3.14–§3.15): with the default
smoother (KR, Gaussian kernel, no prior weight) and a scalar action it is one compiled call
(:func:`lazyrl.memory.kr_kernels.greedy_scalar`, an exact ψ query per evaluated action).
Otherwise it runs over the state ball of s (one state-index ball query, cached): the grid,
the ``n_extra`` nearest states' actions and the user's extra candidate actions in one batch,
then the refinement probes in one more (:mod:`~lazyrl.memory.local_search`); scalar actions
with other kernels take a windowed path, LWR and vector actions evaluate the smoother densely
over the same ball. Batches of states use one state-index k-nearest query for all rows
(:class:`~lazyrl.memory.local_search.Cylinder`).

A ball's radius is the largest reach (k-th ψ-distance, at most the kernel radius) the last
search needed, plus 10 %: consecutive states of a trajectory lie close, so the next search
usually finds its neighbours inside; when not, the ball is gathered again at the radius the
rows showed they need, and whatever a ball still cannot prove (ties) is redone by the ψ
query. A cached ball is reused only while the store's slot count and version are those it
was gathered at.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from lazyrl.action_search import greedy_actions
from lazyrl.memory.index import IntArray
from lazyrl.memory.kr_kernels import cheap_actions, greedy_scalar
from lazyrl.memory.local_search import Cylinder, dense_eval, neighbour_actions, search_scalar
from lazyrl.memory.neighbours import Smoother
from lazyrl.memory.scaling import UnitBoxScaler
from lazyrl.memory.state_balls import (
    PAD,
    StateBall,
    gather,
    kr_rows,
    load_values,
    nearest_states,
)
from lazyrl.memory.store import InstanceStore
from lazyrl.types import FloatArray

__all__ = ["GreedySearch"]

_NO_EXTRA = np.zeros(0)
_MARGIN2 = 1.21  # (1.1)²: the ball radius over the last search's largest reach
_KC_MAX = 1024  # most state neighbours per row of a batched search


class GreedySearch:
    """The greedy and cheap actions of one memory (paper §2; docs/design.md §3.14–§3.16).

    Parameters
    ----------
    store : InstanceStore
    smoother : Smoother
    obs_scaler, act_scaler : UnitBoxScaler
        The state and action boxes.
    grid, grid_u : (g, act_dim) arrays
        The search's candidate grid, centre first, in original and unit-box units.
    config : MemoryConfig
        ``n_extra``, ``n_grid`` and ``grad_steps`` are read.

    Attributes
    ----------
    n_local_, n_fallback_ : int
        Evaluations answered from a ball (or a compiled search) and those that needed the
        exact ψ query.
    """

    def __init__(self, store: InstanceStore, smoother: Smoother, obs_scaler: UnitBoxScaler,
                 act_scaler: UnitBoxScaler, grid: FloatArray, grid_u: FloatArray,
                 config: Any) -> None:
        self.store, self.sm = store, smoother
        self.obs_scaler, self.act_scaler = obs_scaler, act_scaler
        self.obs_dim, self.act_dim = obs_scaler.dim, act_scaler.dim
        self.grid, self.grid_u = grid, grid_u
        self.n_extra, self.n_grid, self.grad_steps = config.n_extra, config.n_grid, \
            config.grad_steps
        self._cands: list[tuple[bytes, StateBall]] = []  # last two searched states
        self._version = store.version  # the store's version the cached balls belong to
        self._reach2: float | None = None  # reach² the last search needed (sizes the next)
        self._kc = 4 * smoother.k  # state neighbours per batched search, adapted to the data
        self._calm = 0  # batched evaluations since the last one that needed the ψ query
        self.n_local_ = 0
        self.n_fallback_ = 0

    def cache_state(self) -> dict[str, Any]:
        """The search's adaptive sizes and counters, as a checkpoint holds them."""
        return {"_reach2": self._reach2, "_kc": self._kc, "_calm": self._calm,
                "n_local_": self.n_local_, "n_fallback_": self.n_fallback_}

    def restore(self, state: dict[str, Any]) -> None:
        """Take back :meth:`cache_state`'s values (the balls are gathered again)."""
        self._reach2, self._kc, self._calm = state["_reach2"], state["_kc"], state["_calm"]
        self.n_local_, self.n_fallback_ = state["n_local_"], state["n_fallback_"]

    def forget_balls(self) -> None:
        """Drop the cached balls (a benchmark's cold searches; answers do not change)."""
        self._cands = []

    def reset(self) -> None:
        """Forget the cached balls and the last reach (after a bulk load)."""
        self._cands, self._reach2 = [], None

    def _fast(self) -> bool:
        return self.sm.smoother == "kr" and self.act_dim == 1 and self.sm.k < PAD

    def _kr_kernel(self) -> Any:
        # None: the Gaussian with non-neighbours at exponent −700 (needs every neighbour's
        # exponent well above it, see kr_rows)
        return None if self.sm.kernel == "gaussian" and self.sm.radius**2 <= 600 else self.sm.kfn

    def _coefficients(self, zq: FloatArray, ids: IntArray, d2: FloatArray) -> FloatArray:
        return self.sm.coefficients(self.store, zq, ids, d2)

    def _exact_values(self, z: FloatArray) -> FloatArray:
        self.n_fallback_ += z.shape[0]
        return self.sm.exact_values(self.store, z)

    # -- balls of single states ----------------------------------------------------------

    def ball_at(self, zs: FloatArray, key: bytes) -> StateBall:
        """The candidate set a search at the scaled state ``zs`` uses.

        A cached set is reused only when a gather now would give the same set (no insertion
        since, the same radius): a search's values sum over whole windows, so they then do not
        depend on what was searched before (a pickled or fresh memory searches alike).
        """
        if self._reach2 is None:  # first search: size the set from the k-th ψ-distance here
            z = np.concatenate([zs, np.full(self.act_dim, 0.5)])
            _, d2 = self.store.psi.query_knn(z, self.sm.k, self.sm.radius * self.sm.tau,
                                             squared=True)
            self._reach2 = min(self.sm.r2, 2.25 * float(d2[0, -1]))
        r2 = min(self.sm.r2, self._reach2 * _MARGIN2)
        if self._version != self.store.version:  # a slot's point moved: no ball holds
            self._cands, self._version = [], self.store.version
        for ck, cand in self._cands:
            if ck == key and cand.stamp == self.store.size and cand.r2 == r2:
                return cand
        cand = gather(self.store.state, self.store.psi_rows, zs, r2, self.obs_dim)
        others = [c for c in self._cands if c[0] != key]
        self._cands = [*others[-1:], (key, cand)]
        return cand

    def _regather(self, cand: StateBall, reach2: float) -> StateBall:
        new = gather(self.store.state, self.store.psi_rows, cand.zs,
                     min(self.sm.r2, reach2 * _MARGIN2),
                     self.obs_dim)
        key = cand.zs.tobytes()
        self._cands = [(k, new if k == key else c) for k, c in self._cands]
        return new

    def _kr_values(self, cand: StateBall,
                   u: FloatArray) -> tuple[FloatArray, StateBall, FloatArray]:
        """Exact Q̂ at the set's state × scaled scalar actions ``u``; the set (gathered again,
        farther, when it was too small) and each row's reach². What a set still cannot prove
        (ties at the k-th place) is redone by the ψ query."""
        opts = {"k": self.sm.k, "r2": self.sm.r2, "tau": self.sm.tau, "kernel": self._kr_kernel(),
                "prior_weight": self.sm.prior_weight, "q0": self.sm.q0}
        self.n_local_ += u.size
        pred, bad, reach = kr_rows(cand, u, **opts)
        if bad is not None and cand.r2 < self.sm.r2 and float(reach.max()) > cand.r2:
            # the reach a partial set shows bounds the true one: gather again that far
            cand = self._regather(cand, float(reach.max()))
            load_values(cand, self.store.values, self.sm.q0)
            pred, bad, reach = kr_rows(cand, u, **opts)
        if bad is not None:
            rows = np.flatnonzero(bad)
            z = np.column_stack([np.broadcast_to(cand.zs, (rows.size, self.obs_dim)), u[rows]])
            pred[rows] = self._exact_values(z)
        return pred, cand, reach

    def _dense_values(
        self, cand: StateBall, za: FloatArray, want_coef: bool = False
    ) -> tuple[FloatArray, StateBall, float, Any, Any]:
        """Any smoother, densely over one candidate set, at scaled actions ``za (p, act_dim)``:
        the values, the set (regathered when too small), the largest reach², and with
        ``want_coef`` the dense d2 and coefficients (None unless every row was exact)."""
        while True:
            cyl = Cylinder(cand.zs[None], cand.ids[None], cand.ds2[None], cand.act[None],
                           np.array([cand.r2]))
            pred, exact, d2, g = dense_eval(cyl, za[None], self.store.values, k=self.sm.k,
                                            r2=self.sm.r2, q0=self.sm.q0,
                                            coefficients=self._coefficients, want_coef=want_coef)
            self.n_local_ += za.shape[0]
            fin = np.isfinite(d2[0])
            kth = np.where(fin, d2[0], 0.0).max(axis=1, initial=0.0)
            reach = float(np.where(fin.sum(axis=1) >= self.sm.k, kth, self.sm.r2).max(initial=0.0))
            if exact.all() or cand.r2 >= self.sm.r2 or reach <= cand.r2:
                break
            cand = self._regather(cand, reach)
        vals = pred[0]
        if not exact.all():
            rows = np.flatnonzero(~exact[0])
            vals[rows] = self._exact_values(np.column_stack(
                [np.broadcast_to(cand.zs, (rows.size, self.obs_dim)), za[rows]]))
            return vals, cand, reach, None, None
        return vals, cand, reach, d2[0], (None if g is None else g[0])


    # -- greedy -----------------------------------------------------------------------------------

    def _user_candidates(self, extra: ArrayLike | None, n: int) -> FloatArray | None:
        if extra is None:
            return None
        ec = np.asarray(extra, dtype=np.float64)
        return np.broadcast_to(ec, (n, *ec.shape)) if ec.ndim == 2 else ec

    def greedy_one(self, zs: FloatArray,
                   extra: FloatArray | None = None) -> tuple[FloatArray, float]:
        """Greedy action (original units) and its value at one scaled state ``zs``."""
        if self.sm.compiled_search is not None and self.act_dim == 1:
            return self._greedy_compiled(zs, extra)
        cand = self.ball_at(zs, zs.tobytes())
        lo, span = self.act_scaler.low, self.act_scaler.high - self.act_scaler.low
        m = min(self.n_extra, cand.size)
        near = cand.act[nearest_states(cand.ds2, cand.ids, m)] if m else None
        if not self._fast():
            ex = None if near is None else self.act_scaler.inverse_transform(near)[None]
            if extra is not None:
                ex = extra if ex is None else np.concatenate([ex, extra], axis=1)
            box: dict[str, Any] = {"cand": cand, "first": True}

            def q_fn(_obs: FloatArray, act: FloatArray) -> FloatArray:
                vals, box["cand"], reach, _, _ = self._dense_values(box["cand"],
                                                               self.act_scaler.transform(act))
                if box["first"]:  # the grid spans the action range: its reach sizes the next set
                    self._reach2, box["first"] = reach, False
                return vals

            acts, vals = greedy_actions(q_fn, zs[None], lo, self.act_scaler.high,
                                        n_grid=self.n_grid,
                                        extra_candidates=ex, grad_steps=self.grad_steps,
                                        grid=self.grid)
            return acts[0], float(vals[0])
        parts = [self.grid_u[:, 0]]
        if near is not None:
            parts.append(np.minimum(np.maximum(near[:, 0], 0.0), 1.0))  # onto the box
        if extra is not None:
            ue = self.act_scaler.transform(np.clip(extra[0], lo, self.act_scaler.high))[:, 0]
            parts.append(ue[~np.isnan(ue)])
        u = np.concatenate(parts)
        load_values(cand, self.store.values, self.sm.q0)
        state: dict[str, Any] = {"cand": cand, "first": True}

        def evaluate(uu: FloatArray) -> FloatArray:
            vals, state["cand"], reach = self._kr_values(state["cand"], uu)
            if state["first"]:  # the grid spans the action range: its reach sizes the next set
                self._reach2, state["first"] = float(reach.max()), False
            return vals

        ub, vb = search_scalar(evaluate, u, self.n_grid, self.grad_steps)
        return lo + ub * span, vb

    def _greedy_compiled(self, zs: FloatArray,
                         extra: FloatArray | None) -> tuple[FloatArray, float]:
        """:meth:`greedy_one` for KR with the Gaussian kernel or LWR (no prior weight) and a
        scalar action: one compiled call (:func:`lazyrl.memory.kr_kernels.greedy_scalar`)
        over the ψ and state indexes, with the same candidates and refinement."""
        lo, hi = self.act_scaler.low, self.act_scaler.high
        eu = _NO_EXTRA if extra is None else self.act_scaler.transform(
            np.clip(extra[0], lo, hi))[:, 0]
        st, sm = self.store, self.sm
        assert sm.compiled_search is not None  # greedy_one sends only such searches here
        u, v = greedy_scalar(st.psi_args(), st.state_args(), st.psi_rows, st.values,
                             np.ascontiguousarray(zs), self.grid_u[:, 0], np.ascontiguousarray(eu),
                             self.n_extra, self.grad_steps, sm.k, sm.r2, sm.neg_inv_tau2, sm.q0,
                             sm.compiled_search)
        self.n_local_ += 1  # a search answered without the ψ fallback
        return lo + u * (hi - lo), float(v)

    def greedy_batch(self, s: FloatArray,
                      extra_candidates: FloatArray | None) -> tuple[FloatArray, FloatArray]:
        """The batched search: one state-index k-nearest query for all rows, dense evaluation,
        :func:`lazyrl.action_search.greedy_actions`."""
        n = s.shape[0]
        zs = self.obs_scaler.transform(s)
        ids, ds2, bound2 = self.store.state.candidates(zs, self._kc, self.sm.radius * self.sm.tau)
        keep = np.isfinite(ds2).any(axis=0)
        if not keep.all():
            ids, ds2 = ids[:, keep], ds2[:, keep]
        cyl = Cylinder(zs, ids, ds2, self.store.psi_rows[ids, self.obs_dim :], bound2)

        def q_fn(_obs_rows: FloatArray, act: FloatArray) -> FloatArray:
            za = self.act_scaler.transform(act).reshape(n, -1, self.act_dim)
            pred, exact, _, _ = dense_eval(cyl, za, self.store.values, k=self.sm.k,
                                           r2=self.sm.r2, q0=self.sm.q0,
                                           coefficients=self._coefficients)
            self.n_local_ += pred.size
            if exact.all():
                self._calm += 1
                if self._calm >= 64 and self._kc > 4 * self.sm.k:  # shrink back while sets suffice
                    self._kc, self._calm = max(4 * self.sm.k, int(0.9 * self._kc)), 0
                return pred.reshape(-1)
            bad = np.flatnonzero(~exact.reshape(-1))
            zb = np.concatenate([np.repeat(zs, za.shape[1], axis=0),
                                 za.reshape(-1, self.act_dim)], axis=1)[bad]
            pred = pred.reshape(-1).copy()
            pred[bad] = self._exact_values(zb)
            self._kc, self._calm = min(int(1.25 * self._kc) + 1, _KC_MAX), 0
            return pred

        near = neighbour_actions(cyl, self.n_extra)
        extra = None if near is None else self.act_scaler.inverse_transform(near)
        if extra_candidates is not None:
            extra = extra_candidates if extra is None else np.concatenate(
                [extra, extra_candidates], axis=1)
        return greedy_actions(q_fn, s, self.act_scaler.low, self.act_scaler.high,
                              n_grid=self.n_grid, extra_candidates=extra,
                              grad_steps=self.grad_steps, grid=self.grid)


    # -- the paper's cheap action ------------------------------------------------------------------

    def cheap(self, s: FloatArray) -> FloatArray:
        """The paper's neighbour-weighted action â at observations ``s (n, obs_dim)``
        (docs/design.md §3.16), ``(n, act_dim)``:

        .. math:: \\hat a = \\frac{\\sum_i w_i g_i a_i}{\\sum_i w_i g_i}, \\quad
                  g_i = \\exp((Q_i - \\max_j Q_j)/T)

        over the ``k`` nearest *state*-space neighbours within ``radius · τ`` (kernel weights
        ``w_i`` of the state distance), T the standard deviation of their Q (1 if zero).
        A state with no neighbour gets the centre of the action box. Cost: one state-index
        query for the whole batch, no Q evaluation; one compiled call for the Gaussian kernel.
        """
        return self._cheap_compiled(s) if self.sm.kernel == "gaussian" else self.cheap_numpy(s)

    def cheap_numpy(self, s: FloatArray) -> FloatArray:
        """:meth:`cheap` in numpy, any kernel, for observations ``s (n, obs_dim)``."""
        ids, d2 = self.store.state.query_knn(self.obs_scaler.transform(s), self.sm.k,
                                       self.sm.radius * self.sm.tau, squared=True)
        ok = ids >= 0
        w = self.sm.kfn(d2, self.sm.tau)
        q = np.where(ok, self.store.values[ids], np.nan)
        cnt = ok.sum(axis=1)
        qmax = np.where(cnt > 0, np.nanmax(np.where(ok, q, -np.inf), axis=1), 0.0)
        mean = np.where(ok, q, 0.0).sum(axis=1) / np.maximum(cnt, 1)
        std = np.sqrt(np.where(ok, (q - mean[:, None]) ** 2, 0.0).sum(axis=1) / np.maximum(cnt, 1))
        temp = np.where(std > 0, std, 1.0)
        wg = np.where(ok, w * np.exp((np.where(ok, q, qmax[:, None]) - qmax[:, None])
                                     / temp[:, None]), 0.0)
        a = self.act_scaler.inverse_transform(self.store.psi_rows[ids, self.obs_dim :])
        num = np.einsum("nk,nkj->nj", wg, np.where(ok[..., None], a, 0.0))
        den = wg.sum(axis=1)
        centre = 0.5 * (self.act_scaler.low + self.act_scaler.high)
        out: FloatArray = np.where((den > 0)[:, None], num / np.where(den > 0, den, 1.0)[:, None],
                                   centre)
        return out

    def _cheap_compiled(self, s: FloatArray) -> FloatArray:
        """:meth:`cheap` for the Gaussian kernel in one compiled call
        (:func:`lazyrl.memory.kr_kernels.cheap_actions`); ``(n, act_dim)``."""
        u = np.empty((s.shape[0], self.act_dim))
        found = cheap_actions(self.store.state_args(), self.store.psi_rows, self.store.values,
                              np.ascontiguousarray(self.obs_scaler.transform(s)), self.sm.k,
                              self.sm.r2,
                              self.sm.neg_inv_tau2, u)
        centre = 0.5 * (self.act_scaler.low + self.act_scaler.high)
        return np.where(found[:, None], self.act_scaler.inverse_transform(u), centre)
