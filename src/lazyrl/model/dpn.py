"""The dynamic probabilistic network model of the world (paper §3.1; docs/design.md
§4).

``DPN(structure)`` learns one conditional distribution per node of a
:class:`~lazyrl.model.structure.Structure` online (:mod:`lazyrl.model.fitting` says how,
and what it predicts before any data) and answers queries about outcomes: means, samples,
log-densities, feature matrices and the change of the mean a coefficient change causes.

Queries are batched over a leading axis and propagate through the DAG level by level (a
node's level is one more than its deepest node parent): each level's features are
evaluated by one shared instruction list and multiplied by one block coefficient matrix.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.special import expit

from lazyrl.model.estimators import bernoulli_log_pmf, gaussian_log_density
from lazyrl.model.fitting import NodeFits
from lazyrl.model.graph import as_batch
from lazyrl.model.structure import REWARD, TERMINATED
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


class DPN(NodeFits):
    """A dynamic probabilistic network with online-learned linear nodes (paper §3.1).

    Parameters
    ----------
    structure : Structure
        The nodes and their features (expert knowledge, e.g. from
        :func:`lazyrl.envs.structure_for`).
    ridge : float
        λ of the Gaussian nodes' ``A = λ·diag(s²) + Σφφᵀ``, ``s_j²`` the mean square of
        feature j (so λ is unit-free; docs/design.md §4.3, :mod:`lazyrl.model.estimators`).
    learn_variance : bool
        Learn each Gaussian node's variance as its residual variance (default), or keep
        ``noise_var`` fixed (the paper's constant variance).
    noise_var : float or mapping of node name to float
        The fixed variances, and the prior variances while a node has no more transitions
        than coefficients.
    var_floor : float
        The learned variance is at least ``var_floor · range²`` (docs/design.md §4.4).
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

    # -- queries --------------------------------------------------------------------------

    def _propagate(self, o: FloatArray, a: FloatArray, rng: np.random.Generator | None,
                   want_features: bool = False, weights: list[FloatArray] | None = None,
                   ) -> tuple[FloatArray, dict[str, FloatArray]]:
        """Evaluate the DAG level by level: means (``rng=None``) or ancestral samples.

        Returns the value store ``(slots, n)`` of :mod:`lazyrl.model.interpreter` (row
        ``var_slot[name]`` holds each variable) and, with ``want_features``, each node's
        feature matrix. Each level is one compiled run of its features, one gather of its
        stacked rows and one matrix product (docs/design.md §4.6).
        """
        g = self._g
        n = o.shape[0]
        vals = g.compiled.new_store(n)
        feats: dict[str, FloatArray] = {}
        for k, nodes in enumerate(g.levels):
            if k == 0:
                g.compiled.run(g.level_codes[0], vals, o, a)
            else:
                g.compiled.resume(g.level_codes[k], vals)
            phi = vals[g.level_gather[k]]
            out = (g.weights if weights is None else weights)[k] @ phi
            for j, name in enumerate(nodes):
                if want_features:
                    feats[name] = phi[g.rows[name]].T
                kind_bern = name in self._logit
                if rng is None:
                    vals[g.var_slot[name]] = expit(out[j]) if kind_bern else out[j]
                elif kind_bern:
                    vals[g.var_slot[name]] = (rng.random(n) < expit(out[j])).astype(float)
                else:
                    sd = np.sqrt(self.noise_var_[name])
                    vals[g.var_slot[name]] = out[j] + sd * rng.standard_normal(n)
        return vals, feats

    def _collect(self, values: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """``(next_obs (n, obs_dim), reward (n,), p_terminated (n,))`` from a value store;
        ``next_obs`` C-contiguous, as ``numpy.stack`` of its columns gave it."""
        g = self._g
        nxt = np.ascontiguousarray(values[g.next_rows].T)
        return nxt, values[g.var_slot[REWARD]], values[g.var_slot[TERMINATED]]

    def mean_next(self, obs: ArrayLike, action: ArrayLike) -> MeanNext:
        """The mean outcome of ``(s, a)``, propagated through the DAG (docs/design.md §4.6).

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
        their observed values (the factorization of paper §3.1). A next-state node whose features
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
        bias. The priorities' model term is ``Δμ_i = φ_i(ψ) · Δθ_i`` (docs/design.md §6.4).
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
        term of the priorities (docs/design.md §4.6, §6.4).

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
            store, _ = self._propagate(o, a, None)
            return store[self._g.gather([node])].T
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
