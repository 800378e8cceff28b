"""Random candidate ψ for planning: the paper's ``PickRandomPsi`` (paper §4).

The paper's ``update-priorities`` evaluates the priority of ``W = PickRandomPsi(NumStates) ∪
UseMCMCForPsi(state)``. This module is the first part (the second is
:mod:`lazyrl.planning.predecessors`): :class:`RandomCandidates` draws each state attribute
from a Gaussian with its running mean and variance (:class:`RunningGaussian`), mixed with
draws uniform over the env's ``scale_bounds`` (so planning reaches the walls the model knows
before the agent hits them), the action uniform over its box. They are Dyna's candidates and
the fallback of an empty queue (``docs/design.md §6.7``).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from lazyrl._validation import check_positive, check_real
from lazyrl.types import FloatArray


class RunningGaussian:
    """Running per-coordinate mean and variance (Welford): the paper's random-state prior.

    Parameters
    ----------
    low, high : (n,) arrays
        The scale box: before two observations the Gaussian is the box's centre and
        ``range/√12`` (the uniform's standard deviation); the std never drops below
        ``floor · range``.
    floor : float
    """

    def __init__(self, low: ArrayLike, high: ArrayLike, floor: float = 0.01) -> None:
        self.low = np.asarray(low, dtype=np.float64).reshape(-1)
        self.high = np.asarray(high, dtype=np.float64).reshape(-1)
        self.range = self.high - self.low
        self.floor = check_positive(floor, "floor", allow_zero=True)
        self.n_ = 0
        self._mean = 0.5 * (self.low + self.high)
        self._m2 = np.zeros_like(self._mean)

    def observe(self, x: ArrayLike) -> None:
        """Add one observation ``(n,)``."""
        v = np.asarray(x, dtype=np.float64).reshape(-1)
        self.n_ += 1
        if self.n_ == 1:
            self._mean = v.copy()
            return
        d = v - self._mean
        self._mean = self._mean + d / self.n_
        self._m2 = self._m2 + d * (v - self._mean)

    @property
    def mean(self) -> FloatArray:
        """Running mean ``(n,)`` (the box centre before any observation)."""
        return self._mean.copy()

    @property
    def std(self) -> FloatArray:
        """Running standard deviation ``(n,)``, floored."""
        if self.n_ < 2:
            return self.range / math.sqrt(12.0)
        out: FloatArray = np.maximum(np.sqrt(self._m2 / (self.n_ - 1)), self.floor * self.range)
        return out


class RandomCandidates:
    """``PickRandomPsi`` mixed with uniform draws over the scale box (paper §4).

    Parameters
    ----------
    obs_low, obs_high : (obs_dim,) arrays
        The env's ``scale_bounds`` (the uniform part, and the Gaussian's start).
    act_low, act_high : (act_dim,) arrays
        The action box (actions are always uniform on it).
    uniform_fraction : float
        Share of draws uniform over the scale box (default one half).
    """

    def __init__(self, obs_low: ArrayLike, obs_high: ArrayLike, act_low: ArrayLike,
                 act_high: ArrayLike, uniform_fraction: float = 0.5) -> None:
        self.states = RunningGaussian(obs_low, obs_high)
        self.act_low = np.asarray(act_low, dtype=np.float64).reshape(-1)
        self.act_high = np.asarray(act_high, dtype=np.float64).reshape(-1)
        self.uniform_fraction = check_real(uniform_fraction, "uniform_fraction", low=0.0,
                                           high=1.0)

    def observe(self, obs: ArrayLike) -> None:
        """Feed a real observed state to the running Gaussian."""
        self.states.observe(obs)

    def draw(self, n: int, rng: np.random.Generator) -> tuple[FloatArray, FloatArray]:
        """``n`` candidates: ``obs (n, obs_dim)``, ``act (n, act_dim)``.

        Row i is uniform over the box with probability ``uniform_fraction``, else from the
        running Gaussian truncated to the box (redrawn up to ``_REDRAWS`` times, then
        uniform): a state outside the box is one the episode has already left, and a
        backup there would pull the values of the instances nearest to it, at the box's
        edge, toward the model's extrapolation.
        """
        st = self.states
        gauss = st.mean + st.std * rng.standard_normal((n, st.mean.size))
        unif = st.low + st.range * rng.random((n, st.mean.size))
        pick = rng.random(n) < self.uniform_fraction
        bad = ~pick & ~inside_box(gauss, st.low, st.high)
        for _ in range(_REDRAWS):
            if not bad.any():
                break
            rows = np.flatnonzero(bad)
            gauss[rows] = st.mean + st.std * rng.standard_normal((rows.size, st.mean.size))
            bad[rows] = ~inside_box(gauss[rows], st.low, st.high)
        obs = np.where((pick | bad)[:, None], unif, gauss)
        act = self.act_low + (self.act_high - self.act_low) * rng.random((n, self.act_low.size))
        return obs, act


_REDRAWS = 8


def inside_box(x: FloatArray, low: FloatArray, high: FloatArray) -> NDArray[np.bool_]:
    """Rows of ``x`` inside the box ``[low, high]`` (inclusive)."""
    out: NDArray[np.bool_] = np.all((x >= low) & (x <= high), axis=1)
    return out


__all__ = ["RandomCandidates", "RunningGaussian", "inside_box"]
