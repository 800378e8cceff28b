"""Shared pieces of the domains' reference controllers (DOMAINS.md §5).

:func:`discrete_lqr` is the one discounted discrete-time LQR solver behind
:class:`~lazyrl.envs.cart_centering.CartCenteringLQR`,
:class:`~lazyrl.envs.cart_pole.CartPoleLQR` and
:func:`~lazyrl.envs.lane_following.lqr_gain`; :func:`unwrapped_env` is the check every
controller makes that it was given the env it was written for.
"""

from __future__ import annotations

from typing import TypeVar

import gymnasium as gym
import numpy as np
import scipy.linalg
from numpy.typing import ArrayLike

from lazyrl.types import FloatArray

_Env = TypeVar("_Env", bound=gym.Env)


def discrete_lqr(
    A: ArrayLike, B: ArrayLike, Q: ArrayLike, R: ArrayLike, gamma: float = 1.0
) -> tuple[FloatArray, FloatArray]:
    """Discounted discrete-time LQR gain and cost matrix (DOMAINS.md §5).

    The discounted Riccati equation
    ``P = Q + γAᵀPA − γ²AᵀPB (R + γBᵀPB)⁻¹ BᵀPA`` is the undiscounted one of the scaled
    system ``√γ·A``, ``√γ·B``, so it is solved with
    :func:`scipy.linalg.solve_discrete_are` on those (the √γ scaling of DOMAINS.md §5).

    .. math:: K = \\gamma (R + \\gamma B^\\top P B)^{-1} B^\\top P A,\\qquad u = -Kx

    Parameters
    ----------
    A : (n_states, n_states) array_like
        Discrete-time state matrix.
    B : (n_states, n_actions) array_like
        Discrete-time input matrix.
    Q : (n_states, n_states) array_like
        State weight (symmetric, positive semi-definite).
    R : (n_actions, n_actions) array_like or float
        Action weight (symmetric, positive definite); a scalar for one action.
    gamma : float
        Discount in (0, 1]; 1 is the undiscounted problem.

    Returns
    -------
    K : (n_actions, n_states) array
        The gain of ``u = −K x``.
    P : (n_states, n_states) array
        The cost-to-go ``xᵀPx`` of the (unclipped) policy.

    Examples
    --------
    >>> import numpy as np
    >>> A, B = [[1.0, 0.05], [0.0, 1.0]], [[0.00125], [0.05]]  # cart-centering, Δt = 0.05
    >>> K, P = discrete_lqr(A, B, np.diag([1.0, 0.0]), 1.0)
    >>> np.round(K, 4)
    array([[0.9653, 1.3894]])
    """
    root = float(np.sqrt(gamma))
    A_g = root * np.asarray(A, dtype=np.float64)
    B_g = root * np.asarray(B, dtype=np.float64)
    Q_ = np.asarray(Q, dtype=np.float64)
    R_ = np.atleast_2d(np.asarray(R, dtype=np.float64))
    P = scipy.linalg.solve_discrete_are(A_g, B_g, Q_, R_)
    K = np.linalg.solve(R_ + B_g.T @ P @ B_g, B_g.T @ P @ A_g)
    return K, P


def unwrapped_env(env: gym.Env, env_type: type[_Env], who: str, what: str | None = None) -> _Env:
    """``env.unwrapped`` if it is an ``env_type``, else ``TypeError`` naming ``who`` and it.

    Parameters
    ----------
    env : gymnasium.Env
        The env a controller was given, possibly wrapped.
    env_type : type
        The env class the controller needs.
    who : str
        The controller's name, for the message.
    what : str or None
        How the message names the env needed; default ``env_type.__name__``.

    Raises
    ------
    TypeError
        If the unwrapped env is not an ``env_type``.
    """
    base = env.unwrapped
    if not isinstance(base, env_type):
        needed = env_type.__name__ if what is None else what
        raise TypeError(f"{who} needs a {needed}, got {type(base).__name__}")
    return base
