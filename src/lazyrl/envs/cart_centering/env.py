"""The cart-centering environments: Figure 1's small world and Figure 3's (docs/domains.md
§2).

A unit-mass cart on a frictionless track is pushed by a bounded acceleration and must be
brought to rest at the origin. The paper's Figure 1 uses the small world
(:class:`CartCenteringSmallEnv`, CC-A) and Figure 3 the "second", coarser problem
(:class:`CartCenteringEnv`, CC-B); the dynamics are in
:mod:`lazyrl.envs.cart_centering.dynamics`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np

from lazyrl._validation import check_choice, check_positive, check_real
from lazyrl.envs._base import LazyEnv
from lazyrl.envs.cart_centering.dynamics import in_world, reward, terminal, transition
from lazyrl.types import FloatArray


@dataclass(eq=False, repr=False)  # an env compares by identity and keeps Gymnasium's repr
class CartCenteringEnv(LazyEnv):
    """Cart-centering, the paper's "second" problem of Figure 3 (CC-B).

    ## Description

    The double integrator of Santamaria, Sutton & Ram (1998) as used by Forbes & Andre,
    "Practical reinforcement learning in continuous domains", §5 (Figure 3): a unit-mass
    cart on a frictionless track, pushed by a bounded acceleration, must be brought to rest
    at the origin without leaving the world. This variant has the larger world and the
    coarser time scale (docs/domains.md §2.5); :class:`CartCenteringSmallEnv` is Figure 1's.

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
    the step plus an additive exit penalty (docs/domains.md §1.4, §2.3; :func:`reward`).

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

    * v0: initial version (docs/domains.md §2).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 2}  # noqa: RUF012

    state_names = ("x", "v")
    action_names = ("a",)
    events = ("out_of_world",)
    failure_events = ("out_of_world",)

    # The constructor's arguments, in order, with CC-B's values (docs/domains.md §2.5): a
    # dataclass's fields, so that CartCenteringSmallEnv restates only the ones it changes.
    dt: float = 0.5  # control interval Δt [s]
    p_max: float = 2.0  # world: |x| ≤ p_max [m]
    v_max: float = 2.0  # world: |v| ≤ v_max [m/s]
    a_max: float = 1.0  # action box: |a| ≤ a_max [m/s²]
    exit_penalty: float = 50.0  # added once when the cart leaves [reward]
    start_p_max: float = 1.5  # x₀ ~ U[−start_p_max, start_p_max] [m]
    render_mode: str | None = None

    def __post_init__(self) -> None:
        """Check the arguments and build the spaces (the dataclass's ``__init__`` set them)."""
        self.dt = check_positive(self.dt, "dt")
        self.p_max = check_positive(self.p_max, "p_max")
        self.v_max = check_positive(self.v_max, "v_max")
        self.a_max = check_positive(self.a_max, "a_max")
        self.exit_penalty = check_positive(self.exit_penalty, "exit_penalty", allow_zero=True)
        self.start_p_max = check_real(self.start_p_max, "start_p_max", low=0.0, high=self.p_max)
        modes = (None, *self.metadata["render_modes"])
        self.render_mode = check_choice(self.render_mode, "render_mode", modes)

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
        start = self._begin_reset(seed, options)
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
        a = self._begin_step(action)
        assert self.state is not None  # set by every reset, which _begin_step requires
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


@dataclass(eq=False, repr=False)
class CartCenteringSmallEnv(CartCenteringEnv):
    """Cart-centering in the small world with the small time step: Figure 1's domain (CC-A).

    ## Description

    Forbes & Andre, "Practical reinforcement learning in continuous domains", §5, Figure 1
    (Q-learning with NN, KR and LWR against an LQR "optimal policy"); the double integrator
    of Santamaria, Sutton & Ram (1998) with Santamaria's bounds (docs/domains.md §2.4). The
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

    ``r = −(x² + a²)·Δt − 50·(1 − inWorld')``, bounds inclusive (docs/domains.md §1.4, §2.3).

    ## Starting State

    ``x₀ ~ U[−1, 1]``, ``v₀ = 0``; Figure 1's schedule (±1, ±0.5, ±0.25, ±0.125) is set
    through ``reset(options={"state": (x0, 0.0)})``.

    ## Episode End

    * Termination: leaving the world (``out_of_world``).
    * Truncation: 50 steps (10 s), from ``register(max_episode_steps=50)``.

    ## Arguments

    As :class:`CartCenteringEnv` (``dt``, ``p_max``, ``v_max``, ``a_max``,
    ``exit_penalty``, ``start_p_max``, ``render_mode``), with the defaults above. The
    Δt = 0.05 ablation of docs/domains.md §2.6 is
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

    * v0: initial version (docs/domains.md §2).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 5}  # noqa: RUF012

    # Figure 1's constants (docs/domains.md §2.4); a_max and exit_penalty are CC-B's, and
    # the fields keep CartCenteringEnv's order, so the constructor's arguments do too.
    dt: float = 0.2
    p_max: float = 1.0
    v_max: float = 1.0
    start_p_max: float = 1.0
