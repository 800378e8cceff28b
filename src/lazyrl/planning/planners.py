"""The three planners of ``DoModelBasedRL``'s "while there is computation time" loop (paper §4).

* :class:`RandomPlanner` — Dyna: back up random candidates
  (:class:`~lazyrl.planning.candidates.RandomCandidates`).
* :class:`LookaheadPlanner` — simulate N steps forward from the agent's current (s, a) with the
  model and back them up from the far end first.
* :class:`~lazyrl.planning.sweeping.PrioritizedPlanner` — continuous generalized prioritized
  sweeping (in :mod:`lazyrl.planning.sweeping`).

All three are :class:`~lazyrl.planning.base.Planner` s and share its loop, budget and backup;
:func:`make_planner` builds one by name. See ``docs/design.md §5.4, §5.5, §6.9``.
"""

from __future__ import annotations

import time
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from lazyrl._validation import as_finite_vector, check_int, check_positive
from lazyrl.model import MeanNext
from lazyrl.planning.backup import pick_actions

# Budget, PlanStats, Planner and RealStep were defined here before base.py: still importable
# from this module for code written against it.
from lazyrl.planning.base import Budget, Planner, PlanStats, RealStep
from lazyrl.planning.sweeping import PrioritizedPlanner
from lazyrl.types import FloatArray

PLANNERS = ("prioritized", "random", "lookahead")
"""Planner names accepted by :func:`make_planner`."""


class RandomPlanner(Planner):
    """Dyna (Sutton 1990): back up random candidates with the model (paper §4's control)."""

    def _round(self, size: int, deadline: float | None) -> int:
        obs, act = self._draw(size)
        self.backup(obs, act)
        return size


class LookaheadPlanner(Planner):
    """N-step forward simulation from the current (s, a), backed up from the far end (paper §4).

    The first trajectory follows the model's mean outcomes and the ``next_action`` rule from
    the action the agent is about to take; each further one (a larger budget, or ``batch``
    trajectories side by side) adds Gaussian noise of ``noise`` × the action range to every
    later action. A trajectory stops where the model's termination probability passes 1/2.
    A round of ``room`` backups runs ``min(batch, room // depth)`` trajectories (at least
    one) of ``min(depth, room // trajectories)`` steps, so the budget is never exceeded.

    Parameters
    ----------
    depth : int
        Simulated steps per trajectory (N).
    noise : float
    state_box : (low, high) of (obs_dim,) arrays, optional
        Every simulated state is clipped into this box (the agent passes the box it clips
        real observations into: no simulated state should lie where no real one can).
        Without it a model fitted to a few transitions can blow a trajectory up: with
        quadratic features each step squares the state, and two real steps from
        ``(0, 0.25)`` to ``(1, 174)`` sent a 10-step trajectory to ``inf`` (and the
        backups' targets to NaN) on the generic structure.
    """

    state_box: tuple[FloatArray, FloatArray] | None = None  # what older checkpoints read

    def __init__(self, *args: Any, depth: int = 10, noise: float = 0.1,
                 state_box: tuple[Any, Any] | None = None, **kw: Any) -> None:
        super().__init__(*args, **kw)
        self.depth = check_int(depth, "lookahead_depth", low=1)
        self.noise = check_positive(noise, "noise", allow_zero=True)
        if state_box is not None:
            od = self.memory.obs_dim
            box_low, box_high = state_box
            low = as_finite_vector(box_low, od, "state_box low")
            high = as_finite_vector(box_high, od, "state_box high")
            if np.any(high < low):
                raise ValueError(f"state_box needs low <= high, got {low.tolist()}, "
                                 f"{high.tolist()}")
            self.state_box = (low, high)
        self._start: tuple[FloatArray, FloatArray] | None = None
        self._n_traj = 0

    def _round_size(self) -> int:
        return self.batch * self.depth

    def _begin(self, step: RealStep) -> None:
        ok = not step.terminated and step.next_action is not None
        self._start = (step.next_obs, np.asarray(step.next_action)) if ok else None
        self._n_traj = 0

    def _round(self, size: int, deadline: float | None) -> int:
        if self._start is None:
            return 0
        t0 = time.perf_counter()
        # `batch` trajectories side by side when the room allows whole ones, else one
        b = max(1, min(self.batch, size // self.depth))
        levels = self._simulate(b, max(1, min(self.depth, size // b)))
        self.stats.candidates_s += time.perf_counter() - t0
        self._n_traj += b
        done = 0
        for level in reversed(levels):  # from the far end first
            if deadline is not None and done and time.perf_counter() >= deadline:
                break
            rows = np.flatnonzero(level.alive)
            outcome = tuple(np.atleast_1d(np.asarray(x))[rows] for x in level.outcome)
            self.backup(level.obs[rows], level.act[rows], outcome=outcome,
                        next_acts=level.next_act[rows])
            done += rows.size
        return done

    def _simulate(self, b: int, depth: int) -> list[_Level]:
        """``b`` trajectories of at most ``depth`` steps from the start, level by level."""
        assert self._start is not None
        obs0, act0 = self._start
        lo, hi = self.candidates.act_low, self.candidates.act_high
        s = np.repeat(obs0[None], b, axis=0)
        a = np.repeat(act0[None], b, axis=0)
        levels = []
        alive = np.ones(b, dtype=bool)
        for _ in range(depth):
            out = self.model.mean_next(s, a)
            nxt = np.atleast_2d(out.next_obs)
            if self.state_box is not None:
                nxt = np.clip(nxt, *self.state_box)
                out = MeanNext(nxt, out.reward, out.p_terminated)
            a_next = pick_actions(self.memory, nxt, self.next_action)
            noisy = np.arange(b) + self._n_traj > 0  # all but the agent's own trajectory
            a_next = np.where(noisy[:, None], np.clip(
                a_next + self.noise * (hi - lo) * self.rng.standard_normal(a_next.shape), lo, hi),
                a_next)
            levels.append(_Level(s, a, out, a_next, alive.copy()))
            alive &= np.asarray(out.p_terminated) < 0.5
            if not alive.any():
                break
            s, a = nxt, a_next
        return levels


class _Level(NamedTuple):
    """One step of the lookahead trajectories: ψ, its simulated outcome, the next action and
    which trajectories are still running."""

    obs: FloatArray
    act: FloatArray
    outcome: MeanNext
    next_act: FloatArray
    alive: NDArray[np.bool_]


def make_planner(name: str, *args: Any, **kw: Any) -> Planner:
    """Build the planner called ``name`` (one of :data:`PLANNERS`).

    Parameters
    ----------
    name : {"prioritized", "random", "lookahead"}
    *args, **kw
        The planner's constructor arguments (``memory, model, candidates`` and keywords);
        keywords the planner does not take are refused by its constructor.

    Returns
    -------
    Planner
    """
    classes: dict[str, type[Planner]] = {"prioritized": PrioritizedPlanner,
                                         "random": RandomPlanner, "lookahead": LookaheadPlanner}
    if name not in classes:
        raise ValueError(f"planner must be one of {PLANNERS}, got {name!r}")
    return classes[name](*args, **kw)


__all__ = ["PLANNERS", "Budget", "LookaheadPlanner", "PlanStats", "Planner", "RandomPlanner",
           "RealStep", "make_planner"]
