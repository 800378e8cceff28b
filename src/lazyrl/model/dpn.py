"""The dynamic probabilistic network model of the world (paper §3.1; DESIGN.md "The DPN model").

``DPN(structure)`` learns, online, one conditional distribution per node of a
:class:`~lazyrl.model.structure.Structure`:

* Gaussian nodes ``Y_i ~ N(θ_iᵀ φ_i, σ_i²)`` by ridge least squares (λ = 10⁻⁶ relative
  to each feature's mean square, DOMAINS.md §8.10), σ_i² the running residual variance
  with a floor of 10⁻⁸·range² (``range`` the spread of the node's targets seen so far), or
  fixed (``learn_variance=False``, the paper's choice);
* the Bernoulli node ``terminated ~ Bernoulli(sigmoid(θᵀφ))`` by online Laplace logistic
  regression with an L2 prior (:mod:`lazyrl.model.estimators` says why).

Every ``φ_i`` starts with a bias. Queries are batched over a leading axis and propagate
through the DAG level by level (a node's level is one more than its deepest node parent):
each level's features are evaluated by one shared instruction list and multiplied by one
block coefficient matrix.

Before any data: the prior
    A model that has seen nothing predicts with its prior — all coefficients zero
    (the ridge solution of an empty data set), so every Gaussian mean is 0,
    ``p_terminated = 0.5``, and variances equal ``noise_var``. This is defined rather than
    an error because the model-based agent queries the model from its first step;
    ``is_fitted`` (``n_updates_ > 0``) tells callers whether to trust it.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.special import expit

from lazyrl._validation import check_bool, check_positive
from lazyrl.model.estimators import (
    GaussianBank,
    LogisticNode,
    bernoulli_log_pmf,
    gaussian_log_density,
)
from lazyrl.model.graph import CompiledGraph, as_batch, as_transitions
from lazyrl.model.structure import REWARD, TERMINATED, Structure
from lazyrl.types import FloatArray


class MeanNext(NamedTuple):
    """The mean outcome of a batch of ``(s, a)``: shapes ``(n, obs_dim)``, ``(n,)``, ``(n,)``."""

    next_obs: FloatArray
    reward: FloatArray
    p_terminated: FloatArray


class SampledNext(NamedTuple):
    """One sampled outcome per ``(s, a)``: shapes ``(n, obs_dim)``, ``(n,)``, ``(n,)`` bool."""

    next_obs: FloatArray
    reward: FloatArray
    terminated: NDArray[np.bool_]


class DPN:
    """A dynamic probabilistic network with online-learned linear nodes (paper §3.1).

    Parameters
    ----------
    structure : Structure
        The nodes and their features (expert knowledge, e.g. from
        :func:`lazyrl.model.structure_for`).
    ridge : float
        λ of the Gaussian nodes' ``A = λ·diag(s²) + Σφφᵀ``, ``s_j²`` the mean square of
        feature j (so λ is unit-free; DOMAINS.md §8.10, :mod:`lazyrl.model.estimators`).
    learn_variance : bool
        Learn each Gaussian node's variance as its residual variance (default), or keep
        ``noise_var`` fixed (the paper's constant variance).
    noise_var : float or mapping of node name to float
        The fixed variances, and the prior variances while a node has no more transitions
        than coefficients.
    var_floor : float
        The learned variance is at least ``var_floor · range²`` (DOMAINS.md §8.10).
    logistic_l2 : float
        Prior precision (L2 penalty) of the Bernoulli node's coefficients.

    Attributes
    ----------
    coef_ : dict of str to (p_i,) array
        Each node's coefficients θ_i; index 0 is the bias (labels in :meth:`feature_labels`).
    noise_var_ : dict of str to float
        Each Gaussian node's current variance σ_i².
    n_updates_ : int
        Number of transitions learned from.

    Examples
    --------
    >>> from lazyrl.model.structure import Node, Structure
    >>> s = Structure(("x",), ("a",), (Node("next_x", ("x", "a")),
    ...     Node("terminated", ("next_x**2",), kind="bernoulli"), Node("reward", ("x**2",))))
    >>> rng = np.random.default_rng(0)
    >>> x, a = rng.uniform(-1, 1, (2, 50))
    >>> m = DPN(s)
    >>> _ = m.partial_fit(x[:, None], a[:, None], -x**2, (x + 0.5 * a)[:, None], np.zeros(50))
    >>> np.round(m.coef_["next_x"], 6)
    array([0. , 1. , 0.5])
    """

    def __init__(
        self,
        structure: Structure,
        *,
        ridge: float = 1e-6,
        learn_variance: bool = True,
        noise_var: float | Mapping[str, float] = 1.0,
        var_floor: float = 1e-8,
        logistic_l2: float = 1e-6,
    ) -> None:
        if not isinstance(structure, Structure):
            raise TypeError(f"structure must be a Structure, got {type(structure).__name__}")
        self.structure = structure
        self.ridge = check_positive(ridge, "ridge")
        self.learn_variance = check_bool(learn_variance, "learn_variance")
        self.var_floor = check_positive(var_floor, "var_floor")
        self.logistic_l2 = check_positive(logistic_l2, "logistic_l2")
        self._gauss = [n for n in structure.order if structure.node(n).kind == "gaussian"]
        self._bern = [n for n in structure.order if structure.node(n).kind == "bernoulli"]
        if isinstance(noise_var, Mapping):
            unknown = set(noise_var) - set(self._gauss)
            if unknown:
                raise ValueError(f"noise_var names unknown Gaussian node(s) {sorted(unknown)}")
            self._prior_var = {n: check_positive(noise_var.get(n, 1.0), f"noise_var[{n!r}]")
                               for n in self._gauss}
        else:
            v = check_positive(noise_var, "noise_var")
            self._prior_var = dict.fromkeys(self._gauss, v)
        self._g = CompiledGraph(structure)
        self._n_obs, self._n_act = self._g.n_obs, self._g.n_act
        self._bank = GaussianBank([self._g.size[n] for n in self._gauss], self.ridge)
        self._logit = {n: LogisticNode(self._g.size[n], self.logistic_l2) for n in self._bern}
        self.coef_: dict[str, FloatArray] = {n: np.zeros(self._g.size[n]) for n in structure.order}
        self.noise_var_: dict[str, float] = dict(self._prior_var)
        self.n_updates_ = 0
        self._y_min = np.full(len(self._gauss), np.inf)
        self._y_max = np.full(len(self._gauss), -np.inf)

    # -- learning ------------------------------------------------------------------------

    def partial_fit(
        self,
        obs: ArrayLike,
        action: ArrayLike,
        reward: ArrayLike,
        next_obs: ArrayLike,
        terminated: ArrayLike,
    ) -> dict[str, FloatArray]:
        """Learn from one transition or a batch; return Δθ per node (paper §3.1, §4).

        Parameters
        ----------
        obs : (n, obs_dim) or (obs_dim,) array
        action : (n, act_dim) or (act_dim,) array
        reward : (n,) array or float
        next_obs : (n, obs_dim) or (obs_dim,) array
        terminated : (n,) bool array or bool
            True when the step ended the episode in failure (not at a time limit).

        Returns
        -------
        dict of str to (p_i,) array
            ``θ_new − θ_old`` for every node (the priorities need it, DOMAINS.md §6.2).

        Raises
        ------
        ValueError
            On a shape mismatch or a non-finite value (it would poison the statistics).
        """
        o, a, r, nxt, t = as_transitions(obs, action, reward, next_obs, terminated,
                                         self._n_obs, self._n_act)
        n = o.shape[0]
        observed = self._observed_values(o, a, nxt, r, t)
        delta = self._learn(observed, n)
        self.n_updates_ += n
        return delta

    def _observed_values(self, o: FloatArray, a: FloatArray, nxt: FloatArray,
                         r: FloatArray, t: FloatArray) -> list[Any]:
        values = self._g.inputs(o, a)
        st = self.structure
        for i, name in enumerate(st.next_state_nodes):
            values[self._g.var_slot[name]] = nxt[:, i]
        values[self._g.var_slot[REWARD]] = r
        values[self._g.var_slot[TERMINATED]] = t
        self._g.program.run(values, self._g.all_order)
        return values

    def _check_features(self, values: list[Any]) -> None:
        """A feature that is NaN/inf on a real transition would poison a node for good."""
        for name in self.structure.order:
            for feat, slot in zip(self.structure.node(name).feature_labels[1:],
                                  self._g.slots[name], strict=True):
                bad = ~np.isfinite(values[slot])
                if np.any(bad):
                    raise ValueError(
                        f"feature {feat!r} of node {name!r} is not finite for transition(s) "
                        f"{np.flatnonzero(np.broadcast_to(bad, (np.size(bad),))).tolist()}; "
                        "nothing was learned from this batch"
                    )

    def _learn(self, values: list[Any], n: int) -> dict[str, FloatArray]:
        rows = self._bank.rows_buffer(n)
        for i, name in enumerate(self._gauss):
            rows[i, :, 0] = 1.0
            for j, slot in enumerate(self._g.slots[name], start=1):
                rows[i, :, j] = values[slot]
            rows[i, :, -1] = values[self._g.var_slot[name]]
        phis = {name: self._g.fill(values, [name], n).T for name in self._bern}
        if not (np.all(np.isfinite(rows)) and all(np.all(np.isfinite(p)) for p in phis.values())):
            self._check_features(values)  # raises before anything is learned
        targets = rows[:, :, -1]
        np.minimum(self._y_min, targets.min(axis=1), out=self._y_min)
        np.maximum(self._y_max, targets.max(axis=1), out=self._y_max)
        delta: dict[str, FloatArray] = {}
        if self._gauss:
            d = self._bank.update(rows)
            for i, name in enumerate(self._gauss):
                p = self._g.size[name]
                delta[name] = d[i, :p]
                self.coef_[name] = self._bank.coef_[i, :p].copy()
        for name, phi in phis.items():
            delta[name] = self._logit[name].update(phi, values[self._g.var_slot[name]])
            self.coef_[name] = self._logit[name].coef_.copy()
        self._update_variances(self.n_updates_ + n)
        for name in self.structure.order:
            self._g.set_coef(name, self.coef_[name])
        return {name: delta[name] for name in self.structure.order}

    def _update_variances(self, n_seen: int) -> None:
        if not self.learn_variance:
            return
        rss = self._bank.rss_
        for i, name in enumerate(self._gauss):
            p = self._g.size[name]
            if n_seen <= p:
                continue  # no residual degrees of freedom yet: keep the prior
            spread = self._y_max[i] - self._y_min[i]
            floor = self.var_floor * spread**2
            var = max(float(rss[i]) / (n_seen - p), float(floor))
            self.noise_var_[name] = var if var > 0 else self._prior_var[name]

    @property
    def is_fitted(self) -> bool:
        """Whether the model has learned from at least one transition (else: the prior)."""
        return self.n_updates_ > 0

    # -- queries --------------------------------------------------------------------------

    def _propagate(self, o: FloatArray, a: FloatArray, rng: np.random.Generator | None,
                   want_features: bool = False, weights: list[FloatArray] | None = None,
                   ) -> tuple[list[Any], dict[str, FloatArray]]:
        """Evaluate the DAG level by level: means (``rng=None``) or ancestral samples."""
        n = o.shape[0]
        values = self._g.inputs(o, a)
        feats: dict[str, FloatArray] = {}
        for k, nodes in enumerate(self._g.levels):
            self._g.program.run(values, self._g.level_order[k])
            phi = self._g.fill(values, nodes, n)
            out = (self._g.weights if weights is None else weights)[k] @ phi
            for j, name in enumerate(nodes):
                if want_features:
                    feats[name] = phi[self._g.rows[name]].T
                kind_bern = name in self._logit
                if rng is None:
                    values[self._g.var_slot[name]] = expit(out[j]) if kind_bern else out[j]
                elif kind_bern:
                    values[self._g.var_slot[name]] = (rng.random(n) < expit(out[j])).astype(float)
                else:
                    sd = np.sqrt(self.noise_var_[name])
                    values[self._g.var_slot[name]] = out[j] + sd * rng.standard_normal(n)
        return values, feats

    def _collect(self, values: list[Any]) -> tuple[FloatArray, FloatArray, FloatArray]:
        st = self.structure
        nxt = np.stack([values[self._g.var_slot[m]] for m in st.next_state_nodes], axis=1)
        return nxt, values[self._g.var_slot[REWARD]], values[self._g.var_slot[TERMINATED]]

    def mean_next(self, obs: ArrayLike, action: ArrayLike) -> MeanNext:
        """The mean outcome of ``(s, a)``, propagated through the DAG (DESIGN.md).

        Children of a node see its mean (for ``terminated``: the probability), in
        topological order. Inputs as in :meth:`partial_fit`; one row broadcasts against many.

        Returns
        -------
        MeanNext
            ``next_obs (n, obs_dim)``, ``reward (n,)``, ``p_terminated (n,)``; without the
            leading axis for a single ``(obs_dim,)`` query.
        """
        o, a, single = as_batch(obs, action, self._n_obs, self._n_act)
        values, _ = self._propagate(o, a, None)
        nxt, r, p = self._collect(values)
        if single:
            return MeanNext(nxt[0], r[0], p[0])
        return MeanNext(nxt, r, p)

    def sample_next(self, obs: ArrayLike, action: ArrayLike,
                    rng: np.random.Generator | int | None) -> SampledNext:
        """Draw one outcome per ``(s, a)`` by ancestral sampling in topological order.

        Parameters
        ----------
        obs, action : arrays
            As in :meth:`mean_next`.
        rng : numpy.random.Generator or int or None
            Normalized with ``numpy.random.default_rng``.
        """
        gen = np.random.default_rng(rng)
        o, a, single = as_batch(obs, action, self._n_obs, self._n_act)
        values, _ = self._propagate(o, a, gen)
        nxt, r, t = self._collect(values)
        term = t.astype(bool)
        if single:
            return SampledNext(nxt[0], r[0], term[0])
        return SampledNext(nxt, r, term)

    def log_prob_nodes(
        self,
        next_obs: ArrayLike,
        obs: ArrayLike,
        action: ArrayLike,
        reward: ArrayLike | None = None,
        terminated: ArrayLike | None = None,
    ) -> dict[str, FloatArray]:
        """Per-node log-densities of observed outcomes, ``log p(y_i | parents_i)``.

        The next-state nodes always; ``reward`` and ``terminated`` when given. Parents take
        their observed values (the factorization of §3.1). A next-state node whose features
        use an outcome that is not given raises ``ValueError``.
        """
        o, a, single = as_batch(obs, action, self._n_obs, self._n_act)
        n = o.shape[0]
        nxt = np.asarray(next_obs, dtype=np.float64)
        nxt = np.broadcast_to(nxt.reshape(-1, self._n_obs), (n, self._n_obs))
        values = self._g.inputs(o, a)
        st = self.structure
        for i, name in enumerate(st.next_state_nodes):
            values[self._g.var_slot[name]] = nxt[:, i]
        given = set(st.next_state_nodes)
        for name, arr in ((REWARD, reward), (TERMINATED, terminated)):
            if arr is not None:
                values[self._g.var_slot[name]] = np.broadcast_to(
                    np.asarray(arr, dtype=np.float64), (n,))
                given.add(name)
        for name in given:
            missing = [p for p in st.node_parents(name) if p not in given]
            if missing:
                raise ValueError(f"log_prob of node {name!r} needs the outcome(s) {missing}")
        order = self._g.program.dependencies([s for m in given for s in self._g.slots[m]])
        self._g.program.run(values, order)
        out: dict[str, FloatArray] = {}
        for name in st.order:
            if name not in given:
                continue
            phi = self._g.fill(values, [name], n)
            z = self.coef_[name] @ phi
            y = values[self._g.var_slot[name]]
            if name in self._logit:
                out[name] = bernoulli_log_pmf(y, z)
            else:
                out[name] = gaussian_log_density(y, z, self.noise_var_[name])
            if single:
                out[name] = out[name][0]
        return out

    def log_prob(self, next_obs: ArrayLike, obs: ArrayLike, action: ArrayLike,
                 reward: ArrayLike | None = None,
                 terminated: ArrayLike | None = None) -> FloatArray:
        """``log p(s' | s, a)`` (plus the reward and termination terms when given), ``(n,)``.

        The sum of :meth:`log_prob_nodes`; the Metropolis–Hastings predecessor sampler's
        likelihood (paper §4).
        """
        parts = self.log_prob_nodes(next_obs, obs, action, reward, terminated)
        return np.asarray(sum(parts.values()), dtype=np.float64)

    def node_features(self, obs: ArrayLike, action: ArrayLike) -> dict[str, FloatArray]:
        """Every node's feature matrix φ_i(ψ) ``(n, p_i)`` at the mean outcome, in one pass.

        Node parents take their propagated means, as in :meth:`mean_next`; column 0 is the
        bias. The priorities' model term is ``Δμ_i = φ_i(ψ) · Δθ_i`` (DESIGN.md §4).
        """
        o, a, _ = as_batch(obs, action, self._n_obs, self._n_act)
        _, feats = self._propagate(o, a, None, want_features=True)
        return feats

    def mean_change(self, delta: Mapping[str, ArrayLike], obs: ArrayLike,
                    action: ArrayLike) -> MeanNext:
        """The change of the mean outcome caused by the coefficient change ``delta``.

        ``mean_next`` now minus ``mean_next`` with every θ_i replaced by ``θ_i − Δθ_i``
        (``delta`` as returned by :meth:`partial_fit`; missing nodes count as unchanged).
        For a node whose parents are all current-state or action variables this is
        ``Δμ_i = φ_i(ψ)·Δθ_i``; for a node that uses earlier next-step nodes it also
        carries their changes down the DAG (exactly, not only to first order) — the model
        term of the priorities (DESIGN.md "Prioritized sweeping").

        Returns
        -------
        MeanNext
            Differences: ``next_obs (n, obs_dim)``, ``reward (n,)``, ``p_terminated (n,)``.
        """
        unknown = set(delta) - set(self.coef_)
        if unknown:
            raise ValueError(f"delta names unknown node(s) {sorted(unknown)}")
        old = {}
        for name, theta in self.coef_.items():
            d = np.asarray(delta.get(name, 0.0), dtype=np.float64)
            if d.shape not in ((), theta.shape):
                raise ValueError(f"delta[{name!r}] must have shape {theta.shape}, got {d.shape}")
            old[name] = theta - d
        o, a, single = as_batch(obs, action, self._n_obs, self._n_act)
        now = self._collect(self._propagate(o, a, None)[0])
        before = self._collect(self._propagate(o, a, None, weights=self._g.block_weights(old))[0])
        diff = [x - y for x, y in zip(now, before, strict=True)]
        if single:
            return MeanNext(diff[0][0], diff[1][0], diff[2][0])
        return MeanNext(*diff)

    def features(self, node: str, obs: ArrayLike, action: ArrayLike,
                 parents_values: Mapping[str, ArrayLike] | None = None) -> FloatArray:
        """One node's feature matrix ``(n, p)`` (bias in column 0).

        Parameters
        ----------
        node : str
            The node.
        obs, action : arrays
            A batch of ``(s, a)``.
        parents_values : mapping of node name to (n,) array, optional
            Values of the node's node parents; by default their propagated means.
        """
        if node not in self._g.size:
            raise ValueError(f"unknown node {node!r}; nodes are {list(self.structure.order)}")
        o, a, _ = as_batch(obs, action, self._n_obs, self._n_act)
        n = o.shape[0]
        if parents_values is None:
            values, _ = self._propagate(o, a, None)
        else:
            values = self._g.inputs(o, a)
            for p in self.structure.node_parents(node):
                if p not in parents_values:
                    raise ValueError(f"parents_values lacks {p!r}, a parent of {node!r}")
                values[self._g.var_slot[p]] = np.broadcast_to(
                    np.asarray(parents_values[p], dtype=np.float64), (n,))
            self._g.program.run(values, self._g.program.dependencies(self._g.slots[node]))
        return self._g.fill(values, [node], n).T

    def feature_labels(self, node: str) -> tuple[str, ...]:
        """Names of ``coef_[node]``'s entries: ``("1", feature, ...)``."""
        return self.structure.node(node).feature_labels

    def __repr__(self) -> str:
        return (f"DPN({self.structure.name or 'structure'!s}, nodes={list(self.structure.order)}, "
                f"n_updates_={self.n_updates_})")


__all__ = ["DPN", "MeanNext", "SampledNext"]
