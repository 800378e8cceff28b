"""Tailgating's reference laws: the Intelligent Driver Model and the constant-time-gap ACC
law (docs/domains.md §5.7).

:func:`idm_controller` and :func:`time_gap_controller` build them from a
:class:`~lazyrl.envs.tailgating.env.TailgatingEnv`'s constants; the ``idm`` and ``time-gap``
agents wrap them.
"""

from __future__ import annotations

from dataclasses import dataclass

import gymnasium as gym
import numpy as np
from numpy.typing import ArrayLike

from lazyrl._validation import check_positive
from lazyrl.envs.control import unwrapped_env
from lazyrl.envs.tailgating.dynamics import DEFAULTS, safe_distance
from lazyrl.envs.tailgating.env import TailgatingEnv
from lazyrl.types import FloatArray


def idm_acceleration(state: ArrayLike, law: IDMLaw | None = None) -> FloatArray:
    """The Intelligent Driver Model (Treiber, Hennecke & Helbing 2000; docs/domains.md §5.7).

    .. math:: a = a_{max}[1 - (v/v_0)^\\delta - (s^*/g)^2],\\quad
              s^* = s_0 + \\max(0, vT + v\\,\\Delta v_{IDM} / (2\\sqrt{a_{max} b}))

    with IDM's own ``Δv_IDM = v − v_L = −dv``. ``state`` (..., 3) is (g, v, dv); the gap
    is floored at 1 cm so a touching car brakes as hard as it can. The parameters are
    ``law``'s (default :class:`IDMLaw`'s: the defaults of :func:`idm_controller` on the
    default env).
    """
    p = IDMLaw() if law is None else law
    x = np.asarray(state, dtype=np.float64)
    g, v, dv = x[..., 0], x[..., 1], x[..., 2]
    s_star = p.s0 + np.maximum(0.0, v * p.T + v * (-dv) / (2.0 * np.sqrt(p.a_max * p.b)))
    return p.a_max * (1.0 - (v / p.v0) ** p.delta - (s_star / np.maximum(g, 0.01)) ** 2)


@dataclass(eq=False)  # a law compares by identity, as before it held its parameters
class IDMLaw:
    """:func:`idm_acceleration` with fixed parameters, as a law ``obs -> (a,)`` (unclipped).

    Its fields are IDM's parameters, and their defaults are the ones of
    :func:`idm_controller` (which reads them from here) with the domain's v_max and s₀.

    Parameters
    ----------
    T, a_max, b, delta, v0 : float
        IDM's parameters (> 0), as in :func:`idm_acceleration`.
    s0 : float
        Jam distance [m] (≥ 0).
    """

    T: float = 2.0
    a_max: float = 1.5
    b: float = 2.0
    delta: float = 4.0
    v0: float = DEFAULTS.v_max
    s0: float = DEFAULTS.s0

    def __post_init__(self) -> None:
        self.T = check_positive(self.T, "T")
        self.a_max = check_positive(self.a_max, "a_max")
        self.b = check_positive(self.b, "b")
        self.delta = check_positive(self.delta, "delta")
        self.v0 = check_positive(self.v0, "v0")
        self.s0 = check_positive(self.s0, "s0", allow_zero=True)

    def __call__(self, obs: FloatArray) -> FloatArray:
        """The ego acceleration for ``obs = (g, v, dv)``."""
        return np.atleast_1d(idm_acceleration(obs, self))


def idm_controller(
    env: gym.Env,
    T: float = IDMLaw.T,
    a_max: float = IDMLaw.a_max,
    b: float = IDMLaw.b,
    delta: float = IDMLaw.delta,
    v0: float | None = None,
    s0: float | None = None,
) -> IDMLaw:
    """IDM driving the ego car: the tailgating reference (docs/domains.md §5.7).

    Parameters
    ----------
    env : gymnasium.Env
        A :class:`~lazyrl.envs.tailgating.env.TailgatingEnv`, possibly wrapped.
    T : float
        Desired time headway [s]; at least the env's ``h_safe`` (2 s) keeps it out of
        the tailgating zone in steady following (docs/domains.md §5.7).
    a_max, b : float
        IDM's maximum and comfortable accelerations [m/s²]. The deceleration actually
        commanded is limited only by the env's box (−6), which is what avoids collisions
        when the lead brakes hard.
    delta : float
        Free-road exponent.
    v0, s0 : float or None
        Desired speed and jam distance; default the env's ``v_max`` and ``s0``.

    Raises
    ------
    TypeError
        If ``env`` is not a tailgating env, or for a parameter of the wrong type.
    ValueError
        For a parameter out of range.
    """
    base = unwrapped_env(env, TailgatingEnv, "tailgating.idm_controller")
    return IDMLaw(T, a_max, b, delta, base.v_max if v0 is None else v0,
                  base.s0 if s0 is None else s0)


class TimeGapLaw:
    """The constant-time-gap ACC law ``a = k₁·(g − d_safe(v)) + k₂·Δv`` (unclipped), with
    ``d_safe(v) = s₀ + h_safe·v`` (docs/domains.md §5.5, §5.7).

    Parameters
    ----------
    k1 : float
        Gap gain [1/s²] (≥ 0).
    k2 : float
        Relative-speed gain [1/s] (≥ 0); Δv = v_L − v.
    s0, h_safe : float
        The safe distance's jam distance [m] and time headway [s].
    """

    def __init__(self, k1: float, k2: float, s0: float, h_safe: float) -> None:
        self.k1 = check_positive(k1, "k1", allow_zero=True)
        self.k2 = check_positive(k2, "k2", allow_zero=True)
        self.s0, self.h_safe = float(s0), float(h_safe)

    def __call__(self, obs: FloatArray) -> FloatArray:
        """The ego acceleration for ``obs = (g, v, dv)``."""
        g, v, dv = obs
        return np.array([self.k1 * (g - float(safe_distance(v, self.s0, self.h_safe)))
                         + self.k2 * dv])


def time_gap_controller(env: gym.Env, k1: float = 0.1, k2: float = 0.5) -> TimeGapLaw:
    """The constant-time-gap law with the env's d_safe (docs/domains.md §5.7).

    Parameters
    ----------
    env : gymnasium.Env
        A :class:`~lazyrl.envs.tailgating.env.TailgatingEnv`, possibly wrapped.
    k1 : float
        Gap gain [1/s²].
    k2 : float
        Relative-speed gain [1/s]; Δv = v_L − v.

    Raises
    ------
    TypeError
        If ``env`` is not a tailgating env, or for a gain of the wrong type.
    ValueError
        For a negative gain.
    """
    base = unwrapped_env(env, TailgatingEnv, "tailgating.time_gap_controller")
    return TimeGapLaw(k1, k2, base.s0, base.h_safe)
