"""InstanceQ: the instance-based Q-function of the paper's §2.

Stored instances ψ_i = (s_i, a_i) (scaled into the unit box) with values Q_i; queries answered
by a linear smoother over the neighbours (:mod:`lazyrl.memory.smoothers`); the TD update of the
neighbours ``Q[idx] += α δ g``; novelty-limited insertion; greedy and cheap actions
(:mod:`lazyrl.memory.acting`).

Two indexes share the instance ids: one over ψ (exact k-nearest queries at any (s, a)) and one
over the state part only. A greedy search at s gathers, by one ball query of the state index,
the instances whose state lies near s (:mod:`lazyrl.memory.candidates`): that set holds the
exact ψ-neighbours of (s, a) for every action the search evaluates, and of the Q̂(s, a′) the
agent asks for next. An evaluation the set cannot prove exact is redone by the ψ query, so
every answer equals the exact k-nearest smoother (tested against brute force).

Caches (exact; dropped on eviction and on :meth:`InstanceQ.add_instances`): the candidate
sets of the last two searched states, and the neighbour sets of the last two single-ψ
predictions (SARSA predicts Q(s′, a′) and updates at that same (s′, a′) one step later).
Both remember the slot count they were built at and take in the instances stored since then
when next used, so an insertion costs nothing until a cache is read.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from lazyrl._validation import (
    check_choice,
    check_int,
    check_positive,
    check_real,
    describe,
)
from lazyrl.action_search import DEFAULT_GRAD_STEPS, candidate_grid
from lazyrl.memory import acting, learning, persistence
from lazyrl.memory.candidates import StateCandidates
from lazyrl.memory.index import IntArray, NeighbourIndex
from lazyrl.memory.kernels import KERNELS, get_kernel
from lazyrl.memory.learning import INSERT_MODES, BatchUpdateResult, UpdateResult
from lazyrl.memory.neighbours import Neighbours, coefficients, exact_smoother, neighbours_of
from lazyrl.memory.scaling import UnitBoxScaler
from lazyrl.memory.smoothers import SMOOTHERS, predict_linear
from lazyrl.types import FloatArray

__all__ = ["INSERT_MODES", "BatchUpdateResult", "InstanceQ", "UpdateResult"]


class InstanceQ:
    """Instance-based Q-function with kernel regression or LWR (paper §2).

    Parameters
    ----------
    obs_low, obs_high, act_low, act_high : (obs_dim,), (act_dim,) arrays
        Finite scaling bounds (:func:`lazyrl.memory.scaling.scale_bounds_for`); ψ is mapped
        by ``(ψ − low)/(high − low)`` and every distance below is in those units.
    smoother : {"kr", "lwr"}
    kernel : {"gaussian", "exponential", "epanechnikov"}
    tau : float
        Kernel width τ.
    k : int
        Most neighbours per query.
    radius : float
        Neighbours lie within ``radius · τ``.
    alpha : float
        TD step size α.
    epsilon : float
        Insert when ``|δ| > ε`` (error before the update) ...
    min_distance : float
        ... or when no neighbour lies within ``min_distance · τ`` (0: only when the query has
        no neighbour at all within the radius).
    q0 : float
        Prior value of an empty neighbourhood (optimistic by default in the cost domains).
    ridge : float
        LWR's relative ridge λ_rel on the slopes.
    max_instances : int, optional
        Memory cap; beyond it each insertion evicts the most redundant of 32 sampled
        instances (:func:`lazyrl.memory.eviction.eviction_victim`). Off by default, as in
        the paper.
    n_grid, grad_steps : int
        Greedy search: grid size and gradient-ascent steps
        (:func:`lazyrl.action_search.greedy_actions`).
    prior_weight : float
        Weight w₀ of Q₀ as a pseudo-neighbour (:func:`~lazyrl.memory.smoothers.blend_prior`);
        0 (the default) makes Q₀ count only where there is no neighbour.
    n_extra : int
        The actions of this many nearest state-neighbours join the greedy candidates (they
        come with the search's state query at no extra query).
    rng : numpy.random.Generator or seed, optional
        Used by eviction sampling and the vector-action candidate set.
    batch_update : {"sum", "mean", "averager"}
        How :meth:`update_batch` (the planners' simulated backups; real steps use
        :meth:`update`) changes the instances its rows share.

        * ``"sum"`` (default): every row's ``α δ_r g_ri`` is added, ``δ_r`` the row's TD
          error (the paper's rule, applied to all rows at once). When the rows' weights on
          one instance add up past 1 (a planning round backs up nearby ψ together) the
          instance moves past every row's target: 20 rows at one ψ with α = 0.3 move it 6×
          the distance to the target.
        * ``"mean"``: the instance's summed change is divided by ``max(1, Σ_r |g_ri|)``, so
          it moves by α times the weight-averaged TD error, as one row alone would. Rows
          that share nothing are updated exactly as with ``"sum"``.
        * ``"averager"`` (KR only): as ``"mean"`` with the changes ``α g_ri (y_r − Q_i)``:
          each instance moves toward the rows' targets ``y_r`` instead of by the error of
          the smoothed prediction, so a new value is a convex combination of the old one
          and the targets, and no stored value can leave the targets' range (kernel
          regression as an averager, Gordon 1995). The paper's rule lets an instance whose
          value lies above its neighbours' rise past the target. The price: every
          neighbour, whatever its action, is pulled toward the row's target even when the
          prediction is already right, which should flatten the values over nearby actions
          where backups concentrate on few actions (not checked directly). Measured on
          CC-B at 10 backups per step
          (8 seeds, limit 25 trials): lookahead, which backs up its own trajectory's
          actions, reached a score of 0.9 on 0 seeds against 6 with ``"sum"``; ps and
          dyna, whose candidates spread over the actions, were unchanged within the noise
          (median 11 vs 13 and 6.5 vs 7.5 trials).

    Notes
    -----
    Paper §2; DESIGN.md "The linear-smoother view" and "The instance memory"; DOMAINS.md §6.1
    and §8.9 (the defaults).
    """

    batch_update = "sum"  # what a memory pickled before the option existed did

    def __init__(
        self, obs_low: ArrayLike, obs_high: ArrayLike, act_low: ArrayLike, act_high: ArrayLike,
        *, smoother: str = "kr", kernel: str = "gaussian", tau: float = 0.1, k: int = 20,
        radius: float = 3.0, alpha: float = 0.8, epsilon: float = 0.02,
        min_distance: float = 0.5, q0: float = 0.0, ridge: float = 1e-3,
        max_instances: int | None = None, n_grid: int = 21,
        grad_steps: int = DEFAULT_GRAD_STEPS, prior_weight: float = 0.0, n_extra: int = 5,
        rng: np.random.Generator | int | None = None, batch_update: str = "sum",
    ) -> None:
        self._obs_scaler = UnitBoxScaler(obs_low, obs_high)
        self._act_scaler = UnitBoxScaler(act_low, act_high)
        self.obs_dim, self.act_dim = self._obs_scaler.dim, self._act_scaler.dim
        self.dim = self.obs_dim + self.act_dim
        self.smoother = check_choice(smoother, "smoother", SMOOTHERS)
        self.kernel = check_choice(kernel, "kernel", tuple(KERNELS))
        self.tau = check_positive(tau, "tau")
        self.k = check_int(k, "k", low=1)
        self.radius = check_positive(radius, "radius")
        self.alpha = check_positive(alpha, "alpha", allow_zero=True)
        self.epsilon = check_positive(epsilon, "epsilon", allow_zero=True)
        self.min_distance = check_real(min_distance, "min_distance", low=0.0, high=self.radius)
        self.q0 = check_real(q0, "q0")
        self.ridge = check_positive(ridge, "ridge", allow_zero=True)
        self.max_instances = check_int(max_instances, "max_instances", low=1, allow_none=True)
        self.n_grid = check_int(n_grid, "n_grid", low=2)
        self.grad_steps = check_int(grad_steps, "grad_steps", low=0)
        self.n_extra = check_int(n_extra, "n_extra", low=0)
        self.prior_weight = check_positive(prior_weight, "prior_weight", allow_zero=True)
        self.batch_update = learning.check_batch_update(batch_update, smoother)
        self.rng = np.random.default_rng(rng)
        self._r2 = (self.radius * self.tau) ** 2
        self._min_d2 = (self.min_distance * self.tau) ** 2
        self._kfn = get_kernel(kernel, squared=True)
        self._neg_inv_tau2 = -1.0 / self.tau**2
        self._kr_gaussian = smoother == "kr" and kernel == "gaussian" and self.prior_weight == 0
        # KR coefficients of every neighbour (within the radius) are positive: no underflow
        self._positive_weights = smoother == "kr" and (
            (kernel == "gaussian" and self.radius**2 < 700)
            or (kernel == "exponential" and self.radius < 700))
        grid = candidate_grid(self._act_scaler.low, self._act_scaler.high, self.n_grid, self.rng)
        centre = 0.5 * (self._act_scaler.low + self._act_scaler.high)
        # centre first: where Q is flat (an empty neighbourhood) the search returns the centre
        self._grid = grid[np.argsort(np.abs(grid - centre).sum(axis=1), kind="stable")]
        self._grid_u = self._act_scaler.transform(self._grid)
        self._psi_low = np.concatenate([self._obs_scaler.low, self._act_scaler.low])
        self._psi_scale = np.concatenate([self._obs_scaler.scale, self._act_scaler.scale])
        # the ψ index is rarely queried on a SARSA step: cheap inserts, more trees; the state
        # index is queried on every search: fewer trees
        self._psi = NeighbourIndex(self.dim, growth=4.0, merge_below=4096)
        self._state = NeighbourIndex(self.obs_dim, growth=8.0, merge_below=16384)
        self._q = np.zeros(65)  # values by id; the last entry is the id −1 sentinel (always 0)
        self._cache: list[Neighbours] = []  # neighbour sets of the last two single ψ
        self._cands: list[tuple[bytes, StateCandidates]] = []  # last two searched states
        self._reach2: float | None = None  # reach² the last search needed (sizes the next set)
        self._kc = 4 * self.k  # state candidates per batched search, adapted to the data
        self._calm = 0  # batched evaluations since the last one that needed the ψ query
        self.n_local_ = 0  # evaluations answered from a candidate set ...
        self.n_fallback_ = 0  # ... and those that needed the exact ψ query

    # -- state --------------------------------------------------------------------------

    @property
    def n_instances(self) -> int:
        """Number of stored instances."""
        return self._psi.n

    @property
    def points_(self) -> FloatArray:
        """``(n, obs_dim + act_dim)`` view of the stored ψ in unit-box coordinates."""
        return self._psi.points

    @property
    def values_(self) -> FloatArray:
        """``(n,)`` view of the stored Q-values."""
        return self._q[: self._psi.size]

    @property
    def scaler(self) -> UnitBoxScaler:
        """The ψ scaler (state coordinates then action coordinates)."""
        return UnitBoxScaler(np.concatenate([self._obs_scaler.low, self._act_scaler.low]),
                             np.concatenate([self._obs_scaler.high, self._act_scaler.high]))

    def _drop_caches(self) -> None:
        self._cache, self._cands = [], []

    def _rows(self, x: ArrayLike, dim: int, name: str) -> FloatArray:
        a = np.asarray(x, dtype=np.float64)
        if a.ndim <= 1:
            a = a.reshape(1, -1)
        if a.ndim != 2 or a.shape[1] != dim:
            raise ValueError(f"{name} must be ({dim},) or (n, {dim}), got shape {a.shape}")
        if not np.isfinite(a).all():
            raise ValueError(f"{name} must be finite")
        return a

    def _scale(self, obs: ArrayLike, actions: ArrayLike) -> tuple[FloatArray, FloatArray]:
        s = self._rows(obs, self.obs_dim, "obs")
        a = self._rows(actions, self.act_dim, "actions")
        if s.shape[0] != a.shape[0] and s.shape[0] != 1:
            raise ValueError(f"obs and actions need one row each (or one obs for all), got "
                             f"{s.shape[0]} and {a.shape[0]}")
        return self._obs_scaler.transform(s), self._act_scaler.transform(a)

    def _scale_one(self, obs: ArrayLike, action: ArrayLike) -> FloatArray | None:
        """Scaled ψ ``(dim,)`` of one (obs, action), or None when they hold several rows."""
        s = np.asarray(obs, dtype=np.float64)
        a = np.asarray(action, dtype=np.float64)
        if s.size != self.obs_dim or a.size != self.act_dim:
            zs, za = self._scale(s, a)  # raises on a wrong shape
            return None if zs.shape[0] != 1 or za.shape[0] != 1 else np.concatenate(
                [zs[0], za[0]])
        z = np.concatenate((s, a), axis=None)
        z -= self._psi_low
        z *= self._psi_scale
        # one reduction: a NaN or inf anywhere makes the sum non-finite (an overflowing sum
        # of finite entries is then told apart by the full check)
        if not math.isfinite(float(z.sum())) and not np.isfinite(z).all():
            raise ValueError("obs and action must be finite")
        return z

    # -- the smoother -------------------------------------------------------------------

    def _coefficients(self, zq: FloatArray, ids: IntArray, d2: FloatArray) -> FloatArray:
        """The smoother's coefficients ``g (m, K)`` at ``zq (m, dim)`` over neighbours ``ids``
        with squared distances ``d2`` (``inf`` for non-neighbours)."""
        return coefficients(self, zq, ids, d2)

    def _exact(self, z: FloatArray) -> tuple[IntArray, FloatArray, FloatArray]:
        """ψ-index k-nearest smoother at scaled points ``z (m, dim)``: ids, d2, g ``(m, K)``
        (:func:`lazyrl.memory.neighbours.exact_smoother`)."""
        return exact_smoother(self, z)

    def _exact_values(self, z: FloatArray) -> FloatArray:
        """Q̂ at scaled points ``z (m, dim)`` by the ψ query."""
        ids, _, g = exact_smoother(self, z)
        self.n_fallback_ += z.shape[0]
        return predict_linear(g, self._q[ids], self.q0)

    def _neighbours(self, z: FloatArray, store: bool = True) -> Neighbours:
        """The (cached) neighbour set of one scaled ψ ``z (dim,)``
        (:func:`lazyrl.memory.neighbours.neighbours_of`)."""
        return neighbours_of(self, z, store)

    def smooth(self, obs: ArrayLike, actions: ArrayLike) -> tuple[IntArray, FloatArray]:
        """Neighbour ids and smoother coefficients at ``(obs, actions)``.

        Returns
        -------
        ids : (m, k) int array
            Neighbour ids in no particular order, −1 for empty slots.
        g : (m, k) array
            Coefficients (0 in empty slots): ``Q̂ = Σ g Q[ids] + (1 − Σ g) Q₀``, so a query
            with no neighbour predicts Q₀ and ``∂Q̂/∂Q_i = g_i``.
        """
        z = self._scale_one(obs, actions)
        if z is not None:
            ent = self._neighbours(z)
            c = ent.ids.size
            ids = np.full((1, max(self.k, c)), -1, dtype=np.int64)
            g = np.zeros((1, max(self.k, c)))
            ids[0, :c], g[0, :c] = ent.ids, ent.g
            return ids, g
        zs, za = self._scale(obs, actions)
        ids, d2, g = self._exact(np.concatenate(
            [np.broadcast_to(zs, (za.shape[0], self.obs_dim)), za], axis=1))
        if ids.shape[1] > self.k:  # a dense candidate row: keep its (at most k) neighbours
            pos = np.argpartition(d2, self.k - 1, axis=1)[:, : self.k]
            ids = np.take_along_axis(ids, pos, axis=1)
            d2 = np.take_along_axis(d2, pos, axis=1)
            g = np.take_along_axis(g, pos, axis=1)
        return np.where(np.isfinite(d2), ids, -1), np.where(np.isfinite(d2), g, 0.0)

    def smooth_dense(
        self, obs: ArrayLike, actions: ArrayLike
    ) -> tuple[IntArray, FloatArray, FloatArray]:
        """The smoother at ``(obs, actions)`` as :meth:`update_batch` computes it: ids, squared
        scaled distances and coefficients ``(m, K)``, dense over the index's candidates
        (non-neighbours carry ``d2 = inf`` and ``g = 0``; K may exceed ``k``). Pass it to
        :meth:`update_batch` as ``neighbours`` while the memory is unchanged."""
        zs, za = self._scale(obs, actions)
        return self._exact(np.concatenate(
            [np.broadcast_to(zs, (za.shape[0], self.obs_dim)), za], axis=1))

    def predict(self, obs: ArrayLike, actions: ArrayLike) -> FloatArray:
        """Q̂(s, a) for a batch ``(m,)``; one observation may pair with many actions."""
        z = self._scale_one(obs, actions)
        if z is not None:
            ent = self._neighbours(z)
            return np.array([float(ent.g @ (self._q[ent.ids] - self.q0)) + self.q0])
        zs, za = self._scale(obs, actions)
        ids, _, g = self._exact(np.concatenate(
            [np.broadcast_to(zs, (za.shape[0], self.obs_dim)), za], axis=1))
        return predict_linear(g, self._q[ids], self.q0)

    # -- learning -----------------------------------------------------------------------

    def update(
        self, obs: ArrayLike, action: ArrayLike, target: float, *, insert: str = "novelty"
    ) -> UpdateResult:
        """One TD update at (s, a) toward ``target``, then novelty insertion (paper §2).

        ``δ = target − Q̂(s, a)``; every neighbour moves by ``ΔQ_i = α δ g_i``; then (s, a)
        is stored with value ``target`` when ``insert`` says so:

        * ``"novelty"`` (real steps): ``|δ| > ε`` or no neighbour within ``min_distance · τ``;
        * ``"if_no_neighbour"`` (simulated backups, DESIGN.md "Model-based RL");
        * ``"never"``, ``"always"``.
        """
        t = float(target)
        if not math.isfinite(t):
            raise ValueError(f"target must be finite, got {target!r}")
        if insert not in INSERT_MODES:
            raise ValueError(f"insert must be one of {INSERT_MODES}, got {insert!r}")
        z = self._scale_one(obs, action)
        if z is None:
            raise ValueError("update takes one (obs, action); use update_batch for many")
        return learning.td_update(self, z, t, insert)

    def update_batch(
        self, obs: ArrayLike, actions: ArrayLike, targets: ArrayLike, *, insert: str = "novelty",
        alpha: float | None = None,
        neighbours: tuple[IntArray, FloatArray, FloatArray] | None = None,
        max_inserts: int | None = None,
    ) -> BatchUpdateResult:
        """TD updates of many (s, a) pairs with *simultaneous* semantics.

        All predictions and TD errors use the memory as it was before the batch; the
        neighbours' changes ``α δ_r g_r`` of all rows are summed; then the rows that pass the
        ``insert`` rule (against the pre-batch memory) are stored. With
        ``"if_no_neighbour"`` a row is also skipped when an earlier stored row of the same
        batch lies within ``min_distance · τ``. Equal to a loop of :meth:`update` when no two
        rows share a neighbour and nothing is inserted.

        ``alpha`` overrides the memory's step size for this batch (simulated backups);
        ``neighbours`` is :meth:`smooth_dense` of the same rows on the memory as it is now,
        when the caller has it (the prioritized planner computed it with the backups' TD
        errors), and saves the query. ``max_inserts`` stores at most that many of the rows
        that pass the rule, the first in batch order (a planner's insertion allowance).
        """
        return learning.update_batch(self, obs, actions, targets, insert, alpha, neighbours,
                                     max_inserts)

    def _insert(self, z: FloatArray, value: float, protect: IntArray) -> tuple[int, int]:
        """Store scaled ψ ``z (dim,)`` with ``value`` (:func:`lazyrl.memory.learning.store`);
        returns the new id and the evicted one (−1 if none)."""
        return learning.store(self, z, value, protect)

    # -- acting -------------------------------------------------------------------------

    def greedy_action(
        self, obs: ArrayLike, *, extra_candidates: ArrayLike | None = None
    ) -> tuple[FloatArray, Any]:
        """``argmax_a Q̂(s, a)`` over the action box, for one observation or a batch.

        The grid (centre first), the actions of the ``n_extra`` nearest state-neighbours
        and ``extra_candidates`` (``(n, c, act_dim)`` or ``(c, act_dim)``, e.g. the last
        action) are evaluated at once, then refined by ``grad_steps`` probe steps
        (:func:`lazyrl.action_search.greedy_actions`; the paper assumes Q unimodal in a).
        See :func:`lazyrl.memory.acting.greedy_action`.

        Returns
        -------
        action : (act_dim,) or (n, act_dim) array
        value : float or (n,) array
            Q̂ at the returned action (exactly :meth:`predict` there).
        """
        return acting.greedy_action(self, obs, extra_candidates)

    def value(self, obs: ArrayLike) -> Any:
        """V̂(s) = max_a Q̂(s, a) by :meth:`greedy_action`."""
        return self.greedy_action(obs)[1]

    def cheap_action(self, obs: ArrayLike) -> FloatArray:
        """The paper's neighbour-weighted action â at states ``obs`` (DOMAINS.md §6.5);
        see :func:`lazyrl.memory.acting.cheap_action`."""
        return acting.cheap_action(self, obs)

    def sarsa_step(
        self, obs: ArrayLike, action: ArrayLike, reward: float, next_obs: ArrayLike,
        terminated: bool, gamma: float, explore_fn: Any = None,
    ) -> tuple[FloatArray | None, UpdateResult]:
        """One real SARSA step of §2 in one call: what an agent does per environment step.

        ``a′ = clip(explore_fn(greedy_action(s′)))`` (the greedy action when ``explore_fn``
        is None), ``target = r + γ Q̂(s′, a′)`` (just ``r`` when ``terminated``: no search,
        ``a′ = None``), then ``update(s, a, target)`` with novelty insertion. Exactly those
        public calls in that order (the same numbers, tested), minus their repeated
        validation. ``explore_fn(action (act_dim,)) -> action`` carries the agent's own
        exploration noise and random stream.

        Returns
        -------
        next_action : (act_dim,) array or None
        result : UpdateResult
            The update at (s, a).
        """
        return acting.sarsa_step(self, obs, action, reward, next_obs, terminated, gamma,
                                 explore_fn)

    # -- persistence --------------------------------------------------------------------

    def config(self) -> dict[str, Any]:
        """Constructor arguments (bounds included) that rebuild an empty twin."""
        return persistence.config(self)

    def state_dict(self) -> dict[str, Any]:
        """``{"config": ..., "points": (n, dim) scaled ψ, "values": (n,)}`` (copies)."""
        return persistence.state_dict(self)

    @classmethod
    def from_state_dict(cls, state: dict[str, Any],
                        rng: np.random.Generator | int | None = None) -> InstanceQ:
        """Rebuild a memory from :meth:`state_dict` (ids are renumbered 0..n−1).

        Every setting is checked as by the constructor, the points and values as by
        :meth:`add_instances`: a state holding more instances than its ``max_instances``
        is refused (no state dict written by a capped memory does).

        Raises
        ------
        TypeError, ValueError
            Naming what is missing or wrong.
        """
        if not isinstance(state, dict) or not {"config", "points", "values"} <= set(state):
            raise ValueError("state must be a dict with 'config', 'points' and 'values' (from "
                             f"InstanceQ.state_dict), got {describe(state)}")
        cfg = dict(state["config"])
        bounds = ("obs_low", "obs_high", "act_low", "act_high")
        missing = [k for k in bounds if k not in cfg]
        if missing:
            raise ValueError(f"state['config'] lacks {missing}")
        lows = tuple(cfg.pop(k) for k in bounds)
        mem = cls(*lows, **cfg, rng=rng)
        mem.add_instances(np.asarray(state["points"]), np.asarray(state["values"]), scaled=True)
        return mem

    def add_instances(self, psi: ArrayLike, values: ArrayLike, *, scaled: bool = False) -> IntArray:
        """Store many instances at once (no novelty test): one tree per index.

        ``psi (n, obs_dim + act_dim)`` in original units (or unit-box units when ``scaled``).
        A batch that would take a capped memory past ``max_instances`` is refused, before
        anything is stored (:func:`lazyrl.memory.persistence.add_instances` says why).

        Raises
        ------
        ValueError
            On bad points or values, or a batch past the cap.
        """
        return persistence.add_instances(self, psi, values, scaled)

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        state["_cache"], state["_cands"] = [], []
        return state
