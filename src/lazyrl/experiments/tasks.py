"""The units of parallel work of a run, and the task list built from an experiment.

A run is a list of independent tasks, each seeded on its own, so that their numbers do
not depend on how many run at once or in which order (docs/design.md
§7.2). There are three kinds:

- :class:`CellTask`: one agent learning one env for one seed (the rows of ``trials.csv``),
  greedy-evaluated on a schedule when the experiment asks for it;
- :class:`LineTask`: a reference controller run through the same start schedule, drawn
  as a line on the plots;
- :class:`BaselineTask`: the zero-action and reference returns of an env's evaluation
  episodes, the bottom and the top of its normalized score.

Each knows how to run itself in this process (:meth:`CellTask.run`, ...); a task and what
it gives back (:class:`TaskResult`) are plain data, sent to and from worker processes.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np

from lazyrl.agents.registry import AgentSpec, agent_spec, make_agent, register_spec
from lazyrl.experiments.config import EvalConfig, ExperimentConfig
from lazyrl.experiments.evaluation import evaluate, evaluate_episodes, zero_action_return
from lazyrl.experiments.wrappers import StartSchedule


@dataclass(frozen=True)
class TaskEnv:
    """The env of a task: how to make it, its start schedule and its trials per run."""

    label: str
    """The env's label in the experiment (the ``env`` column of ``trials.csv``)."""
    spec: gym.envs.registration.EnvSpec
    kwargs: dict[str, Any]
    """Keyword arguments of :func:`gymnasium.make`."""
    start_states: tuple[tuple[float, ...], ...] | None
    """Applied trial by trial when learning (:class:`StartSchedule`); None for the env's own."""
    trials: int

    def make(self, schedule: bool = False) -> gym.Env[Any, Any]:
        """A new instance; with ``schedule``, wrapped in the start schedule (if any)."""
        env = gym.make(self.spec, **self.kwargs)
        if schedule and self.start_states is not None:
            env = StartSchedule(env, self.start_states)
        return env


@dataclass(frozen=True)
class AgentRun:
    """An agent to build: its registry entry and its parameters."""

    spec: AgentSpec
    """The registry entry itself, not only its name: the parent's registry may hold agents
    registered at run time (tests, notebooks), and a fresh worker knows only the built-ins."""
    params: dict[str, Any]

    def make(self, env: gym.Env[Any, Any], seed: int) -> Any:
        """The agent on ``env``, seeded with ``seed`` (registered here first)."""
        register_spec(self.spec)
        return make_agent(self.spec.name, env, seed=seed, **self.params)


@dataclass(frozen=True)
class EvalSchedule:
    """When a learning cell is greedy-evaluated, and on which episodes."""

    config: EvalConfig
    every: int
    """After every this many trials, and after the last."""
    first: int = 0
    """Also after each of the first this many trials."""


def eval_points(trials: int, every: int | None, first: int = 0) -> list[int]:
    """The trials after which a greedy evaluation runs (always ending at ``trials``).

    Parameters
    ----------
    trials : int
        Trials of the run.
    every : int or None
        Evaluate after every this many trials; None for after the last trial only.
    first : int
        Also evaluate after each of the first this many trials.
    """
    if every is None:
        return [trials]
    points = set(range(every, trials + 1, every)) | set(range(1, min(first, trials) + 1))
    return sorted(points | {trials})


@dataclass
class TaskResult:
    """What a task gives back: its trial records, or its baseline, or its error."""

    task: Task
    records: list[dict[str, Any]] = field(default_factory=list)
    """One dict per trial (a learning task's ``learn`` callback records)."""
    events: tuple[str, ...] = ()
    """The env's domain event names (columns of ``trials.csv``)."""
    baseline: dict[str, Any] = field(default_factory=dict)
    """A baseline task's ``episodes``, ``r_zero`` (and ``r_ref``) with their returns."""
    wall_s: float = 0.0
    error: str | None = None
    trace: str | None = None
    platform: dict[str, str] | None = None
    """Where it ran (:func:`~lazyrl.experiments.provenance.platform_info`); None for a cell
    file written before platforms were recorded."""
    host: str | None = None
    """The name of the machine it ran on; None for a cell file written before hosts were
    recorded."""


def _learn(task: LearningTask, out: TaskResult, schedule: EvalSchedule | None) -> None:
    """Let the task's agent learn its env, recording each trial (and each evaluation)."""
    env = task.env.make(schedule=True)
    out.events = tuple(getattr(env.unwrapped, "events", ()))
    agent = task.agent.make(env, task.seed)
    eval_env = task.env.make() if schedule is not None else None
    done = 0
    every, first = (schedule.every, schedule.first) if schedule is not None else (None, 0)
    for point in eval_points(task.env.trials, every, first):
        before = len(out.records)
        agent.learn(env, trials=point - done, callback=lambda r: out.records.append(dict(r)))
        if len(out.records) == before and len(agent.history_) >= point - done:
            # an agent whose learn ignores callbacks: take its history
            out.records.extend(dict(r) for r in agent.history_[-(point - done) :])
        done = point
        if schedule is not None and eval_env is not None:
            ev = schedule.config
            episodes = evaluate_episodes(agent, eval_env, starts=ev.starts, seeds=ev.seeds)
            out.records[-1]["eval_return"] = float(np.mean([e.ret for e in episodes]))
            out.records[-1]["eval_failures"] = sum(e.terminated for e in episodes)
    env.close()


@dataclass(frozen=True)
class LearningTask:
    """What the two learning kinds share: an agent running trials on an env for a seed."""

    name: str
    """The cell file's name: ``{env}__{agent}__{seed}`` (``{env}__ref-{label}__{seed}``
    for a reference line)."""
    env: TaskEnv
    label: str
    """The agent's label (the ``agent`` column)."""
    agent: AgentRun
    seed: int

    def run(self, out: TaskResult) -> None:
        """Run the trials, filling ``out.records``."""
        _learn(self, out, None)


@dataclass(frozen=True)
class CellTask(LearningTask):
    """One agent learning one env for one seed: rows of ``trials.csv``."""

    kind: ClassVar[str] = "cell"
    """The task's kind as the cell files and the failure reports name it."""
    evaluation: EvalSchedule | None = None

    def run(self, out: TaskResult) -> None:
        """Learn, filling ``out.records`` (with ``eval_return`` after each evaluation)."""
        _learn(self, out, self.evaluation)


@dataclass(frozen=True)
class LineTask(LearningTask):
    """A reference controller through the env's start schedule: a line on the plots."""

    kind: ClassVar[str] = "line"


@dataclass(frozen=True)
class BaselineTask:
    """An env's evaluation baseline: the zero-action return and the reference's."""

    kind: ClassVar[str] = "baseline"
    name: str
    """``{env}__eval-baseline``."""
    env: TaskEnv
    evaluation: EvalConfig
    reference: AgentRun | None
    """The controller of ``evaluation.reference`` (None without one)."""

    def run(self, out: TaskResult) -> None:
        """Fill ``out.baseline`` with the episodes, ``r_zero`` and (with a reference)
        ``r_ref``, and the returns behind them."""
        ev = self.evaluation
        env = self.env.make()
        zero = zero_action_return(env, starts=ev.starts, seeds=ev.seeds)
        out.baseline = {"episodes": ev.episodes, "r_zero": float(np.mean(zero)),
                        "zero_returns": zero}
        if ev.reference is not None and self.reference is not None:
            ref_agent = self.reference.make(env, seed=0)
            ref = evaluate(ref_agent, env, starts=ev.starts, seeds=ev.seeds)
            out.baseline.update(
                reference=ev.reference.label, r_ref=float(np.mean(ref)), ref_returns=ref
            )
        env.close()


Task = CellTask | LineTask | BaselineTask
"""One unit of parallel work."""


def build_tasks(cfg: ExperimentConfig,
                specs: dict[str, gym.envs.registration.EnvSpec]) -> list[Task]:
    """The tasks of a resolved experiment, in the order of the run files.

    Per env: its evaluation baseline (when the experiment evaluates), then every agent's
    cells seed by seed, then every reference line's.

    Parameters
    ----------
    cfg : ExperimentConfig
        The resolved experiment.
    specs : dict
        Per env label, its Gymnasium spec (:func:`lazyrl.experiments.preflight.env_specs`).
    """
    tasks: list[Task] = []
    for e in cfg.envs:
        lab = str(e.label)
        env = TaskEnv(lab, specs[lab], dict(e.kwargs), e.start_states, cfg.trials_for(lab))
        schedule = None
        if cfg.eval_every:
            ev = e.evaluation or EvalConfig()
            ref = ev.reference
            ref_run = None if ref is None else AgentRun(agent_spec(ref.agent), dict(ref.params))
            tasks.append(BaselineTask(f"{lab}__eval-baseline", env, ev, ref_run))
            schedule = EvalSchedule(ev, cfg.eval_every, cfg.eval_first)
        for a in cfg.agents_for(lab):
            run = AgentRun(agent_spec(a.agent), dict(a.params))
            tasks += [CellTask(f"{lab}__{a.label}__{seed}", env, a.label, run, seed, schedule)
                      for seed in cfg.seed_list]
        for r in e.reference_lines:
            run = AgentRun(agent_spec(r.agent), dict(r.params))
            tasks += [LineTask(f"{lab}__ref-{r.label}__{seed}", env, str(r.label), run, seed)
                      for seed in cfg.seed_list]
    return tasks
