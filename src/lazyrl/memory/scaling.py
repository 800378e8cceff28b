"""Scaling of ψ = (s, a) into the unit box, and where the bounds come from.

docs/design.md §3.1: before any distance, points are mapped by
``z = (ψ − low) / (high − low)``, so each coordinate spans [0, 1] over its range and the kernel
width τ is a fraction of every range. The bounds come, in this order, from the env's finite
``scale_bounds``, from finite observation/action spaces, or from a running mean ± 3 std
(the paper's "dimension scaling", paper §2), or are passed by the user.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from lazyrl.types import FloatArray


class UnitBoxScaler:
    """Affine map of a box ``[low, high]`` onto the unit box: ``z = (x − low)/(high − low)``.

    Parameters
    ----------
    low, high : (dim,) arrays
        Finite bounds with ``high > low`` in every coordinate. Points outside the box map
        outside [0, 1] (they are not clipped: an observation may lie past the world).
    """

    def __init__(self, low: ArrayLike, high: ArrayLike) -> None:
        lo = np.atleast_1d(np.asarray(low, dtype=np.float64)).copy()
        hi = np.atleast_1d(np.asarray(high, dtype=np.float64)).copy()
        if lo.ndim != 1 or lo.shape != hi.shape:
            raise ValueError(
                f"low and high must be 1-D of one shape, got {lo.shape} and {hi.shape}"
            )
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
            raise ValueError(
                f"scaling bounds must be finite, got low={lo.tolist()} high={hi.tolist()}; "
                "pass finite bounds (e.g. a typical range for unbounded variables)"
            )
        bad = np.flatnonzero(hi <= lo)
        if bad.size:
            raise ValueError(
                f"scaling bounds need high > low, violated at index {bad.tolist()}: "
                f"low={lo.tolist()} high={hi.tolist()}"
            )
        self.low = lo
        self.high = hi
        self.scale = 1.0 / (hi - lo)

    @property
    def dim(self) -> int:
        """Number of coordinates."""
        return int(self.low.size)

    def transform(self, x: ArrayLike) -> FloatArray:
        """Map points ``(..., dim)`` into unit-box coordinates."""
        return (np.asarray(x, dtype=np.float64) - self.low) * self.scale

    def inverse_transform(self, z: ArrayLike) -> FloatArray:
        """Map unit-box coordinates ``(..., dim)`` back to the original units."""
        return np.asarray(z, dtype=np.float64) / self.scale + self.low

    def __repr__(self) -> str:
        return f"UnitBoxScaler(low={self.low.tolist()}, high={self.high.tolist()})"


def _finite_box(space: Any) -> tuple[FloatArray, FloatArray] | None:
    low = getattr(space, "low", None)
    high = getattr(space, "high", None)
    if low is None or high is None:
        return None
    lo = np.asarray(low, dtype=np.float64).ravel()
    hi = np.asarray(high, dtype=np.float64).ravel()
    if np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(hi > lo):
        return lo, hi
    return None


def scale_bounds_for(env: Any) -> tuple[FloatArray, FloatArray]:
    """Return finite ``(obs_low, obs_high)`` used to scale the state part of ψ.

    Order (docs/design.md §3.1): ``env.unwrapped.scale_bounds`` when the env
    declares it (every lazyrl env does), else the observation space's bounds when finite.

    Raises
    ------
    ValueError
        When neither gives finite bounds: pass bounds yourself, or estimate them with
        :class:`RunningBoxEstimate`.
    """
    base = getattr(env, "unwrapped", env)
    bounds = getattr(base, "scale_bounds", None)
    if bounds is not None:
        lo = np.asarray(bounds[0], dtype=np.float64).ravel()
        hi = np.asarray(bounds[1], dtype=np.float64).ravel()
        return lo, hi
    box = _finite_box(getattr(env, "observation_space", None))
    if box is not None:
        return box
    raise ValueError(
        f"cannot find finite scaling bounds for {env!r}: it has no scale_bounds and its "
        "observation space is unbounded; pass obs_low/obs_high explicitly (or estimate them "
        "from data with lazyrl.memory.RunningBoxEstimate)"
    )


def action_bounds_for(env: Any) -> tuple[FloatArray, FloatArray]:
    """Return the finite ``(act_low, act_high)`` of ``env.action_space``.

    Raises
    ------
    ValueError
        When the action space has no finite box.
    """
    box = _finite_box(getattr(env, "action_space", None))
    if box is None:
        raise ValueError(
            f"the action space of {env!r} is not a finite Box; instance-based agents need "
            "finite action bounds"
        )
    return box


class RunningBoxEstimate:
    """Running mean ± ``n_std`` standard deviations per coordinate (Welford's algorithm).

    The paper's "dimension scaling" (paper §2) for variables with no known range: feed it
    observations from a warm-up phase, then freeze the bounds with :meth:`bounds` and build the
    memory from them (the memory's scaling must not drift once instances are stored).

    Parameters
    ----------
    dim : int
        Number of coordinates.
    n_std : float
        Half-width of the box in standard deviations (3 by default).
    """

    def __init__(self, dim: int, n_std: float = 3.0) -> None:
        if int(dim) < 1:
            raise ValueError(f"dim must be >= 1, got {dim!r}")
        if not float(n_std) > 0:
            raise ValueError(f"n_std must be > 0, got {n_std!r}")
        self.n_std = float(n_std)
        self.count_ = 0
        self.mean_ = np.zeros(int(dim))
        self._m2 = np.zeros(int(dim))

    def update(self, x: ArrayLike) -> RunningBoxEstimate:
        """Add observations ``(dim,)`` or ``(n, dim)`` (Chan et al.'s batched update)."""
        xb = np.atleast_2d(np.asarray(x, dtype=np.float64))
        if xb.shape[1] != self.mean_.size or not np.all(np.isfinite(xb)):
            raise ValueError(f"x must be finite with {self.mean_.size} columns, got {xb.shape}")
        nb = xb.shape[0]
        mb = xb.mean(axis=0)
        m2b = ((xb - mb) ** 2).sum(axis=0)
        n = self.count_ + nb
        delta = mb - self.mean_
        self.mean_ = self.mean_ + delta * (nb / n)
        self._m2 = self._m2 + m2b + delta**2 * (self.count_ * nb / n)
        self.count_ = n
        return self

    @property
    def std_(self) -> FloatArray:
        """Population standard deviation per coordinate."""
        return np.sqrt(self._m2 / max(self.count_, 1))

    def bounds(self, min_width: float = 1e-6) -> tuple[FloatArray, FloatArray]:
        """Return ``(mean − n_std·std, mean + n_std·std)``, each half-width ≥ ``min_width``.

        Raises
        ------
        ValueError
            Before any observation.
        """
        if self.count_ == 0:
            raise ValueError("RunningBoxEstimate.bounds() needs at least one observation")
        half = np.maximum(self.n_std * self.std_, float(min_width))
        return self.mean_ - half, self.mean_ + half
