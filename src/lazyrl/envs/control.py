"""Shared pieces of the domains' reference control laws (docs/domains.md §2.8, §3.5, §4.7, §5.7).

The laws know nothing of agents: each is a plain callable ``law(obs) -> action`` (the
action before it is clipped into the env's box), built by a domain's ``*_controller``
function from an env's constants; :mod:`lazyrl.agents.reference` wraps them into agents.

* :func:`discrete_lqr` is the one discounted discrete-time LQR solver, behind the
  cart-centering, cart-pole and lane-following laws;
* :class:`LinearFeedback` is the law ``u = −K·x`` with its LQR cost-to-go (cart-centering,
  cart-pole);
* :func:`unwrapped_env` is the check every ``*_controller`` makes that it was given the env
  it was written for.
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
    """Discounted discrete-time LQR gain and cost matrix (docs/domains.md §2.8).

    The discounted Riccati equation
    ``P = Q + γAᵀPA − γ²AᵀPB (R + γBᵀPB)⁻¹ BᵀPA`` is the undiscounted one of the scaled
    system ``√γ·A``, ``√γ·B``, so it is solved with
    :func:`scipy.linalg.solve_discrete_are` on those (the √γ scaling of docs/domains.md §2.8).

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


class LinearFeedback:
    """The state-feedback law ``u = −K·x`` of an LQR problem, with its cost-to-go ``xᵀPx``.

    Parameters
    ----------
    K : (n_actions, n_states) array
        The gain.
    P : (n_states, n_states) array
        The Riccati solution: the (discounted) cost ``Σ γᵗ (xᵀQx + uᵀRu)`` of the law on
        the linear model is ``x₀ᵀ P x₀``.
    cost_scale : float
        The env's reward per step is ``−cost_scale·(xᵀQx + uᵀRu)`` (cart-centering's
        reward is its LQ cost times Δt, so its ``cost_scale`` is Δt).

    Examples
    --------
    >>> law = LinearFeedback.solve([[1.0, 0.05], [0.0, 1.0]], [[0.00125], [0.05]],
    ...                            np.diag([1.0, 0.0]), 1.0)
    >>> np.round(law(np.array([1.0, 0.0])), 4)
    array([-0.9653])
    """

    def __init__(self, K: ArrayLike, P: ArrayLike, cost_scale: float = 1.0) -> None:
        self.K: FloatArray = np.asarray(K, dtype=np.float64)
        self.P: FloatArray = np.asarray(P, dtype=np.float64)
        self.cost_scale = float(cost_scale)

    @classmethod
    def solve(
        cls, A: ArrayLike, B: ArrayLike, Q: ArrayLike, R: ArrayLike, gamma: float = 1.0,
        cost_scale: float = 1.0,
    ) -> LinearFeedback:
        """The LQR law of ``(A, B, Q, R, γ)`` (:func:`discrete_lqr`)."""
        K, P = discrete_lqr(A, B, Q, R, gamma)
        return cls(K, P, cost_scale)

    def __call__(self, obs: FloatArray) -> FloatArray:
        """``−K·obs``, unclipped."""
        return -self.K @ obs

    def predicted_return(self, obs: ArrayLike) -> float:
        """``−cost_scale·xᵀPx``: the return of the unclipped law from ``obs`` on the linear
        model (exact for γ = 1 when the model is the env's, the action never clips and the
        episode never fails)."""
        s = np.asarray(obs, dtype=np.float64)
        return float(-self.cost_scale * s @ self.P @ s)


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
