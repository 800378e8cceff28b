"""The random highway of the lane-following domain (docs/domains.md §4.2).

:class:`Road` gives the centre-line curvature κ(s) of a road of straights, arcs and
clothoids; :class:`~lazyrl.envs.lane_following.LaneFollowingEnv` draws a new one per
episode. The module constants are the default segment ranges of docs/domains.md §4.2, shared by
:class:`Road` and the env's constructor.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from lazyrl._validation import check_bool, check_positive, check_range
from lazyrl.types import FloatArray

STRAIGHT_LENGTH = (100.0, 300.0)  # length of a straight ~ U[100, 300] [m]
ARC_LENGTH = (150.0, 400.0)  # length of an arc ~ U[150, 400] [m]
RADIUS = (300.0, 1500.0)  # radius of an arc ~ U[300, 1500] [m]
CLOTHOID_LENGTH = 50.0  # length of each transition curve [m]


class Road:
    """Centre-line curvature κ(s) of a random highway (docs/domains.md §4.2).

    Alternating straights (length U[100, 300] m) and arcs (length U[150, 400] m,
    radius U[300, 1500] m, random sign), each arc entered and left through a clothoid
    of 50 m (κ linear in s). κ is piecewise linear in s, stored as knots; the road
    starts with a straight at s = 0 and grows on demand, drawing only from its own
    generator, so the same generator always yields the same road however far it is
    queried.

    Parameters
    ----------
    rng : numpy.random.Generator, int or None
        The road's random stream (normalised with ``numpy.random.default_rng``).
    curved : bool
        ``False`` gives a straight road (κ ≡ 0), for tests and demonstrations.
    straight_length, arc_length, radius : (float, float)
        Uniform ranges [m].
    clothoid_length : float
        Length of each transition curve [m].
    """

    def __init__(
        self,
        rng: np.random.Generator | int | None = None,
        *,
        curved: bool = True,
        straight_length: tuple[float, float] = STRAIGHT_LENGTH,
        arc_length: tuple[float, float] = ARC_LENGTH,
        radius: tuple[float, float] = RADIUS,
        clothoid_length: float = CLOTHOID_LENGTH,
    ) -> None:
        self.rng = np.random.default_rng(rng)
        self.curved = check_bool(curved, "curved")
        self.straight_length = check_range(straight_length, "straight_length")
        self.arc_length = check_range(arc_length, "arc_length")
        self.radius = check_range(radius, "radius")
        self.clothoid_length = check_positive(clothoid_length, "clothoid_length")
        self._knots_s: list[float] = [0.0]
        self._knots_kappa: list[float] = [0.0]
        self._next_is_straight = True
        self._arrays = (np.zeros(1), np.zeros(1))

    @property
    def length(self) -> float:
        """Arc length generated so far [m]."""
        return self._knots_s[-1]

    def extend_to(self, s_max: float) -> None:
        """Generate segments until the road covers ``[0, s_max]``."""
        if not self.curved or s_max <= self.length:
            return
        while self.length < s_max:
            s = self.length
            if self._next_is_straight:
                self._add(s + self.rng.uniform(*self.straight_length), 0.0)
            else:
                arc = self.rng.uniform(*self.arc_length)
                kappa = self.rng.choice((-1.0, 1.0)) / self.rng.uniform(*self.radius)
                s += self.clothoid_length
                self._add(s, kappa)
                self._add(s + arc, kappa)
                self._add(s + arc + self.clothoid_length, 0.0)
            self._next_is_straight = not self._next_is_straight
        self._arrays = (np.array(self._knots_s), np.array(self._knots_kappa))

    def _add(self, s: float, kappa: float) -> None:
        self._knots_s.append(float(s))
        self._knots_kappa.append(float(kappa))

    def curvature(self, s: ArrayLike) -> FloatArray:
        """κ(s) [1/m] at arc lengths ``s`` (any shape; s < 0 reads κ(0) = 0)."""
        s_arr = np.asarray(s, dtype=np.float64)
        if not self.curved:
            return np.zeros_like(s_arr)
        self.extend_to(float(np.max(s_arr)) + 1.0)
        knots_s, knots_kappa = self._arrays
        return np.interp(s_arr, knots_s, knots_kappa)
