"""Tailgating: follow a lead car as fast as possible without tailgating (DOMAINS.md §4.2,
§8.7, §8.17).

The paper's second driving task ("maintain a minimal safe following distance from
another car … never tailgate, but still maximise speed", Forbes & Andre §5), rebuilt from
standard models: an ego point mass behind a lead car whose desired speed changes at
random and which brakes hard now and then. The module holds the pure dynamics
(:func:`transition`, :func:`reward`, :func:`terminal`, :func:`safe_distance`,
:func:`lead_acceleration`), the env (:class:`TailgatingEnv`) and two reference
controllers (:class:`IDMController`, :class:`TimeGapController`).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from numpy.typing import ArrayLike

from lazyrl._validation import check_choice, check_positive, check_range, check_real, describe
from lazyrl.agents.reference import ReferenceAgent
from lazyrl.envs._base import LazyEnv
from lazyrl.envs._control import unwrapped_env
from lazyrl.types import FloatArray

# -- pure dynamics --------------------------------------------------------------------


def safe_distance(v: ArrayLike, s0: float = 2.0, h_safe: float = 2.0) -> FloatArray:
    """``d_safe(v) = s₀ + h_safe·v`` [m]: IDM's jam distance plus the two-second rule."""
    return s0 + h_safe * np.asarray(v, dtype=np.float64)


def lead_acceleration(
    v_lead: ArrayLike,
    v_desired: ArrayLike,
    braking: ArrayLike,
    *,
    accel: float = 0.73,
    exponent: float = 4.0,
    limits: tuple[float, float] = (-4.0, 1.5),
    braking_decel: float = -6.0,
) -> FloatArray:
    """The lead car's acceleration (DOMAINS.md §4.2).

    .. math:: a_L = \\mathrm{clip}(a_0 (1 - (v_L/v_L^*)^\\delta), a_{min}, a_{max}),
              \\text{or } a_{brake} \\text{ during a braking event}

    the IDM free-road term toward the desired speed v_L*. Shapes broadcast.
    """
    v_l = np.asarray(v_lead, dtype=np.float64)
    free = accel * (1.0 - (v_l / np.asarray(v_desired, dtype=np.float64)) ** exponent)
    return np.where(np.asarray(braking, dtype=bool), braking_decel, np.clip(free, *limits))


def _advance(
    v: FloatArray, a: FloatArray, dt: float, v_max: float
) -> tuple[FloatArray, FloatArray]:
    """Speed and distance after ``dt`` under constant ``a`` with the speed held in
    [0, v_max]: the exact integral of the clipped speed ramp (no reversing, §8.7)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        to_bound = np.where(a > 0, (v_max - v) / a, np.where(a < 0, v / -a, np.inf))
    t_free = np.clip(to_bound, 0.0, dt)
    v_next = np.clip(v + a * dt, 0.0, v_max)
    return v_next, v * t_free + 0.5 * a * t_free**2 + v_next * (dt - t_free)


def transition(
    state: ArrayLike,
    action: ArrayLike,
    lead_accel: ArrayLike,
    *,
    dt: float = 0.1,
    v_max: float = 33.3,
) -> FloatArray:
    """One step of the two-car kinematics (DOMAINS.md §4.2, §8.7).

    Both cars hold their acceleration over the step with speeds clipped to [0, v_max];
    positions integrate the clipped speeds. Unclipped this is
    ``v' = v + aΔt``, ``g' = g + Δv·Δt + ½(a_L − a)Δt²``, ``Δv' = Δv + (a_L − a)Δt``.

    Parameters
    ----------
    state : array_like, shape (..., 3)
        (g [m] net gap, v [m/s] ego speed, Δv = v_L − v [m/s]).
    action : array_like, shape (..., 1)
        Ego acceleration a [m/s²] (already clipped).
    lead_accel : array_like, shape (...)
        The lead car's acceleration a_L [m/s²] (hidden from the agent).

    Returns
    -------
    next_state : ndarray, shape (..., 3)
    """
    x = np.asarray(state, dtype=np.float64)
    a = np.asarray(action, dtype=np.float64)[..., 0]
    g, v, dv = x[..., 0], x[..., 1], x[..., 2]
    v_next, dx = _advance(v, a, dt, v_max)
    vl_next, dxl = _advance(v + dv, np.asarray(lead_accel, dtype=np.float64), dt, v_max)
    return np.stack([g + dxl - dx, v_next, vl_next - v_next], axis=-1)


def reward(
    state: ArrayLike,
    collided: ArrayLike,
    *,
    v_max: float = 33.3,
    s0: float = 2.0,
    h_safe: float = 2.0,
    tailgating_weight: float = 5.0,
    collision_penalty: float = 100.0,
) -> FloatArray:
    """``v/v_max − 5·max(0, 1 − g/d_safe(v)) − 100·collision`` (DOMAINS.md §8.0, §8.7).

    ``state`` (..., 3) is the state *before* the step; ``collided`` (...) the failure
    flag of its outcome. The action does not enter the reward.
    """
    x = np.asarray(state, dtype=np.float64)
    g, v = x[..., 0], x[..., 1]
    intrusion = np.maximum(0.0, 1.0 - g / safe_distance(v, s0, h_safe))
    penalty = collision_penalty * np.asarray(collided, dtype=np.float64)
    return v / v_max - tailgating_weight * intrusion - penalty


def terminal(state: ArrayLike) -> np.ndarray:
    """Collision: the net gap ``g ≤ 0``."""
    return np.asarray(state, dtype=np.float64)[..., 0] <= 0.0


# -- the environment ------------------------------------------------------------------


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
    Bayesian Automated Taxi*, IJCAI-95; the paper cites it as 1997, DOMAINS.md §0.3).
    BAT's simulator is not public; this is the substitute of DOMAINS.md §4.2/§8.7: one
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
    [0, v_max] and positions integrating the clipped speeds (:func:`transition`);
    ``a_L = clip(0.73·(1 − (v_L/v_L*)⁴), −4, 1.5)``, or −6 while braking
    (:func:`lead_acceleration`). A braking event starts with per-step probability
    ``1 − exp(−0.02·Δt)`` when none is running.

    ## Reward

    ``r = v/v_max − 5·max(0, 1 − g/d_safe(v)) − 100·collision`` on the state before the
    step, with ``d_safe(v) = 2 + 2.0·v`` (:func:`reward`, DOMAINS.md §8.0).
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

    * v0: initial version (DOMAINS.md §4.2, §8.7, §8.17).
    """

    state_names = ("g", "v", "dv")
    action_names = ("a",)
    events = ("tailgating", "collision", "lead_braking")
    failure_events = ("collision",)

    def __init__(
        self,
        render_mode: str | None = None,
        *,
        dt: float = 0.1,
        v_max: float = 33.3,
        a_min: float = -6.0,
        a_max: float = 2.0,
        car_length: float = 5.0,
        s0: float = 2.0,
        h_safe: float = 2.0,
        tailgating_weight: float = 5.0,
        collision_penalty: float = 100.0,
        lead_speed_range: tuple[float, float] = (15.0, 30.0),
        lead_resample_time: tuple[float, float] = (5.0, 20.0),
        lead_accel: float = 0.73,
        lead_accel_limits: tuple[float, float] = (-4.0, 1.5),
        braking_rate: float = 0.02,
        braking_decel: float = -6.0,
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
        super().reset(seed=seed)
        rng = self.np_random
        v = rng.uniform(*self.start_speed)
        self._x = np.array([self.safe_distance(v) * rng.uniform(*self.start_gap_factor), v, 0.0])
        self._lead_desired = float(rng.uniform(*self.lead_speed_range))
        self._resample_left = float(rng.uniform(*self.lead_resample_time))
        self._braking_left, self._lead_a = 0.0, 0.0
        given = self._start_state_option(options)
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
        self._check_running()
        a = self._clip_action(action)
        rng = self.np_random
        if self._resample_left <= 0:
            self._lead_desired = float(rng.uniform(*self.lead_speed_range))
            self._resample_left += float(rng.uniform(*self.lead_resample_time))
        if self._braking_left <= 0 and rng.random() < self.braking_probability:
            self._braking_left = float(rng.uniform(*self.braking_duration))
        braking = self._braking_left > 0
        v_lead = self._x[1] + self._x[2]
        self._lead_a = float(
            lead_acceleration(
                v_lead,
                self._lead_desired,
                braking,
                accel=self.lead_accel,
                limits=self.lead_accel_limits,
                braking_decel=self.braking_decel,
            )
        )
        x_next = transition(self._x, a, self._lead_a, dt=self.dt, v_max=self.v_max)
        collided = bool(terminal(x_next))
        self._running = not collided
        tailgating = bool(self._x[0] < self.safe_distance(self._x[1]))
        r = reward(
            self._x,
            collided,
            v_max=self.v_max,
            s0=self.s0,
            h_safe=self.h_safe,
            tailgating_weight=self.tailgating_weight,
            collision_penalty=self.collision_penalty,
        )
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
        return float(safe_distance(v, self.s0, self.h_safe))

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


# -- reference controllers ---------------------------------------------------------------


def idm_acceleration(
    state: ArrayLike,
    *,
    T: float = 2.0,
    v0: float = 33.3,
    a_max: float = 1.5,
    b: float = 2.0,
    delta: float = 4.0,
    s0: float = 2.0,
) -> FloatArray:
    """The Intelligent Driver Model (Treiber, Hennecke & Helbing 2000; DOMAINS.md §4.1).

    .. math:: a = a_{max}[1 - (v/v_0)^\\delta - (s^*/g)^2],\\quad
              s^* = s_0 + \\max(0, vT + v\\,\\Delta v_{IDM} / (2\\sqrt{a_{max} b}))

    with IDM's own ``Δv_IDM = v − v_L = −dv``. ``state`` (..., 3) is (g, v, dv); the gap
    is floored at 1 cm so a touching car brakes as hard as it can.
    """
    x = np.asarray(state, dtype=np.float64)
    g, v, dv = x[..., 0], x[..., 1], x[..., 2]
    s_star = s0 + np.maximum(0.0, v * T + v * (-dv) / (2.0 * np.sqrt(a_max * b)))
    return a_max * (1.0 - (v / v0) ** delta - (s_star / np.maximum(g, 0.01)) ** 2)


class IDMController(ReferenceAgent):
    """IDM driving the ego car: the tailgating reference (DOMAINS.md §8.7, §8.17).

    Parameters
    ----------
    env : TailgatingEnv (possibly wrapped)
    seed : int or None
        Seeds the env's first reset when the agent runs trials.
    T : float
        Desired time headway [s]; at least the env's ``h_safe`` (2 s) keeps it out of
        the tailgating zone in steady following (§8.17).
    a_max, b : float
        IDM's maximum and comfortable accelerations [m/s²]. The deceleration actually
        commanded is limited only by the env's box (−6), which is what avoids collisions
        when the lead brakes hard.
    delta : float
        Free-road exponent.
    v0, s0 : float or None
        Desired speed and jam distance; default the env's ``v_max`` and ``s0``.
    """

    def __init__(
        self,
        env: gym.Env,
        seed: int | None = None,
        T: float = 2.0,
        a_max: float = 1.5,
        b: float = 2.0,
        delta: float = 4.0,
        v0: float | None = None,
        s0: float | None = None,
    ) -> None:
        super().__init__(env, seed)
        base = unwrapped_env(env, TailgatingEnv, "IDMController")
        self.T = check_positive(T, "T")
        self.a_max = check_positive(a_max, "a_max")
        self.b = check_positive(b, "b")
        self.delta = check_positive(delta, "delta")
        self.v0 = check_positive(base.v_max if v0 is None else v0, "v0")
        self.s0 = check_positive(base.s0 if s0 is None else s0, "s0", allow_zero=True)

    def _policy(self, obs: FloatArray, deterministic: bool) -> FloatArray:
        a = idm_acceleration(
            obs, T=self.T, v0=self.v0, a_max=self.a_max, b=self.b, delta=self.delta, s0=self.s0
        )
        return np.clip(np.atleast_1d(a), self.action_low, self.action_high)


class TimeGapController(ReferenceAgent):
    """Constant-time-gap ACC law ``a = k₁·(g − d_safe(v)) + k₂·Δv``, clipped
    (DOMAINS.md §4.2, §8.7), with the env's d_safe.

    Parameters
    ----------
    env : TailgatingEnv (possibly wrapped)
    seed : int or None
        Seeds the env's first reset when the agent runs trials.
    k1 : float
        Gap gain [1/s²].
    k2 : float
        Relative-speed gain [1/s]; Δv = v_L − v.
    """

    def __init__(
        self, env: gym.Env, seed: int | None = None, k1: float = 0.1, k2: float = 0.5
    ) -> None:
        super().__init__(env, seed)
        base = unwrapped_env(env, TailgatingEnv, "TimeGapController")
        self.k1 = check_positive(k1, "k1", allow_zero=True)
        self.k2 = check_positive(k2, "k2", allow_zero=True)
        self.s0, self.h_safe = base.s0, base.h_safe

    def _policy(self, obs: FloatArray, deterministic: bool) -> FloatArray:
        g, v, dv = obs
        a = self.k1 * (g - float(safe_distance(v, self.s0, self.h_safe))) + self.k2 * dv
        return np.clip(np.array([a]), self.action_low, self.action_high)
