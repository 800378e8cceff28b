"""The lane-following environment: keep a car centred on a curved highway (docs/domains.md
§4).

The paper's BAT simulator could not be found; this is the documented substitute: the
kinematic bicycle of :mod:`lazyrl.envs.lane_following.dynamics` on a random road of
straights, arcs and clothoids (:class:`~lazyrl.envs.lane_following.road.Road`).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from lazyrl._validation import check_bool, check_choice, check_positive, check_range
from lazyrl.envs._base import LazyEnv
from lazyrl.envs.lane_following.dynamics import (
    DEFAULTS,
    LaneFollowingConstants,
    reward,
    terminal,
    transition,
)
from lazyrl.envs.lane_following.road import (
    ARC_LENGTH,
    CLOTHOID_LENGTH,
    RADIUS,
    STRAIGHT_LENGTH,
    Road,
)


class LaneFollowingEnv(LazyEnv):
    """Keep a car centred in its lane on a curved highway.

    ## Description

    The paper's lane-following task ("keep a car centred in its lane on a curved
    highway", Forbes & Andre §5), whose simulator came from the BATmobile project
    (Forbes, Huang, Kanazawa & Russell, *The BATmobile: Towards a Bayesian Automated
    Taxi*, IJCAI-95; the paper cites it as 1997, docs/domains.md §8.1). BAT's simulator is
    not public, so this is the substitute of docs/domains.md §4.1: a kinematic bicycle
    at a constant 25 m/s in road (Frenet) coordinates on a random road of straights,
    arcs and clothoids, steered by the front-wheel angle. Lateral quantities are
    positive to the left; the reference point is the rear axle (docs/domains.md §4.1).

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
    (:func:`reward`, docs/domains.md §1.4, §4.5).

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

    * v0: initial version (docs/domains.md §4).
    """

    state_names = ("e_y", "e_psi", "kappa", "kappa_ahead")
    action_names = ("u",)
    events = ("lane_departure",)
    failure_events = ("lane_departure",)

    def __init__(
        self,
        render_mode: str | None = None,
        *,
        dt: float = DEFAULTS.dt,
        speed: float = DEFAULTS.speed,
        wheelbase: float = DEFAULTS.wheelbase,
        u_max: float = DEFAULTS.u_max,
        lane_width: float = 3.66,
        steering_lag: bool = False,
        tau_delta: float = 0.2,
        noise: bool = True,
        noise_e_y: float = 0.02,
        noise_e_psi: float = 0.002,
        measurement_noise: float = 0.0,
        control_weight: float = DEFAULTS.control_weight,
        departure_penalty: float = DEFAULTS.departure_penalty,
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
        # std of the sensor noise on the observed e_y [m]; docs/domains.md §4.3 suggests 0.05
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
        # what the dynamics, the reward and the LQR gain read
        self.constants = LaneFollowingConstants(
            dt=self.dt, speed=self.speed, wheelbase=self.wheelbase, u_max=self.u_max,
            tau_delta=self.tau_delta if self.steering_lag else None,
            control_weight=self.control_weight, departure_penalty=self.departure_penalty,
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
        given = self._begin_reset(seed, options)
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
        u = self._begin_step(action)
        kappa = self._road.curvature(self._s)
        r_cost = reward(self._x, u, False, self.constants)  # the penalty follows the noise
        x, ds = transition(self._x, u, kappa, self.constants)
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
