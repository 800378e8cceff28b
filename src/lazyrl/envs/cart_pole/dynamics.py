"""The cart-pole dynamics and constants as pure functions (docs/domains.md §3.1–§3.3).

Gymnasium's frictionless cart-pole equations (correct without friction, Florian 2007),
explicit Euler with τ = 0.02 s, one decision per Euler step, and a bounded continuous
force. :func:`transition`, :func:`reward` and :func:`terminal` hold the true dynamics for
the env, tests and the DPN structure (whose exact features are in docs/domains.md §3.4);
:func:`linearize` is the model of the LQR reference.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from types import MappingProxyType

import numpy as np
from numpy.typing import ArrayLike, NDArray

from lazyrl.types import FloatArray

GRAVITY = 9.8  # g [m/s²], Gymnasium's value
MASSCART = 1.0  # m_c [kg]
MASSPOLE = 0.1  # m_p [kg]
LENGTH = 0.5  # l [m]: HALF the pole's length (the pivot-to-centre distance)
TAU = 0.02  # Euler step τ [s] = one decision
FORCE_MAX = 10.0  # |F| ≤ 10 N, Gymnasium's force_mag
X_THRESHOLD = 2.4  # |x| > 2.4 m fails
THETA_THRESHOLD = 12 * 2 * math.pi / 360  # |θ| > 12° (0.2094 rad, Gymnasium's exact value) fails
COST_WEIGHTS = (0.01, 0.01, 1.0, 0.1, 0.001)  # on x², ẋ², θ², θ̇², (F/F_max)² (docs/domains.md §3.3)
PHYSICS: Mapping[str, float] = MappingProxyType(
    {"tau": TAU, "gravity": GRAVITY, "masscart": MASSCART, "masspole": MASSPOLE, "length": LENGTH}
)
"""The model's constants by the keyword names of :func:`transition` (its defaults): what
:func:`linearize` takes and ``ContinuousCartPoleEnv.physics()`` returns."""


def transition(
    state: ArrayLike,
    force: ArrayLike,
    *,
    tau: float = TAU,
    gravity: float = GRAVITY,
    masscart: float = MASSCART,
    masspole: float = MASSPOLE,
    length: float = LENGTH,
) -> FloatArray:
    """One explicit-Euler step of Gymnasium's frictionless cart-pole (docs/domains.md §3.1).

    .. math::

        T = \\frac{F + m_p l \\dot\\theta^2 \\sin\\theta}{M},\\quad
        \\ddot\\theta = \\frac{g \\sin\\theta - \\cos\\theta\\, T}
                            {l\\,(4/3 - m_p \\cos^2\\theta / M)},\\quad
        \\ddot x = T - \\frac{m_p l \\ddot\\theta \\cos\\theta}{M}

    then ``x += τẋ, ẋ += τẍ, θ += τθ̇, θ̇ += τθ̈`` with the old values on the right.

    Parameters
    ----------
    state : (..., 4) array_like
        ``(x, ẋ, θ, θ̇)``, θ = 0 upright, positive θ leaning towards +x.
    force : (..., 1) array_like
        The force F [N] on the cart (not clipped here).
    tau, gravity, masscart, masspole, length : float
        Constants; ``length`` is half the pole length.

    Returns
    -------
    next_state : (..., 4) float64 array
    """
    s = np.asarray(state, dtype=np.float64)
    f = np.asarray(force, dtype=np.float64)[..., 0]
    x, x_dot, theta, theta_dot = s[..., 0], s[..., 1], s[..., 2], s[..., 3]
    total_mass = masscart + masspole
    polemass_length = masspole * length
    cos, sin = np.cos(theta), np.sin(theta)
    temp = (f + polemass_length * theta_dot**2 * sin) / total_mass
    theta_acc = (gravity * sin - cos * temp) / (
        length * (4.0 / 3.0 - masspole * cos**2 / total_mass)
    )
    x_acc = temp - polemass_length * theta_acc * cos / total_mass
    return np.stack(
        (
            x + tau * x_dot,
            x_dot + tau * x_acc,
            theta + tau * theta_dot,
            theta_dot + tau * theta_acc,
        ),
        axis=-1,
    )


def terminal(
    next_state: ArrayLike,
    x_threshold: float = X_THRESHOLD,
    theta_threshold: float = THETA_THRESHOLD,
) -> NDArray[np.bool_]:
    """True where the cart left the track (``|x| > x_threshold``) or the pole fell
    (``|θ| > theta_threshold``), the two failures of docs/domains.md §3.3.

    Parameters
    ----------
    next_state : (..., 4) array_like

    Returns
    -------
    (...) bool array
    """
    s = np.asarray(next_state, dtype=np.float64)
    return (np.abs(s[..., 0]) > x_threshold) | (np.abs(s[..., 2]) > theta_threshold)


def running_cost(
    state: ArrayLike,
    force: ArrayLike,
    weights: ArrayLike = COST_WEIGHTS,
    force_max: float = FORCE_MAX,
) -> FloatArray:
    """``w_x x² + w_ẋ ẋ² + w_θ θ² + w_θ̇ θ̇² + w_F (F/F_max)²`` on the state before the step.

    Returns
    -------
    (...) float64 array
    """
    s = np.asarray(state, dtype=np.float64)
    f = np.asarray(force, dtype=np.float64)[..., 0] / force_max
    w = np.asarray(weights, dtype=np.float64)
    return np.asarray((s * s) @ w[:4] + w[4] * f * f, dtype=np.float64)


def reward(
    state: ArrayLike,
    force: ArrayLike,
    next_state: ArrayLike,
    *,
    weights: ArrayLike = COST_WEIGHTS,
    force_max: float = FORCE_MAX,
    x_threshold: float = X_THRESHOLD,
    theta_threshold: float = THETA_THRESHOLD,
    penalty: float = 100.0,
) -> FloatArray:
    """Running cost plus an additive failure penalty (docs/domains.md §1.4, §3.3).

    .. math:: r = -(\\theta^2 + 0.1\\dot\\theta^2 + 0.01\\dot x^2 + 0.01 x^2
              + 0.001 (F/10)^2) - 100\\cdot\\mathrm{failure}(s')

    Returns
    -------
    (...) float64 array
    """
    failed = terminal(next_state, x_threshold, theta_threshold).astype(np.float64)
    return -running_cost(state, force, weights, force_max) - penalty * failed


def linearize(physics: Mapping[str, float] = PHYSICS) -> tuple[FloatArray, FloatArray]:
    """Analytic Jacobians of :func:`transition` at the upright equilibrium (0, 0, 0, 0), F = 0.

    With ``M = m_c + m_p`` and ``d₀ = 4/3 − m_p/M``: ``∂θ̈/∂θ = g/(l d₀)``,
    ``∂θ̈/∂F = −1/(M l d₀)``, ``∂ẍ/∂θ = −m_p g/(M d₀)``, ``∂ẍ/∂F = 1/M + m_p/(M² d₀)``;
    the Euler step gives ``A_d = I + τ·A_c``, ``B_d = τ·B_c``.

    Parameters
    ----------
    physics : mapping of str to float
        Some or all of :data:`PHYSICS`'s keys, as :func:`transition` takes them (an env's
        ``physics()``); the others keep :data:`PHYSICS`'s values.

    Returns
    -------
    A_d : (4, 4) array
    B_d : (4, 1) array
    """
    unknown = set(physics) - set(PHYSICS)
    if unknown:
        raise TypeError(f"linearize: unknown physics constant(s) {sorted(unknown)}")
    p = {**PHYSICS, **physics}
    tau, gravity, length = p["tau"], p["gravity"], p["length"]
    masscart, masspole = p["masscart"], p["masspole"]
    total_mass = masscart + masspole
    d0 = 4.0 / 3.0 - masspole / total_mass
    A_c = np.zeros((4, 4))
    A_c[0, 1] = 1.0
    A_c[2, 3] = 1.0
    A_c[3, 2] = gravity / (length * d0)
    A_c[1, 2] = -masspole * gravity / (total_mass * d0)
    B_c = np.zeros((4, 1))
    B_c[3, 0] = -1.0 / (total_mass * length * d0)
    B_c[1, 0] = 1.0 / total_mass + masspole / (total_mass**2 * d0)
    return np.eye(4) + tau * A_c, tau * B_c
