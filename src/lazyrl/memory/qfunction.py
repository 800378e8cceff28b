"""InstanceQ: the instance-based Q-function of the paper's §2.

Stored instances ψ_i = (s_i, a_i) (scaled into the unit box) with values Q_i; queries answered
by a linear smoother over the neighbours (:mod:`lazyrl.memory.smoothers`); the TD update of the
neighbours ``Q[idx] += α δ g``; novelty-limited insertion; greedy and cheap actions.

Two indexes share the instance ids: one over ψ (exact k-nearest queries at any (s, a)) and one
over the state part only. The state index serves the paper's cheap action â (neighbours of s′
in state space, DOMAINS.md §6.5) and the greedy search: one state query at s gathers the
instances whose state lies near s (a "cylinder" over the whole action range), and since a
ψ-distance is at least the state distance, that set holds the exact ψ-neighbours of (s, a)
for every action whose k-th neighbour lies inside the set's completeness bound. The grid,
the refinement steps and the Q(s′, a′) the agent asks for next are then evaluated by numpy
over that one set; an evaluation the bound does not cover is redone by the ψ query, so every
answer equals the exact k-nearest smoother (tested against brute force). The cost of the
second index: a copy of the state coordinates and a second tree rebuilt on the same schedule
(both rebuilds are in the insert figure of ``lazyrl bench memory``).

Caches (exact, dropped on eviction): the cylinders of the last two searched states, and the
neighbour sets of the last two single-ψ predictions (SARSA predicts Q(s′, a′) and updates at
that same (s′, a′) one step later). An insertion joins the cylinders near it and enters the
cached neighbour sets it belongs to, so neither goes stale.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from lazyrl.action_search import DEFAULT_GRAD_STEPS, candidate_grid, greedy_actions
from lazyrl.memory.index import IntArray, NeighbourIndex
from lazyrl.memory.kernels import get_kernel
from lazyrl.memory.scaling import UnitBoxScaler
from lazyrl.memory.smoothers import (
    SMOOTHERS,
    dense_select,
    predict_linear,
    smoother_coefficients,
)
from lazyrl.types import FloatArray

INSERT_MODES = ("novelty", "if_no_neighbour", "never", "always")
_KC_MAX = 1024
"""Most state candidates gathered per search; past it the evaluations the set cannot cover
are answered by the exact ψ query (correct either way; this bounds the dense work)."""


@dataclass(frozen=True)
class UpdateResult:
    """What one TD update changed (DESIGN.md "The instance memory").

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


class _Cylinder:
    """State-candidate sets of ``n`` scaled states (see :meth:`InstanceQ._cylinder`)."""

    __slots__ = ("act", "bound2", "ds2", "ids", "zs")

    def __init__(self, zs: FloatArray, ids: IntArray, ds2: FloatArray, act: FloatArray,
                 bound2: FloatArray) -> None:
        self.zs, self.ids, self.ds2, self.act, self.bound2 = zs, ids, ds2, act, bound2


def _check_pos(value: Any, name: str, allow_zero: bool = False) -> float:
    v = float(value)
    if not np.isfinite(v) or v < 0 or (v == 0 and not allow_zero):
        raise ValueError(f"{name} must be a {'non-negative' if allow_zero else 'positive'} "
                         f"finite number, got {value!r}")
    return v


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
        instances (:meth:`_eviction_victim`). Off by default, as in the paper.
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

    Notes
    -----
    Paper §2; DESIGN.md "The linear-smoother view" and "The instance memory"; DOMAINS.md §6.1
    and §8.9 (the defaults).
    """

    def __init__(
        self, obs_low: ArrayLike, obs_high: ArrayLike, act_low: ArrayLike, act_high: ArrayLike,
        *, smoother: str = "kr", kernel: str = "gaussian", tau: float = 0.1, k: int = 20,
        radius: float = 3.0, alpha: float = 0.8, epsilon: float = 0.02,
        min_distance: float = 0.5, q0: float = 0.0, ridge: float = 1e-3,
        max_instances: int | None = None, n_grid: int = 21,
        grad_steps: int = DEFAULT_GRAD_STEPS, prior_weight: float = 0.0, n_extra: int = 5,
        rng: np.random.Generator | int | None = None,
    ) -> None:
        self._obs_scaler = UnitBoxScaler(obs_low, obs_high)
        self._act_scaler = UnitBoxScaler(act_low, act_high)
        self.obs_dim, self.act_dim = self._obs_scaler.dim, self._act_scaler.dim
        self.dim = self.obs_dim + self.act_dim
        if smoother not in SMOOTHERS:
            raise ValueError(f"smoother must be one of {SMOOTHERS}, got {smoother!r}")
        get_kernel(kernel)
        self.smoother, self.kernel = smoother, kernel
        self.tau = _check_pos(tau, "tau")
        if int(k) < 1:
            raise ValueError(f"k must be >= 1, got {k!r}")
        self.k = int(k)
        self.radius = _check_pos(radius, "radius")
        self.alpha = _check_pos(alpha, "alpha", allow_zero=True)
        self.epsilon = _check_pos(epsilon, "epsilon", allow_zero=True)
        self.min_distance = _check_pos(min_distance, "min_distance", allow_zero=True)
        if self.min_distance > self.radius:
            raise ValueError(f"min_distance ({min_distance!r}) must not exceed radius "
                             f"({radius!r}): neighbours are only searched within the radius")
        self.q0 = float(q0)
        if not np.isfinite(self.q0):
            raise ValueError(f"q0 must be finite, got {q0!r}")
        self.ridge = _check_pos(ridge, "ridge", allow_zero=True)
        if max_instances is not None and int(max_instances) < 1:
            raise ValueError(f"max_instances must be None or >= 1, got {max_instances!r}")
        self.max_instances = None if max_instances is None else int(max_instances)
        if int(n_grid) < 2 or int(grad_steps) < 0 or int(n_extra) < 0:
            raise ValueError(f"need n_grid >= 2, grad_steps >= 0, n_extra >= 0; got "
                             f"{n_grid!r}, {grad_steps!r}, {n_extra!r}")
        self.n_grid, self.grad_steps, self.n_extra = int(n_grid), int(grad_steps), int(n_extra)
        self.prior_weight = _check_pos(prior_weight, "prior_weight", allow_zero=True)
        self.rng = np.random.default_rng(rng)
        self._r2 = (self.radius * self.tau) ** 2
        self._min_d2 = (self.min_distance * self.tau) ** 2
        self._kfn = get_kernel(kernel, squared=True)
        self._neg_inv_tau2 = -1.0 / self.tau**2
        grid = candidate_grid(self._act_scaler.low, self._act_scaler.high, self.n_grid, self.rng)
        centre = 0.5 * (self._act_scaler.low + self._act_scaler.high)
        # centre first: where Q is flat (an empty neighbourhood) the search returns the centre
        self._grid = grid[np.argsort(np.abs(grid - centre).sum(axis=1), kind="stable")]
        self._psi_low = np.concatenate([self._obs_scaler.low, self._act_scaler.low])
        self._psi_scale = np.concatenate([self._obs_scaler.scale, self._act_scaler.scale])
        self._psi = NeighbourIndex(self.dim)
        self._state = NeighbourIndex(self.obs_dim)
        self._q = np.zeros(65)  # values by id; the last entry is the id −1 sentinel (always 0)
        # smoother cache: (ψ bytes, ids, d2, reach²) of the last two single-ψ queries
        self._cache: list[tuple[bytes, IntArray, FloatArray, float]] = []
        # state-candidate sets ("cylinders") of the last two searched states
        self._scache: list[tuple[bytes, _Cylinder]] = []
        self._kc = 4 * self.k  # state candidates per search, adapted to the data
        self._calm = 0
        self.n_local_ = 0  # evaluations answered from a cylinder ...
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
        """Scaled ψ ``(1, dim)`` of one (obs, action), or None when they hold several rows."""
        s = np.asarray(obs, dtype=np.float64)
        a = np.asarray(action, dtype=np.float64)
        if s.size != self.obs_dim or a.size != self.act_dim:
            zs, za = self._scale(s, a)  # raises on a wrong shape
            return None if zs.shape[0] != 1 or za.shape[0] != 1 else np.concatenate(
                [zs, za], axis=1)
        z = (np.concatenate([s.reshape(-1), a.reshape(-1)]) - self._psi_low) * self._psi_scale
        if not np.isfinite(z).all():
            raise ValueError("obs and action must be finite")
        return z[None, :]

    def _psi_rows(self, zs: FloatArray, za: FloatArray) -> FloatArray:
        return np.concatenate([np.broadcast_to(zs, (za.shape[0], self.obs_dim)), za], axis=1)

    # -- the smoother -------------------------------------------------------------------

    def _coefficients(self, zq: FloatArray, ids: IntArray, d2: FloatArray) -> FloatArray:
        if self.smoother == "kr" and self.prior_weight == 0 and self.kernel == "gaussian":
            w = np.exp(d2 * self._neg_inv_tau2)
            return w / np.maximum(w.sum(axis=-1, keepdims=True), 1e-300)  # 0 rows stay 0
        if self.smoother == "kr" and self.prior_weight == 0:
            w = self._kfn(d2, self.tau)
            return w / np.maximum(w.sum(axis=-1, keepdims=True), 1e-300)
        return smoother_coefficients(self.smoother, zq, self._psi._pts[ids], d2,
                                     kernel=self.kernel, tau=self.tau, ridge=self.ridge,
                                     prior_weight=self.prior_weight)

    def _exact(self, z: FloatArray) -> tuple[IntArray, FloatArray, FloatArray]:
        """ψ-index k-nearest smoother at scaled points ``z (m, dim)``: ids, d2, g ``(m, K)``.

        Dense over the index's candidates (non-neighbours carry ``d2 = inf``, ``g = 0``);
        rows the fast selection cannot prove exact (ties, see
        :func:`~lazyrl.memory.smoothers.dense_select`) are redone by the sorted query.
        """
        ids, d2, bound2 = self._psi._candidates(z, self.k + 1, self.radius * self.tau,
                                                mask_radius=False)
        d2, exact = dense_select(d2, self.k, self._r2, bound2)
        if not exact.all():
            bad = np.flatnonzero(~exact)
            ids_b, d2_b = self._psi.query_knn(z[bad], self.k, self.radius * self.tau,
                                              squared=True)
            width = ids.shape[1]
            ids = ids.copy()
            ids[bad] = -1
            d2[bad] = np.inf
            ids[bad, : self.k] = ids_b[:, :width]
            d2[bad, : self.k] = d2_b[:, :width]
        return ids, d2, self._coefficients(z, ids, d2)

    def _smooth_scaled(
        self, zs: FloatArray, za: FloatArray, store: bool = True
    ) -> tuple[IntArray, FloatArray, FloatArray]:
        """ids, d2, g ``(m, width)`` at one state ``zs (1, ·)`` with actions ``za (m, ·)``, or
        at matching rows. A single ψ is answered from the smoother cache when it holds it
        (SARSA predicts Q(s', a') and updates at (s', a') one step later)."""
        z = self._psi_rows(zs, za)
        if z.shape[0] != 1:
            return self._exact(z)
        key = z.tobytes()
        for ck, ids_c, d2_c, _ in self._cache:
            if ck == key:
                return ids_c[None], d2_c[None], self._coefficients(z, ids_c[None], d2_c[None])
        zs1 = z[:, : self.obs_dim].tobytes()
        for ck, cyl in self._scache:
            if ck == zs1:  # searched at this state: answer from its cylinder
                _, d2c, gc = self._local_eval(cyl, z[None, :, self.obs_dim :], want_coef=True)
                if d2c is not None and gc is not None:
                    ids, d2, g = cyl.ids, d2c[0], gc[0]
                    break
        else:
            ids, d2, g = self._exact(z)
        if not store:
            return ids, d2, g
        fin = np.isfinite(d2[0])
        ids_f, d2_f = ids[0][fin], d2[0][fin]
        reach2 = float(d2_f.max()) if d2_f.size >= self.k else self._r2
        self._cache = [*self._cache[-1:], (key, ids_f, d2_f, reach2)]
        return ids, d2, g

    def _cache_insert(self, z: FloatArray, new: int) -> None:
        """Keep the cached smoothers exact after instance ``new`` was stored at ``z (dim,)``.

        A cached neighbour set is the exact k nearest among the old instances, so the new set
        is that one with the new point in place of the farthest (or added, while fewer than
        k lie within the radius); an entry the new point would tie with is dropped (ties go
        to the smaller id).
        """
        kept = []
        for key, ids, d2, reach2 in self._cache:
            diff = np.frombuffer(key) - z
            dn = float(diff @ diff)
            if dn > reach2:
                kept.append((key, ids, d2, reach2))
                continue
            if dn in d2 or dn == reach2:
                continue
            fin = np.isfinite(d2)
            n_fin = int(fin.sum())
            if n_fin < self.k:  # room left: take a padding slot or grow
                free = np.flatnonzero(~fin)
                if free.size:
                    ids, d2 = ids.copy(), d2.copy()
                    ids[free[0]], d2[free[0]] = new, dn
                else:
                    ids, d2 = np.append(ids, new), np.append(d2, dn)
                reach = float(d2[np.isfinite(d2)].max()) if n_fin + 1 >= self.k else self._r2
            else:
                j = int(np.argmax(np.where(fin, d2, -1.0)))
                ids, d2 = ids.copy(), d2.copy()
                ids[j], d2[j] = new, dn
                reach = float(d2[fin].max())
            kept.append((key, ids, d2, reach))
        self._cache = kept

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
        ids, d2, g = self._smooth_scaled(*self._scale(obs, actions))
        if ids.shape[1] > self.k:  # a dense candidate row: keep its (at most k) neighbours
            pos = np.argpartition(d2, self.k - 1, axis=1)[:, : self.k]
            ids = np.take_along_axis(ids, pos, axis=1)
            d2 = np.take_along_axis(d2, pos, axis=1)
            g = np.take_along_axis(g, pos, axis=1)
        return np.where(np.isfinite(d2), ids, -1), np.where(np.isfinite(d2), g, 0.0)

    def predict(self, obs: ArrayLike, actions: ArrayLike) -> FloatArray:
        """Q̂(s, a) for a batch ``(m,)``; one observation may pair with many actions."""
        z = self._scale_one(obs, actions)
        if z is not None:
            ids, _, g = self._smooth_scaled(z[:, : self.obs_dim], z[:, self.obs_dim :])
            return g @ (self._q[ids[0]] - self.q0) + self.q0
        ids, _, g = self._smooth_scaled(*self._scale(obs, actions))
        return predict_linear(g, self._q[ids], self.q0)

    # -- learning -----------------------------------------------------------------------

    def _far(self, nearest2: float) -> bool:
        return nearest2 > self._min_d2 if self._min_d2 > 0 else math.isinf(nearest2)

    def _wants_insert(self, mode: str, td: FloatArray, nearest2: FloatArray) -> NDArray[np.bool_]:
        # min_distance = 0: only a query with no neighbour at all within the radius counts
        far = nearest2 > self._min_d2 if self._min_d2 > 0 else np.isinf(nearest2)
        if mode == "novelty":
            return far | (np.abs(td) > self.epsilon)
        if mode == "if_no_neighbour":
            return far
        if mode == "always":
            return np.ones_like(far)
        if mode == "never":
            return np.zeros_like(far)
        raise ValueError(f"insert must be one of {INSERT_MODES}, got {mode!r}")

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
        z = self._scale_one(obs, action)
        if z is None:
            raise ValueError("update takes one (obs, action); use update_batch for many")
        ids, d2, g = self._smooth_scaled(z[:, : self.obs_dim], z[:, self.obs_dim :],
                                         store=False)  # predict() fills the cache
        ids, d2, g = ids[0], d2[0], g[0]
        pred = float(g @ (self._q[ids] - self.q0)) + self.q0
        td = t - pred
        dq = (self.alpha * td) * g
        self._q[ids] += dq
        self._q[-1] = 0.0
        nz = g != 0
        ids_c, dq_c = ids[nz], dq[nz]
        nearest2 = float(d2.min()) if d2.size else math.inf
        if insert == "novelty":
            wants = abs(td) > self.epsilon or self._far(nearest2)
        elif insert == "if_no_neighbour":
            wants = self._far(nearest2)
        elif insert in ("always", "never"):
            wants = insert == "always"
        else:
            raise ValueError(f"insert must be one of {INSERT_MODES}, got {insert!r}")
        if not wants:
            return UpdateResult(pred, td, ids_c, dq_c, False)
        pred_after = pred + float(g @ dq)
        new, evicted = self._insert(z, t, protect=ids_c)
        return UpdateResult(pred, td, np.append(ids_c, new), np.append(dq_c, t - pred_after),
                            True, new, evicted)

    def update_batch(
        self, obs: ArrayLike, actions: ArrayLike, targets: ArrayLike, *, insert: str = "novelty"
    ) -> BatchUpdateResult:
        """TD updates of many (s, a) pairs with *simultaneous* semantics.

        All predictions and TD errors use the memory as it was before the batch; the
        neighbours' changes ``α δ_r g_r`` of all rows are summed; then the rows that pass the
        ``insert`` rule (against the pre-batch memory) are stored. With
        ``"if_no_neighbour"`` a row is also skipped when an earlier stored row of the same
        batch lies within ``min_distance · τ``. Equal to a loop of :meth:`update` when no two
        rows share a neighbour and nothing is inserted.
        """
        zs, za = self._scale(obs, actions)
        tg = np.asarray(targets, dtype=np.float64).reshape(-1)
        if zs.shape[0] != za.shape[0] or tg.size != za.shape[0] or not np.isfinite(tg).all():
            raise ValueError(f"need matching rows of obs, actions and finite targets, got "
                             f"{zs.shape[0]}, {za.shape[0]}, {tg.size}")
        z = np.concatenate([zs, za], axis=1)
        ids, d2, g = self._exact(z)
        preds = predict_linear(g, self._q[ids], self.q0)
        td = tg - preds
        dq = (self.alpha * td)[:, None] * g
        valid = (ids >= 0) & (g != 0)
        uniq, inv = np.unique(ids[valid], return_inverse=True)
        dq_sum = np.bincount(inv, weights=dq[valid], minlength=uniq.size).astype(np.float64)
        np.add.at(self._q, ids[valid], dq[valid])
        wants = self._wants_insert(insert, td, np.min(d2, axis=1, initial=np.inf))
        rows = np.flatnonzero(wants)
        if insert == "if_no_neighbour" and rows.size > 1:
            keep: list[int] = []
            for r in rows:  # pairwise among this batch's new points only
                if all(np.sum((z[r] - z[j]) ** 2) > self._min_d2 for j in keep):
                    keep.append(int(r))
            rows = np.asarray(keep, dtype=np.int64)
        inserted = np.zeros(tg.size, dtype=bool)
        new_ids = np.full(tg.size, -1, dtype=np.int64)
        if rows.size:
            # what the memory predicts at the new points after this batch's TD updates
            after = predict_linear(g[rows], self._q[ids[rows]], self.q0)
            protect = uniq
            for r in rows:
                new_ids[r], _ = self._insert(z[r : r + 1], float(tg[r]), protect=protect)
            inserted[rows] = True
            uniq = np.concatenate([uniq, new_ids[rows]])
            dq_sum = np.concatenate([dq_sum, tg[rows] - after])
        return BatchUpdateResult(preds, td, uniq, dq_sum, inserted, new_ids)

    def _insert(self, z: FloatArray, value: float, protect: IntArray) -> tuple[int, int]:
        """Store scaled ψ ``z (1, dim)`` with ``value``; evict first when at the cap."""
        if self.max_instances is not None and self._psi.n >= self.max_instances:
            victim = self._eviction_victim(protect)
            self._psi.replace(victim, z[0])
            self._state.replace(victim, z[0, : self.obs_dim])
            self._q[victim] = value
            self._cache, self._scache = [], []
            return victim, victim
        new = self._psi._add_one(z[0])
        self._state._add_one(z[0, : self.obs_dim])
        if new + 1 >= self._q.size:
            grown = np.zeros(2 * self._q.size)
            grown[: self._q.size - 1] = self._q[:-1]
            self._q = grown
        self._q[new] = value
        self._cache_insert(z[0], new)
        for _, cyl in self._scache:  # a new point near a cached state joins its cylinder
            ds = z[0, : self.obs_dim] - cyl.zs[0]
            ds2 = float(ds @ ds)
            if ds2 <= self._r2:
                cyl.ids = np.append(cyl.ids, new)[None, :]
                cyl.ds2 = np.append(cyl.ds2, ds2)[None, :]
                cyl.act = np.concatenate([cyl.act, z[None, :, self.obs_dim :]], axis=1)
        return new, -1

    def _eviction_victim(self, protect: IntArray, n_sample: int = 32) -> int:
        """The sampled instance best predicted by its other neighbours (leave-one-out).

        Beyond the paper. The rule mirrors its novelty test (§2: do not store what the memory
        already predicts within ε): among ``n_sample`` instances drawn at random, drop the one
        whose value its neighbours reproduce best, ``argmin |Q_j − Q̂_{−j}(ψ_j)|``. Unlike
        "oldest first" it keeps rarely visited regions (the paper's point against
        forgetting); isolated instances (no other neighbour) are never chosen while another
        candidate exists. Cost: one batched query of ``n_sample`` points per eviction.
        """
        live = np.flatnonzero(self._psi.alive)
        cand = self.rng.choice(live, size=min(n_sample, live.size), replace=False)
        ids, d2 = self._psi.query_knn(self._psi.points[cand], self.k + 1,
                                      self.radius * self.tau, squared=True)
        d2 = np.where(ids == cand[:, None], np.inf, d2)
        g = self._coefficients(self._psi.points[cand], ids, d2)
        loo = predict_linear(g, self._q[ids], self.q0)
        err = np.abs(self._q[cand] - loo)
        err[g.sum(axis=1) == 0] = np.inf
        err[np.isin(cand, protect)] = np.inf
        if np.all(np.isinf(err)):
            err = np.where(np.isin(cand, protect), np.inf, 0.0)
        return int(cand[int(np.argmin(err))])

    # -- acting -------------------------------------------------------------------------

    def greedy_action(
        self, obs: ArrayLike, *, extra_candidates: ArrayLike | None = None
    ) -> tuple[FloatArray, Any]:
        """``argmax_a Q̂(s, a)`` over the action box, for one observation or a batch.

        The grid (centre first), the actions of the ``n_extra`` nearest state-neighbours
        and ``extra_candidates`` (, ``(n, c, act_dim)`` or ``(c, act_dim)``, e.g. the last
        action) are evaluated at once, then refined by projected gradient ascent
        (:func:`lazyrl.action_search.greedy_actions`; the paper assumes Q unimodal in a).

        Returns
        -------
        action : (act_dim,) or (n, act_dim) array
        value : float or (n,) array
            Q̂ at the returned action (exactly :meth:`predict` there).
        """
        s = self._rows(obs, self.obs_dim, "obs")
        single = np.asarray(obs).ndim <= 1
        n = s.shape[0]
        zs = self._obs_scaler.transform(s)
        cyl = self._cylinder(zs)

        def q_fn(_obs_rows: FloatArray, act: FloatArray) -> FloatArray:
            za = self._act_scaler.transform(act).reshape(n, -1, self.act_dim)
            return self._local_eval(cyl, za)[0].reshape(-1)

        extra = self._neighbour_actions(cyl)
        if extra_candidates is not None:
            ec = np.asarray(extra_candidates, dtype=np.float64)
            ec = np.broadcast_to(ec, (n, *ec.shape)) if ec.ndim == 2 else ec
            extra = ec if extra is None else np.concatenate([extra, ec], axis=1)
        acts, vals = greedy_actions(
            q_fn, s, self._act_scaler.low, self._act_scaler.high, n_grid=self.n_grid,
            extra_candidates=extra, grad_steps=self.grad_steps, grid=self._grid,
        )
        if single:
            return acts[0], float(vals[0])
        return acts, vals

    def _cylinder(self, zs: FloatArray) -> _Cylinder:
        """The instances whose state lies near each scaled state ``zs (n, obs_dim)``.

        One state-index query of the ``K`` nearest states within ``radius · τ`` (``K``
        adapts to the data). Since a ψ-distance is at least the state distance, the set
        holds the ψ-neighbours of ``(s, a)`` for every action a whose k-th neighbour lies
        inside the set's completeness bound, so a whole search at s (grid, refinement) and
        the Q(s, a′) that follows it are evaluated by numpy over this one set. Cached for
        the last two single states.
        """
        key = zs.tobytes() if zs.shape[0] == 1 else b""
        for ck, cyl in self._scache:
            if ck == key:
                return cyl
        ids, ds2, bound2 = self._state._candidates(zs, self._kc, self.radius * self.tau)
        keep = np.isfinite(ds2).any(axis=0)
        if not keep.all():
            ids, ds2 = ids[:, keep], ds2[:, keep]
        cyl = _Cylinder(zs, ids, ds2, self._psi._pts[ids, self.obs_dim :], bound2)
        if key:
            self._scache = [*self._scache[-1:], (key, cyl)]
        return cyl

    def _local_eval(
        self, cyl: _Cylinder, za: FloatArray, want_coef: bool = False
    ) -> tuple[FloatArray, FloatArray | None, FloatArray | None]:
        """Q̂ ``(n, p)`` at the cylinder's states × scaled actions ``za (n, p, act_dim)``.

        Exact: evaluations whose k nearest the cylinder cannot prove complete are redone by
        the ψ query. With ``want_coef`` (one state, one action, all exact) also returns the
        dense ``d2`` and ``g`` over the cylinder's ids.
        """
        n, p, _ = za.shape
        d2 = np.broadcast_to(cyl.ds2[:, None, :], (n, p, cyl.ds2.shape[1])).copy()
        for j in range(self.act_dim):  # the same sequential sum as sq_distances
            x = np.subtract(za[:, :, j, None], cyl.act[:, None, :, j])
            x *= x
            d2 += x
        d2, exact = dense_select(d2, self.k, self._r2, cyl.bound2[:, None])
        qc = self._q[cyl.ids] - self.q0
        g = None
        if self.smoother == "kr" and self.prior_weight == 0:
            w = self._kfn(d2, self.tau)
            tot = np.maximum(w.sum(axis=2), 1e-300)
            pred = np.einsum("npk,nk->np", w, qc) / tot + self.q0
            if want_coef:
                g = w / tot[..., None]
        else:
            zq = np.concatenate([np.broadcast_to(cyl.zs[:, None, :], (n, p, self.obs_dim)),
                                 za], axis=2).reshape(n * p, self.dim)
            idr = np.broadcast_to(cyl.ids[:, None, :], d2.shape).reshape(n * p, -1)
            g = self._coefficients(zq, idr, d2.reshape(n * p, -1)).reshape(d2.shape)
            pred = np.einsum("npk,nk->np", g, qc) + self.q0
        self.n_local_ += n * p
        if exact.all():
            self._calm += 1
            if self._calm >= 64 and self._kc > 4 * self.k:
                self._kc, self._calm = max(4 * self.k, int(0.9 * self._kc)), 0
            return pred, d2, g
        bad = np.flatnonzero(~exact.reshape(-1))
        zb = np.concatenate([np.repeat(cyl.zs, p, axis=0), za.reshape(n * p, -1)], axis=1)[bad]
        ids_b, _, g_b = self._exact(zb)
        pred = pred.reshape(-1)
        pred[bad] = predict_linear(g_b, self._q[ids_b], self.q0)
        self.n_fallback_ += bad.size
        self._kc, self._calm = min(int(1.25 * self._kc) + 1, _KC_MAX), 0
        return pred.reshape(n, p), None, None

    def _neighbour_actions(self, cyl: _Cylinder) -> FloatArray | None:
        """Actions of the ``n_extra`` nearest states of each cylinder, NaN where none."""
        m = min(self.n_extra, cyl.ids.shape[1])
        if m == 0:
            return None
        if cyl.ids.shape[1] > m:
            pos = np.argpartition(cyl.ds2, m - 1, axis=1)[:, :m]
        else:
            pos = np.broadcast_to(np.arange(m), (cyl.ids.shape[0], m))
        near = np.take_along_axis(cyl.ds2, pos, axis=1)
        act = self._act_scaler.inverse_transform(np.take_along_axis(cyl.act, pos[..., None], 1))
        return np.where(np.isfinite(near)[..., None], act, np.nan)

    def value(self, obs: ArrayLike) -> Any:
        """V̂(s) = max_a Q̂(s, a) by :meth:`greedy_action`."""
        return self.greedy_action(obs)[1]

    def cheap_action(self, obs: ArrayLike) -> FloatArray:
        """The paper's neighbour-weighted action â at states ``obs`` (DOMAINS.md §6.5).

        .. math:: \\hat a = \\frac{\\sum_i w_i g_i a_i}{\\sum_i w_i g_i}, \\quad
                  g_i = \\exp((Q_i - \\max_j Q_j)/T)

        over the ``k`` nearest *state*-space neighbours within ``radius · τ`` (kernel weights
        ``w_i`` of the state distance), T the standard deviation of their Q (1 if zero).
        A state with no neighbour gets the centre of the action box. Cost: one state-index
        query for the whole batch, no Q evaluation.

        Returns
        -------
        (n, act_dim) array, or (act_dim,) for one observation.
        """
        s = self._rows(obs, self.obs_dim, "obs")
        single = np.asarray(obs).ndim <= 1
        ids, d2 = self._state.query_knn(self._obs_scaler.transform(s), self.k,
                                        self.radius * self.tau, squared=True)
        ok = ids >= 0
        w = self._kfn(d2, self.tau)
        q = np.where(ok, self._q[ids], np.nan)
        cnt = ok.sum(axis=1)
        qmax = np.where(cnt > 0, np.nanmax(np.where(ok, q, -np.inf), axis=1), 0.0)
        mean = np.where(ok, q, 0.0).sum(axis=1) / np.maximum(cnt, 1)
        std = np.sqrt(np.where(ok, (q - mean[:, None]) ** 2, 0.0).sum(axis=1)
                      / np.maximum(cnt, 1))
        temp = np.where(std > 0, std, 1.0)
        wg = np.where(ok, w * np.exp((np.where(ok, q, qmax[:, None]) - qmax[:, None])
                                     / temp[:, None]), 0.0)
        a = self._act_scaler.inverse_transform(self._psi._pts[ids, self.obs_dim :])
        num = np.einsum("nk,nkj->nj", wg, np.where(ok[..., None], a, 0.0))
        den = wg.sum(axis=1)
        centre = 0.5 * (self._act_scaler.low + self._act_scaler.high)
        out = np.where((den > 0)[:, None], num / np.where(den > 0, den, 1.0)[:, None], centre)
        return out[0] if single else out

    # -- persistence --------------------------------------------------------------------

    def config(self) -> dict[str, Any]:
        """Constructor arguments (bounds included) that rebuild an empty twin."""
        return {
            "obs_low": self._obs_scaler.low.tolist(), "obs_high": self._obs_scaler.high.tolist(),
            "act_low": self._act_scaler.low.tolist(), "act_high": self._act_scaler.high.tolist(),
            "smoother": self.smoother, "kernel": self.kernel, "tau": self.tau, "k": self.k,
            "radius": self.radius, "alpha": self.alpha, "epsilon": self.epsilon,
            "min_distance": self.min_distance, "q0": self.q0, "ridge": self.ridge,
            "max_instances": self.max_instances, "n_grid": self.n_grid,
            "grad_steps": self.grad_steps, "prior_weight": self.prior_weight,
            "n_extra": self.n_extra,
        }

    def state_dict(self) -> dict[str, Any]:
        """``{"config": ..., "points": (n, dim) scaled ψ, "values": (n,)}`` (copies)."""
        live = np.flatnonzero(self._psi.alive)
        return {"config": self.config(), "points": self._psi.points[live].copy(),
                "values": self._q[live].copy()}

    @classmethod
    def from_state_dict(cls, state: dict[str, Any],
                        rng: np.random.Generator | int | None = None) -> InstanceQ:
        """Rebuild a memory from :meth:`state_dict` (ids are renumbered 0..n−1)."""
        cfg = dict(state["config"])
        lows = (cfg.pop("obs_low"), cfg.pop("obs_high"), cfg.pop("act_low"), cfg.pop("act_high"))
        mem = cls(*lows, **cfg, rng=rng)
        mem.add_instances(np.asarray(state["points"]), np.asarray(state["values"]), scaled=True)
        return mem

    def add_instances(self, psi: ArrayLike, values: ArrayLike, *, scaled: bool = False) -> IntArray:
        """Store many instances at once (no novelty test, no cap): one index rebuild.

        ``psi (n, obs_dim + act_dim)`` in original units (or unit-box units when ``scaled``).
        """
        p = self._rows(psi, self.dim, "psi")
        v = np.asarray(values, dtype=np.float64).reshape(-1)
        if v.size != p.shape[0] or not np.isfinite(v).all():
            raise ValueError(f"values must be {p.shape[0]} finite numbers, got {v.size}")
        z = p if scaled else self.scaler.transform(p)
        ids = self._psi.add_batch(z)
        self._state.add_batch(z[:, : self.obs_dim])
        need = self._psi.size + 1
        if need > self._q.size:
            grown = np.zeros(max(need, 2 * self._q.size))
            grown[: self._q.size - 1] = self._q[:-1]
            self._q = grown
        self._q[ids] = v
        self._cache, self._scache = [], []
        return ids

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        state["_cache"], state["_scache"] = [], []
        return state
