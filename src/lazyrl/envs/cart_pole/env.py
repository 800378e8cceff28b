"""The cart-pole environment with a continuous force (docs/domains.md §3).

Gymnasium's ``CartPole`` physics (:mod:`lazyrl.envs.cart_pole.dynamics`) with a bounded
continuous force instead of Gymnasium's two fixed pushes.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from numpy.typing import ArrayLike

import lazyrl.envs.cart_pole.dynamics as dyn
from lazyrl._validation import check_choice, check_positive
from lazyrl.envs._base import LazyEnv
from lazyrl.types import FloatArray


class ContinuousCartPoleEnv(LazyEnv):
    """Cart-pole balancing with a continuous force (CP).

    ## Description

    The cart-pole domain of Forbes & Andre, "Practical reinforcement learning in
    continuous domains", §5 ("keep the pole vertical, with zero velocities"), built on
    Gymnasium's ``CartPole`` physics (Barto, Sutton & Anderson 1983; frictionless, hence the
    correct equations per Florian 2007) with a continuous force (docs/domains.md §3.1, §3.2).

    ## Observation Space

    | Num | Observation          | Min    | Max   | Unit  |
    |-----|----------------------|--------|-------|-------|
    | 0   | cart position x      | -3.4   | 3.4   | m     |
    | 1   | cart velocity ẋ      | -50    | 50    | m/s   |
    | 2   | pole angle θ         | -1.209 | 1.209 | rad   |
    | 3   | pole angular vel. θ̇  | -50    | 50    | rad/s |

    (defaults: the velocity limits are generous caps far above anything reachable while
    the pole is up; x and θ are the failure thresholds plus one step at those caps, so the
    failing state is a valid observation). ``scale_bounds`` is the world
    ``|x| ≤ 2.4``, ``|θ| ≤ 12°`` with the typical velocity ranges ``|ẋ| ≤ 3``, ``|θ̇| ≤ 3.5``.

    ## Action Space

    ``Box(-10, 10, (1,), float32)``: the horizontal force F [N] on the cart (positive
    pushes towards +x). Finite actions outside are clipped; NaN/inf raise ``ValueError``.

    ## Transition Dynamics

    Gymnasium's equations (:func:`~.dynamics.transition`), with ``M = m_c + m_p``:
    ``T = (F + m_p l θ̇² sin θ)/M``,
    ``θ̈ = (g sin θ − cos θ·T) / (l (4/3 − m_p cos²θ / M))``,
    ``ẍ = T − m_p l θ̈ cos θ / M``; explicit Euler ``x += τẋ, ẋ += τẍ, θ += τθ̇,
    θ̇ += τθ̈`` with τ = 0.02 s; g = 9.8, m_c = 1, m_p = 0.1, l = 0.5 (half length).

    ## Reward

    ``r = −(θ² + 0.1·θ̇² + 0.01·ẋ² + 0.01·x² + 0.001·(F/10)²) − 100·failure'``: the running
    cost on the state and force *before* the step plus an additive failure penalty
    (docs/domains.md §1.4, §3.3; :func:`~.dynamics.reward`).

    ## Starting State

    Every coordinate ~ U(−0.05, 0.05); ``reset(options={"state": (x, ẋ, θ, θ̇)})`` sets it
    (it must lie in ``scale_bounds``).

    ## Episode End

    * Termination: ``|x| > 2.4`` (event ``out_of_world``) or ``|θ| > 12°`` (event
      ``pole_down``), both failures. ``info["balance_steps"]`` / ``info["balance_time"]``
      count the steps / seconds survived so far (comparable with Gymnasium's +1 per step).
    * Truncation: 500 steps (10 s), from ``register(max_episode_steps=500)``.

    ## Arguments

    ``gravity``, ``masscart``, ``masspole``, ``length``, ``force_max``, ``tau``,
    ``x_threshold``, ``theta_threshold``, ``failure_penalty``, ``cost_weights`` (on x², ẋ²,
    θ², θ̇², (F/F_max)²), ``start_noise`` and ``render_mode`` (``None`` or ``"rgb_array"``).

    >>> import gymnasium as gym
    >>> import lazyrl
    >>> env = gym.make("lazyrl/CartPole-v0")
    >>> env
    <TimeLimit<OrderEnforcing<PassiveEnvChecker<ContinuousCartPoleEnv<lazyrl/CartPole-v0>>>>>
    >>> obs, info = env.reset(seed=0, options={"state": (0.0, 0.0, 0.1, 0.0)})
    >>> obs, info["pole_down"], info["balance_steps"]
    (array([0. , 0. , 0.1, 0. ], dtype=float32), False, 0)

    ## Version History

    * v0: initial version (docs/domains.md §3).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 50}  # noqa: RUF012

    state_names = ("x", "x_dot", "theta", "theta_dot")
    action_names = ("F",)
    events = ("out_of_world", "pole_down")
    failure_events = ("out_of_world", "pole_down")

    # Generous caps on the observed velocities: with |F| ≤ 10 N the cart accelerates at
    # < 15 m/s² and must stay within ±2.4 m, the pole within ±12°, so neither velocity gets
    # near these while an episode runs. Constant and bang-bang forces from anywhere in the
    # start box reached at most |ẋ| = 7.5 m/s, |θ̇| = 5.2 rad/s, |x| = 2.51 m, |θ| = 0.30 rad
    # on the failing step (tests/envs/test_cart_pole.py drives such forces to check it).
    VELOCITY_CAPS = (50.0, 50.0)  # |ẋ| [m/s], |θ̇| [rad/s] of the observation box

    def __init__(
        self,
        gravity: float = dyn.GRAVITY,
        masscart: float = dyn.MASSCART,
        masspole: float = dyn.MASSPOLE,
        length: float = dyn.LENGTH,
        force_max: float = dyn.FORCE_MAX,
        tau: float = dyn.TAU,
        x_threshold: float = dyn.X_THRESHOLD,
        theta_threshold: float = dyn.THETA_THRESHOLD,
        failure_penalty: float = 100.0,
        cost_weights: ArrayLike = dyn.COST_WEIGHTS,
        start_noise: float = 0.05,
        render_mode: str | None = None,
    ) -> None:
        self.gravity = check_positive(gravity, "gravity")  # g [m/s²]
        self.masscart = check_positive(masscart, "masscart")  # m_c [kg]
        self.masspole = check_positive(masspole, "masspole")  # m_p [kg]
        self.length = check_positive(length, "length")  # l [m], half the pole length
        self.force_max = check_positive(force_max, "force_max")  # |F| ≤ force_max [N]
        self.tau = check_positive(tau, "tau")  # Euler step = decision step [s]
        self.x_threshold = check_positive(x_threshold, "x_threshold")  # |x| > this fails [m]
        self.theta_threshold = check_positive(theta_threshold, "theta_threshold")  # [rad]
        # added on the failing step
        self.failure_penalty = check_positive(failure_penalty, "failure_penalty", allow_zero=True)
        weights = np.asarray(cost_weights, dtype=np.float64)
        if weights.shape != (5,) or not np.all(np.isfinite(weights)) or np.any(weights < 0):
            raise ValueError(f"cost_weights must be 5 finite values ≥ 0, got {cost_weights!r}")
        self.cost_weights: FloatArray = weights  # on x², ẋ², θ², θ̇², (F/force_max)²
        # every coordinate ~ U(±start_noise) at reset
        self.start_noise = check_positive(start_noise, "start_noise", allow_zero=True)
        modes = (None, *self.metadata["render_modes"])
        self.render_mode = check_choice(render_mode, "render_mode", modes)

        vx_cap, omega_cap = self.VELOCITY_CAPS
        obs_high = np.array(
            [
                self.x_threshold + self.tau * vx_cap,
                vx_cap,
                self.theta_threshold + self.tau * omega_cap,
                omega_cap,
            ],
            dtype=np.float32,
        )
        self.observation_space = gym.spaces.Box(-obs_high, obs_high, dtype=np.float32)
        self.action_space = gym.spaces.Box(
            -np.float32(self.force_max), np.float32(self.force_max), shape=(1,), dtype=np.float32
        )
        # Typical velocities, used only to scale ψ into the unit box: under uniform random
        # forces from the default start (20 000 episodes) the 99th percentiles were
        # |ẋ| ≈ 1.1 m/s and |θ̇| ≈ 1.6 rad/s and the maxima 2.9 and 2.8; ±3 and ±3.5 cover
        # them with a margin (a balancing controller stays far inside).
        scale = np.array([self.x_threshold, 3.0, self.theta_threshold, 3.5])
        self._scale_bounds = (-scale, scale.copy())
        self.state: FloatArray | None = None
        self.balance_steps = 0

    @property
    def dt(self) -> float:
        """The decision step [s] (= ``tau``, one Euler step per decision)."""
        return self.tau

    def physics(self) -> dict[str, float]:
        """The keyword arguments of :func:`~.dynamics.transition` for this env (the keys of
        :data:`~.dynamics.PHYSICS`, each an attribute), which :func:`~.dynamics.linearize`
        takes as one mapping."""
        return {name: getattr(self, name) for name in dyn.PHYSICS}

    def reward_args(self) -> dict[str, Any]:
        """The keyword arguments of :func:`~.dynamics.reward` for this env, as
        :meth:`physics` gives :func:`~.dynamics.transition`'s."""
        return {
            "weights": self.cost_weights,
            "force_max": self.force_max,
            "x_threshold": self.x_threshold,
            "theta_threshold": self.theta_threshold,
            "penalty": self.failure_penalty,
        }

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start at ``options["state"]`` or with every coordinate ~ U(±start_noise)."""
        start = self._begin_reset(seed, options)
        if start is None:
            start = self.np_random.uniform(-self.start_noise, self.start_noise, size=4)
        else:
            low, high = self._scale_bounds
            if np.any(start < low) or np.any(start > high):
                raise ValueError(
                    f"options['state'] {start.tolist()} lies outside the start box "
                    f"(scale_bounds) ±{high.tolist()}"
                )
        self.state = np.asarray(start, dtype=np.float64)
        self._running = True
        self.balance_steps = 0
        return self.state.astype(np.float32), self._info(False, False)

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Apply the (clipped) force for one Euler step; see the class docstring."""
        force = self._begin_step(action)
        assert self.state is not None  # set by every reset, which _begin_step requires
        next_state = dyn.transition(self.state, force, **self.physics())
        r = float(dyn.reward(self.state, force, next_state, **self.reward_args()))
        out = bool(abs(next_state[0]) > self.x_threshold)
        down = bool(abs(next_state[2]) > self.theta_threshold)
        self.state = next_state
        terminated = out or down
        self._running = not terminated
        if not terminated:
            self.balance_steps += 1
        info = self._info(out, down)
        return next_state.astype(np.float32), r, terminated, False, info

    def _info(self, out: bool, down: bool) -> dict[str, Any]:
        info: dict[str, Any] = self._events_info(out_of_world=out, pole_down=down)
        info["balance_steps"] = self.balance_steps
        info["balance_time"] = self.balance_steps * self.tau
        return info

    def render(self) -> np.ndarray | None:
        """A ``(120, 360, 3)`` uint8 frame: track, limits (red), cart (blue), pole (brown)."""
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; pass render_mode='rgb_array'")
            return None
        height, width = 120, 360
        frame = np.full((height, width, 3), 255, dtype=np.uint8)
        extent = 1.25 * self.x_threshold
        pixels_per_m = 0.5 * (width - 1) / extent
        track_row = 95
        frame[track_row : track_row + 2, :] = (120, 120, 120)
        for limit in (-self.x_threshold, self.x_threshold):
            c = round((limit + extent) * pixels_per_m)
            frame[70:110, max(c - 1, 0) : c + 1] = (200, 30, 30)
        if self.state is not None:
            x, theta = float(self.state[0]), float(self.state[2])
            c = int(np.clip(round((x + extent) * pixels_per_m), 0, width - 1))
            frame[track_row - 12 : track_row, max(c - 14, 0) : c + 14] = (40, 70, 200)
            pole = 2.0 * self.length * pixels_per_m
            t = np.linspace(0.0, 1.0, 200)
            cols = np.clip(np.round(c + t * pole * np.sin(theta)), 0, width - 1).astype(int)
            rows = np.clip(np.round(track_row - 12 - t * pole * np.cos(theta)), 0, height - 1)
            rows_i = rows.astype(int)
            for dc in (-1, 0, 1):
                frame[rows_i, np.clip(cols + dc, 0, width - 1)] = (150, 90, 40)
        return frame
