"""The DPN's online learning: one estimator per node, fed transition by transition (paper
§3.1, §4; docs/design.md §4.3–§4.5).

:class:`NodeFits` holds what :class:`~lazyrl.model.dpn.DPN` learns, one conditional
distribution per node of a :class:`~lazyrl.model.structure.Structure`:

* Gaussian nodes ``Y_i ~ N(θ_iᵀ φ_i, σ_i²)`` by ridge least squares (λ = 10⁻⁶ relative
  to each feature's mean square, docs/design.md §4.3), σ_i² the running residual variance
  with a floor of 10⁻⁸·range² (``range`` the spread of the node's targets seen so far), or
  fixed (``learn_variance=False``, the paper's choice);
* the Bernoulli node ``terminated ~ Bernoulli(sigmoid(θᵀφ))`` by online Laplace logistic
  regression with an L2 prior (:mod:`lazyrl.model.estimators` says why).

Every ``φ_i`` starts with a bias; the features of a batch are evaluated by the structure's
:class:`~lazyrl.model.graph.CompiledGraph`.

Before any data: the prior
    A model that has seen nothing predicts with its prior — all coefficients zero
    (the ridge solution of an empty data set), so every Gaussian mean is 0,
    ``p_terminated = 0.5``, and variances equal ``noise_var``. This is defined rather than
    an error because the model-based agent queries the model from its first step;
    ``is_fitted`` (``n_updates_ > 0``) tells callers whether to trust it.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from lazyrl._validation import check_bool, check_positive
from lazyrl.model.estimators import GaussianBank, LogisticNode
from lazyrl.model.graph import CompiledGraph, as_transitions
from lazyrl.model.one_step import OneStep
from lazyrl.model.structure import REWARD, TERMINATED, Structure
from lazyrl.types import FloatArray


class NodeFits:
    """The learned side of a DPN: its nodes' estimators and :meth:`partial_fit`.

    :class:`~lazyrl.model.dpn.DPN` adds the queries; its docstring describes the
    parameters and the attributes.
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
        self._one: OneStep | None = None

    def __getstate__(self) -> dict[str, Any]:
        """The state without the one-transition buffers (:mod:`lazyrl.model.one_step`),
        which are rebuilt, checked, from the rest on first use."""
        return {k: v for k, v in self.__dict__.items() if k != "_one"}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._one = None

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
            ``θ_new − θ_old`` for every node (the priorities need it, docs/design.md §4.3).

        Raises
        ------
        ValueError
            On a shape mismatch or a non-finite value (it would poison the statistics).
        """
        if self._one is None:
            self._one = OneStep(self)
        fast = self._one.fit(self, obs, action, reward, next_obs, terminated)
        if fast is not None:
            return fast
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
