"""The batches the prioritized planner passes between its steps (paper §4).

:class:`~lazyrl.planning.sweeping.PrioritizedPlanner` works in batched calls: a round scores
the candidates of the changes pending since the last one and verifies and backs up popped
queue entries, all in one model call and one memory query of each kind. What flows between
those steps is named here:

* :class:`Changes` — value and model changes not yet scored (collected by
  :class:`PendingChanges`);
* :class:`DenseNeighbours` — a dense neighbour set of the memory's smoother, rows of equal width;
* :class:`Reach`, :class:`Outcomes` — which candidates get priority terms, and what those
  terms are computed from;
* :class:`Evaluated` — rows to back up with everything their backup needs: ψ, the model's
  mean outcome, ``Q̂(ŝ′, â′)``, the TD error and the rows' own neighbours.

See ``docs/design.md §6.9``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from lazyrl.model import MeanNext
from lazyrl.types import FloatArray


class Changes(NamedTuple):
    """Changes since the last priority update, to be scored.

    Attributes
    ----------
    ids : (c,) int array
        Ids of the changed stored values.
    delta_q : (c,) array
        Their changes ΔQ.
    states : (b, obs_dim) array
        The states whose values changed (predecessors are sought of them).
    delta_theta : dict of node name to array, or None
        The summed model change Δθ (None: the model did not change).
    """

    ids: NDArray[np.int64]
    delta_q: FloatArray
    states: FloatArray
    delta_theta: dict[str, FloatArray] | None


class PendingChanges:
    """Changes not yet scored: value changes (ids, ΔQ), the states whose values changed, and
    the summed model change Δθ."""

    def __init__(self) -> None:
        self.ids: list[NDArray[np.int64]] = []
        self.dq: list[FloatArray] = []
        self.states: list[FloatArray] = []
        self.delta_theta: dict[str, FloatArray] | None = None

    def add(self, ids: Any, dq: Any, states: FloatArray,
            delta_theta: Mapping[str, FloatArray] | None = None) -> None:
        """Add the value changes ``ids, dq`` of ``states`` and the model change, if any."""
        self.ids.append(np.asarray(ids, dtype=np.int64).reshape(-1))
        self.dq.append(np.asarray(dq, dtype=np.float64).reshape(-1))
        self.states.append(np.atleast_2d(states))
        if delta_theta:
            old = self.delta_theta or {}
            self.delta_theta = {k: np.asarray(v, dtype=np.float64) + old.get(k, 0.0)
                                for k, v in delta_theta.items()}

    def take(self) -> Changes | None:
        """Everything added since the last call, as one :class:`Changes` (None: nothing)."""
        if not self.states:
            return None
        out = Changes(np.concatenate(self.ids), np.concatenate(self.dq),
                      np.concatenate(self.states), self.delta_theta)
        self.ids, self.dq, self.states, self.delta_theta = [], [], [], None
        return out


class DenseNeighbours(NamedTuple):
    """A dense neighbour set, as :meth:`~lazyrl.memory.InstanceQ.smooth_dense` returns it.

    Attributes
    ----------
    ids : (m, k) int array
        Neighbour ids per row.
    d2 : (m, k) array
        Their squared scaled distances (``inf`` in empty slots).
    g : (m, k) array
        Their smoother coefficients (0 in empty slots).
    """

    ids: NDArray[np.int64]
    d2: FloatArray
    g: FloatArray

    @staticmethod
    def empty() -> DenseNeighbours:
        """No rows (one empty slot wide)."""
        return DenseNeighbours(np.zeros((0, 1), dtype=np.int64), np.zeros((0, 1)), np.zeros((0, 1)))

    def take(self, rows: Any) -> DenseNeighbours:
        """The sets of ``rows``."""
        return DenseNeighbours(self.ids[rows], self.d2[rows], self.g[rows])

    @staticmethod
    def stack(parts: Sequence[DenseNeighbours]) -> DenseNeighbours:
        """Row-stack sets of different widths, padding with non-neighbours (id −1,
        ``d2 = inf``, ``g = 0``)."""
        width = max(max(p.ids.shape[1] for p in parts), 1)
        rows = sum(p.ids.shape[0] for p in parts)
        ids = np.full((rows, width), -1, dtype=np.int64)
        d2 = np.full((rows, width), np.inf)
        g = np.zeros((rows, width))
        r = 0
        for p in parts:  # one block copy per part (np.pad per array cost ~100 µs a round)
            n, w = p.ids.shape
            ids[r:r + n, :w], d2[r:r + n, :w], g[r:r + n, :w] = p.ids, p.d2, p.g
            r += n
        return DenseNeighbours(ids, d2, g)


class Reach(NamedTuple):
    """Which candidates of a priority update get priority terms.

    Attributes
    ----------
    out : (u,) int array
        Rows whose outcome lies within the smoother's reach of a changed instance, or whose
        model terms may reach the queue's threshold.
    own : (v,) int array
        Rows whose own point lies within that reach (``own_change`` only).
    delta_theta : dict of node name to array, or None
        The model change, if it can matter to some candidate.
    change : MeanNext or None
        The model's mean change at the ``out`` rows (with ``delta_theta``).
    """

    out: NDArray[np.int64]
    own: NDArray[np.int64]
    delta_theta: dict[str, FloatArray] | None
    change: MeanNext | None


class Outcomes(NamedTuple):
    """The ``out`` candidates' mean outcome ``ŝ′, p``, the next action â there and the
    smoother's neighbours ``ids, g`` of ``(ŝ′, â)`` (``ids`` −1 in empty slots)."""

    next_obs: FloatArray
    p_terminated: FloatArray
    a_hat: FloatArray
    ids: NDArray[np.int64]
    g: FloatArray


class Evaluated(NamedTuple):
    """Rows to back up, evaluated in the round's shared model call and memory query.

    Attributes
    ----------
    obs, act : (b, obs_dim), (b, act_dim) arrays
        ψ = (s, a).
    next_obs, reward, p_terminated : (b, obs_dim), (b,), (b,) arrays
        The model's mean outcome.
    q_next : (b,) array
        ``Q̂(ŝ′, â′)``.
    td : (b,) array
        The TD error ``r̂ + γ (1 − p) Q̂(ŝ′, â′) − Q̂(ψ)`` before the backup.
    neighbours : DenseNeighbours
        The rows' own dense neighbours, handed to their update (no second query).
    """

    obs: FloatArray
    act: FloatArray
    next_obs: FloatArray
    reward: FloatArray
    p_terminated: FloatArray
    q_next: FloatArray
    td: FloatArray
    neighbours: DenseNeighbours

    @staticmethod
    def empty(obs_dim: int, act_dim: int) -> Evaluated:
        """No rows."""
        none = np.zeros(0)
        return Evaluated(np.zeros((0, obs_dim)), np.zeros((0, act_dim)), np.zeros((0, obs_dim)),
                         none, none.copy(), none.copy(), none.copy(), DenseNeighbours.empty())

    def take(self, rows: Any) -> Evaluated:
        """The rows ``rows``."""
        arrays = [getattr(self, f)[rows] for f in _ARRAY_FIELDS]
        return Evaluated._make([*arrays, self.neighbours.take(rows)])

    @staticmethod
    def concat(parts: Sequence[Evaluated]) -> Evaluated:
        """Row-concatenate ``parts`` (neighbour sets padded to the widest)."""
        arrays = [np.concatenate([getattr(p, f) for p in parts]) for f in _ARRAY_FIELDS]
        return Evaluated._make([*arrays, DenseNeighbours.stack([p.neighbours for p in parts])])


_ARRAY_FIELDS = Evaluated._fields[:-1]  # every field but the neighbours


__all__ = ["Changes", "DenseNeighbours", "Evaluated", "Outcomes", "PendingChanges", "Reach"]
