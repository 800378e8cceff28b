"""InstanceQ: the instance-based Q-function of paper §2.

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

A single ψ's neighbours are one compiled query of the ψ index (:mod:`lazyrl.memory.
neighbours`); the default smoother's greedy search over a scalar action is one compiled call
(:mod:`lazyrl.memory.kr_kernels`). Cache (dropped on eviction and on
:meth:`InstanceQ.add_instances`): the candidate sets of the last two states the other
searches searched, reused only while nothing has been stored since.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from lazyrl._validation import check_config, describe
from lazyrl.action_search import candidate_grid
from lazyrl.memory import acting, learning, persistence
from lazyrl.memory.candidates import StateCandidates
from lazyrl.memory.config import MemoryConfig
from lazyrl.memory.index import IntArray, NeighbourIndex
from lazyrl.memory.kernels import get_kernel
from lazyrl.memory.learning import INSERT_MODES, BatchUpdateResult, UpdateResult
from lazyrl.memory.neighbours import Neighbours, coefficients, exact_smoother, neighbours_of
from lazyrl.memory.scaling import UnitBoxScaler
from lazyrl.memory.smoothers import predict_linear
from lazyrl.types import FloatArray

__all__ = ["INSERT_MODES", "BatchUpdateResult", "InstanceQ", "UpdateResult"]


class InstanceQ:
    """Instance-based Q-function with kernel regression or LWR (paper §2).

    Parameters
    ----------
    obs_low, obs_high, act_low, act_high : (obs_dim,), (act_dim,) arrays
        Finite scaling bounds (:func:`lazyrl.memory.scaling.scale_bounds_for`); ψ is mapped
        by ``(ψ − low)/(high − low)`` and every distance below is in those units.
    config : MemoryConfig, mapping or None
        The settings (:class:`~lazyrl.memory.config.MemoryConfig`, where each is
        documented); ``None`` for the defaults.
    rng : numpy.random.Generator or seed, optional
        Used by eviction sampling and the vector-action candidate set.
    **settings
        Fields of :class:`~lazyrl.memory.config.MemoryConfig` overriding ``config``'s
        (``InstanceQ(low, high, a_low, a_high, tau=0.2)``).

    Attributes
    ----------
    config : MemoryConfig
        The settings; each field is also an attribute of the memory (``memory.tau``).

    Notes
    -----
    Paper §2; ``docs/design.md §3`` (what ``batch_update="averager"`` costs, as measured:
    ``docs/design.md §3.11``).
    """

    batch_update = "sum"  # what a memory pickled before the option existed did

    def __init__(
        self, obs_low: ArrayLike, obs_high: ArrayLike, act_low: ArrayLike, act_high: ArrayLike,
        config: MemoryConfig | None = None, *, rng: np.random.Generator | int | None = None,
        **settings: Any,
    ) -> None:
        self.config = check_config(MemoryConfig, config, "memory", **settings)
        self._obs_scaler = UnitBoxScaler(obs_low, obs_high)
        self._act_scaler = UnitBoxScaler(act_low, act_high)
        self.obs_dim, self.act_dim = self._obs_scaler.dim, self._act_scaler.dim
        self.dim = self.obs_dim + self.act_dim
        # the settings as attributes, as the memory's modules read them (read-only mirrors)
        c = self.config
        self.smoother, self.kernel, self.tau, self.k = c.smoother, c.kernel, c.tau, c.k
        self.radius, self.alpha, self.epsilon = c.radius, c.alpha, c.epsilon
        self.min_distance, self.q0, self.ridge = c.min_distance, c.q0, c.ridge
        self.max_instances, self.n_grid, self.grad_steps = c.max_instances, c.n_grid, c.grad_steps
        self.prior_weight, self.n_extra, self.batch_update = c.prior_weight, c.n_extra, \
            c.batch_update
        self.rng = np.random.default_rng(rng)
        self._r2 = (self.radius * self.tau) ** 2
        self._min_d2 = (self.min_distance * self.tau) ** 2
        self._kfn = get_kernel(self.kernel, squared=True)
        self._neg_inv_tau2 = -1.0 / self.tau**2
        self._kr_gaussian = (self.smoother == "kr" and self.kernel == "gaussian"
                             and self.prior_weight == 0)
        # KR coefficients of every neighbour (within the radius) are positive: no underflow
        self._positive_weights = self.smoother == "kr" and (
            (self.kernel == "gaussian" and self.radius**2 < 700)
            or (self.kernel == "exponential" and self.radius < 700))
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
        self._cands = []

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

    def _neighbours(self, z: FloatArray) -> Neighbours:
        """The neighbour set of one scaled ψ ``z (dim,)``
        (:func:`lazyrl.memory.neighbours.neighbours_of`)."""
        return neighbours_of(self, z)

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
        return ids, np.where(np.isfinite(d2), g, 0.0)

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
        * ``"if_no_neighbour"`` (simulated backups, docs/design.md §5.2);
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
        """TD updates of many (s, a) pairs with *simultaneous* semantics
        (:func:`lazyrl.memory.learning.update_batch`, docs/design.md §3.11): predictions and TD
        errors from the memory before the batch, the rows' changes combined by
        ``batch_update``, then the insertions. ``alpha`` overrides α for the batch;
        ``neighbours`` is :meth:`smooth_dense` of the same rows on the unchanged memory;
        ``max_inserts`` stores at most that many rows, the first in batch order."""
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
        """The paper's neighbour-weighted action â at states ``obs`` (docs/design.md §3.16);
        see :func:`lazyrl.memory.acting.cheap_action`."""
        return acting.cheap_action(self, obs)

    def sarsa_step(
        self, obs: ArrayLike, action: ArrayLike, reward: float, next_obs: ArrayLike,
        terminated: bool, gamma: float, explore_fn: Any = None,
    ) -> tuple[FloatArray | None, UpdateResult]:
        """One real SARSA step of paper §2 in one call: ``a′ = clip(explore_fn(greedy(s′)))``,
        ``target = r + γ Q̂(s′, a′)`` (``r`` and ``a′ = None`` when ``terminated``), then
        :meth:`update` at (s, a) with novelty insertion; the same numbers as those public calls
        (:func:`lazyrl.memory.acting.sarsa_step`). Returns ``(a′, UpdateResult)``."""
        return acting.sarsa_step(self, obs, action, reward, next_obs, terminated, gamma,
                                 explore_fn)

    # -- persistence --------------------------------------------------------------------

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
        state["_cands"] = []
        state.pop("_cache", None)  # held by memories saved before the compiled index
        return state
