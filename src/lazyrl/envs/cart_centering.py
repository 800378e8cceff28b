"""Cart-centering (the double integrator) and its LQR reference (DOMAINS.md §1, §5, §8.2).

A unit-mass cart on a frictionless track is pushed by a bounded acceleration and must be
brought to rest at the origin. The paper's Figure 1 uses the small world
(:class:`CartCenteringSmallEnv`, CC-A) and Figure 3 the "second", coarser problem
(:class:`CartCenteringEnv`, CC-B). The dynamics are the exact zero-order-hold
discretisation, so the next position is linear in {x, v, a} and the next velocity in
{v, a} — the paper's DPN features (§1.5).

The pure functions :func:`transition`, :func:`reward`, :func:`terminal` and
:func:`zoh_matrices` hold the true dynamics for tests and for the DPN structure;
:class:`CartCenteringLQR` is Figure 1's "optimal policy" line.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import scipy.linalg
from numpy.typing import ArrayLike, NDArray

from lazyrl._validation import check_choice, check_discount, check_positive, check_real
from lazyrl.agents.reference import ReferenceAgent
from lazyrl.envs._base import LazyEnv
from lazyrl.envs._control import discrete_lqr, unwrapped_env  # discrete_lqr: also public here
from lazyrl.types import FloatArray

# -- the dynamics as pure functions -------------------------------------------------


def zoh_matrices(dt: float) -> tuple[FloatArray, FloatArray]:
    """Exact zero-order-hold discretisation of the double integrator (DOMAINS.md §1.2).

    The continuous system ``ẋ = v, v̇ = a`` is discretised through the matrix exponential
    of the augmented matrix ``[[A, B], [0, 0]]·Δt``.

    Parameters
    ----------
    dt : float
        Control interval Δt [s], positive.

    Returns
    -------
    A_d : (2, 2) array
        ``[[1, Δt], [0, 1]]``.
    B_d : (2, 1) array
        ``[[Δt²/2], [Δt]]``.
    """
    dt = check_positive(dt, "dt")
    augmented = np.zeros((3, 3))
    augmented[0, 1] = 1.0  # dx/dt = v
    augmented[1, 2] = 1.0  # dv/dt = a
    expm = scipy.linalg.expm(augmented * dt)
    return expm[:2, :2].copy(), expm[:2, 2:].copy()


def transition(state: ArrayLike, action: ArrayLike, dt: float) -> FloatArray:
    """One zero-order-hold step ``x' = x + Δt·v + ½Δt²·a``, ``v' = v + Δt·a`` (§8.2).

    Parameters
    ----------
    state : (..., 2) array_like
        ``(x, v)`` per item.
    action : (..., 1) array_like
        The acceleration ``a`` held over the step (not clipped here).
    dt : float
        Control interval Δt [s].

    Returns
    -------
    next_state : (..., 2) float64 array
    """
    s = np.asarray(state, dtype=np.float64)
    a = np.asarray(action, dtype=np.float64)[..., 0]
    x, v = s[..., 0], s[..., 1]
    return np.stack((x + dt * v + 0.5 * dt * dt * a, v + dt * a), axis=-1)


def in_world(state: ArrayLike, bounds: ArrayLike) -> NDArray[np.bool_]:
    """``inWorld = 1[|x| ≤ x_max and |v| ≤ v_max]``, bounds inclusive (DOMAINS.md §1.2).

    Parameters
    ----------
    state : (..., 2) array_like
    bounds : (2,) array_like
        ``(p_max, v_max)``.

    Returns
    -------
    (...) bool array
    """
    s = np.asarray(state, dtype=np.float64)
    return np.all(np.abs(s) <= np.asarray(bounds, dtype=np.float64), axis=-1)


def terminal(next_state: ArrayLike, bounds: ArrayLike) -> NDArray[np.bool_]:
    """True where the successor has left the world (the only failure, §8.2).

    Parameters
    ----------
    next_state : (..., 2) array_like
    bounds : (2,) array_like
        ``(p_max, v_max)``.

    Returns
    -------
    (...) bool array
    """
    return ~in_world(next_state, bounds)


def reward(
    state: ArrayLike,
    action: ArrayLike,
    next_state: ArrayLike,
    bounds: ArrayLike,
    dt: float,
    penalty: float,
) -> FloatArray:
    """Running cost on the state before the step plus an additive exit penalty (§8.0, §8.2).

    .. math:: r = -(x^2 + a^2)\\,\\Delta t - c\\,(1 - \\mathrm{inWorld}(s'))

    The Δt factor makes the sum of rewards the cost integral of Santamaria's LQ problem.

    Parameters
    ----------
    state : (..., 2) array_like
    action : (..., 1) array_like
    next_state : (..., 2) array_like
    bounds : (2,) array_like
        ``(p_max, v_max)``.
    dt : float
    penalty : float
        The exit penalty ``c`` (50 by default in the envs).

    Returns
    -------
    (...) float64 array
    """
    x = np.asarray(state, dtype=np.float64)[..., 0]
    a = np.asarray(action, dtype=np.float64)[..., 0]
    exited = terminal(next_state, bounds)
    return -(x * x + a * a) * dt - penalty * exited.astype(np.float64)


# -- the environments ---------------------------------------------------------------


class CartCenteringEnv(LazyEnv):
    """Cart-centering, the paper's "second" problem of Figure 3 (CC-B).

    ## Description

    The double integrator of Santamaria, Sutton & Ram (1998) as used by Forbes & Andre,
    "Practical reinforcement learning in continuous domains", §5 (Figure 3): a unit-mass
    cart on a frictionless track, pushed by a bounded acceleration, must be brought to rest
    at the origin without leaving the world. This variant has the larger world and the
    coarser time scale (DOMAINS.md §1.4, §8.2); :class:`CartCenteringSmallEnv` is Figure 1's.

    ## Observation Space

    | Num | Observation   | Min   | Max   | Unit |
    |-----|---------------|-------|-------|------|
    | 0   | position x    | -6.25 | 6.25  | m    |
    | 1   | velocity v    | -5.0  | 5.0   | m/s  |

    (defaults; the box is twice the world's reach in one step, ``p_max + Δt·v_max +
    ½Δt²·a_max`` and ``v_max + Δt·a_max``, so the state that leaves the world is a valid
    observation). The world itself is ``|x| ≤ p_max = 2``, ``|v| ≤ v_max = 2``; it is the
    env's ``scale_bounds``.

    ## Action Space

    ``Box(-a_max, a_max, (1,), float32)``: the acceleration a [m/s²] (= force, unit mass),
    held over the step. Finite actions outside the box are clipped; NaN/inf raise
    ``ValueError``.

    ## Transition Dynamics

    Exact zero-order hold over Δt = 0.5 s:
    ``x' = x + Δt·v + ½Δt²·a``, ``v' = v + Δt·a`` (:func:`transition`).

    ## Reward

    ``r = −(x² + a²)·Δt − 50·(1 − inWorld')`` with ``inWorld' = 1[|x'| ≤ p_max and
    |v'| ≤ v_max]`` (bounds inclusive): the running cost on the state and action *before*
    the step plus an additive exit penalty (DOMAINS.md §8.0, :func:`reward`).

    ## Starting State

    ``x₀ ~ U[−1.5, 1.5]``, ``v₀ = 0``; ``reset(options={"state": (x0, v0)})`` sets it
    (it must lie in the world).

    ## Episode End

    * Termination: the cart leaves the world (event ``out_of_world``, the only failure).
    * Truncation: 40 steps (20 s), from ``register(max_episode_steps=40)``; the env never
      truncates itself.

    ## Arguments

    Every constant is a constructor argument: ``dt``, ``p_max``, ``v_max``, ``a_max``,
    ``exit_penalty``, ``start_p_max`` (half-width of the uniform start), ``render_mode``
    (``None`` or ``"rgb_array"``).

    >>> import gymnasium as gym
    >>> import lazyrl
    >>> env = gym.make("lazyrl/CartCentering-v0")
    >>> env
    <TimeLimit<OrderEnforcing<PassiveEnvChecker<CartCenteringEnv<lazyrl/CartCentering-v0>>>>>
    >>> obs, info = env.reset(seed=1, options={"state": (1.0, 0.0)})
    >>> obs, info
    (array([1., 0.], dtype=float32), {'out_of_world': False})
    >>> env.step([-1.0])[:3]
    (array([ 0.875, -0.5  ], dtype=float32), -1.0, False)

    ## Version History

    * v0: initial version (DOMAINS.md §8.2).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 2}  # noqa: RUF012

    state_names = ("x", "v")
    action_names = ("a",)
    events = ("out_of_world",)
    failure_events = ("out_of_world",)

    def __init__(
        self,
        dt: float = 0.5,
        p_max: float = 2.0,
        v_max: float = 2.0,
        a_max: float = 1.0,
        exit_penalty: float = 50.0,
        start_p_max: float = 1.5,
        render_mode: str | None = None,
    ) -> None:
        self.dt = check_positive(dt, "dt")  # control interval Δt [s]
        self.p_max = check_positive(p_max, "p_max")  # world: |x| ≤ p_max [m]
        self.v_max = check_positive(v_max, "v_max")  # world: |v| ≤ v_max [m/s]
        self.a_max = check_positive(a_max, "a_max")  # action box: |a| ≤ a_max [m/s²]
        # added once when the cart leaves [reward]
        self.exit_penalty = check_positive(exit_penalty, "exit_penalty", allow_zero=True)
        # x₀ ~ U[−start_p_max, start_p_max] [m]
        self.start_p_max = check_real(start_p_max, "start_p_max", low=0.0, high=self.p_max)
        modes = (None, *self.metadata["render_modes"])
        self.render_mode = check_choice(render_mode, "render_mode", modes)

        self.bounds: FloatArray = np.array([self.p_max, self.v_max])
        reach = np.array(
            [
                self.p_max + self.dt * self.v_max + 0.5 * self.dt**2 * self.a_max,
                self.v_max + self.dt * self.a_max,
            ]
        )
        obs_high = (2.0 * reach).astype(np.float32)
        self.observation_space = gym.spaces.Box(-obs_high, obs_high, dtype=np.float32)
        self.action_space = gym.spaces.Box(
            -np.float32(self.a_max), np.float32(self.a_max), shape=(1,), dtype=np.float32
        )
        self._scale_bounds = (-self.bounds.copy(), self.bounds.copy())
        self.state: FloatArray | None = None

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start an episode at ``options["state"]`` or at ``(U[−start_p_max, start_p_max], 0)``."""
        super().reset(seed=seed)
        start = self._start_state_option(options)
        if start is None:
            start = np.array([self.np_random.uniform(-self.start_p_max, self.start_p_max), 0.0])
        elif not bool(in_world(start, self.bounds)):
            raise ValueError(
                f"options['state'] {start.tolist()} lies outside the world "
                f"|x| ≤ {self.p_max}, |v| ≤ {self.v_max}"
            )
        self.state = start
        self._running = True
        return self.state.astype(np.float32), self._events_info(out_of_world=False)

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Apply the (clipped) acceleration for Δt; see the class docstring."""
        self._check_running()
        assert self.state is not None  # set by every reset, which _check_running requires
        a = self._clip_action(action)
        next_state = transition(self.state, a, self.dt)
        r = float(reward(self.state, a, next_state, self.bounds, self.dt, self.exit_penalty))
        out = bool(terminal(next_state, self.bounds))
        self.state = next_state
        self._running = not out
        return next_state.astype(np.float32), r, out, False, self._events_info(out_of_world=out)

    def render(self) -> np.ndarray | None:
        """An ``(80, 320, 3)`` uint8 frame: track, world limits (red), goal (green), cart."""
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; pass render_mode='rgb_array'")
            return None
        height, width = 80, 320
        frame = np.full((height, width, 3), 255, dtype=np.uint8)
        extent = float(self.observation_space.high[0])

        def column(x: float) -> int:
            return int(np.clip((x / extent + 1.0) * 0.5 * (width - 1), 0, width - 1))

        frame[55:57, :] = (120, 120, 120)  # track
        for limit in (-self.p_max, self.p_max):
            frame[35:65, max(column(limit) - 1, 0) : column(limit) + 1] = (200, 30, 30)
        frame[40:60, column(0.0)] = (30, 160, 30)
        if self.state is not None:
            c = column(float(self.state[0]))
            frame[38:55, max(c - 10, 0) : c + 10] = (40, 70, 200)
        return frame


class CartCenteringSmallEnv(CartCenteringEnv):
    """Cart-centering in the small world with the small time step: Figure 1's domain (CC-A).

    ## Description

    Forbes & Andre, "Practical reinforcement learning in continuous domains", §5, Figure 1
    (Q-learning with NN, KR and LWR against an LQR "optimal policy"); the double integrator
    of Santamaria, Sutton & Ram (1998) with Santamaria's bounds (DOMAINS.md §1.3, §8.2). The
    same physics as :class:`CartCenteringEnv`, with other constants.

    ## Observation Space

    | Num | Observation   | Min   | Max   | Unit |
    |-----|---------------|-------|-------|------|
    | 0   | position x    | -2.44 | 2.44  | m    |
    | 1   | velocity v    | -2.4  | 2.4   | m/s  |

    (twice the world's one-step reach); the world ``|x| ≤ 1``, ``|v| ≤ 1`` is
    ``scale_bounds``.

    ## Action Space

    ``Box(-1, 1, (1,), float32)``: the acceleration a [m/s²]; clipped when finite and
    outside, ``ValueError`` when NaN/inf.

    ## Transition Dynamics

    Exact zero-order hold over Δt = 0.2 s (Santamaria's ``DELTA_T = 0.05`` ×
    ``NUM_ITS_PER_STEP = 4``): ``x' = x + Δt·v + ½Δt²·a``, ``v' = v + Δt·a``.

    ## Reward

    ``r = −(x² + a²)·Δt − 50·(1 − inWorld')``, bounds inclusive (§8.0, §8.2).

    ## Starting State

    ``x₀ ~ U[−1, 1]``, ``v₀ = 0``; Figure 1's schedule (±1, ±0.5, ±0.25, ±0.125) is set
    through ``reset(options={"state": (x0, 0.0)})``.

    ## Episode End

    * Termination: leaving the world (``out_of_world``).
    * Truncation: 50 steps (10 s), from ``register(max_episode_steps=50)``.

    ## Arguments

    As :class:`CartCenteringEnv` (``dt``, ``p_max``, ``v_max``, ``a_max``,
    ``exit_penalty``, ``start_p_max``, ``render_mode``), with the defaults above. The
    Δt = 0.05 ablation of §8.2 is
    ``gym.make("lazyrl/CartCenteringSmall-v0", dt=0.05, max_episode_steps=200)``.

    >>> import gymnasium as gym
    >>> import lazyrl
    >>> env = gym.make("lazyrl/CartCenteringSmall-v0")
    >>> obs, info = env.reset(seed=3, options={"state": (-0.5, 0.0)})
    >>> obs
    array([-0.5,  0. ], dtype=float32)
    >>> env.unwrapped.dt, env.unwrapped.p_max
    (0.2, 1.0)

    ## Version History

    * v0: initial version (DOMAINS.md §8.2).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 5}  # noqa: RUF012

    def __init__(
        self,
        dt: float = 0.2,
        p_max: float = 1.0,
        v_max: float = 1.0,
        a_max: float = 1.0,
        exit_penalty: float = 50.0,
        start_p_max: float = 1.0,
        render_mode: str | None = None,
    ) -> None:
        super().__init__(dt, p_max, v_max, a_max, exit_penalty, start_p_max, render_mode)


# -- the reference controller -------------------------------------------------------


class CartCenteringLQR(ReferenceAgent):
    """The LQR "optimal policy" of Figure 1: ``a = clip(−K·(x, v), −a_max, a_max)``.

    The gain solves the discrete Riccati equation of the exact ZOH model (DOMAINS.md §5)
    with ``Q = diag(1, 0)`` and ``R = 1``. The env's reward is this quadratic cost times
    Δt (§8.2); a common factor on Q and R leaves K unchanged, so only the cost-to-go
    scales: the undiscounted return from ``(x₀, v₀)`` without clipping is
    ``−Δt·sᵀ P s``, e.g. ``−1.5177·x₀²`` on CC-A.

    Parameters
    ----------
    env : gymnasium.Env
        A cart-centering env, possibly wrapped (its constants are read from
        ``env.unwrapped``).
    seed : int or None
        Unused by the policy (deterministic); kept for the common agent interface.
    gamma : float
        Discount in (0, 1]; 1 (the default) is the reference line of §8.4.

    Attributes
    ----------
    K_ : (1, 2) array
        The gain on ``(x, v)``.
    P_ : (2, 2) array
        The Riccati solution (cost-to-go of ``Q = diag(1, 0)``, ``R = 1``).
    """

    def __init__(self, env: gym.Env, seed: int | None = None, gamma: float = 1.0) -> None:
        super().__init__(env, seed)
        base = unwrapped_env(env, CartCenteringEnv, "CartCenteringLQR", "cart-centering env")
        self.gamma = check_discount(gamma)
        self.dt = base.dt
        A, B = zoh_matrices(base.dt)
        self.K_, self.P_ = discrete_lqr(A, B, np.diag([1.0, 0.0]), np.eye(1), self.gamma)

    def predicted_return(self, obs: ArrayLike) -> float:
        """``−Δt·sᵀPs``: the infinite-horizon return of the unclipped policy from ``obs``
        (exact for γ = 1 when the action never clips and the cart stays in the world)."""
        s = self._check_obs(obs)
        return float(-self.dt * s @ self.P_ @ s)

    def _policy(self, obs: FloatArray, deterministic: bool) -> FloatArray:
        return np.clip(-self.K_ @ obs, self.action_low, self.action_high)
