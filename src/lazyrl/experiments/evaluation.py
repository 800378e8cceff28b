"""Greedy evaluation, the zero-action baseline and the normalized score (docs/domains.md §7.2).

Evaluation runs the deterministic policy without learning, from fixed start states or
from fixed env seeds, so that scores taken at different points of learning (and by
different agents) are measured on the same episodes. The normalized score

.. math:: \\text{score} = \\frac{R - R_\\text{zero}}{R_\\text{ref} - R_\\text{zero}}

puts the zero-action policy at 0 and the reference controller (LQR, IDM) at 1, which
makes the domains comparable.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import gymnasium as gym
import numpy as np
from numpy.typing import ArrayLike

from lazyrl.types import FloatArray

EVAL_SEED_BASE = 1000
"""Env seeds of evaluation episodes from fixed starts: 1000, 1001, ... (docs/domains.md §7.2)."""


class Policy(Protocol):
    """Anything with a ``predict`` like :class:`lazyrl.types.Agent`'s."""

    def predict(self, obs: Any, deterministic: bool = True) -> FloatArray:
        """Return the action for one observation."""
        ...


class ZeroPolicy:
    """The zero-action policy ("hold speed / no steering", docs/domains.md §7.2).

    Parameters
    ----------
    action_space : gymnasium.spaces.Box
        The action zero is clipped into this box (so a box without 0 gets its nearest
        point).
    """

    def __init__(self, action_space: gym.spaces.Box) -> None:
        low = np.asarray(action_space.low, dtype=np.float64)
        high = np.asarray(action_space.high, dtype=np.float64)
        self.action: FloatArray = np.clip(np.zeros(action_space.shape), low, high)

    def predict(self, obs: Any, deterministic: bool = True) -> FloatArray:
        """Return the (clipped) zero action, whatever the observation."""
        return self.action.copy()


def _episodes(
    starts: Sequence[ArrayLike] | None, seeds: Sequence[int] | None
) -> list[tuple[int | None, dict[str, Any] | None]]:
    if starts is None and seeds is None:
        raise ValueError("evaluation needs fixed starts or fixed seeds; got neither")
    if starts is not None:
        if len(starts) == 0:
            raise ValueError("evaluation starts must not be empty")
        if seeds is not None and len(seeds) != len(starts):
            raise ValueError(
                f"evaluation seeds ({len(seeds)}) and starts ({len(starts)}) differ in length"
            )
        env_seeds = (
            list(seeds) if seeds is not None else [EVAL_SEED_BASE + i for i in range(len(starts))]
        )
        return [
            (s, {"state": np.asarray(x, dtype=np.float64)})
            for s, x in zip(env_seeds, starts, strict=True)
        ]
    assert seeds is not None  # both None was refused above
    if len(seeds) == 0:
        raise ValueError("evaluation seeds must not be empty")
    return [(int(s), None) for s in seeds]


@dataclass(frozen=True)
class Episode:
    """What one greedy episode gave: its undiscounted return, its length, and whether it
    ended by the env's ``terminated`` (a failure in every lazyrl domain, docs/domains.md
    §7.1) rather than by its time limit."""

    ret: float
    length: int
    terminated: bool


def run_episode(
    policy: Policy,
    env: gym.Env[Any, Any],
    seed: int | None = None,
    options: dict[str, Any] | None = None,
    max_steps: int = 100_000,
) -> float:
    """Run one greedy episode and return its undiscounted return (docs/domains.md §7.1).

    Raises
    ------
    RuntimeError
        If the episode neither terminates nor truncates within ``max_steps`` (an env
        without a time limit).
    """
    return run_greedy_episode(policy, env, seed, options, max_steps).ret


def run_greedy_episode(
    policy: Policy,
    env: gym.Env[Any, Any],
    seed: int | None = None,
    options: dict[str, Any] | None = None,
    max_steps: int = 100_000,
) -> Episode:
    """:func:`run_episode`, returning the episode's length and how it ended as well.

    Raises
    ------
    RuntimeError
        As :func:`run_episode`.
    """
    obs, _ = env.reset(seed=seed, options=options)
    total = 0.0
    for n in range(1, max_steps + 1):
        obs, reward, terminated, truncated, _ = env.step(policy.predict(obs, deterministic=True))
        total += float(reward)
        if terminated or truncated:
            return Episode(total, n, bool(terminated))
    raise RuntimeError(
        f"an evaluation episode ran {max_steps} steps without ending; "
        "give the env a time limit (max_episode_steps)"
    )


def evaluate(
    agent: Policy,
    env: gym.Env[Any, Any],
    starts: Sequence[ArrayLike] | None = None,
    seeds: Sequence[int] | None = None,
) -> list[float]:
    """Greedy episodes of ``agent`` on ``env``, without learning (docs/domains.md §7.2).

    Parameters
    ----------
    agent : Agent
        Acts through ``predict(obs, deterministic=True)``; ``learn`` is never called.
    env : gymnasium.Env
        A separate evaluation env (resetting the learning env with a seed would change
        its random stream, and so what the agent learns next).
    starts : sequence of array_like, shape (n_episodes, state_dim), optional
        One episode from each start state, ``reset(seed=1000 + i, options={"state": ...})``
        (the seed fixes any process noise).
    seeds : sequence of int, optional
        One episode from each env seed (``reset(seed=...)``), or the seeds to pair with
        ``starts``.

    Returns
    -------
    list of float
        The undiscounted return of each episode, in order.

    Notes
    -----
    If the agent has a ``numpy.random.Generator`` in ``rng`` (every ``BaseAgent``), its
    state is restored afterwards: evaluating does not change what the agent does next.
    """
    return [e.ret for e in evaluate_episodes(agent, env, starts=starts, seeds=seeds)]


def evaluate_episodes(
    agent: Policy,
    env: gym.Env[Any, Any],
    starts: Sequence[ArrayLike] | None = None,
    seeds: Sequence[int] | None = None,
) -> list[Episode]:
    """:func:`evaluate`, returning each episode's :class:`Episode` (its return, length and
    whether it failed) instead of its return alone."""
    episodes = _episodes(starts, seeds)
    rng = getattr(agent, "rng", None)
    saved = rng.bit_generator.state if isinstance(rng, np.random.Generator) else None
    try:
        return [run_greedy_episode(agent, env, seed, options) for seed, options in episodes]
    finally:
        if saved is not None:
            assert isinstance(rng, np.random.Generator)
            rng.bit_generator.state = saved


def zero_action_return(
    env: gym.Env[Any, Any],
    starts: Sequence[ArrayLike] | None = None,
    seeds: Sequence[int] | None = None,
) -> list[float]:
    """Returns of the zero-action policy over the same episodes as :func:`evaluate`.

    Returns
    -------
    list of float
        One return per episode: the ``R_zero`` of :func:`normalized_score`.
    """
    if not isinstance(env.action_space, gym.spaces.Box):
        raise TypeError(f"the zero-action policy needs a Box action space, got {env.action_space}")
    return evaluate(ZeroPolicy(env.action_space), env, starts=starts, seeds=seeds)


def normalized_score(returns: ArrayLike, r_zero: float, r_ref: float) -> FloatArray:
    """The normalized score ``(R − R_zero) / (R_ref − R_zero)`` (docs/domains.md §7.2).

    Parameters
    ----------
    returns : array_like, any shape
        Returns ``R`` (e.g. mean eval returns).
    r_zero : float
        The zero-action policy's mean return over the same episodes (score 0).
    r_ref : float
        The reference controller's mean return over the same episodes (score 1).

    Returns
    -------
    ndarray, same shape as ``returns``
        The scores; NaN everywhere when ``r_ref == r_zero`` (the score is undefined) or
        when an input is NaN.

    Examples
    --------
    >>> normalized_score([-10.0, -2.0, -6.0], r_zero=-10.0, r_ref=-2.0).tolist()
    [0.0, 1.0, 0.5]
    """
    r = np.asarray(returns, dtype=np.float64)
    span = float(r_ref) - float(r_zero)
    if span == 0.0 or not np.isfinite(span):
        return np.full(r.shape, np.nan)
    out: FloatArray = (r - float(r_zero)) / span
    return out
