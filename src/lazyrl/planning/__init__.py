"""Planning: which simulated backups to do (the paper's §4; DESIGN.md "Prioritized sweeping").

Re-exports the public names of the planning modules.
"""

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
from lazyrl.planning.queue import CellQueue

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
]
