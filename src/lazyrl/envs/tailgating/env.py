"""The tailgating environment: follow a lead car as fast as possible without tailgating
(docs/domains.md §5).

The paper's second driving task, rebuilt from standard models
(:mod:`lazyrl.envs.tailgating.dynamics`): an ego point mass behind a lead car whose
desired speed changes at random and which brakes hard now and then.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

import lazyrl.envs.tailgating.dynamics as dyn
from lazyrl._validation import check_choice, check_positive, check_range, check_real, describe
from lazyrl.envs._base import LazyEnv


def _bracket(value: Any, name: str) -> tuple[float, float]:
    """``value`` as a pair ``(low < 0, high > 0)`` of finite floats, or raise naming ``name``."""
    if isinstance(value, (str, bytes)) or not isinstance(value, (tuple, list, np.ndarray)) \
            or len(value) != 2:
        raise TypeError(f"{name} must be a pair (low < 0, high > 0), got {describe(value)}")
    return (check_real(value[0], f"{name}[0]", high=0.0, high_open=True),
            check_real(value[1], f"{name}[1]", low=0.0, low_open=True))


class TailgatingEnv(LazyEnv):
    """Follow a lead car at the highest speed without tailgating it.

    ## Description

    The paper's car-following task ("maintain a minimal safe following distance from
    another car … never tailgate, but still maximise speed", Forbes & Andre §5), from
    the BATmobile project (Forbes, Huang, Kanazawa & Russell, *The BATmobile: Towards a
    Bayesian Automated Taxi*, IJCAI-95; the paper cites it as 1997, docs/domains.md §8.1).
    BAT's simulator is not public; this is the substitute of docs/domains.md §5.1: one
    straight lane, an ego point mass driven by its acceleration behind a lead car whose
    desired speed is resampled every U[5, 20] s from U[15, 30] m/s, reached with IDM's
    free-road term, and which brakes hard (−6 m/s² for U[1, 3] s) at random, 0.02
    events per second, never two at once.

    ## Observation Space

    A ``Box`` of shape (3,); the lead car's acceleration is hidden:

    | Num | Observation                        | Min          | Max    | Unit |
    |-----|------------------------------------|--------------|--------|------|
    | 0   | g, net gap (bumper to bumper)      | -2·v_max·Δt  | g_max  | m    |
    | 1   | v, ego speed                       | 0            | v_max  | m/s  |
    | 2   | Δv = v_L − v, relative speed       | -v_max       | v_max  | m/s  |

    g can fall below 0 only on the colliding step, by at most v_max·Δt. The sensor range
    g_max (``max_gap``, 10 km) caps the *observed* gap; the lead can pull away by at most
    v_max·120 s = 4 km in a 1200-step episode, so it binds only in far longer ones.
    ``scale_bounds``:
    g [0, 150] (about twice d_safe(v_max) = 68.6 m), v [0, v_max], Δv ±15 (the spread
    of the lead's desired speeds).

    ## Action Space

    ``Box(-6, 2, (1,))``: the ego acceleration a [m/s²]; finite values outside the box
    are clipped, NaN/inf raise ``ValueError``.

    ## Transition Dynamics

    Δt = 0.1 s, both cars at constant acceleration over the step, speeds clipped to
    [0, v_max] and positions integrating the clipped speeds (:func:`~.dynamics.transition`);
    ``a_L = clip(0.73·(1 − (v_L/v_L*)⁴), −4, 1.5)``, or −6 while braking
    (:func:`~.dynamics.lead_acceleration`). A braking event starts with per-step probability
    ``1 − exp(−0.02·Δt)`` when none is running.

    ## Reward

    ``r = v/v_max − 5·max(0, 1 − g/d_safe(v)) − 100·collision`` on the state before the
    step, with ``d_safe(v) = 2 + 2.0·v`` (:func:`~.dynamics.reward`, docs/domains.md §1.4, §5.5).
    ``info["tailgating"]`` flags that this step's state was inside d_safe (the steps the
    reward penalises), ``info["lead_braking"]`` a braking event during the step.

    ## Starting State

    v = v_L ~ U[20, 28] m/s, g = d_safe(v)·U[1, 2], a fresh desired lead speed and
    timer, no braking. ``options={"state": (g, v, dv)}`` sets them (v_L = v + Δv;
    0 < g ≤ g_max, both speeds in [0, v_max]).

    ## Episode End

    Termination: collision, g ≤ 0 after the step (``info["collision"]``). Truncation:
    the registration's time limit, 1200 steps (120 s); the env never truncates itself.

    ## Arguments

    >>> import gymnasium as gym
    >>> import lazyrl
    >>> env = gym.make("lazyrl/Tailgating-v0", h_safe=2.0)
    >>> obs, info = env.reset(seed=0, options={"state": (50.0, 25.0, 0.0)})
    >>> [round(float(x), 3) for x in obs], info["collision"]
    ([50.0, 25.0, 0.0], False)

    Every constant is a constructor argument (see ``__init__``).

    ## Version History

    * v0: initial version (docs/domains.md §5).
    """

    state_names = ("g", "v", "dv")
    action_names = ("a",)
    events = ("tailgating", "collision", "lead_braking")
    failure_events = ("collision",)

    def __init__(
        self,
        render_mode: str | None = None,
        *,
        dt: float = dyn.DEFAULTS.dt,
        v_max: float = dyn.DEFAULTS.v_max,
        a_min: float = -6.0,
        a_max: float = 2.0,
        car_length: float = 5.0,
        s0: float = dyn.DEFAULTS.s0,
        h_safe: float = dyn.DEFAULTS.h_safe,
        tailgating_weight: float = dyn.DEFAULTS.tailgating_weight,
        collision_penalty: float = dyn.DEFAULTS.collision_penalty,
        lead_speed_range: tuple[float, float] = (15.0, 30.0),
        lead_resample_time: tuple[float, float] = (5.0, 20.0),
        lead_accel: float = dyn.DEFAULTS.lead_accel,
        lead_accel_limits: tuple[float, float] = dyn.DEFAULTS.lead_accel_limits,
        braking_rate: float = 0.02,
        braking_decel: float = dyn.DEFAULTS.braking_decel,
        braking_duration: tuple[float, float] = (1.0, 3.0),
        start_speed: tuple[float, float] = (20.0, 28.0),
        start_gap_factor: tuple[float, float] = (1.0, 2.0),
        max_gap: float = 10_000.0,
    ) -> None:
        modes = (None, *self.metadata["render_modes"])
        self.render_mode = check_choice(render_mode, "render_mode", modes)
        self.dt = check_positive(dt, "dt")  # decision step [s]
        self.v_max = check_positive(v_max, "v_max")  # speed limit of both cars [m/s] (120 km/h)
        # hardest ego braking [m/s²] (< 0)
        self.a_min = check_real(a_min, "a_min", high=0.0, high_open=True)
        self.a_max = check_positive(a_max, "a_max")  # strongest ego acceleration [m/s²]
        self.car_length = check_positive(car_length, "car_length", allow_zero=True)  # ℓ [m]
        self.s0 = check_positive(s0, "s0", allow_zero=True)  # jam distance of d_safe [m]
        self.h_safe = check_positive(h_safe, "h_safe", allow_zero=True)  # safe time headway [s]
        self.tailgating_weight = check_positive(
            tailgating_weight, "tailgating_weight", allow_zero=True
        )
        self.collision_penalty = check_positive(
            collision_penalty, "collision_penalty", allow_zero=True
        )
        self.lead_speed_range = check_range(lead_speed_range, "lead_speed_range")  # v_L* [m/s]
        self.lead_resample_time = check_range(lead_resample_time, "lead_resample_time")  # [s]
        self.lead_accel = check_positive(lead_accel, "lead_accel")  # IDM a_max of the lead [m/s²]
        self.lead_accel_limits = _bracket(lead_accel_limits, "lead_accel_limits")
        # rate of the lead's braking events [1/s]
        self.braking_rate = check_positive(braking_rate, "braking_rate", allow_zero=True)
        self.braking_decel = check_real(  # [m/s²] (< 0)
            braking_decel, "braking_decel", high=0.0, high_open=True)
        self.braking_duration = check_range(braking_duration, "braking_duration")  # [s]
        self.start_speed = check_range(start_speed, "start_speed")  # v = v_L at reset [m/s]
        self.start_gap_factor = check_range(start_gap_factor, "start_gap_factor")  # × d_safe
        self.max_gap = check_positive(max_gap, "max_gap")  # range of the gap sensor [m]
        if self.lead_speed_range[1] > self.v_max or self.start_speed[1] > self.v_max:
            raise ValueError("lead_speed_range and start_speed must not exceed v_max")
        # what the dynamics and the reward read
        self.constants = dyn.TailgatingConstants(
            dt=self.dt, v_max=self.v_max, lead_accel=self.lead_accel,
            lead_accel_limits=self.lead_accel_limits, braking_decel=self.braking_decel,
            s0=self.s0, h_safe=self.h_safe, tailgating_weight=self.tailgating_weight,
            collision_penalty=self.collision_penalty,
        )
        # per-step probability of a braking event: a Poisson process of rate braking_rate
        self.braking_probability = 1.0 - float(np.exp(-self.braking_rate * self.dt))

        low = np.array([-2 * self.v_max * self.dt, 0.0, -self.v_max], dtype=np.float32)
        high = np.array([self.max_gap, self.v_max, self.v_max], dtype=np.float32)
        self.observation_space = gym.spaces.Box(low, high, dtype=np.float32)
        # gap: about twice d_safe(v_max); Δv: the spread of the lead's desired speeds
        self._scale_bounds = (
            np.array([0.0, 0.0, -15.0]),
            np.array([150.0, self.v_max, 15.0]),
        )
        self.action_space = gym.spaces.Box(
            np.array([self.a_min], dtype=np.float32),
            np.array([self.a_max], dtype=np.float32),
            dtype=np.float32,
        )
        self._x = np.zeros(3)  # (g, v, dv)
        self._lead_desired = 0.0  # v_L* [m/s]
        self._resample_left = 0.0  # time to the next v_L* draw [s]
        self._braking_left = 0.0  # remaining time of the braking event [s]
        self._lead_a = 0.0

    # -- Gymnasium API ------------------------------------------------------------------

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        given = self._begin_reset(seed, options)
        rng = self.np_random
        v = rng.uniform(*self.start_speed)
        self._x = np.array([self.safe_distance(v) * rng.uniform(*self.start_gap_factor), v, 0.0])
        self._lead_desired = float(rng.uniform(*self.lead_speed_range))
        self._resample_left = float(rng.uniform(*self.lead_resample_time))
        self._braking_left, self._lead_a = 0.0, 0.0
        if given is not None:
            g, v, dv = given
            if (
                not 0 < g <= self.max_gap
                or not 0 <= v <= self.v_max
                or not 0 <= v + dv <= self.v_max
            ):
                raise ValueError(
                    f"options['state'] = {given.tolist()} needs 0 < g <= max_gap ({self.max_gap}) "
                    f"and both speeds v and v + dv in [0, {self.v_max}]"
                )
            self._x = given
        self._running = True
        return self._obs(), {**self._events_info(), **self._diagnostics()}

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        a = self._begin_step(action)
        rng = self.np_random
        if self._resample_left <= 0:
            self._lead_desired = float(rng.uniform(*self.lead_speed_range))
            self._resample_left += float(rng.uniform(*self.lead_resample_time))
        if self._braking_left <= 0 and rng.random() < self.braking_probability:
            self._braking_left = float(rng.uniform(*self.braking_duration))
        braking = self._braking_left > 0
        v_lead = self._x[1] + self._x[2]
        self._lead_a = float(
            dyn.lead_acceleration(v_lead, self._lead_desired, braking, self.constants)
        )
        x_next = dyn.transition(self._x, a, self._lead_a, self.constants)
        collided = bool(dyn.terminal(x_next))
        self._running = not collided
        tailgating = bool(self._x[0] < self.safe_distance(self._x[1]))
        r = dyn.reward(self._x, collided, self.constants)
        self._x = x_next
        self._braking_left = max(0.0, self._braking_left - self.dt)
        self._resample_left -= self.dt
        events = self._events_info(tailgating=tailgating, collision=collided, lead_braking=braking)
        return self._obs(), float(r), collided, False, {**events, **self._diagnostics()}

    def render(self) -> np.ndarray | None:
        if self.render_mode != "rgb_array":
            return None
        return _draw_road(self._x[0], self.safe_distance(self._x[1]), self.car_length)

    def safe_distance(self, v: float) -> float:
        """``d_safe(v)`` with this env's s₀ and h_safe [m]."""
        return float(dyn.safe_distance(v, self.s0, self.h_safe))

    # -- internals ------------------------------------------------------------------------

    def _obs(self) -> np.ndarray:
        obs = self._x.astype(np.float32)
        return np.clip(obs, self.observation_space.low, self.observation_space.high)

    def _diagnostics(self) -> dict[str, Any]:
        g, v, dv = self._x
        return {
            "headway": float(g / max(v, 0.1)),  # time headway h = g / max(v, 0.1) [s]
            "lead_speed": float(v + dv),
            "lead_acceleration": self._lead_a,  # of the step just taken (hidden state)
            "lead_desired_speed": self._lead_desired,
            "lead_braking_left": self._braking_left,  # remaining braking time [s]
        }


def _draw_road(gap: float, d_safe: float, car_length: float) -> np.ndarray:
    """A 32×200 side strip, 2 px per metre: ego (blue), lead (red), d_safe mark (yellow)."""
    h, w, px = 32, 200, 2.0
    frame = np.full((h, w, 3), (90, 90, 90), dtype=np.uint8)
    x_ego = 10 + int(car_length * px)  # ego front bumper column
    col = lambda m: int(np.clip(x_ego + m * px, 0, w - 1))  # noqa: E731
    frame[10:22, 10:x_ego] = (40, 80, 220)
    frame[10:22, col(gap) : col(gap + car_length) + 1] = (220, 40, 40)
    frame[4:28, col(d_safe)] = (240, 200, 0)
    return frame
