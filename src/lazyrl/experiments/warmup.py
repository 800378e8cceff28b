"""Compile a run's kernels once, before its cells go to the worker processes
(docs/performance.md, "Compilation").

lazyrl's kernels are compiled by numba the first time each is called with a new kind of
argument (one set per ψ and state dimension) and cached on disk; later processes load them
in well under a second. A fresh install has an empty cache, and every worker of a parallel
run then compiles the same kernels at the same time: on this project's machine that was
about 90 s of CPU per process for cart-centering and cart-pole alone, billed to the first
trials' ``ms_per_step``. :func:`warm_kernels` runs each distinct kind of (env, agent) of the
run for a hundred-odd steps in the calling process first, so the kernels are compiled once
and the workers load them. The agents and envs it makes are thrown away; no cell's numbers change.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

from gymnasium.wrappers import TimeLimit

WARM_STEPS = 120
"""Real steps per distinct kind of (env, agent), in trials of at most :data:`WARM_TRIAL`
steps: enough for the memory to build its first tree, for planning rounds to back up and
score candidates, and (on most domains) for a terminal step, whose model update takes
another kernel (measured: with 5 steps, a ps cell's first trial still compiled for 10 s)."""
WARM_TRIAL = 40

_KERNEL_SETTINGS = ("planner", "smoother", "kernel")
"""The settings that choose which kernels an agent calls (its budget and the like do not)."""


def _key(task: Any) -> tuple[str, ...]:
    spec = task.agent.spec
    settings = {**dict(spec.defaults), **task.agent.params}
    factory = spec.factory if isinstance(spec.factory, str) else repr(spec.factory)
    return (str(task.env.spec.id), repr(sorted(task.env.kwargs.items())), factory,
            *(repr(settings.get(name)) for name in _KERNEL_SETTINGS))


def warm_kernels(tasks: Sequence[Any]) -> float:
    """Run each distinct kind of (env, agent) among the learning ``tasks`` (:func:`_key`:
    the env, the agent's class and the settings that choose its kernels) for
    :data:`WARM_STEPS` steps in this process, compiling (or loading) the kernels they call;
    returns the seconds it took. Tasks without an agent (the baselines) are skipped, and one
    that fails here is left to fail in its cell, where the run reports it."""
    start = time.perf_counter()
    seen: set[tuple[str, ...]] = set()
    for task in tasks:
        if getattr(task, "agent", None) is None or getattr(task, "env", None) is None:
            continue
        key = _key(task)
        if key in seen:
            continue
        seen.add(key)
        try:
            env = TimeLimit(task.env.make(), max_episode_steps=WARM_TRIAL)
            try:
                agent = task.agent.make(env, seed=0)
                for _ in range(2 * WARM_STEPS // WARM_TRIAL):  # (a bound, whatever learn does)
                    if sum(r["length"] for r in agent.history_) >= WARM_STEPS:
                        break
                    agent.learn(env, trials=1)
            finally:
                env.close()
        except Exception:  # the cell itself will fail and report why
            continue
    return time.perf_counter() - start


__all__ = ["WARM_STEPS", "WARM_TRIAL", "warm_kernels"]
