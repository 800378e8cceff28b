"""Lane following on a curved highway (DOMAINS.md §3.2, §8.6, §8.17).

The paper's BAT simulator could not be found; this is the documented substitute: a
kinematic bicycle at constant speed in road (Frenet) coordinates on a random road of
straights, arcs and clothoids. The module holds the pure dynamics (:func:`transition`,
:func:`reward`, :func:`terminal`), the env (:class:`LaneFollowingEnv`) and its reference
controller (:class:`LaneFollowingLQR`, LQR on the linearised error model plus curvature
feed-forward). The road generator :class:`Road` lives in :mod:`lazyrl.envs._road` and is
importable from here as before.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from numpy.typing import ArrayLike

from lazyrl._validation import check_bool, check_choice, check_discount, check_positive, check_range
from lazyrl.agents.reference import ReferenceAgent
from lazyrl.envs._base import LazyEnv
from lazyrl.envs._control import discrete_lqr, unwrapped_env
from lazyrl.envs._road import ARC_LENGTH, CLOTHOID_LENGTH, RADIUS, STRAIGHT_LENGTH, Road
from lazyrl.types import FloatArray

# -- pure dynamics --------------------------------------------------------------------


def transition(
    state: ArrayLike,
    action: ArrayLike,
    kappa: ArrayLike,
    *,
    dt: float = 0.1,
    v: float = 25.0,
    L: float = 2.7,
    tau_delta: float | None = None,
) -> tuple[FloatArray, FloatArray]:
    """One explicit-Euler step of the Frenet kinematic bicycle, without noise (§3.2).

    .. math::
        \\dot s = v\\cos e_\\psi / (1 - \\kappa e_y),\\quad
        \\dot e_y = v \\sin e_\\psi,\\quad
        \\dot e_\\psi = (v/L)\\tan\\delta - \\kappa \\dot s,\\quad
        \\dot\\delta = (u - \\delta)/\\tau_\\delta \\;(\\text{lag; else } \\delta = u)

    Parameters
    ----------
    state : array_like, shape (..., 2) or (..., 3)
        (e_y [m], e_ψ [rad]) and, with the steering lag, δ [rad] last.
    action : array_like, shape (..., 1)
        Steering command u [rad] (already clipped).
    kappa : array_like, shape (...)
        Road curvature at the car [1/m].
    dt, v, L : float
        Time step [s], speed [m/s], wheelbase [m].
    tau_delta : float or None
        Steering time constant [s]; required exactly when ``state`` holds δ.

    Returns
    -------
    next_state : ndarray, shape like ``state``
    ds : ndarray, shape (...)
        Arc length advanced along the centre line [m].
    """
    x = np.asarray(state, dtype=np.float64)
    u = np.asarray(action, dtype=np.float64)[..., 0]
    k = np.asarray(kappa, dtype=np.float64)
    if (x.shape[-1] == 3) != (tau_delta is not None):
        raise ValueError("tau_delta must be given exactly when state holds the steering angle")
    e_y, e_psi = x[..., 0], x[..., 1]
    delta = u if tau_delta is None else x[..., 2]
    s_dot = v * np.cos(e_psi) / (1.0 - k * e_y)
    out = [e_y + dt * v * np.sin(e_psi), e_psi + dt * ((v / L) * np.tan(delta) - k * s_dot)]
    if tau_delta is not None:
        out.append(delta + dt * (u - delta) / tau_delta)
    return np.stack(out, axis=-1), dt * s_dot


def reward(
    state: ArrayLike,
    action: ArrayLike,
    departed: ArrayLike,
    *,
    dt: float = 0.1,
    u_max: float = 0.03,
    control_weight: float = 0.1,
    departure_penalty: float = 50.0,
) -> FloatArray:
    """``−(e_y² + w·(u/u_max)²)·Δt − penalty·departed`` (DOMAINS.md §8.0, §8.6).

    ``state`` (..., ≥1) is the state *before* the step (e_y first), ``action`` (..., 1)
    the clipped command and ``departed`` (...) the failure flag of the step's outcome.
    """
    e_y = np.asarray(state, dtype=np.float64)[..., 0]
    u = np.asarray(action, dtype=np.float64)[..., 0]
    cost = (e_y**2 + control_weight * (u / u_max) ** 2) * dt
    return -cost - departure_penalty * np.asarray(departed, dtype=np.float64)


def terminal(state: ArrayLike, lane_half_width: float = 1.83) -> np.ndarray:
    """Lane departure: ``|e_y| > W/2`` (the reference point crosses a lane line)."""
    return np.abs(np.asarray(state, dtype=np.float64)[..., 0]) > lane_half_width


def lqr_gain(
    *,
    dt: float = 0.1,
    v: float = 25.0,
    L: float = 2.7,
    u_max: float = 0.03,
    control_weight: float = 0.1,
    tau_delta: float | None = None,
    gamma: float = 1.0,
) -> FloatArray:
    """Discrete LQR gain on the Euler-linearised error model (DOMAINS.md §3.2, §8.17).

    About the feed-forward steering δ_ff = atan(Lκ) (and κ ≈ 0 for the gain):
    ``e_y' = e_y + vΔt·e_ψ``, ``e_ψ' = e_ψ + (vΔt/L)·δ̃`` and, with the lag,
    ``δ̃' = (1 − Δt/τ)δ̃ + (Δt/τ)ũ``; weights from the reward, Q = diag(Δt, 0[, 0]),
    R = w·Δt/u_max²; discounted through :func:`~lazyrl.envs._control.discrete_lqr`.

    Returns
    -------
    K : ndarray, shape (2,) or (3,)
        ``u = δ_ff − K·x̃`` on (e_y, e_ψ[, δ − δ_ff]); K ≈ [0.068, 0.696] by default.
    """
    if tau_delta is None:
        a = np.array([[1.0, v * dt], [0.0, 1.0]])
        b = np.array([[0.0], [v * dt / L]])
    else:
        a = np.array([[1.0, v * dt, 0.0], [0.0, 1.0, v * dt / L], [0.0, 0.0, 1.0 - dt / tau_delta]])
        b = np.array([[0.0], [0.0], [dt / tau_delta]])
    q = np.zeros((a.shape[0], a.shape[0]))
    q[0, 0] = dt
    r = np.array([[control_weight * dt / u_max**2]])
    return discrete_lqr(a, b, q, r, gamma)[0][0]


# -- the environment ------------------------------------------------------------------


class LaneFollowingEnv(LazyEnv):
    """Keep a car centred in its lane on a curved highway.

    ## Description

    The paper's lane-following task ("keep a car centred in its lane on a curved
    highway", Forbes & Andre §5), whose simulator came from the BATmobile project
    (Forbes, Huang, Kanazawa & Russell, *The BATmobile: Towards a Bayesian Automated
    Taxi*, IJCAI-95; the paper cites it as 1997, DOMAINS.md §0.3). BAT's simulator is
    not public, so this is the substitute of DOMAINS.md §3.2/§8.6: a kinematic bicycle
    at a constant 25 m/s in road (Frenet) coordinates on a random road of straights,
    arcs and clothoids, steered by the front-wheel angle. Lateral quantities are
    positive to the left; the reference point is the rear axle (§8.17).

    ## Observation Space

    A ``Box`` of shape (4,) (5 with the steering lag):

    | Num | Observation                              | Min      | Max     | Unit |
    |-----|------------------------------------------|----------|---------|------|
    | 0   | e_y, lateral offset from the lane centre | -e_max   | e_max   | m    |
    | 1   | e_ψ, heading error                       | -π       | π       | rad  |
    | 2   | κ, road curvature at the car             | -2/R_min | 2/R_min | 1/m  |
    | 3   | κ_ahead = κ(s + v·1 s)                   | -2/R_min | 2/R_min | 1/m  |
    | 4   | δ, steering angle (lag option only)      | -2·u_max | 2·u_max | rad  |

    e_max = W/2 + v·Δt + 1 m + 10·(σ_y + σ_meas) (5.53 m by default): one step past the
    lane line plus a margin no noise draw reaches in practice. |e_ψ| stays far below π:
    turning the heading by θ against the road takes about 69·(1 − cos θ) m of lateral
    travel at full steering, so |e_ψ| stays below about 0.5 rad before a departure (the
    largest in 3,000 bang-bang episodes: 0.46; starts need |e_ψ| < π/2). The observation
    is clipped into this box, a guarantee that binds only beyond these margins.
    ``scale_bounds``: e_y ±1.83 (the lane), e_ψ ±0.1 (beyond it the car leaves the
    lane within a second), κ ±1/R_min, δ ±u_max.

    ## Action Space

    ``Box(-0.03, 0.03, (1,))``: the steering command u [rad]; finite values outside the
    box are clipped, NaN/inf raise ``ValueError``.

    ## Transition Dynamics

    Explicit Euler with Δt = 0.1 s (:func:`transition`):
    ``ṡ = v·cos e_ψ/(1 − κe_y)``, ``ė_y = v·sin e_ψ``, ``ė_ψ = (v/L)·tan δ − κṡ``,
    δ = u, or ``δ̇ = (u − δ)/τ_δ`` with the lag. Then process noise
    e_y += N(0, 0.02²), e_ψ += N(0, 0.002²); optional measurement noise on the
    observed e_y (off by default).

    ## Reward

    ``r = −(e_y² + 0.1·(u/u_max)²)·Δt − 50·departure`` on the state before the step
    (:func:`reward`, DOMAINS.md §8.0).

    ## Starting State

    A new road per episode, e_y ~ U[−0.5, 0.5] m, e_ψ ~ U[−0.01, 0.01] rad, δ = 0, at
    s ~ U[0, 1000] m. ``options={"state": (e_y, e_psi, kappa, kappa_ahead[, delta])}``
    sets e_y, e_ψ (and δ); the κ entries are ignored — they are the road's at the
    random start s.

    ## Episode End

    Termination: lane departure, |e_y| > 1.83 m after the step's noise
    (``info["lane_departure"]``). Truncation: the time limit of the registration,
    600 steps (60 s, about 1.5 km); the env never truncates itself.

    ## Arguments

    >>> import gymnasium as gym
    >>> import lazyrl
    >>> env = gym.make("lazyrl/LaneFollowing-v0", steering_lag=False, road="random")
    >>> obs, info = env.reset(seed=0, options={"state": (0.3, 0.0, 0.0, 0.0)})
    >>> obs.shape, round(float(obs[0]), 3), info["lane_departure"]
    ((4,), 0.3, False)

    Every constant is a constructor argument (see ``__init__``).

    ## Version History

    * v0: initial version (DOMAINS.md §3.2, §8.6, §8.17).
    """

    state_names = ("e_y", "e_psi", "kappa", "kappa_ahead")
    action_names = ("u",)
    events = ("lane_departure",)
    failure_events = ("lane_departure",)

    def __init__(
        self,
        render_mode: str | None = None,
        *,
        dt: float = 0.1,
        speed: float = 25.0,
        wheelbase: float = 2.7,
        u_max: float = 0.03,
        lane_width: float = 3.66,
        steering_lag: bool = False,
        tau_delta: float = 0.2,
        noise: bool = True,
        noise_e_y: float = 0.02,
        noise_e_psi: float = 0.002,
        measurement_noise: float = 0.0,
        control_weight: float = 0.1,
        departure_penalty: float = 50.0,
        preview_time: float = 1.0,
        road: str = "random",
        straight_length: tuple[float, float] = STRAIGHT_LENGTH,
        arc_length: tuple[float, float] = ARC_LENGTH,
        radius: tuple[float, float] = RADIUS,
        clothoid_length: float = CLOTHOID_LENGTH,
        start_e_y: float = 0.5,
        start_e_psi: float = 0.01,
        start_s_range: float = 1000.0,
    ) -> None:
        modes = (None, *self.metadata["render_modes"])
        self.render_mode = check_choice(render_mode, "render_mode", modes)
        check_choice(road, "road", ("random", "straight"))
        self.dt = check_positive(dt, "dt")  # decision and Euler step [s]
        self.speed = check_positive(speed, "speed")  # constant forward speed v [m/s]
        self.wheelbase = check_positive(wheelbase, "wheelbase")  # L [m]
        self.u_max = check_positive(u_max, "u_max")  # steering bound [rad]
        self.lane_width = check_positive(lane_width, "lane_width")  # W [m], US Interstate 12 ft
        self.lane_half_width = self.lane_width / 2  # departure threshold on |e_y| [m]
        # first-order steering actuator on/off
        self.steering_lag = check_bool(steering_lag, "steering_lag")
        self.tau_delta = check_positive(tau_delta, "tau_delta")  # steering time constant [s]
        self.noise = check_bool(noise, "noise")  # process noise on/off
        # process-noise stds [m/step], [rad/step]
        self.noise_e_y = check_positive(noise_e_y, "noise_e_y", allow_zero=True)
        self.noise_e_psi = check_positive(noise_e_psi, "noise_e_psi", allow_zero=True)
        # std of the sensor noise on the observed e_y [m]; §3.2 suggests 0.05 when on
        self.measurement_noise = check_positive(
            measurement_noise, "measurement_noise", allow_zero=True
        )
        # weight on (u/u_max)² in the reward
        self.control_weight = check_positive(control_weight, "control_weight", allow_zero=True)
        self.departure_penalty = check_positive(
            departure_penalty, "departure_penalty", allow_zero=True
        )
        # κ_ahead is read at s + v·preview_time [s]
        self.preview_time = check_positive(preview_time, "preview_time", allow_zero=True)
        self.road = road
        self._road_args: dict[str, Any] = {
            "curved": road == "random",
            "straight_length": check_range(straight_length, "straight_length"),
            "arc_length": check_range(arc_length, "arc_length"),
            "radius": check_range(radius, "radius"),
            "clothoid_length": check_positive(clothoid_length, "clothoid_length"),
        }
        # half-widths of the uniform start draws of e_y [m], e_ψ [rad], and the range of s [m]
        self.start_e_y = check_positive(start_e_y, "start_e_y", allow_zero=True)
        self.start_e_psi = check_positive(start_e_psi, "start_e_psi", allow_zero=True)
        self.start_s_range = check_positive(start_s_range, "start_s_range", allow_zero=True)
        if self.start_e_y > self.lane_half_width:
            raise ValueError(
                f"start_e_y {start_e_y} lies outside the lane (half width {self.lane_half_width})"
            )
        if self.steering_lag:
            # state_names is a ClassVar of LazyEnv; the lag variant extends it per instance
            self.__dict__["state_names"] = (*type(self).state_names, "delta")

        k_max = 1.0 / self._road_args["radius"][0]
        lag_entries = [self.u_max] if self.steering_lag else []
        # one step past the lane line plus a margin of 1 m and 10 noise sigmas (docstring)
        e_max = self.lane_half_width + self.speed * self.dt + 1.0
        e_max += 10 * (self.noise_e_y * self.noise + self.measurement_noise)
        obs_high = np.array([e_max, np.pi, 2 * k_max, 2 * k_max] + [2 * u for u in lag_entries])
        obs_high32 = obs_high.astype(np.float32)  # float32 bounds: no precision warning
        self.observation_space = gym.spaces.Box(-obs_high32, obs_high32, dtype=np.float32)
        # finite ranges to scale ψ: the lane, a heading error that leaves it within ~1 s,
        # the sharpest curve, the steering box
        scale_high = np.array([self.lane_half_width, 0.1, k_max, k_max, *lag_entries])
        self._scale_bounds = (-scale_high, scale_high)
        u_high = np.full(1, self.u_max, dtype=np.float32)  # float32(0.03) > 0.03: _clip_action
        self.action_space = gym.spaces.Box(-u_high, u_high, dtype=np.float32)

        self._road = Road(0, **self._road_args)
        self._x = np.zeros(3 if self.steering_lag else 2)  # (e_y, e_psi[, delta])
        self._s = 0.0
        self._last_u = 0.0

    # -- Gymnasium API ------------------------------------------------------------------

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        rng = self.np_random
        self._road = Road(int(rng.integers(2**63)), **self._road_args)
        self._s = float(rng.uniform(0.0, self.start_s_range))
        x = np.array(
            [
                rng.uniform(-self.start_e_y, self.start_e_y),
                rng.uniform(-self.start_e_psi, self.start_e_psi),
            ]
            + [0.0] * self.steering_lag
        )
        given = self._start_state_option(options)
        if given is not None:
            if abs(given[0]) > self.lane_half_width:
                raise ValueError(
                    f"options['state'] e_y = {given[0]} lies outside the lane "
                    f"(|e_y| <= {self.lane_half_width})"
                )
            if abs(given[1]) >= np.pi / 2:
                raise ValueError(
                    f"options['state'] e_psi = {given[1]} must face along the road (|e_psi| < π/2)"
                )
            x[:2] = given[:2]
            if self.steering_lag:
                if abs(given[4]) > self.u_max:
                    raise ValueError(
                        f"options['state'] delta = {given[4]} exceeds u_max {self.u_max}"
                    )
                x[2] = given[4]
        self._x = x
        self._last_u = 0.0
        self._running = True
        return self._obs(), {**self._events_info(), **self._diagnostics()}

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        self._check_running()
        u = self._clip_action(action)
        kappa = self._road.curvature(self._s)
        tau = self.tau_delta if self.steering_lag else None
        r_cost = reward(
            self._x, u, False, dt=self.dt, u_max=self.u_max, control_weight=self.control_weight
        )
        x, ds = transition(
            self._x, u, kappa, dt=self.dt, v=self.speed, L=self.wheelbase, tau_delta=tau
        )
        if self.noise:
            x[0] += self.np_random.normal(0.0, self.noise_e_y)
            x[1] += self.np_random.normal(0.0, self.noise_e_psi)
        self._x, self._s, self._last_u = x, self._s + float(ds), float(u[0])
        departed = bool(terminal(x, self.lane_half_width))
        self._running = not departed
        r = float(r_cost) - self.departure_penalty * departed
        info = {**self._events_info(lane_departure=departed), **self._diagnostics()}
        return self._obs(), r, departed, False, info

    def render(self) -> np.ndarray | None:
        if self.render_mode != "rgb_array":
            return None
        kappa = float(self._road.curvature(self._s))
        return _draw_lane(
            self._x[0], self._x[1], kappa, self.lane_half_width, 1.0 / self._road_args["radius"][0]
        )

    # -- internals ------------------------------------------------------------------------

    def _obs(self) -> np.ndarray:
        e_y = self._x[0]
        if self.measurement_noise > 0:
            e_y = e_y + self.np_random.normal(0.0, self.measurement_noise)
        kappa = self._road.curvature([self._s, self._s + self.speed * self.preview_time])
        obs = np.array([e_y, self._x[1], kappa[0], kappa[1], *self._x[2:]], dtype=np.float32)
        return np.clip(obs, self.observation_space.low, self.observation_space.high)

    def _diagnostics(self) -> dict[str, Any]:
        return {"s": self._s, "e_y_true": float(self._x[0]), "steering": self._last_u}


def _draw_lane(e_y: float, e_psi: float, kappa: float, half: float, k_max: float) -> np.ndarray:
    """A 64×160 top view in road coordinates: lane, car, and a curvature bar on top."""
    h, w, px_lat, px_lon = 64, 160, 8.0, 2.5  # pixels per metre across and along
    frame = np.full((h, w, 3), (60, 140, 60), dtype=np.uint8)
    row = lambda y: int(np.clip(round(h / 2 - y * px_lat), 0, h - 1))  # noqa: E731
    frame[row(half + 0.5) : row(-half - 0.5) + 1] = (90, 90, 90)
    frame[[row(half), row(-half)]] = (255, 255, 255)
    x0 = 40  # the car's rear axle column
    for i in range(int(4.5 * px_lon)):  # the car, tilted by e_psi
        y = e_y + np.tan(e_psi) * i / px_lon
        frame[row(y + 0.9) : row(y - 0.9) + 1, x0 + i] = (200, 30, 30)
    bar = int(np.clip(kappa / k_max, -1, 1) * (w / 2 - 2))
    lo, hi = sorted((w // 2, w // 2 + bar))
    frame[1:4, lo : hi + 1] = (240, 200, 0)
    return frame


# -- reference controller ---------------------------------------------------------------


class LaneFollowingLQR(ReferenceAgent):
    """LQR on the linearised error model plus curvature feed-forward (DOMAINS.md §8.6).

    ``u = clip(atan(L·κ) − K·(e_y, e_ψ[, δ − atan(L·κ)]))`` with K from :func:`lqr_gain`
    (the steering state enters K when the env's lag is on, §8.17).

    Parameters
    ----------
    env : LaneFollowingEnv (possibly wrapped)
    seed : int or None
        Seeds the env's first reset when the agent runs trials.
    gamma : float
        Discount of the LQR objective; 1 (undiscounted) for the reference line (§8.4).
    """

    def __init__(self, env: gym.Env, seed: int | None = None, gamma: float = 1.0) -> None:
        super().__init__(env, seed)
        base = unwrapped_env(env, LaneFollowingEnv, "LaneFollowingLQR")
        self.gamma = check_discount(gamma)
        self.wheelbase = base.wheelbase
        self.steering_lag = base.steering_lag
        self.gain: FloatArray = lqr_gain(
            dt=base.dt,
            v=base.speed,
            L=base.wheelbase,
            u_max=base.u_max,
            control_weight=base.control_weight,
            tau_delta=base.tau_delta if base.steering_lag else None,
            gamma=self.gamma,
        )
        """K on (e_y, e_ψ[, δ − δ_ff])."""

    def _policy(self, obs: FloatArray, deterministic: bool) -> FloatArray:
        delta_ff = np.arctan(self.wheelbase * obs[2])
        x = obs[:2] if not self.steering_lag else np.array([obs[0], obs[1], obs[4] - delta_ff])
        u = delta_ff - float(self.gain @ x)
        return np.clip(np.array([u]), self.action_low, self.action_high)
