"""InstanceQ: the instance-based Q-function of paper §2, composed of a store and kernels.

Stored instances ψ_i = (s_i, a_i) (scaled into the unit box) with values Q_i; queries answered
by a linear smoother over the neighbours; the TD update of the neighbours
``Q[idx] += α δ g``; novelty-limited insertion; greedy and cheap actions. An
:class:`InstanceQ` is the validation of its public calls over four parts:

* :attr:`InstanceQ.store` (:class:`~lazyrl.memory.store.InstanceStore`): the points, values
  and both indexes, and the only code that changes them (insert, evict, grow, bulk load);
* :attr:`InstanceQ.smoothing` (:class:`~lazyrl.memory.neighbours.Smoother`): the queries and
  smoother coefficients;
* :attr:`InstanceQ.rule` (:class:`~lazyrl.memory.learning.UpdateRule`): the TD update and
  novelty insertion of :mod:`lazyrl.memory.learning`;
* :attr:`InstanceQ.search` (:class:`~lazyrl.memory.acting.GreedySearch`): the greedy search
  (one compiled call for the default smoother and a scalar action,
  :mod:`lazyrl.memory.kr_kernels`), the cheap action and the cache of the last states' balls.

Every answer equals the exact k-nearest smoother (tested against brute force);
docs/design.md §3.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from lazyrl._validation import check_config
from lazyrl.action_search import candidate_grid
from lazyrl.memory.acting import GreedySearch
from lazyrl.memory.config import MemoryConfig
from lazyrl.memory.index import IntArray
from lazyrl.memory.learning import (
    INSERT_MODES,
    BatchUpdateResult,
    RuleSetting,
    UpdateResult,
    UpdateRule,
    td_update,
    update_batch,
)
from lazyrl.memory.neighbours import Smoother
from lazyrl.memory.persistence import (
    check_batch,
    check_rows,
    checkpoint_layout,
    config_dict,
    constructor_args,
    from_checkpoint_layout,
)
from lazyrl.memory.sarsa import fused_sarsa_step
from lazyrl.memory.scaling import UnitBoxScaler
from lazyrl.memory.smoothers import predict_linear
from lazyrl.memory.store import InstanceStore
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

    # setting these on a memory changes its update rule (they stay in its __dict__)
    alpha, epsilon = RuleSetting(), RuleSetting()
    batch_update = RuleSetting("sum")  # what a memory saved before the option existed did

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
        # the settings as attributes (read-only mirrors)
        c = self.config
        self.smoother, self.kernel, self.tau, self.k = c.smoother, c.kernel, c.tau, c.k
        self.radius, self.alpha, self.epsilon = c.radius, c.alpha, c.epsilon
        self.min_distance, self.q0, self.ridge = c.min_distance, c.q0, c.ridge
        self.max_instances, self.n_grid, self.grad_steps = c.max_instances, c.n_grid, c.grad_steps
        self.prior_weight, self.n_extra, self.batch_update = c.prior_weight, c.n_extra, \
            c.batch_update
        self.rng = np.random.default_rng(rng)
        sm = Smoother(c)
        # derived constants, kept as attributes: a checkpoint holds them (persistence.py)
        self._r2, self._min_d2, self._kfn = sm.r2, (self.min_distance * self.tau) ** 2, sm.kfn
        self._neg_inv_tau2, self._kr_gaussian = sm.neg_inv_tau2, sm.kr_gaussian
        self._positive_weights = sm.positive_weights
        grid = candidate_grid(self._act_scaler.low, self._act_scaler.high, self.n_grid, self.rng)
        centre = 0.5 * (self._act_scaler.low + self._act_scaler.high)
        # centre first: where Q is flat (an empty neighbourhood) the search returns the centre
        self._grid = grid[np.argsort(np.abs(grid - centre).sum(axis=1), kind="stable")]
        self._grid_u = self._act_scaler.transform(self._grid)
        self._psi_low = np.concatenate([self._obs_scaler.low, self._act_scaler.low])
        self._psi_scale = np.concatenate([self._obs_scaler.scale, self._act_scaler.scale])
        self._compose(InstanceStore(self.obs_dim, self.act_dim), sm)

    def _compose(self, store: InstanceStore, sm: Smoother) -> None:
        """Attach the parts (module docstring) around ``store``."""
        self.store, self.smoothing = store, sm
        self.rule = UpdateRule(self, self.rng)
        self.search = GreedySearch(store, sm, self._obs_scaler, self._act_scaler, self._grid,
                                   self._grid_u, self.config)

    # -- state --------------------------------------------------------------------------

    @property
    def n_instances(self) -> int:
        """Number of stored instances."""
        return self.store.n

    @property
    def points_(self) -> FloatArray:
        """``(n, obs_dim + act_dim)`` view of the stored ψ in unit-box coordinates."""
        return self.store.psi.points

    @property
    def values_(self) -> FloatArray:
        """``(n,)`` view of the stored Q-values."""
        return self.store.values[: self.store.size]

    @property
    def scaler(self) -> UnitBoxScaler:
        """The ψ scaler (state coordinates then action coordinates)."""
        return UnitBoxScaler(np.concatenate([self._obs_scaler.low, self._act_scaler.low]),
                             np.concatenate([self._obs_scaler.high, self._act_scaler.high]))

    obs_scaler = property(lambda self: self._obs_scaler, doc="The state box's scaler.")
    act_scaler = property(lambda self: self._act_scaler, doc="The action box's scaler.")

    # the searches' counters (GreedySearch): evaluations answered without, and with, the ψ query
    n_local_ = property(lambda self: self.search.n_local_)
    n_fallback_ = property(lambda self: self.search.n_fallback_)

    def _rows(self, x: ArrayLike, dim: int, name: str) -> FloatArray:
        return check_rows(x, dim, name)

    def _scale(self, obs: ArrayLike, actions: ArrayLike) -> tuple[FloatArray, FloatArray]:
        s = self._rows(obs, self.obs_dim, "obs")
        a = self._rows(actions, self.act_dim, "actions")
        if s.shape[0] != a.shape[0] and s.shape[0] != 1:
            raise ValueError(f"obs and actions need one row each (or one obs for all), got "
                             f"{s.shape[0]} and {a.shape[0]}")
        return self._obs_scaler.transform(s), self._act_scaler.transform(a)

    def scaled_pairs(self, obs: ArrayLike, actions: ArrayLike) -> FloatArray:
        """Scaled ψ ``(m, dim)`` of ``(obs, actions)`` rows, checked (finite, the right
        widths, one row each or one observation for all) before anything else reads them."""
        zs, za = self._scale(obs, actions)
        return np.concatenate([np.broadcast_to(zs, (za.shape[0], self.obs_dim)), za], axis=1)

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
            ent = self.smoothing.neighbours(self.store, z)
            c = ent.ids.size
            ids = np.full((1, max(self.k, c)), -1, dtype=np.int64)
            g = np.zeros((1, max(self.k, c)))
            ids[0, :c], g[0, :c] = ent.ids, ent.g
            return ids, g
        ids, d2, g = self.smoothing.exact(self.store, self.scaled_pairs(obs, actions))
        return ids, np.where(np.isfinite(d2), g, 0.0)

    def smooth_dense(
        self, obs: ArrayLike, actions: ArrayLike
    ) -> tuple[IntArray, FloatArray, FloatArray]:
        """The smoother at ``(obs, actions)`` as :meth:`update_batch` computes it: ids, squared
        scaled distances and coefficients ``(m, K)``, dense over the index's candidates
        (non-neighbours carry ``d2 = inf`` and ``g = 0``; K may exceed ``k``). Pass it to
        :meth:`update_batch` as ``neighbours`` while the memory is unchanged."""
        return self.smoothing.exact(self.store, self.scaled_pairs(obs, actions))

    def predict(self, obs: ArrayLike, actions: ArrayLike) -> FloatArray:
        """Q̂(s, a) for a batch ``(m,)``; one observation may pair with many actions."""
        z = self._scale_one(obs, actions)
        if z is not None:
            return np.array([self.smoothing.value(self.store, z)])
        ids, _, g = self.smoothing.exact(self.store, self.scaled_pairs(obs, actions))
        return predict_linear(g, self.store.values[ids], self.q0)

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
        return td_update(self, z, t, insert)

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
        if max_inserts is not None and int(max_inserts) < 0:
            raise ValueError(f"max_inserts must be None or >= 0, got {max_inserts!r}")
        zs, za = self._scale(obs, actions)
        tg = np.asarray(targets, dtype=np.float64).reshape(-1)
        if zs.shape[0] != za.shape[0] or tg.size != za.shape[0] or not np.isfinite(tg).all():
            raise ValueError(f"need matching rows of obs, actions and finite targets, got "
                             f"{zs.shape[0]}, {za.shape[0]}, {tg.size}")
        return update_batch(self, np.concatenate([zs, za], axis=1), tg, insert, alpha,
                            neighbours, max_inserts)

    # -- acting -------------------------------------------------------------------------

    def greedy_action(
        self, obs: ArrayLike, *, extra_candidates: ArrayLike | None = None
    ) -> tuple[FloatArray, Any]:
        """``argmax_a Q̂(s, a)`` over the action box, for one observation or a batch.

        The grid (centre first), the actions of the ``n_extra`` nearest state-neighbours
        and ``extra_candidates`` (``(n, c, act_dim)`` or ``(c, act_dim)``, e.g. the last
        action) are evaluated at once, then refined by ``grad_steps`` probe steps
        (:func:`lazyrl.action_search.greedy_actions`; the paper assumes Q unimodal in a).
        See :class:`lazyrl.memory.acting.GreedySearch`.

        Returns
        -------
        action : (act_dim,) or (n, act_dim) array
        value : float or (n,) array
            Q̂ at the returned action (exactly :meth:`predict` there).
        """
        s = self._rows(obs, self.obs_dim, "obs")
        single = np.asarray(obs).ndim <= 1
        extra = None
        if extra_candidates is not None:
            ec = np.asarray(extra_candidates, dtype=np.float64)
            extra = np.broadcast_to(ec, (s.shape[0], *ec.shape)) if ec.ndim == 2 else ec
        if s.shape[0] == 1:
            a, v = self.search.greedy_one(self._obs_scaler.transform(s[0]), extra)
            return (a, v) if single else (a[None, :], np.array([v]))
        return self.search.greedy_batch(s, extra)

    def value(self, obs: ArrayLike) -> Any:
        """V̂(s) = max_a Q̂(s, a) by :meth:`greedy_action`."""
        return self.greedy_action(obs)[1]

    def cheap_action(self, obs: ArrayLike) -> FloatArray:
        """The paper's neighbour-weighted action â at states ``obs`` (docs/design.md §3.16);
        see :meth:`lazyrl.memory.acting.GreedySearch.cheap`."""
        out = self.search.cheap(self._rows(obs, self.obs_dim, "obs"))
        return out[0] if np.asarray(obs).ndim <= 1 else out

    def sarsa_step(
        self, obs: ArrayLike, action: ArrayLike, reward: float, next_obs: ArrayLike,
        terminated: bool, gamma: float, explore_fn: Any = None,
    ) -> tuple[FloatArray | None, UpdateResult]:
        """One real SARSA step of paper §2 in one call: ``a′ = clip(explore_fn(greedy(s′)))``,
        ``target = r + γ Q̂(s′, a′)`` (``r`` and ``a′ = None`` when ``terminated``), then
        :meth:`update` at (s, a) with novelty insertion; the same numbers as those public calls
        (:func:`lazyrl.memory.sarsa.fused_sarsa_step`). Returns ``(a′, UpdateResult)``."""
        return fused_sarsa_step(self, obs, action, reward, next_obs, terminated, gamma,
                                explore_fn)

    # -- persistence --------------------------------------------------------------------

    def state_dict(self) -> dict[str, Any]:
        """``{"config": ..., "points": (n, dim) scaled ψ, "values": (n,)}`` (copies)."""
        points, values = self.store.live()
        return {"config": config_dict(self._obs_scaler, self._act_scaler, self.config),
                "points": points, "values": values}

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
        lows, cfg = constructor_args(state)
        mem = cls(*lows, **cfg, rng=rng)
        mem.add_instances(np.asarray(state["points"]), np.asarray(state["values"]), scaled=True)
        return mem

    def add_instances(self, psi: ArrayLike, values: ArrayLike, *, scaled: bool = False) -> IntArray:
        """Store many instances at once (no novelty test): one tree per index.

        ``psi (n, obs_dim + act_dim)`` in original units (or unit-box units when ``scaled``).
        A batch that would take a capped memory past ``max_instances`` is refused, before
        anything is stored (:func:`lazyrl.memory.persistence.check_batch` says why).

        Raises
        ------
        ValueError
            On bad points or values, or a batch past the cap.
        """
        p = self._rows(psi, self.dim, "psi")
        v = check_batch(p, values, self.n_instances, self.max_instances)
        ids = self.store.add_batch(p if scaled else self.scaler.transform(p), v)
        self.search.reset()
        return ids

    def __getstate__(self) -> dict[str, Any]:
        """The checkpoint layout (:func:`lazyrl.memory.persistence.checkpoint_layout`)."""
        return checkpoint_layout(self.__dict__, self.store, self.search.cache_state())

    def __setstate__(self, state: dict[str, Any]) -> None:
        """Rebuild from :meth:`__getstate__`'s layout, or an earlier version's."""
        attrs, store, search = from_checkpoint_layout(state)
        self.__dict__.update(attrs)
        self._compose(store, Smoother(self.config))
        self.search.restore(search)
