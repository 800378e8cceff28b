"""Compile a run's kernels once, before its cells go to the worker processes
(docs/performance.md, "Compilation").

lazyrl's kernels are compiled by numba the first time each is called with a new kind of
argument (one set per ψ and state dimension) and cached on disk; later processes load them
in well under a second. A fresh install has an empty cache, and every worker of a parallel
run then compiles the same kernels at the same time: on this project's machine that was
about 90 s of CPU per process for cart-centering and cart-pole alone, billed to the first
trials' ``ms_per_step``. :func:`warm_kernels` runs each distinct (env, agent) of the run for
a few steps in the calling process first, so the kernels are compiled once and the workers
load them. The agents and envs it makes are thrown away; no cell's numbers change.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

from gymnasium.wrappers import TimeLimit

WARM_STEPS = 5
"""Real steps per distinct (env, agent): every kernel of a learning step runs in the first
few (the memory's searches and updates, a planning round, the model's update)."""


def _key(task: Any) -> tuple[str, str, str, str]:
    return (str(task.env.spec.id), repr(sorted(task.env.kwargs.items())),
            str(task.agent.spec.name), repr(sorted(task.agent.params.items())))


def warm_kernels(tasks: Sequence[Any]) -> float:
    """Run each distinct (env, agent) among the learning ``tasks`` for :data:`WARM_STEPS`
    steps in this process, compiling (or loading) the kernels they call; returns the
    seconds it took. Tasks without an agent (the baselines) are skipped, and one that fails
    here is left to fail in its cell, where the run reports it."""
    start = time.perf_counter()
    seen: set[tuple[str, str, str, str]] = set()
    for task in tasks:
        if getattr(task, "agent", None) is None or getattr(task, "env", None) is None:
            continue
        key = _key(task)
        if key in seen:
            continue
        seen.add(key)
        try:
            env = TimeLimit(task.env.make(), max_episode_steps=WARM_STEPS)
            try:
                task.agent.make(env, seed=0).learn(env, trials=1)
            finally:
                env.close()
        except Exception:  # the cell itself will fail and report why
            continue
    return time.perf_counter() - start


__all__ = ["WARM_STEPS", "warm_kernels"]
