"""The fused real SARSA step of paper §2: one call for what an agent does per real step.

:func:`fused_sarsa_step` chains the greedy search at s′
(:meth:`~lazyrl.memory.acting.GreedySearch.greedy_one`), the exploration and the clip into
the action box, Q̂(s′, a′) (:meth:`~lazyrl.memory.neighbours.Smoother.value`) and the TD
update at (s, a) with novelty insertion (:func:`lazyrl.memory.learning.td_update`): the same
numbers as :meth:`InstanceQ.greedy_action <lazyrl.memory.InstanceQ.greedy_action>`,
:meth:`~lazyrl.memory.InstanceQ.predict` and :meth:`~lazyrl.memory.InstanceQ.update` in that
order, without their repeated validation (docs/design.md §3.9, §3.14).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Protocol

import numpy as np
from numpy.typing import ArrayLike

from lazyrl.memory.acting import GreedySearch
from lazyrl.memory.learning import Learner, UpdateResult, td_update
from lazyrl.types import FloatArray

__all__ = ["fused_sarsa_step"]


class SarsaMemory(Learner, Protocol):
    """What the fused step reads of a memory: its parts and its input checks."""

    search: GreedySearch
    obs_dim: int
    act_dim: int

    def _rows(self, x: ArrayLike, dim: int, name: str) -> FloatArray: ...

    def _scale_one(self, obs: ArrayLike, action: ArrayLike) -> FloatArray | None: ...


def fused_sarsa_step(
    mem: SarsaMemory, obs: ArrayLike, action: ArrayLike, reward: float, next_obs: ArrayLike,
    terminated: bool, gamma: float, explore_fn: Callable[[FloatArray], Any] | None = None,
) -> tuple[FloatArray | None, UpdateResult]:
    """:meth:`InstanceQ.sarsa_step <lazyrl.memory.InstanceQ.sarsa_step>`.

    ``a′ = clip(explore_fn(greedy(s′)))`` (the greedy action when ``explore_fn`` is None),
    ``target = r + γ Q̂(s′, a′)``, then the update at (s, a); a terminal step does not
    search, bootstraps nothing and returns ``a′ = None``.
    """
    t_r, g = float(reward), float(gamma)
    if not (np.isfinite(t_r) and 0.0 <= g <= 1.0):
        raise ValueError(f"need a finite reward and 0 <= gamma <= 1, got {reward!r}, {gamma!r}")
    z = mem._scale_one(obs, action)
    if z is None:
        raise ValueError("sarsa_step takes one (obs, action)")
    if terminated:
        return None, td_update(mem, z, t_r, "novelty")
    search = mem.search
    s2 = mem._rows(next_obs, mem.obs_dim, "next_obs")[0]
    a_greedy, _ = search.greedy_one(search.obs_scaler.transform(s2))
    a2 = a_greedy if explore_fn is None else np.asarray(explore_fn(a_greedy), dtype=np.float64)
    a2 = np.clip(a2.reshape(mem.act_dim), search.act_scaler.low, search.act_scaler.high)
    z2 = mem._scale_one(s2, a2)
    assert z2 is not None  # one row each by construction
    return a2, td_update(mem, z, t_r + g * mem.smoothing.value(mem.store, z2), "novelty")
