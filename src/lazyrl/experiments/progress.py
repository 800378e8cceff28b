"""Progress of a run: a bar on a terminal, one line per finished cell elsewhere, and an
estimate of the time left that weights each remaining cell by its expected cost.

Cells differ in cost by orders of magnitude (a model-based agent's real step costs 10–50×
kr-q's, a reference controller's almost nothing), so counting cells says little: a run with
most kr-q cells done and its ps cells still to come has most of its time ahead. The
estimate (:class:`CostModel`) starts from a prior cost per cell — its trials × the env's
steps per trial × a factor for the agent's kind — and learns from the cells that finished:
a (env, agent) pair with finished cells costs what they cost; the others cost their prior
× the run's measured seconds per unit of prior. The time left is the remaining cost over
the workers.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Mapping, Sequence
from typing import Any

from lazyrl.experiments.tasks import BaselineTask, LearningTask, Task, TaskResult

_MODEL_BASED = ("ps", "dyna", "lookahead", "prioritized", "random-planning")


def prior_cost(task: Task) -> float:
    """A cell's expected cost in arbitrary units (only ratios matter).

    Steps × a factor: 1 for the instance-based learners, 10 per 10 planning backups for the
    model-based ones (×2 when they act through their model), 0.1 for reference controllers
    and baselines, whose steps do no learning.
    """
    env = task.env
    steps = float(env.trials if isinstance(task, LearningTask) else 10)
    steps *= float(getattr(env.spec, "max_episode_steps", None) or 1000)
    if isinstance(task, BaselineTask) or not isinstance(task, LearningTask):
        return 0.1 * steps
    spec, params = task.agent.spec, task.agent.params
    if not spec.learns or spec.name == "random":
        return 0.1 * steps
    settings: Mapping[str, Any] = {**spec.defaults, **params}
    if spec.name.split("-")[0] in _MODEL_BASED or "planner" in settings:
        backups = settings.get("backups_per_step") or 10
        factor = 10.0 * max(1.0, float(backups) / 10.0)
        if settings.get("act_by") == "model":
            factor *= 2.0
        return factor * steps
    if spec.name.startswith(("lwr", "nn")):
        return 2.0 * steps
    return steps


def _key(task: Task) -> tuple[str, str]:
    label = task.label if isinstance(task, LearningTask) else task.kind
    return task.env.label, label


class CostModel:
    """The time left in a run, from the cells' prior costs and the cells that finished."""

    def __init__(self, tasks: Sequence[Task], workers: int) -> None:
        self.workers = max(1, workers)
        self.remaining: dict[str, Task] = {t.name: t for t in tasks}
        self._seen: dict[tuple[str, str], list[float]] = {}
        self._done_prior = 0.0
        self._done_wall = 0.0

    def finished(self, result: TaskResult) -> None:
        """Learn from a finished cell's wall time."""
        task = self.remaining.pop(result.task.name, result.task)
        if result.error is None and result.wall_s > 0:
            self._seen.setdefault(_key(task), []).append(result.wall_s)
            self._done_prior += prior_cost(task)
            self._done_wall += result.wall_s

    def seconds_left(self) -> float | None:
        """The expected wall time until every remaining cell is done, or None before the
        first cell finished (nothing measured yet)."""
        if self._done_prior <= 0:
            return None
        rate = self._done_wall / self._done_prior
        total = 0.0
        for task in self.remaining.values():
            seen = self._seen.get(_key(task))
            total += sum(seen) / len(seen) if seen else prior_cost(task) * rate
        return total / self.workers


def clock(seconds: float) -> str:
    """``h:mm:ss`` or ``m:ss``."""
    s = round(seconds)
    h, rest = divmod(s, 3600)
    m, s = divmod(rest, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m}:{s:02d}"


def cell_words(task: Task) -> str:
    """How a log line names a cell: env, agent and seed (or what else it is)."""
    if isinstance(task, LearningTask):
        kind = "" if task.kind == "cell" else f" ({task.kind})"
        return f"{task.env.label} {task.label} seed {task.seed}{kind}"
    return f"{task.env.label} {task.kind}"


class Progress:
    """What a run shows while its cells finish.

    Parameters
    ----------
    tasks : sequence of Task
    workers : int
    desc : str
        The experiment's name.
    mode : {"bar", "lines", "off"}
        A tqdm bar (a terminal), one line per finished cell on stderr (a log), or nothing.
    """

    def __init__(self, tasks: Sequence[Task], workers: int, desc: str, mode: str) -> None:
        self.total, self.done, self.desc, self.mode = len(tasks), 0, desc, mode
        self.cost = CostModel(tasks, workers)
        self.t0 = time.perf_counter()
        self.bar: Any = None
        if mode == "bar":
            from tqdm.auto import tqdm

            self.bar = tqdm(total=self.total, desc=desc, unit="cell", file=sys.stderr,
                            bar_format="{desc}: {n}/{total} cells |{bar}| {elapsed}{postfix}")

    def _left(self) -> str:
        left = self.cost.seconds_left()
        if self.done == self.total:
            return "done"
        return "time left unknown yet" if left is None else f"about {clock(left)} left"

    def finished(self, result: TaskResult) -> None:
        """A cell came back (finished or failed)."""
        self.done += 1
        self.cost.finished(result)
        what = cell_words(result.task)
        if self.bar is not None:
            self.bar.set_postfix_str(self._left(), refresh=False)
            self.bar.update()
            if result.error:
                self.bar.write(f"failed: {result.task.name}: {result.error}", file=sys.stderr)
        elif self.mode == "lines":
            status = f"failed ({result.error})" if result.error else f"{result.wall_s:.1f} s"
            print(f"[{self.desc}] {self.done}/{self.total} {what}: {status}; elapsed "
                  f"{clock(time.perf_counter() - self.t0)}, {self._left()}",
                  file=sys.stderr, flush=True)

    def close(self) -> None:
        """Close the bar (if any)."""
        if self.bar is not None:
            self.bar.close()


__all__ = ["CostModel", "Progress", "cell_words", "clock", "prior_cost"]
