"""The instance store: the one owner of a memory's points, values and index arrays.

An :class:`~lazyrl.memory.InstanceQ` holds its instances ψ_i = (s_i, a_i), scaled into the
unit box, and their values Q_i (paper §2) in one :class:`InstanceStore`. Two indexes share the
instance ids (docs/design.md §3.7): one over ψ (exact k-nearest queries at any (s, a)) and
one over the state part only (the greedy search's state balls, the cheap action). The values
live in one array by id whose last entry is the sentinel of id −1 (always 0), so a gather
``values[ids]`` with −1 padding reads 0.

Every change of the arrays goes through this class: :meth:`InstanceStore.append` (growing
the values with the indexes), :meth:`InstanceStore.replace` (a capped memory's eviction,
docs/design.md §3.12), :meth:`InstanceStore.add_batch` (bulk loading, docs/design.md §3.13)
and value writes through :attr:`InstanceStore.values`. The kernels that read it
(:mod:`lazyrl.memory.neighbours`, :mod:`lazyrl.memory.learning`, :mod:`lazyrl.memory.acting`,
the compiled :mod:`lazyrl.memory.kr_kernels`) take its public views: the indexes'
``kernel_args()``, :attr:`InstanceStore.psi_rows` and :attr:`InstanceStore.values`.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from lazyrl.memory.index import IntArray, NeighbourIndex
from lazyrl.types import FloatArray

__all__ = ["InstanceStore"]


class InstanceStore:
    """The points, values and both indexes of one instance memory.

    Parameters
    ----------
    obs_dim, act_dim : int
        The state and action dimensions (ψ has ``obs_dim + act_dim`` coordinates).

    Attributes
    ----------
    psi : NeighbourIndex
        The ψ index. It is rarely queried on a SARSA step: cheap inserts, more trees.
    state : NeighbourIndex
        The state index, queried on every greedy search: fewer trees.
    values : (size + 1,) or larger array
        Q by id; entry −1 is the sentinel of the padding id −1 (always 0). Replaced by a
        larger array when the store grows, so read it afresh after an insertion.
    version : int
        Counts the changes that move an existing slot's point (evictions, bulk loads):
        a cached state ball is reused only while the slot count and this are unchanged.

    Notes
    -----
    paper §2; docs/design.md §3.7 and §3.13.
    """

    def __init__(self, obs_dim: int, act_dim: int) -> None:
        self.obs_dim = int(obs_dim)
        self.psi = NeighbourIndex(self.obs_dim + int(act_dim), growth=4.0, merge_below=4096)
        self.state = NeighbourIndex(self.obs_dim, growth=8.0, merge_below=16384)
        self.values = np.zeros(65)
        self.version = 0

    @classmethod
    def from_parts(cls, psi: NeighbourIndex, state: NeighbourIndex,
                   values: FloatArray) -> InstanceStore:
        """A store around existing indexes and values (a loaded checkpoint's, which the
        checkpoint's checks have already compared)."""
        store = cls.__new__(cls)
        store.obs_dim, store.psi, store.state = state.dim, psi, state
        store.values, store.version = values, 0
        return store

    # -- views ----------------------------------------------------------------------------

    @property
    def n(self) -> int:
        """Number of live instances."""
        return self.psi.n

    @property
    def size(self) -> int:
        """Number of slots; ids lie in ``range(size)``."""
        return self.psi.size

    @property
    def psi_rows(self) -> FloatArray:
        """The ψ points by id with the ``inf`` sentinel row −1 (:attr:`NeighbourIndex.rows`)."""
        return self.psi.rows

    def psi_args(self) -> tuple[Any, ...]:
        """The ψ index's arguments of the compiled queries (``Forest.kernel_args``)."""
        return self.psi.kernel_args()

    def state_args(self) -> tuple[Any, ...]:
        """The state index's arguments of the compiled queries."""
        return self.state.kernel_args()

    def live(self) -> tuple[FloatArray, FloatArray]:
        """Copies of the live instances' scaled ψ ``(n, dim)`` and values ``(n,)``, by id."""
        keep = np.flatnonzero(self.psi.alive)
        return self.psi.points[keep].copy(), self.values[keep].copy()

    # -- changes --------------------------------------------------------------------------

    def _grow(self, need: int) -> None:
        """Room for ids below ``need`` plus the sentinel, doubling (amortised O(1))."""
        if need + 1 > self.values.size:
            grown = np.zeros(max(need + 1, 2 * self.values.size))
            grown[: self.values.size - 1] = self.values[:-1]
            self.values = grown

    def append(self, z: FloatArray, value: float) -> int:
        """Store one validated scaled ψ ``z (dim,)`` with ``value`` in a new slot; its id.

        A cached state ball takes the new instance in when next read: it remembers the
        slot count it was gathered at.
        """
        new = self.psi.push(z)
        self.state.push(z[: self.obs_dim])
        self._grow(new + 1)
        self.values[new] = value
        return new

    def replace(self, i: int, z: FloatArray, value: float) -> None:
        """Put ``z`` with ``value`` into the live slot ``i`` (the evicted instance's id)."""
        self.psi.replace(i, z)
        self.state.replace(i, z[: self.obs_dim])
        self.values[i] = value
        self.version += 1

    def add_batch(self, z: FloatArray, v: FloatArray) -> IntArray:
        """Store validated scaled points ``z (m, dim)`` with values ``v (m,)``; their ids.
        A batch larger than the insert buffer becomes one new tree in each index."""
        ids = self.psi.add_batch(z)
        self.state.add_batch(z[:, : self.obs_dim])
        self._grow(self.psi.size)
        self.values[ids] = v
        self.version += 1
        return ids

    def rebuild(self) -> None:
        """Everything into one tree per index (the queries' answers do not change)."""
        self.psi.rebuild()
        self.state.rebuild()
