"""``kr-q`` and ``lwr-q``: model-free SARSA over the instance-based Q-function (§2).

Every real transition ``(s, a, r, s', a')`` gives the SARSA target
``r + γ (1 − terminated) Q̂(s', a')`` (a' is the action the agent is about to take, chosen
by the exploration policy); the stored neighbours of ``(s, a)`` move toward it,
``Q_i ← Q_i + α δ ∂Q̂(s, a)/∂Q_i``, and the example is stored when the memory could not
already predict it (§2, DOMAINS.md §6.1). Both smoothers of the paper are offered: kernel
regression (``kr-q``, the one the paper uses after §2) and locally weighted regression
(``lwr-q``, "slightly closer to optimal" in Figure 1). The memory itself is
:class:`lazyrl.memory.InstanceQ`; this module only runs the SARSA loop around it.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np

from lazyrl._validation import (
    check_choice,
    check_real,
    check_seed,
)
from lazyrl.action_search import DEFAULT_GRAD_STEPS
from lazyrl.agents.exploration import (
    DEFAULT_DECAY,
    DEFAULT_MIN_SCALE,
    DEFAULT_SCALE,
    GaussianExploration,
    observation_box,
    resolve_obs_bounds,
)
from lazyrl.agents.sarsa import SarsaAgent
from lazyrl.memory import InstanceQ, UpdateResult
from lazyrl.types import FloatArray

SMOOTHERS = ("kr", "lwr")
"""The two instance-based smoothers of §2."""


LWR_RIDGE = 1.0
"""Default relative ridge of LWR's slopes for the learning agents (measured, see
:class:`InstanceSarsa`; the memory's own default stays DESIGN.md's 10⁻³)."""

class InstanceSarsa(SarsaAgent):
    """SARSA with an instance-based Q-function (§2; DOMAINS.md §6.1, §8.9).

    Parameters
    ----------
    env : gymnasium.Env
        Any env with one-dimensional Box observation and finite Box action spaces.
    seed : int or None
        Seeds the exploration noise, the memory's random stream and the first ``reset``.
    smoother : {"kr", "lwr"}
        Kernel regression or locally weighted regression.
    gamma : float, default 0.99
        Discount factor (DOMAINS.md §8.4).
    kernel, tau, k, radius, alpha, epsilon, min_distance, q0, ridge, max_instances, \
n_grid, grad_steps, prior_weight, n_extra
        Passed to :class:`~lazyrl.memory.InstanceQ` unchanged. The defaults are those of
        DOMAINS.md §8.9 (Gaussian kernel, τ = 0.1, k = 20 within 3τ, α = 0.8, ε = 0.02,
        insertion also when no neighbour within 0.5τ, Q₀ = 0, a grid of 21 actions refined by
        3 gradient-ascent steps; no prior pseudo-neighbour; the actions of the 5 nearest
        state-neighbours join the greedy candidates) except LWR's relative ridge, 1.0 instead
        of 10⁻³ (``ridge`` is unused by KR): on CC-A with the Figure 1 schedule (100 trials,
        4 seeds) ridge 10⁻³ left 48 of 100 trials failing and greedy returns from (±1, 0) of
        −18 on average, because the nearly unregularised local slopes extrapolate Q̂ above
        every stored value at the world's edge and the greedy search picks those actions;
        ridge 0.3–1.0 gave 13–17 failures and −2.6 to −3.7 (LQR −1.52, zero action −10).
    obs_bounds : None or (low, high)
        Observation box used to scale ψ into the unit box; default
        :func:`~lazyrl.memory.scaling.scale_bounds_for` (a lazyrl env's ``scale_bounds``,
        else finite observation-space bounds).
    exploration_scale, exploration_decay, exploration_min_scale : float
        Gaussian exploration noise, a fraction of the action range decayed per trial
        (:class:`~lazyrl.agents.exploration.GaussianExploration`; 0.1 and 0.99 by default).

    Attributes
    ----------
    memory : InstanceQ
        The instance store.
    n_updates_, n_inserts_ : int
        SARSA updates and insertions over the agent's life.

    Notes
    -----
    ``predict(obs)`` is the greedy action of the memory; ``predict(obs, deterministic=False)``
    adds the exploration noise (clipped into the box). Observations are clipped into
    :func:`~lazyrl.agents.exploration.observation_box` (the observation space, at most
    1000 widths of ``obs_bounds`` beyond them) before the memory or the model sees them.
    """

    def __init__(
        self,
        env: gym.Env,
        seed: int | None = None,
        *,
        smoother: str = "kr",
        gamma: float = 0.99,
        kernel: str = "gaussian",
        tau: float = 0.1,
        k: int = 20,
        radius: float = 3.0,
        alpha: float = 0.8,
        epsilon: float = 0.02,
        min_distance: float = 0.5,
        q0: float = 0.0,
        ridge: float = LWR_RIDGE,
        max_instances: int | None = None,
        n_grid: int = 21,
        grad_steps: int = DEFAULT_GRAD_STEPS,
        prior_weight: float = 0.0,
        n_extra: int = 5,
        obs_bounds: Any = None,
        exploration_scale: float = DEFAULT_SCALE,
        exploration_decay: float = DEFAULT_DECAY,
        exploration_min_scale: float = DEFAULT_MIN_SCALE,
    ) -> None:
        super().__init__(env, check_seed(seed))
        self.smoother = check_choice(smoother, "smoother", SMOOTHERS)
        self.gamma = check_real(gamma, "gamma", low=0.0, high=1.0)
        self.exploration = GaussianExploration(
            self.action_low,
            self.action_high,
            scale=exploration_scale,
            decay=exploration_decay,
            min_scale=exploration_min_scale,
        )
        self.obs_low, self.obs_high = resolve_obs_bounds(env, obs_bounds, self.obs_dim)
        self._obs_box = observation_box(self.observation_space, self.obs_low, self.obs_high)
        memory_rng = np.random.default_rng(self._spare_stream.spawn(1)[0])
        self.memory = InstanceQ(
            self.obs_low,
            self.obs_high,
            self.action_low,
            self.action_high,
            smoother=smoother,
            kernel=kernel,
            tau=tau,
            k=k,
            radius=radius,
            alpha=alpha,
            epsilon=epsilon,
            min_distance=min_distance,
            q0=q0,
            ridge=ridge,
            max_instances=max_instances,
            n_grid=n_grid,
            grad_steps=grad_steps,
            prior_weight=prior_weight,
            n_extra=n_extra,
            rng=memory_rng,
        )
        self.n_updates_ = 0
        self.n_inserts_ = 0
        self._reset_trial_counters()

    def _reset_trial_counters(self) -> None:
        self._trial_updates = 0
        self._trial_inserts = 0
        self._trial_abs_td = 0.0
        self._trial_sigma = float(np.mean(self.exploration.sigma))

    # -- the SARSA step ---------------------------------------------------------

    def sarsa_target(
        self,
        reward: float,
        next_obs: FloatArray,
        terminated: bool,
        next_action: FloatArray | None,
    ) -> float:
        """``r + γ (1 − terminated) Q̂(s', a')`` (§2); a terminal step does not bootstrap."""
        if terminated or next_action is None:
            return float(reward)
        q_next = self.memory.predict(next_obs, next_action)[0]
        return float(reward) + self.gamma * float(q_next)

    def update(
        self,
        obs: FloatArray,
        action: FloatArray,
        reward: float,
        next_obs: FloatArray,
        terminated: bool,
        next_action: FloatArray | None,
    ) -> UpdateResult:
        """One SARSA backup of §2 on the memory.

        The target :meth:`sarsa_target` is computed on the memory as it is *before* the
        update; then :meth:`InstanceQ.update <lazyrl.memory.InstanceQ.update>` moves the
        neighbours of ``(s, a)`` by ``α δ g_i`` and stores the example if it is novel.

        Returns
        -------
        UpdateResult
            The memory's record (prediction, TD error, changed ids and their ΔQ, insertion).

        Raises
        ------
        TypeError, ValueError
            For a bad transition (:meth:`check_transition`: a NaN or infinite reward, an
            observation of the wrong shape, ...), before anything changes.
        """
        return self._update(*self.check_transition(
            obs, action, reward, next_obs, terminated, next_action))

    def _update(
        self,
        obs: FloatArray,
        action: FloatArray,
        reward: float,
        next_obs: FloatArray,
        terminated: bool,
        next_action: FloatArray | None,
    ) -> UpdateResult:
        target = self.sarsa_target(reward, next_obs, terminated, next_action)
        result = self.memory.update(obs, action, target)
        self.n_updates_ += 1
        self._trial_updates += 1
        if result.inserted:
            self.n_inserts_ += 1
            self._trial_inserts += 1
        self._trial_abs_td += abs(float(result.td_error))
        return result

    def greedy_action(self, obs: FloatArray) -> tuple[FloatArray, Any]:
        """The memory's greedy action at ``obs`` and its value."""
        action, value = self.memory.greedy_action(obs)
        return action, value

    # -- BaseAgent hooks --------------------------------------------------------

    def _begin_trial(self, obs: FloatArray) -> None:
        self._reset_trial_counters()

    def _trial_stats(self) -> dict[str, Any]:
        mean_td = self._trial_abs_td / self._trial_updates if self._trial_updates else 0.0
        return {
            "instances": int(self.memory.n_instances),
            "updates": self._trial_updates,
            "inserts": self._trial_inserts,
            "mean_abs_td": mean_td,
            "exploration_sigma": self._trial_sigma,
        }


def _fixed_smoother_factory(smoother: str) -> Callable[..., InstanceSarsa]:
    """A factory for :func:`~lazyrl.agents.make_agent` with the smoother fixed; its
    signature is InstanceSarsa's without ``smoother`` (make_agent checks names by it)."""

    def factory(env: gym.Env, seed: int | None = None, **params: Any) -> InstanceSarsa:
        if "smoother" in params:
            raise ValueError(
                f"the {smoother}-q agent fixes smoother={smoother!r}; use the other agent name "
                "(kr-q / lwr-q) for the other smoother"
            )
        return InstanceSarsa(env, seed, smoother=smoother, **params)

    signature = inspect.signature(InstanceSarsa)
    factory.__signature__ = signature.replace(  # type: ignore[attr-defined]
        parameters=[p for p in signature.parameters.values() if p.name != "smoother"],
        return_annotation=InstanceSarsa,
    )
    factory.__name__ = factory.__qualname__ = f"make_{smoother}_q"
    factory.__doc__ = (
        f"Build :class:`InstanceSarsa` with ``smoother={smoother!r}`` (``{smoother}-q``)."
    )
    return factory


make_kr_q = _fixed_smoother_factory("kr")
"""``kr-q``: :class:`InstanceSarsa` with kernel regression (§2)."""
make_lwr_q = _fixed_smoother_factory("lwr")
"""``lwr-q``: :class:`InstanceSarsa` with locally weighted regression (§2)."""
