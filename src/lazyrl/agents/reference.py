"""Reference agents that do not learn: ``random`` for any env, and the domains' control laws.

The laws themselves live beside their envs and know nothing of agents (docs/design.md §2.1:
each domain package of :mod:`lazyrl.envs` holds its env, its dynamics and its reference
control law); :class:`ControllerAgent` wraps a law into an agent that clips its action into
the env's box. The registered ones are :class:`LQRAgent` (``lqr``: cart-centering,
cart-pole, lane following), :class:`IDMAgent` (``idm``) and :class:`TimeGapAgent`
(``time-gap``) for tailgating.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from numpy.typing import ArrayLike

from lazyrl._validation import check_seed
from lazyrl.agents.base import BaseAgent
from lazyrl.envs import cart_centering, cart_pole, lane_following, tailgating
from lazyrl.types import FloatArray

Law = Callable[[FloatArray], ArrayLike]
"""A control law: the action for one observation, before it is clipped into the box."""


class ReferenceAgent(BaseAgent):
    """Base of the non-learning controllers: ``learn`` only runs (and logs) trials.

    Observations are clipped into the observation space (:meth:`BaseAgent.predict`), so a
    controller's closed-form law never sees the huge values that would overflow it.
    """

    def __init__(self, env: gym.Env, seed: int | None = None) -> None:
        super().__init__(env, check_seed(seed))

    def _act(self, obs: FloatArray) -> FloatArray:
        return self._policy(obs, deterministic=True)


class RandomAgent(ReferenceAgent):
    """Uniform random actions over the action box (every env).

    Parameters
    ----------
    env : gymnasium.Env
        Any env with a finite one-dimensional Box action space.
    seed : int or None
        Seeds the action stream.
    """

    agent_name = "random"

    def __init__(self, env: gym.Env, seed: int | None = None) -> None:
        super().__init__(env, seed)
        if not (np.all(np.isfinite(self.action_low)) and np.all(np.isfinite(self.action_high))):
            raise ValueError("the random agent needs a finite action box")

    def _policy(self, obs: FloatArray, deterministic: bool) -> FloatArray:
        return self.rng.uniform(self.action_low, self.action_high)

    def _act(self, obs: FloatArray) -> FloatArray:
        return self._policy(obs, deterministic=False)


class ControllerAgent(ReferenceAgent):
    """An agent acting by a control law: ``action = clip(law(obs), action box)``.

    A subclass names the function that builds its law, ``controller(env, **params)``; the
    agent's parameters are that function's, declared and documented there once (the class's
    signature is the controller's with ``seed`` added, so :func:`lazyrl.make_agent` checks
    them and ``lazyrl list`` shows them).

    Parameters
    ----------
    env : gymnasium.Env
        An env the controller accepts, possibly wrapped.
    seed : int or None
        Unused by the (deterministic) law; seeds the env's first reset when the agent runs
        trials.
    **params
        The controller's parameters.

    Attributes
    ----------
    law : callable
        The law, ``law(obs) -> action`` (e.g. a
        :class:`~lazyrl.envs.control.LinearFeedback` holding the LQR gain ``K`` and
        cost-to-go ``P``).
    """

    controller: ClassVar[Callable[..., Law]]

    def __init__(self, env: gym.Env, seed: int | None = None, **params: Any) -> None:
        super().__init__(env, seed)
        self.law: Law = type(self).controller(env, **params)

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        own = inspect.signature(cls.controller)
        env, *rest = own.parameters.values()
        seed = inspect.Parameter("seed", inspect.Parameter.POSITIONAL_OR_KEYWORD, default=None,
                                 annotation="int | None")
        cls.__signature__ = own.replace(  # type: ignore[attr-defined]
            parameters=[env, seed, *rest], return_annotation="None")

    def _policy(self, obs: FloatArray, deterministic: bool) -> FloatArray:
        return np.clip(np.atleast_1d(self.law(obs)), self.action_low, self.action_high)


_LQR_BY_ENV: tuple[tuple[type[gym.Env], Callable[[gym.Env, float], Law]], ...] = (
    (cart_centering.CartCenteringEnv, cart_centering.lqr_controller),
    (cart_pole.ContinuousCartPoleEnv, cart_pole.lqr_controller),
    (lane_following.LaneFollowingEnv, lane_following.lqr_controller),
)
"""The LQR law of each domain that has one (a subclass of an env takes its law)."""


def lqr_controller(env: gym.Env, gamma: float = 1.0) -> Law:
    """The LQR reference law that fits ``env``: cart-centering's, cart-pole's (about upright)
    or lane following's (plus curvature feed-forward).

    Parameters
    ----------
    env : gymnasium.Env
        A cart-centering, cart-pole or lane-following env, possibly wrapped.
    gamma : float
        Discount of the LQR objective in (0, 1]; 1 (undiscounted) for the reference line.

    Raises
    ------
    ValueError
        For an env without an LQR reference.
    """
    base = env.unwrapped
    for env_type, controller in _LQR_BY_ENV:
        if isinstance(base, env_type):
            return controller(env, gamma)
    known = ", ".join(sorted(env_type.__name__ for env_type, _ in _LQR_BY_ENV))
    raise ValueError(
        f"the lqr agent has no controller for {type(base).__name__}; it knows {known}"
    )


class LQRAgent(ControllerAgent):
    """The ``lqr`` reference: the LQR law of the env's domain (:func:`lqr_controller`)."""

    agent_name = "lqr"
    controller = staticmethod(lqr_controller)


class IDMAgent(ControllerAgent):
    """The ``idm`` reference for tailgating: the Intelligent Driver Model
    (:func:`lazyrl.envs.tailgating.idm_controller`)."""

    agent_name = "idm"
    controller = staticmethod(tailgating.idm_controller)


class TimeGapAgent(ControllerAgent):
    """The ``time-gap`` reference for tailgating: the constant-time-gap ACC law
    (:func:`lazyrl.envs.tailgating.time_gap_controller`)."""

    agent_name = "time-gap"
    controller = staticmethod(tailgating.time_gap_controller)


def make_lqr(env: gym.Env, seed: int | None = None, **params: Any) -> LQRAgent:
    """The ``lqr`` agent for ``env``, an :class:`LQRAgent` (this factory predates the class).

    Raises
    ------
    ValueError
        For an env without an LQR reference.
    """
    return LQRAgent(env, seed, **params)
