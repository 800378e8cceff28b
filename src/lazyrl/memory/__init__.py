"""The instance memory: an incremental neighbour index, kernels, linear smoothers and the
instance-based Q-function of paper §2 (docs/design.md §3)."""

from lazyrl.memory.index import NeighbourIndex, brute_force_knn
from lazyrl.memory.kernels import KERNELS, epanechnikov, exponential, gaussian, get_kernel
from lazyrl.memory.qfunction import BatchUpdateResult, InstanceQ, UpdateResult
from lazyrl.memory.scaling import (
    RunningBoxEstimate,
    UnitBoxScaler,
    action_bounds_for,
    scale_bounds_for,
)
from lazyrl.memory.smoothers import (
    SMOOTHERS,
    blend_prior,
    kernel_weights,
    kr_coefficients,
    lwr_coefficients,
    predict_linear,
    smoother_coefficients,
)

__all__ = [
    "KERNELS",
    "SMOOTHERS",
    "BatchUpdateResult",
    "InstanceQ",
    "NeighbourIndex",
    "RunningBoxEstimate",
    "UnitBoxScaler",
    "UpdateResult",
    "action_bounds_for",
    "blend_prior",
    "brute_force_knn",
    "epanechnikov",
    "exponential",
    "gaussian",
    "get_kernel",
    "kernel_weights",
    "kr_coefficients",
    "lwr_coefficients",
    "predict_linear",
    "scale_bounds_for",
    "smoother_coefficients",
]
