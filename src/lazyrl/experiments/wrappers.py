"""The start-state schedule as a Gymnasium wrapper (docs/design.md §7.1).

Figure 1 of the paper moves the start state as learning goes on (trials 1–20 at ±1,
then ±0.5, ±0.25, ±0.125, then again). A wrapper applies such a schedule to any agent's
``learn`` without the agent knowing: it turns every plain ``reset`` into
``reset(options={"state": schedule[i % n]})``. Its position lives in the wrapper, so it
survives repeated ``agent.learn(env, ...)`` calls on the same wrapped env.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np

from lazyrl._validation import as_finite_vector
from lazyrl.types import FloatArray


class StartSchedule(gym.Wrapper[Any, Any, Any, Any]):
    """Start each episode at the next state of a fixed, cycling schedule.

    Parameters
    ----------
    env : gymnasium.Env
        An env whose ``reset`` accepts ``options={"state": ...}`` (every lazyrl env).
    starts : sequence of array_like, shape (n_starts, state_dim)
        The start states, applied in order and cycling: episode ``i`` (counting every
        plain reset through this wrapper) starts at ``starts[i % n_starts]``.

    Attributes
    ----------
    position : int
        How many scheduled resets have happened; the next one uses
        ``starts[position % n_starts]``.

    Notes
    -----
    A ``reset`` that passes its own ``options`` takes precedence and does not advance the
    schedule (an evaluation episode from a fixed start must not shift the learning
    schedule). ``seed`` is passed through unchanged: agents seed only their first reset
    of an env (:class:`lazyrl.agents.BaseAgent`), the schedule fixes the start.

    Examples
    --------
    >>> import gymnasium as gym
    >>> env = StartSchedule(gym.make("Pendulum-v1"), [(0.1, 0.0), (-0.1, 0.0)])
    >>> env.next_start.tolist(), env.position
    ([0.1, 0.0], 0)
    """

    def __init__(self, env: gym.Env[Any, Any], starts: Sequence[Any]) -> None:
        super().__init__(env)
        if isinstance(starts, (str, bytes)) or len(starts) == 0:
            raise ValueError(f"starts must be a non-empty sequence of states, got {starts!r}")
        names = getattr(env.unwrapped, "state_names", ())
        first = np.asarray(starts[0], dtype=np.float64).reshape(-1)
        size = len(names) if names else int(first.size)
        self.starts: tuple[FloatArray, ...] = tuple(
            as_finite_vector(s, size, f"starts[{i}]") for i, s in enumerate(starts)
        )
        self.position = 0

    @property
    def next_start(self) -> FloatArray:
        """The state the next plain ``reset`` will start from (a copy)."""
        return self.starts[self.position % len(self.starts)].copy()

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        """Reset at the next scheduled start (or at ``options`` when given)."""
        if options:
            return self.env.reset(seed=seed, options=options)
        state = self.next_start
        self.position += 1
        return self.env.reset(seed=seed, options={"state": state})
