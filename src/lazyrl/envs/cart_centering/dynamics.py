"""The cart-centering dynamics as pure functions (docs/domains.md §2.2, §2.3).

The exact zero-order-hold discretisation of the double integrator: the next position is
linear in {x, v, a} and the next velocity in {v, a} — the paper's DPN features
(docs/domains.md §2.7).
These functions hold the true dynamics for the env, for tests and for the DPN structure.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg
from numpy.typing import ArrayLike, NDArray

from lazyrl._validation import check_positive
from lazyrl.types import FloatArray


def zoh_matrices(dt: float) -> tuple[FloatArray, FloatArray]:
    """Exact zero-order-hold discretisation of the double integrator (docs/domains.md §2.2).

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
    """One zero-order-hold step ``x' = x + Δt·v + ½Δt²·a``, ``v' = v + Δt·a``
    (docs/domains.md §2.2).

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
    """``inWorld = 1[|x| ≤ x_max and |v| ≤ v_max]``, bounds inclusive (docs/domains.md §2.3).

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
    """True where the successor has left the world (the only failure, docs/domains.md §2.3).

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
    """Running cost on the state before the step plus an additive exit penalty
    (docs/domains.md §1.4, §2.3).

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
