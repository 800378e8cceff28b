"""Planning: which simulated backups to do (paper §4; ``docs/design.md
§5–§6``).

Re-exports the public names of the planning modules, from the bottom up: the priority queue
(:mod:`~lazyrl.planning.queue`), the simulated backup (:mod:`~lazyrl.planning.backup`), the
priority terms (:mod:`~lazyrl.planning.priority`), random candidates
(:mod:`~lazyrl.planning.candidates`), the generic Metropolis–Hastings sampler
(:mod:`~lazyrl.planning.mcmc`), the linearised predecessor posterior
(:mod:`~lazyrl.planning.linearised`), predecessor sampling
(:mod:`~lazyrl.planning.predecessors`), the planners' shared base
(:mod:`~lazyrl.planning.base`) and the three planners (:mod:`~lazyrl.planning.planners`,
:mod:`~lazyrl.planning.sweeping`).
"""

from lazyrl.planning import backup, base, candidates, predecessors, priority, sweeping
from lazyrl.planning.backup import *  # noqa: F403
from lazyrl.planning.base import *  # noqa: F403
from lazyrl.planning.candidates import *  # noqa: F403
from lazyrl.planning.linearised import linearised_predecessors, linearised_step
from lazyrl.planning.mcmc import MCMCResult, MHStep, adapt_log_scale, metropolis_hastings, mh_step
from lazyrl.planning.planners import PLANNERS, LookaheadPlanner, RandomPlanner, make_planner
from lazyrl.planning.predecessors import *  # noqa: F403
from lazyrl.planning.priority import *  # noqa: F403
from lazyrl.planning.queue import CellQueue
from lazyrl.planning.sweeping import *  # noqa: F403

__all__ = [
    "PLANNERS",
    "CellQueue",
    "LookaheadPlanner",
    "MCMCResult",
    "MHStep",
    "RandomPlanner",
    "adapt_log_scale",
    "linearised_predecessors",
    "linearised_step",
    "make_planner",
    "metropolis_hastings",
    "mh_step",
    *backup.__all__,
    *base.__all__,
    *candidates.__all__,
    *predecessors.__all__,
    *priority.__all__,
    *sweeping.__all__,
]
