"""Reference agents that do not learn: ``random`` for any env and the ``lqr`` dispatcher.

The domain controllers themselves live beside their envs (DESIGN.md: ``envs/`` holds
each domain's env, structure and reference controller); ``make_lqr`` picks the one
that fits the env it is given.
"""

from __future__ import annotations

import importlib
from typing import Any

import gymnasium as gym
import numpy as np

from lazyrl._validation import check_seed
from lazyrl.agents.base import BaseAgent
from lazyrl.types import Agent, FloatArray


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

    def __init__(self, env: gym.Env, seed: int | None = None) -> None:
        super().__init__(env, seed)
        if not (np.all(np.isfinite(self.action_low)) and np.all(np.isfinite(self.action_high))):
            raise ValueError("the random agent needs a finite action box")

    def _policy(self, obs: FloatArray, deterministic: bool) -> FloatArray:
        return self.rng.uniform(self.action_low, self.action_high)

    def _act(self, obs: FloatArray) -> FloatArray:
        return self._policy(obs, deterministic=False)


_LQR_BY_ENV: dict[str, str] = {
    "CartCenteringEnv": "lazyrl.envs.cart_centering:CartCenteringLQR",
    "CartCenteringSmallEnv": "lazyrl.envs.cart_centering:CartCenteringLQR",
    "ContinuousCartPoleEnv": "lazyrl.envs.cart_pole:CartPoleLQR",
    "LaneFollowingEnv": "lazyrl.envs.lane_following:LaneFollowingLQR",
}


def make_lqr(env: gym.Env, seed: int | None = None, **params: Any) -> Agent:
    """Build the LQR reference controller that fits ``env`` (cart-centering, cart-pole,
    lane following).

    Raises
    ------
    ValueError
        For an env without an LQR reference.
    """
    kind = type(env.unwrapped).__name__
    target = _LQR_BY_ENV.get(kind)
    if target is None:
        raise ValueError(
            f"the lqr agent has no controller for {kind}; it knows {', '.join(sorted(_LQR_BY_ENV))}"
        )
    module, _, attr = target.partition(":")
    return getattr(importlib.import_module(module), attr)(env, seed=seed, **params)
