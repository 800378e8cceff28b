"""``nn-q``: the neural-network SARSA baseline of the paper's Figure 1 (paper §2).

A one-hidden-layer tanh network ``Q_w(s, a)`` over ψ = (s, a) scaled to [−1, 1], learned by
the semi-gradient SARSA rule of paper §2, ``w ← w + α δ ∇_w Q_w(s, a)`` with
``δ = r + γ (1 − terminated) Q_w(s', a') − Q_w(s, a)`` (``docs/design.md §3.9``). The greedy
action comes from the same action search as the instance-based agents
(:func:`lazyrl.action_search.greedy_actions`), given the network's analytic ∂Q/∂a.

The network math is pure functions over a batch of inputs; :class:`NeuralQFunction` holds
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

from typing import Any, ClassVar, NamedTuple

import gymnasium as gym
import numpy as np

from lazyrl.action_search import candidate_grid, greedy_actions
from lazyrl.agents.sarsa import SarsaAgent
from lazyrl.agents.settings import ExplorationConfig, NetworkConfig, resolve
from lazyrl.types import FloatArray

__all__ = ["MLPParams", "NetworkStep", "NeuralQ", "NeuralQFunction", "mlp_forward",
           "mlp_init", "mlp_input_grad", "mlp_param_grad", "mlp_value_and_input_grad"]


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

    The arguments are :func:`mlp_forward`'s.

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
    """``Q(x)`` (n,) and its gradient with respect to the input, ``W_1ᵀ (w_2 ⊙ (1 − h²))``
    (n, n_inputs), from one forward pass (arguments as :func:`mlp_forward`)."""
    q, h = mlp_forward(params, x)
    return q, (params.w2 * (1.0 - h * h)) @ params.w1


def mlp_input_grad(params: MLPParams, x: FloatArray) -> FloatArray:
    """Gradient of ``Q(x)`` with respect to its input, shape (n, n_inputs)."""
    return mlp_value_and_input_grad(params, x)[1]


def scale_to_unit(values: FloatArray, low: FloatArray, high: FloatArray) -> FloatArray:
    """Map each coordinate of ``values`` (shape (n, d)) from ``[low, high]`` to [−1, 1]."""
    return 2.0 * (values - low) / (high - low) - 1.0


class NeuralQFunction:
    """The network Q-function of ``nn-q`` as a :class:`~lazyrl.agents.sarsa.QLearner`.

    Parameters
    ----------
    obs_low, obs_high, act_low, act_high : ndarray
        The boxes ψ = (s, a) is mapped to [−1, 1] from.
    config : NetworkConfig
        The network's settings (:class:`~lazyrl.agents.settings.NetworkConfig`).
    rng : numpy.random.Generator
        Draws the initial weights.

    Attributes
    ----------
    params_ : MLPParams
        The weights.
    """

    def __init__(self, obs_low: FloatArray, obs_high: FloatArray, act_low: FloatArray,
                 act_high: FloatArray, config: NetworkConfig, rng: np.random.Generator) -> None:
        self.config = config
        self.obs_dim = int(obs_low.size)
        self.action_low, self.action_high = act_low, act_high
        self._in_low = np.concatenate([obs_low, act_low])
        self._in_high = np.concatenate([obs_high, act_high])
        self._grid = candidate_grid(act_low, act_high, config.n_grid)
        self.params_ = mlp_init(self._in_low.size, config.n_hidden, config.init_scale,
                                config.q0, rng)

    def _inputs(self, obs: FloatArray, actions: FloatArray) -> FloatArray:
        psi = np.concatenate([np.atleast_2d(obs), np.atleast_2d(actions)], axis=1)
        return scale_to_unit(psi, self._in_low, self._in_high)

    def q_values(self, obs: FloatArray, actions: FloatArray) -> FloatArray:
        """``Q(s, a)`` for a batch: obs (m, obs_dim), actions (m, act_dim) → (m,)."""
        return mlp_forward(self.params_, self._inputs(obs, actions))[0]

    def q_value(self, obs: FloatArray, action: FloatArray) -> float:
        """``Q(s, a)`` of one observation and action."""
        return float(self.q_values(obs, action)[0])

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
        """``argmax_a Q(s, a)`` over the action box by the shared search (a grid of
        ``n_grid`` candidates, then ``grad_steps`` gradient steps on the analytic ∂Q/∂a),
        and its value."""
        actions, values = greedy_actions(
            self.q_values, np.atleast_2d(obs), self.action_low, self.action_high,
            n_grid=self.config.n_grid, grad_steps=self.config.grad_steps,
            value_and_grad_fn=self.q_value_and_action_grad, grid=self._grid)
        return actions[0], float(values[0])

    def td_update(self, obs: FloatArray, action: FloatArray, target: float) -> NetworkStep:
        """``w ← w + α δ ∇_w Q(s, a)`` with ``δ = target − Q(s, a)`` (paper §2)."""
        x = self._inputs(obs, action)
        delta = target - float(mlp_forward(self.params_, x)[0][0])
        grad = mlp_param_grad(self.params_, x)
        step = self.config.learning_rate * delta
        self.params_ = MLPParams(*(p + step * g[0]
                                   for p, g in zip(self.params_, grad, strict=True)))
        return NetworkStep(delta)

    def weight_norm(self) -> float:
        """The Euclidean norm of all the weights."""
        return float(np.sqrt(sum(float(np.sum(p * p)) for p in self.params_)))

    def trial_record(self, counts: dict[str, Any]) -> dict[str, Any]:
        """The agent's counts with the weights' norm (no instances to count)."""
        return {"updates": counts["updates"], "weight_norm": self.weight_norm(),
                "mean_abs_td": counts["mean_abs_td"],
                "exploration_sigma": counts["exploration_sigma"]}


class NetworkStep(NamedTuple):
    """What :meth:`NeuralQFunction.td_update` reports."""

    td_error: float
    inserted: bool = False


class NeuralQ(SarsaAgent):
    """SARSA with a one-hidden-layer tanh network Q-function (paper §2, Figure 1).

    Parameters
    ----------
    env : gymnasium.Env
        Any env with one-dimensional Box observation and (finite) action spaces.
    seed : int or None
        Seeds the weight initialisation, the exploration noise and the first ``reset``.
    network : NetworkConfig, mapping or None
        The network's settings (:class:`~lazyrl.agents.settings.NetworkConfig`).
    exploration, gamma, obs_bounds
        As :class:`~lazyrl.agents.sarsa.SarsaAgent` (0.99 for ``gamma``; ``obs_bounds`` is
        the box the state part of the input is mapped to [−1, 1] from).
    **settings
        Flat names of the settings (``learning_rate=0.001``; :mod:`lazyrl.agents.settings`).

    Notes
    -----
    Observations are clipped into :func:`~lazyrl.agents.exploration.observation_box`
    before they reach the network (``predict([1e308, 1e308])`` on CC-A overflowed to
    ``inf`` in the input scaling and returned −1; it now returns the action at the corner
    of the observation space). A learning run never sees the difference: its observations
    lie in the observation space. How the learning rate was chosen:
    ``docs/results/README.md`` ("nn-q").
    """

    agent_name = "nn-q"
    COMPONENTS: ClassVar[tuple[str, ...]] = ("network", "exploration")
    """The settings components it takes (:mod:`lazyrl.agents.settings`)."""
    TOP: ClassVar[tuple[str, ...]] = ("gamma", "obs_bounds")
    """Its own keywords."""

    def __init__(self, env: gym.Env, seed: int | None = None, *,
                 network: NetworkConfig | dict[str, Any] | None = None,
                 exploration: ExplorationConfig | dict[str, Any] | None = None,
                 gamma: float = 0.99, obs_bounds: Any = None, **settings: Any) -> None:
        configs = resolve({"network": network, "exploration": exploration}, settings)
        super().__init__(env, seed, exploration=configs["exploration"], gamma=gamma,
                         obs_bounds=obs_bounds)
        self.network = NeuralQFunction(self.obs_low, self.obs_high, self.action_low,
                                       self.action_high, configs["network"], self.rng)
        self.learner = self.network

    @property
    def params_(self) -> MLPParams:
        """The network's weights."""
        return self.network.params_

    def q_values(self, obs: FloatArray, actions: FloatArray) -> FloatArray:
        """``Q(s, a)`` for a batch (:meth:`NeuralQFunction.q_values`)."""
        return self.network.q_values(obs, actions)
