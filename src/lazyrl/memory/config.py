"""The settings of an instance memory, declared and checked once (:class:`MemoryConfig`).

:class:`~lazyrl.memory.InstanceQ` takes a :class:`MemoryConfig`; the agents that hold a memory
(``kr-q``, ``lwr-q``, ``ps``, ``dyna``, ``lookahead``) take one too, as ``memory=``, or its
fields as flat keywords (``make_agent("kr-q", env, tau=0.2)``; ``docs/design.md §3``, the
defaults' reasons in ``docs/domains.md §6.2``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from lazyrl._validation import check_choice, check_int, check_positive, check_real
from lazyrl.action_search import DEFAULT_GRAD_STEPS
from lazyrl.memory.kernels import KERNELS
from lazyrl.memory.learning import check_batch_update
from lazyrl.memory.smoothers import SMOOTHERS

__all__ = ["MemoryConfig"]


@dataclass(frozen=True)
class MemoryConfig:
    """Settings of the instance-based Q-function (paper §2; ``docs/design.md §3``).

    Every field is checked when the config is made: a wrong kind of value is a
    ``TypeError``, a value out of range a ``ValueError``, each naming the field.
    """

    smoother: str = "kr"
    """``"kr"`` (kernel regression) or ``"lwr"`` (locally weighted regression)."""
    kernel: str = "gaussian"
    """``"gaussian"`` ``exp(−(d/τ)²)``, the paper's ``"exponential"`` ``exp(−d/τ)``, or
    ``"epanechnikov"`` ``¾(1 − (d/τ)²)``."""
    tau: float = 0.1
    """Kernel width τ in unit-box units (a tenth of every range)."""
    k: int = 20
    """Most neighbours per query."""
    radius: float = 3.0
    """Neighbours lie within ``radius · τ``."""
    alpha: float = 0.8
    """TD step size α of the neighbours' update ``Q_i += α δ g_i``."""
    epsilon: float = 0.02
    """Insert an example when the memory's error on it, before the update, exceeds ε ..."""
    min_distance: float = 0.5
    """... or when no neighbour lies within ``min_distance · τ`` (at most ``radius``)."""
    q0: float = 0.0
    """Prior value of an empty neighbourhood (optimism drives exploration)."""
    ridge: float = 1e-3
    """LWR's relative ridge λ_rel on the slopes (unused by KR)."""
    max_instances: int | None = None
    """Memory cap: beyond it each insertion evicts the most redundant of 32 sampled instances
    (:mod:`lazyrl.memory.eviction`); ``None``, as in the paper, keeps everything."""
    n_grid: int = 21
    """Actions per dimension of the greedy search's grid."""
    grad_steps: int = DEFAULT_GRAD_STEPS
    """Projected gradient-ascent steps refining the grid's best action."""
    prior_weight: float = 0.0
    """Weight of Q₀ as a pseudo-neighbour (0: Q₀ counts only where there is no neighbour)."""
    n_extra: int = 5
    """The actions of this many nearest state-neighbours join the greedy candidates."""
    batch_update: str = "sum"
    """How a round of batched backups changes the instances its rows share: ``"sum"`` (the
    paper's rule on every row), ``"mean"`` (a shared instance moves as for one row) or
    ``"averager"`` (KR only: each instance moves toward the rows' targets, so no value
    leaves their range; ``docs/design.md §3.11``)."""

    def __post_init__(self) -> None:
        checked: dict[str, Any] = {
            "smoother": check_choice(self.smoother, "smoother", SMOOTHERS),
            "kernel": check_choice(self.kernel, "kernel", tuple(KERNELS)),
            "tau": check_positive(self.tau, "tau"),
            "k": check_int(self.k, "k", low=1),
            "radius": check_positive(self.radius, "radius"),
            "alpha": check_positive(self.alpha, "alpha", allow_zero=True),
            "epsilon": check_positive(self.epsilon, "epsilon", allow_zero=True),
            "q0": check_real(self.q0, "q0"),
            "ridge": check_positive(self.ridge, "ridge", allow_zero=True),
            "max_instances": check_int(self.max_instances, "max_instances", low=1,
                                       allow_none=True),
            "n_grid": check_int(self.n_grid, "n_grid", low=2),
            "grad_steps": check_int(self.grad_steps, "grad_steps", low=0),
            "prior_weight": check_positive(self.prior_weight, "prior_weight", allow_zero=True),
            "n_extra": check_int(self.n_extra, "n_extra", low=0),
        }
        checked["min_distance"] = check_real(self.min_distance, "min_distance", low=0.0,
                                             high=checked["radius"])
        checked["batch_update"] = check_batch_update(self.batch_update, self.smoother)
        for name, value in checked.items():  # numpy scalars become Python numbers
            object.__setattr__(self, name, value)
