"""Planning: which simulated backups to do (paper §4; ``docs/design.md``, "Prioritized
sweeping in continuous spaces").

Re-exports the public names of the planning modules: the priority queue, the generic
Metropolis–Hastings sampler, the linearised predecessor posterior, predecessor sampling,
random candidates, value propagation with the model, the priority terms and the three
planners.
"""

from lazyrl.planning import backup, candidates, planners, predecessors, priority, sweeping
from lazyrl.planning.backup import *  # noqa: F403
from lazyrl.planning.candidates import *  # noqa: F403
from lazyrl.planning.linearised import linearised_predecessors, linearised_step
from lazyrl.planning.mcmc import MCMCResult, MHStep, adapt_log_scale, metropolis_hastings, mh_step
from lazyrl.planning.planners import *  # noqa: F403
from lazyrl.planning.predecessors import *  # noqa: F403
from lazyrl.planning.priority import *  # noqa: F403
from lazyrl.planning.queue import CellQueue
from lazyrl.planning.sweeping import *  # noqa: F403

__all__ = [
    "CellQueue",
    "MCMCResult",
    "MHStep",
    "adapt_log_scale",
    "linearised_predecessors",
    "linearised_step",
    "metropolis_hastings",
    "mh_step",
    *backup.__all__,
    *candidates.__all__,
    *planners.__all__,
    *predecessors.__all__,
    *priority.__all__,
    *sweeping.__all__,
]
