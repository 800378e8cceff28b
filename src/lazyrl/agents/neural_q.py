"""``nn-q``: the neural-network SARSA baseline of the paper's Figure 1 (§2).

A one-hidden-layer tanh network ``Q_w(s, a)`` over ψ = (s, a) scaled to [−1, 1], learned by
the semi-gradient SARSA rule of §2, ``w ← w + α δ ∇_w Q_w(s, a)`` with
``δ = r + γ (1 − terminated) Q_w(s', a') − Q_w(s, a)`` (DOMAINS.md §6.1, §8.14). The greedy
action comes from the same action search as the instance-based agents
(:func:`lazyrl.action_search.greedy_actions`), given the network's analytic ∂Q/∂a.

The network math is pure functions over a batch of inputs (STYLE.md 2–3); the agent holds
the weights and calls them.

Measured behaviour (CC-A, γ = 0.99): the network learns to keep the cart in the world but
not to centre it — greedy returns from (±1, 0) of about −11 to −17 after 80 trials at ±1,
against −10 for the zero action and −1.52 for the LQR. The cause, measured by supervised
fits of the exact discounted Q of the LQR policy: on LQR-plus-noise trajectories the 20
units fit Q to an RMS error of 0.003 (and give an LQR-optimal greedy policy) once the 0.4 %
of exit samples are left out, but only to 0.19–0.29 with them (greedy policies then fail).
The −50 exit drop next to the ±1 starts is about 250 times the 0.2 spread of Q over the
actions at (1, 0), and one small network cannot fit both. Learning rates (also per layer,
which is the same as output scaling), initialisation, a grid-only action search and error
clipping were tried; none beat the zero action. This is the baseline the paper's §2
argues against; the instance-based agents (``kr-q``, ``lwr-q``) keep each region's values
apart.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import gymnasium as gym
import numpy as np

from lazyrl._validation import (
    check_int,
    check_positive,
    check_real,
    check_seed,
)
from lazyrl.action_search import DEFAULT_GRAD_STEPS, candidate_grid, greedy_actions
from lazyrl.agents.exploration import (
    DEFAULT_DECAY,
    DEFAULT_MIN_SCALE,
    DEFAULT_SCALE,
    GaussianExploration,
    observation_box,
    resolve_obs_bounds,
)
from lazyrl.agents.sarsa import SarsaAgent
from lazyrl.types import FloatArray


class MLPParams(NamedTuple):
    """Weights of ``Q(x) = w2 · tanh(W1 x + b1) + b2``.

    Attributes
    ----------
    w1 : (n_hidden, n_inputs) array
    b1 : (n_hidden,) array
    w2 : (n_hidden,) array
    b2 : () array
    """

    w1: FloatArray
    b1: FloatArray
    w2: FloatArray
    b2: FloatArray


def mlp_init(
    n_inputs: int, n_hidden: int, init_scale: float, q0: float, rng: np.random.Generator
) -> MLPParams:
    """Random initial weights (LeCun-style: standard deviation ``init_scale / √fan_in``).

    The hidden biases are drawn like the weights, the output bias is ``q0`` so the initial
    network predicts about ``q0`` everywhere, as the empty instance memory does.
    """
    w1 = rng.normal(0.0, init_scale / np.sqrt(n_inputs), size=(n_hidden, n_inputs))
    b1 = rng.normal(0.0, init_scale / np.sqrt(n_inputs), size=n_hidden)
    w2 = rng.normal(0.0, init_scale / np.sqrt(n_hidden), size=n_hidden)
    return MLPParams(w1, b1, w2, np.asarray(float(q0)))


def mlp_forward(params: MLPParams, x: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Network output and hidden activations.

    .. math:: h = \\tanh(W_1 x + b_1), \\qquad Q(x) = w_2^\\top h + b_2

    Parameters
    ----------
    params : MLPParams
    x : ndarray, shape (n, n_inputs)

    Returns
    -------
    q : ndarray, shape (n,)
    h : ndarray, shape (n, n_hidden)
    """
    h = np.tanh(x @ params.w1.T + params.b1)
    return h @ params.w2 + params.b2, h


def mlp_param_grad(params: MLPParams, x: FloatArray) -> MLPParams:
    """Gradient of ``Q(x)`` with respect to every weight, one per input row.

    .. math:: \\partial Q/\\partial w_2 = h, \\quad \\partial Q/\\partial b_2 = 1, \\quad
              \\partial Q/\\partial b_1 = w_2 \\odot (1 - h^2), \\quad
              \\partial Q/\\partial W_1 = (w_2 \\odot (1 - h^2))\\, x^\\top

    Parameters
    ----------
    params : MLPParams
    x : ndarray, shape (n, n_inputs)

    Returns
    -------
    MLPParams
        Fields with a leading batch axis: w1 (n, n_hidden, n_inputs), b1 (n, n_hidden),
        w2 (n, n_hidden), b2 (n,).

    Notes
    -----
    The ∇_w F of the paper's §2 update rule.
    """
    _, h = mlp_forward(params, x)
    back = params.w2 * (1.0 - h * h)
    return MLPParams(back[:, :, None] * x[:, None, :], back, h, np.ones(x.shape[0]))


def mlp_value_and_input_grad(params: MLPParams, x: FloatArray) -> tuple[FloatArray, FloatArray]:
    """``Q(x)`` and its gradient with respect to the input, ``W_1ᵀ (w_2 ⊙ (1 − h²))``,
    from one forward pass.

    Parameters
    ----------
    params : MLPParams
    x : ndarray, shape (n, n_inputs)

    Returns
    -------
    q : ndarray, shape (n,)
    grad : ndarray, shape (n, n_inputs)
    """
    q, h = mlp_forward(params, x)
    return q, (params.w2 * (1.0 - h * h)) @ params.w1


def mlp_input_grad(params: MLPParams, x: FloatArray) -> FloatArray:
    """Gradient of ``Q(x)`` with respect to its input, shape (n, n_inputs)."""
    return mlp_value_and_input_grad(params, x)[1]


def scale_to_unit(values: FloatArray, low: FloatArray, high: FloatArray) -> FloatArray:
    """Map each coordinate of ``values`` (shape (n, d)) from ``[low, high]`` to [−1, 1]."""
    return 2.0 * (values - low) / (high - low) - 1.0


class NeuralQ(SarsaAgent):
    """SARSA with a one-hidden-layer tanh network Q-function (§2; DOMAINS.md §8.14).

    Parameters
    ----------
    env : gymnasium.Env
        Any env with one-dimensional Box observation and (finite) action spaces.
    seed : int or None
        Seeds the weight initialisation, the exploration noise and the first ``reset``.
    gamma : float, default 0.99
        Discount factor (DOMAINS.md §8.4).
    learning_rate : float, default 0.002
        α of the semi-gradient step ``w ← w + α δ ∇_w Q``. Chosen on CC-A with the Figure 1
        schedule (100 trials, 2–3 seeds, α ∈ {0.0005, …, 0.2}): α ≥ 0.005 diverged or left
        almost every trial failing; 0.001–0.002 failed least (30–40 of 100 trials). No α
        tried made the greedy policy beat the zero action there (see the module notes).
    n_hidden : int, default 20
        Hidden tanh units (DOMAINS.md §6.1).
    init_scale : float, default 1.0
        Initial weight standard deviation times √fan-in.
    q0 : float, default 0.0
        Initial output bias (the network's initial prediction, ≈ the instance prior Q₀).
    obs_bounds : None or (low, high)
        Observation box mapped to [−1, 1]; default :func:`scale_bounds_for(env)
        <lazyrl.memory.scaling.scale_bounds_for>`.
    exploration_scale, exploration_decay, exploration_min_scale : float
        Gaussian exploration noise (:class:`~lazyrl.agents.exploration.GaussianExploration`).
    n_grid : int, default 21
        Grid candidates per action dimension in the greedy-action search.
    grad_steps : int, default 3
        Projected gradient-ascent steps refining the best candidate.

    Notes
    -----
    Observations are clipped into :func:`~lazyrl.agents.exploration.observation_box`
    before they reach the network (``predict([1e308, 1e308])`` on CC-A overflowed to
    ``inf`` in the input scaling and returned −1; it now returns the action at the corner
    of the observation space). A learning run never sees the difference: its observations
    lie in the observation space.
    """

    def __init__(
        self,
        env: gym.Env,
        seed: int | None = None,
        *,
        gamma: float = 0.99,
        learning_rate: float = 0.002,
        n_hidden: int = 20,
        init_scale: float = 1.0,
        q0: float = 0.0,
        obs_bounds: Any = None,
        exploration_scale: float = DEFAULT_SCALE,
        exploration_decay: float = DEFAULT_DECAY,
        exploration_min_scale: float = DEFAULT_MIN_SCALE,
        n_grid: int = 21,
        grad_steps: int = DEFAULT_GRAD_STEPS,
    ) -> None:
        super().__init__(env, check_seed(seed))
        self.gamma = check_real(gamma, "gamma", low=0.0, high=1.0)
        self.learning_rate = check_positive(learning_rate, "learning_rate")
        self.n_hidden = check_int(n_hidden, "n_hidden", low=1)
        self.init_scale = check_positive(init_scale, "init_scale", allow_zero=True)
        self.q0 = check_real(q0, "q0")
        self.n_grid = check_int(n_grid, "n_grid", low=2)
        self.grad_steps = check_int(grad_steps, "grad_steps", low=0)
        self.exploration = GaussianExploration(
            self.action_low,
            self.action_high,
            scale=exploration_scale,
            decay=exploration_decay,
            min_scale=exploration_min_scale,
        )
        self.obs_low, self.obs_high = resolve_obs_bounds(env, obs_bounds, self.obs_dim)
        self._obs_box = observation_box(self.observation_space, self.obs_low, self.obs_high)
        self._in_low = np.concatenate([self.obs_low, self.action_low])
        self._in_high = np.concatenate([self.obs_high, self.action_high])
        self._grid = candidate_grid(self.action_low, self.action_high, self.n_grid)
        self.params_ = mlp_init(
            self.obs_dim + self.act_dim, self.n_hidden, self.init_scale, self.q0, self.rng
        )
        self.n_updates_ = 0
        self._trial_updates = 0
        self._trial_abs_td = 0.0
        self._trial_sigma = float(np.mean(self.exploration.sigma))

    # -- the Q-function ---------------------------------------------------------

    def _inputs(self, obs: FloatArray, actions: FloatArray) -> FloatArray:
        psi = np.concatenate([np.atleast_2d(obs), np.atleast_2d(actions)], axis=1)
        return scale_to_unit(psi, self._in_low, self._in_high)

    def q_values(self, obs: FloatArray, actions: FloatArray) -> FloatArray:
        """``Q(s, a)`` for a batch: obs (m, obs_dim), actions (m, act_dim) → (m,)."""
        return mlp_forward(self.params_, self._inputs(obs, actions))[0]

    def q_value_and_action_grad(
        self, obs: FloatArray, actions: FloatArray
    ) -> tuple[FloatArray, FloatArray]:
        """``Q(s, a)`` (m,) and ``∂Q/∂a`` (m, act_dim) for a batch, from one forward pass
        (the chain rule through the [−1, 1] scaling gives the factor 2 / range)."""
        q, grad_x = mlp_value_and_input_grad(self.params_, self._inputs(obs, actions))
        return q, grad_x[:, self.obs_dim :] * (2.0 / (self.action_high - self.action_low))

    def q_action_grad(self, obs: FloatArray, actions: FloatArray) -> FloatArray:
        """``∂Q/∂a`` for a batch, shape (m, act_dim)."""
        return self.q_value_and_action_grad(obs, actions)[1]

    def greedy_action(self, obs: FloatArray) -> tuple[FloatArray, float]:
        """``argmax_a Q(s, a)`` over the action box by the shared search (grid of
        ``n_grid`` candidates, then ``grad_steps`` gradient steps on the analytic ∂Q/∂a),
        and its value."""
        actions, values = greedy_actions(
            self.q_values,
            np.atleast_2d(obs),
            self.action_low,
            self.action_high,
            n_grid=self.n_grid,
            grad_steps=self.grad_steps,
            value_and_grad_fn=self.q_value_and_action_grad,
            grid=self._grid,
        )
        return actions[0], float(values[0])

    # -- BaseAgent hooks --------------------------------------------------------

    def update(
        self,
        obs: FloatArray,
        action: FloatArray,
        reward: float,
        next_obs: FloatArray,
        terminated: bool,
        next_action: FloatArray | None,
    ) -> float:
        """Apply ``w ← w + α δ ∇_w Q(s, a)`` and return the TD error δ.

        ``δ = r + γ (1 − terminated) Q(s', a') − Q(s, a)``; a terminal step (or
        ``next_action is None``) does not bootstrap.

        Raises
        ------
        TypeError, ValueError
            For a bad transition (:meth:`check_transition`: a NaN or infinite reward, an
            observation of the wrong shape, ...), before any weight changes. A NaN reward
            used to turn all the weights into NaN.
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
    ) -> float:
        x = self._inputs(obs, action)
        q_sa = float(mlp_forward(self.params_, x)[0][0])
        bootstrap = 0.0
        if not terminated and next_action is not None:
            bootstrap = float(self.q_values(next_obs, next_action)[0])
        delta = float(reward) + self.gamma * bootstrap - q_sa
        grad = mlp_param_grad(self.params_, x)
        step = self.learning_rate * delta
        pairs = zip(self.params_, grad, strict=True)
        self.params_ = MLPParams(*(p + step * g[0] for p, g in pairs))
        self.n_updates_ += 1
        self._trial_updates += 1
        self._trial_abs_td += abs(delta)
        return delta

    def _begin_trial(self, obs: FloatArray) -> None:
        self._trial_updates = 0
        self._trial_abs_td = 0.0
        self._trial_sigma = float(np.mean(self.exploration.sigma))

    def _trial_stats(self) -> dict[str, Any]:
        norm = float(np.sqrt(sum(float(np.sum(p * p)) for p in self.params_)))
        mean_td = self._trial_abs_td / self._trial_updates if self._trial_updates else 0.0
        return {
            "updates": self._trial_updates,
            "weight_norm": norm,
            "mean_abs_td": mean_td,
            "exploration_sigma": self._trial_sigma,
        }
