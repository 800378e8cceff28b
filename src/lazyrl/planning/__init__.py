"""Planning: which simulated backups to do (the paper's §4; DESIGN.md "Prioritized sweeping").

Re-exports the public names of the planning modules: the priority queue, the
Metropolis–Hastings predecessor sampler, candidate generation, value propagation with the
model, the priority terms and the three planners.
"""

from lazyrl.planning import backup, candidates, planners, priority, sweeping
from lazyrl.planning.backup import *  # noqa: F403
from lazyrl.planning.candidates import *  # noqa: F403
from lazyrl.planning.mcmc import (
    MCMCResult,
    MHStep,
    PredecessorSampler,
    adapt_log_scale,
    linearised_step,
    metropolis_hastings,
    mh_step,
    predecessor_log_target,
    sample_predecessors,
    widened_sigma,
)
from lazyrl.planning.planners import *  # noqa: F403
from lazyrl.planning.priority import *  # noqa: F403
from lazyrl.planning.queue import CellQueue
from lazyrl.planning.sweeping import *  # noqa: F403

__all__ = [
    "CellQueue",
    "MCMCResult",
    "MHStep",
    "PredecessorSampler",
    "adapt_log_scale",
    "linearised_step",
    "metropolis_hastings",
    "mh_step",
    "predecessor_log_target",
    "sample_predecessors",
    "widened_sigma",
    *backup.__all__,
    *candidates.__all__,
    *planners.__all__,
    *priority.__all__,
    *sweeping.__all__,
]
