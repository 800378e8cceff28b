"""What every planner shares: the real step it is handed, its budget, its loop (paper §4).

``DoModelBasedRL`` (paper §4) hands each real step to a planner "while there is computation
time". This module holds what the three planners (:mod:`lazyrl.planning.planners`,
:mod:`lazyrl.planning.sweeping`) have in common:

* :class:`RealStep` — what a real step hands to the planner;
* :class:`Budget` — how much planning one real step gets (backups, wall time, or both,
  optionally growing while the values still change fast);
* :class:`Planner` — the shared loop :meth:`Planner.plan` (rounds of at most ``batch``
  backups until the budget is spent; a wall-clock deadline is checked between rounds, so
  planning is anytime) and the timed, counted backup :meth:`Planner.backup`
  (:func:`~lazyrl.planning.backup.model_backup`);
* :class:`PlanStats` — counters and timers that split the planning time into backups,
  priorities and candidate generation, so the cost of focusing can be held against its
  benefit.

See ``docs/design.md §5.1–§5.3``.
"""

from __future__ import annotations

import abc
import math
import time
from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from lazyrl._validation import check_choice, check_int, check_positive, check_real
from lazyrl.memory.learning import INSERT_MODES
from lazyrl.planning.backup import NEXT_ACTIONS, BackupResult, model_backup
from lazyrl.planning.candidates import RandomCandidates
from lazyrl.types import FloatArray


class RealStep(NamedTuple):
    """What a real step hands to the planner (steps (2)–(4) of ``DoModelBasedRL``, paper §4).

    Attributes
    ----------
    obs, action, next_obs : arrays
        The real transition ``(s, a, s′)``.
    terminated : bool
        Whether it ended the episode.
    next_action : array or None
        The action about to be taken at ``s′`` (None after a terminal step).
    delta_theta : mapping of node name to array
        The model change of step (3).
    changed_ids, delta_q : (c,) arrays
        The value changes of the real backup (4): ids of the changed instances, their ΔQ.
    """

    obs: FloatArray
    action: FloatArray
    next_obs: FloatArray
    terminated: bool
    next_action: FloatArray | None
    delta_theta: Mapping[str, FloatArray]
    changed_ids: NDArray[np.int64]
    delta_q: FloatArray


@dataclass
class PlanStats:
    """Planning counters and timers (reset per trial by the agent).

    The ``*_s`` fields split the planning time ``plan_s`` into backups, priorities and
    candidate generation; the counters say where the backups went (``fallback_backups``:
    random ones because the queue held nothing; ``stale_pops``: popped cells whose verified
    priority fell below the threshold; ``grown_steps``: real steps a growing budget extended).
    """

    backups: int = 0
    rounds: int = 0
    fallback_backups: int = 0
    plan_inserts: int = 0
    priority_evals: int = 0
    priority_queried: int = 0
    queue_pushed: int = 0
    popped: int = 0
    stale_pops: int = 0
    verify_passes: int = 0
    grown_steps: int = 0
    outside_predecessors: int = 0
    plan_s: float = 0.0
    backup_s: float = 0.0
    priority_s: float = 0.0
    candidates_s: float = 0.0

    def reset(self) -> None:
        """Zero every field."""
        for f in fields(self):
            setattr(self, f.name, type(getattr(self, f.name))())


@dataclass(frozen=True)
class Budget:
    """Planning budget of one real step: backups, or wall time, or both, optionally growing
    while the values still change fast.

    With ``max_backups`` set, planning goes on past ``backups`` while the last round
    changed some stored value by at least ``tolerance`` (the largest ``|ΔQ|`` of its
    backups), up to ``max_backups`` in all. Early in learning, when each real transition
    teaches the model something and the values are far from their fixed point, a step
    plans up to ``max_backups``; once a round changes nothing by ``tolerance`` the step
    stops at ``backups``. The wall-clock deadline, if any, still ends planning first.
    """

    backups: int | None = 10
    """Simulated backups per real step (None: no count limit)."""
    seconds: float | None = None
    """Wall-clock budget (None: no deadline); checked between rounds."""
    max_backups: int | None = None
    """Most backups of a step while the values change fast (None: no growth)."""
    tolerance: float = 0.0
    """Growth goes on while the last round's largest ``|ΔQ|`` is at least this."""

    def __post_init__(self) -> None:
        # named as ModelBasedAgent's parameters (``seconds`` is its ms_per_step / 1000)
        checked = {
            "backups": check_int(self.backups, "backups_per_step", low=0, allow_none=True),
            "seconds": check_positive(self.seconds, "seconds", allow_zero=True,
                                      allow_none=True),
            "max_backups": check_int(self.max_backups, "max_backups_per_step", low=0,
                                     allow_none=True),
            "tolerance": check_positive(self.tolerance, "plan_tolerance", allow_zero=True),
        }
        for name, value in checked.items():  # numpy scalars become Python ones
            object.__setattr__(self, name, value)
        if self.backups is None and self.seconds is None:
            raise ValueError("a planning budget needs backups_per_step or ms_per_step")
        if self.max_backups is not None:
            if self.backups is None or self.max_backups < self.backups:
                raise ValueError(
                    f"max_backups_per_step ({self.max_backups!r}) needs backups_per_step and "
                    f"must be >= it ({self.backups!r})")
            if not (math.isfinite(self.tolerance) and self.tolerance > 0):
                raise ValueError(
                    f"a growing budget needs plan_tolerance > 0, got {self.tolerance!r}")

    @property
    def cap(self) -> int | None:
        """Most backups of one real step (None: only the deadline ends planning)."""
        return self.backups if self.max_backups is None else self.max_backups


class Planner(abc.ABC):
    """Shared loop and backup of the planners (paper §4, steps (5)–(7)).

    Parameters
    ----------
    memory : InstanceQ
    model : DPN
    candidates : RandomCandidates
    gamma : float
    rng : numpy.random.Generator
    batch : int
        Backups per round (top-B popped at once for the prioritized planner).
    next_action : {"cheap", "best-of", "greedy"}
    insert : str
        Insertion rule of simulated backups (default: only where no neighbour is near).
    alpha : float, optional
        TD step size of simulated backups (default: the memory's, as for a real step).
    inserts_per_step : int, optional
        Most new instances the simulated backups of one real step may store (default: no
        limit beyond ``insert``). In four or more dimensions nearly every simulated backup
        lands where no instance lies within the minimum distance, so without a limit the
        memory grows by about one instance per backup (``docs/design.md §5.2``); a limit
        makes it grow with the real experience instead, at a cost in learning speed
        (measured in ``docs/domains.md §6.7``).
    """

    # Defaults of options added after checkpoints were first written: an older pickled
    # planner has no such attribute and reads these (its behaviour then, unchanged).
    inserts_per_step: int | None = None
    _insert_room: int | None = None

    def __init__(self, memory: Any, model: Any, candidates: RandomCandidates, *, gamma: float,
                 rng: np.random.Generator, batch: int = 1, next_action: str = "cheap",
                 insert: str = "if_no_neighbour", alpha: float | None = None,
                 inserts_per_step: int | None = None) -> None:
        # the names of ModelBasedAgent's parameters, which pass straight through
        self.memory, self.model, self.candidates = memory, model, candidates
        self.gamma = check_real(gamma, "gamma", low=0.0, high=1.0)
        self.rng = rng
        self.batch = check_int(batch, "batch_backups", low=1)
        self.next_action = check_choice(next_action, "next_action", NEXT_ACTIONS)
        self.insert = check_choice(insert, "insert", INSERT_MODES)
        self.alpha = check_real(alpha, "plan_alpha", low=0.0, high=1.0, low_open=True,
                                allow_none=True)
        self.inserts_per_step = check_int(inserts_per_step, "plan_inserts_per_step", low=0,
                                          allow_none=True)
        self._insert_room: int | None = self.inserts_per_step
        self.stats = PlanStats()
        self.last_change_ = np.inf  # largest |ΔQ| of the last round (Budget's growth test)
        self._round_change = 0.0

    def plan(self, step: RealStep, budget: Budget) -> None:
        """Spend ``budget`` on simulated backups after the real ``step``."""
        start = time.perf_counter()
        deadline = None if budget.seconds is None else start + budget.seconds
        self._insert_room = self.inserts_per_step
        self._begin(step)
        done = 0
        cap = budget.cap
        self.last_change_ = np.inf
        while cap is None or done < cap:
            if deadline is not None and time.perf_counter() >= deadline:
                break
            if (budget.backups is not None and done >= budget.backups
                    and self._settled(budget.tolerance)):
                break  # past the base budget and the values have settled
            room = self._round_size() if cap is None else min(self._round_size(), cap - done)
            self._round_change = 0.0
            n = self._round(room, deadline)
            self.last_change_ = self._round_change
            if n == 0:
                break
            done += n
            self.stats.rounds += 1
        if budget.backups is not None and done > budget.backups:
            self.stats.grown_steps += 1
        self.stats.plan_s += time.perf_counter() - start

    def _begin(self, step: RealStep) -> None:
        """Hook: what a planner does with the real step before its rounds."""

    def _settled(self, tolerance: float) -> bool:
        """Whether a growing budget may stop: the last round changed no stored value by
        ``tolerance``."""
        return self.last_change_ < tolerance

    def _round_size(self) -> int:
        """Most backups of one round."""
        return self.batch

    @abc.abstractmethod
    def _round(self, size: int, deadline: float | None) -> int:
        """Do at most ``size`` backups; return how many (0 ends the planning of this step)."""

    def backup(self, obs: FloatArray, act: FloatArray, **kw: Any) -> BackupResult:
        """One batch of simulated backups (:func:`model_backup`), timed and counted."""
        t0 = time.perf_counter()
        res = model_backup(self.memory, self.model, obs, act, self.gamma,
                           next_action=self.next_action, insert=self.insert, alpha=self.alpha,
                           max_inserts=self._insert_room, **kw)
        self.stats.backup_s += time.perf_counter() - t0
        self.stats.backups += int(np.shape(obs)[0])
        self.stats.plan_inserts += res.n_inserted
        if self._insert_room is not None:
            self._insert_room -= res.n_inserted
        if res.delta_q.size:
            self._round_change = max(self._round_change, float(np.max(np.abs(res.delta_q))))
        return res

    def _draw(self, n: int) -> tuple[FloatArray, FloatArray]:
        t0 = time.perf_counter()
        out = self.candidates.draw(n, self.rng)
        self.stats.candidates_s += time.perf_counter() - t0
        return out

    def extra_stats(self) -> dict[str, Any]:
        """Planner-specific statistics for the trial record."""
        return {}


__all__ = ["Budget", "PlanStats", "Planner", "RealStep"]
