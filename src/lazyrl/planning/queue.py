"""Max-priority queue of candidate ψ points keyed by cells (paper §4).

The paper's ``update-priorities`` (paper §4) removes a candidate from the queue if it is there, adds
its new priority to the old one and places it back. Candidates are continuous points that never
repeat exactly, so "already there" means "in the same cell" of the scaled ψ space: a cell is the
integer vector ``floor(z / cell_size)`` (side τ/2 in unit-box units by default;
``docs/design.md §6.6``). Keys are exact (small cells
packed into one integer-valued number, others as tuples of ints), so two points share a cell
exactly when their floored coordinates are equal — no hashing collisions.

Semantics of :meth:`CellQueue.push_batch` (the reference model of the tests):

1. The batch is grouped by cell; a group's priority is the sum of its candidates', its point
   the *last* candidate's.
2. A group whose cell is queued adds its priority to the cell's and replaces the cell's point
   (RemoveFromQueueIfThere + add). A group whose cell is not queued is inserted when its
   accumulated priority is ``≥ threshold``; otherwise it is refused. Since priorities are
   ``≥ 0`` and only grow, every queued priority stays ``≥ threshold``: "nothing above the
   threshold" is the same as an empty queue (``not queue``), an O(1) question.
3. Over ``capacity``, the entries that would be popped last are dropped.

Order: highest priority first; equal priorities leave in the order of their last placement on
the queue, earlier first (a re-added cell is placed anew, as in the paper's pseudo-code).

Implementation: a dict from cell to entry, a max-heap and a min-heap with lazy deletion. Every
placement gets a new sequence number; a max-heap item is live when its sequence number is the
entry's; the min-heap keeps lower bounds, refreshed when they surface (``_low_top``). The heaps
are compacted when stale items outnumber live ones. When a batch would overflow the queue, new
cells below the current minimum wait aside and only the best of them fill the room left at the
end (the same result, without heap traffic).
"""

from __future__ import annotations

import heapq
import math
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from lazyrl._validation import check_int, check_positive
from lazyrl.types import FloatArray

Cell = tuple[int, ...]
"""A cell: ``floor(z / cell_size)`` as a tuple of ints."""
_MAX_CELL = float(2**62)  # |floor(z / cell_size)| must fit an int64 exactly
_COMPACT_SLACK = 256


class CellQueue:
    """Max-priority queue of ψ points with accumulate-on-reinsert per cell (paper §4).

    Parameters
    ----------
    cell_size : float or (d,) array
        Side of a cell in the units of the pushed points (scaled ψ, unit box); the
        prioritized planner uses τ/2. A vector gives one side per coordinate and fixes ``d``.
    capacity : int
        Most entries kept; beyond it the lowest-priority entries are dropped (the planner's
        default: 1000).
    threshold : float
        A cell not yet queued enters only if its accumulated priority is ``≥ threshold``
        (the planner's default: 10⁻⁶). Compared with the accumulated, not the incoming,
        priority; the two differ only when several candidates of one batch share a new cell.

    Attributes
    ----------
    n_inserted_, n_merged_, n_refused_, n_dropped_, n_popped_ : int
        Counters since construction (or :meth:`clear`): new cells at or above the threshold
        (including those the capacity cut at once), candidates merged into a queued cell, new
        cells refused by the threshold, entries dropped by the capacity, entries popped. A
        starving queue shows as many refusals.

    Examples
    --------
    >>> q = CellQueue(0.05)
    >>> q.push_batch([[0.10, 0.20], [0.11, 0.21], [0.90, 0.90]], [1.0, 2.0, 0.5])
    >>> len(q), q.total_priority
    (2, 3.5)
    >>> point, priority = q.pop()
    >>> point.tolist(), priority
    ([0.11, 0.21], 3.0)
    """

    def __init__(self, cell_size: float | ArrayLike, capacity: int = 1000,
                 threshold: float = 1e-6) -> None:
        cs = np.asarray(cell_size, dtype=np.float64)
        if cs.ndim > 1 or cs.size == 0 or not np.all(np.isfinite(cs)) or np.any(cs <= 0):
            raise ValueError(f"cell_size must be a positive finite number or vector, "
                             f"got {cell_size!r}")
        self.cell_size = cs
        self.capacity = check_int(capacity, "capacity", low=1)
        self.threshold = check_positive(threshold, "threshold", allow_zero=True)
        self._dim: int | None = None
        self._half = 0
        self._powers = np.zeros(0)
        self._offset = 0.0
        if cs.ndim == 1:
            self._set_dim(int(cs.size))
        self.clear()

    def _set_dim(self, d: int) -> None:
        self._dim = d
        bits = 52 // d if d else 0  # see _keys
        self._half = 1 << (bits - 1) if bits else 0
        self._powers = np.exp2(bits * np.arange(d if bits else 0, dtype=np.float64))
        self._offset = float(self._half * self._powers.sum())

    # ------------------------------------------------------------------ state
    def clear(self) -> None:
        """Empty the queue and reset the counters (the dimension, once known, stays)."""
        # entry: [priority, seq, batch array, row]; the point is batch[row]
        self._entries: dict[Any, list[Any]] = {}  # key: see _keys
        self._heap: list[tuple[float, int, Any]] = []  # (-priority, seq, key)
        self._low: list[tuple[float, int, Any]] = []  # (priority, -seq, key), lower bounds
        self._seq = 0
        self._total = 0.0
        self.n_inserted_ = self.n_merged_ = self.n_refused_ = 0
        self.n_dropped_ = self.n_popped_ = 0

    def __len__(self) -> int:
        return len(self._entries)

    @property
    def dim(self) -> int | None:
        """Dimension of the points, known from a vector ``cell_size`` or the first push."""
        return self._dim

    @property
    def total_priority(self) -> float:
        """Sum of the queued priorities (kept incrementally; 0 when empty)."""
        return self._total if self._entries else 0.0

    def cells(self, points: ArrayLike) -> list[Cell]:
        """The cell keys ``floor(z / cell_size)`` of ``points (m, d)`` as tuples of ints."""
        pts = self._as_points(points)
        return self._cells(pts)

    # ------------------------------------------------------------------ push
    def push(self, point: ArrayLike, priority: float) -> None:
        """Push one candidate; see :meth:`push_batch`."""
        self.push_batch(np.asarray(point, dtype=np.float64)[None, :], [priority])

    def push_batch(self, points: ArrayLike, priorities: ArrayLike) -> None:
        """Push candidates ``points (m, d)`` with ``priorities (m,)`` (the paper's §4 loop).

        Parameters
        ----------
        points : (m, d) array
            Scaled ψ points; finite.
        priorities : (m,) array
            Non-negative finite priorities (``|sum of terms|``, :mod:`lazyrl.planning.priority`).

        Notes
        -----
        Implements the paper's ``RemoveFromQueueIfThere`` + ``PlaceOnQueueWithPriority`` per
        cell, with the batch semantics of the module docstring: grouped by cell, accumulated,
        threshold on the accumulated priority, then trimmed to ``capacity``.
        """
        pts = self._as_points(points)
        pr = np.asarray(priorities, dtype=np.float64).reshape(-1)
        if pr.shape[0] != pts.shape[0]:
            raise ValueError(f"priorities must hold one value per point ({pts.shape[0]}), "
                             f"got shape {np.shape(priorities)}")
        if not pr.size:
            return
        if not (pr.min() >= 0.0 and np.isfinite(pr).all()):
            raise ValueError(f"priorities must be finite and >= 0, got {pr.tolist()}")
        keys = self._keys(pts)
        entries, heap, low = self._entries, self._heap, self._low
        push, thr, seq, total = heapq.heappush, self.threshold, self._seq, self._total
        # New cells below `bar` wait in `pending` and are placed (best first) only into the
        # room left at the end. With bar = the current minimum they rank below every queued
        # entry (priorities only grow), so this equals placing them all and cutting to
        # capacity; it spares the heaps when a nearly full queue sees many small candidates.
        bar = thr
        if len(entries) + len(keys) > self.capacity:
            bar = max(thr, self._min_priority())
        pending: dict[Any, tuple[float, int]] = {}
        merged = inserted = 0
        prl = pr.tolist()
        for i, key in enumerate(keys):
            p = prl[i]
            e = entries.get(key)
            if e is None:
                if pending and key in pending:
                    p += pending.pop(key)[0]
                if p < bar:
                    pending[key] = (p, i)
                    continue
                e = [p, seq, pts, i]
                entries[key] = e
                inserted += 1
                push(low, (p, -seq, key))
            else:
                if p == 0.0:  # same priority, later place: the old _low item is no bound
                    push(low, (e[0], -seq, key))
                e[0] += p
                e[1], e[2], e[3] = seq, pts, i
                merged += 1
            total += p
            push(heap, (-e[0], seq, key))
            seq += 1
        if pending:
            waiting = [(p, i, key) for key, (p, i) in pending.items() if p >= thr]
            self.n_refused_ += len(pending) - len(waiting)
            room = self.capacity - len(entries)
            if waiting and room > 0:
                waiting.sort(key=lambda w: (-w[0], w[1]))
                for p, i, key in waiting[:room]:
                    entries[key] = [p, seq, pts, i]
                    total += p
                    push(heap, (-p, seq, key))
                    push(low, (p, -seq, key))
                    seq += 1
                self.n_dropped_ += max(0, len(waiting) - room)
            else:
                self.n_dropped_ += len(waiting)
            inserted += len(waiting)
        self._seq, self._total = seq, total
        self.n_inserted_ += inserted
        self.n_merged_ += merged
        if len(entries) > self.capacity:
            self._trim()
        self._maybe_compact()

    def _min_priority(self) -> float:
        """The lowest queued priority (``inf`` when empty); see :meth:`_low_top`."""
        top = self._low_top()
        return math.inf if top is None else top[0]

    def _low_top(self) -> list[Any] | None:
        """The entry that would be popped last, or None when empty.

        ``_low`` holds, for every entry, at least one item ordered no later than the entry's
        current ``(priority, -seq)`` (a merge that raises the priority leaves the old item as a
        lower bound; only a zero-priority merge pushes a new one). An item that is not exact is
        replaced by the entry's current one until the top item is exact.
        """
        low, entries = self._low, self._entries
        while low:
            _, nseq, key = low[0]
            e = entries.get(key)
            if e is None:
                heapq.heappop(low)
            elif e[1] == -nseq:
                return e
            else:
                heapq.heapreplace(low, (e[0], -e[1], key))
        return None

    # ------------------------------------------------------------------ pop
    def peek_priority(self) -> float:
        """The highest queued priority, or ``-inf`` when the queue is empty."""
        heap, entries = self._heap, self._entries
        while heap:
            negp, seq, key = heap[0]
            e = entries.get(key)
            if e is not None and e[1] == seq:
                return -negp
            heapq.heappop(heap)
        return -math.inf

    def pop(self) -> tuple[FloatArray, float]:
        """Remove and return the top entry as ``(point (d,), priority)``.

        Raises
        ------
        IndexError
            If the queue is empty (the planner then falls back to a random candidate).
        """
        heap, entries = self._heap, self._entries
        pop = heapq.heappop
        while heap:
            _, seq, key = pop(heap)
            e = entries.get(key)
            if e is not None and e[1] == seq:
                del entries[key]
                self._total -= e[0]
                self.n_popped_ += 1
                return e[2][e[3]].copy(), e[0]
        raise IndexError("pop from an empty CellQueue")

    def pop_batch(self, size: int) -> tuple[FloatArray, FloatArray]:
        """Remove the top ``min(size, len)`` entries, in pop order (batched backups).

        Returns
        -------
        points : (b, d) array
        priorities : (b,) array, non-increasing
        """
        b = min(check_int(size, "size", low=0), len(self._entries))
        rows = []
        prs = np.empty(b)
        for j in range(b):
            point, prs[j] = self.pop()
            rows.append(point)
        d = self._dim if self._dim is not None else 0
        pts = np.stack(rows) if rows else np.empty((0, d))
        self._maybe_compact()
        return pts, prs

    def snapshot(self) -> tuple[FloatArray, FloatArray]:
        """All entries in pop order, without removing them: ``points (n, d), priorities (n,)``."""
        order = sorted(self._entries.values(), key=lambda e: (-e[0], e[1]))
        d = self._dim if self._dim is not None else 0
        pts = np.array([e[2][e[3]] for e in order]).reshape(len(order), d)
        return pts, np.array([e[0] for e in order], dtype=np.float64)

    # ------------------------------------------------------------------ helpers
    def _as_points(self, points: ArrayLike) -> FloatArray:
        # a private copy: entries keep rows of it, so later edits by the caller cannot leak in
        pts = np.array(points, dtype=np.float64)
        if pts.ndim != 2:
            raise ValueError(f"points must be a (m, d) array, got shape {pts.shape}")
        if self._dim is None:
            self._set_dim(pts.shape[1])
        elif pts.shape[1] != self._dim:
            raise ValueError(f"points must have {self._dim} columns, got shape {pts.shape}")
        return pts

    def _floor(self, pts: FloatArray) -> tuple[FloatArray, float]:
        c = np.floor(pts / self.cell_size)
        top = float(np.abs(c).max(initial=0.0))
        if not top < _MAX_CELL:  # also catches NaN and inf
            bad = np.flatnonzero(~np.all(np.abs(c) < _MAX_CELL, axis=1))
            raise ValueError(f"points must be finite and within 2**62 cells of the origin; "
                             f"bad rows {bad.tolist()}: {pts[bad].tolist()}")
        return c, top

    def _cells(self, pts: FloatArray) -> list[Cell]:
        return list(map(tuple, self._floor(pts)[0].astype(np.int64).tolist()))

    def _keys(self, pts: FloatArray) -> list[Any]:
        """Exact dict keys of the cells.

        A cell whose coordinates all satisfy ``|c_j| < half`` is the integer
        ``Σ_j (c_j + half) · 2^(bits·j)`` with ``d · bits ≤ 52``: computed in float64, every
        term and partial sum is an integer below 2⁵³, hence exact, and a number hashes faster
        than a tuple. Any other cell is its tuple; a number never equals a tuple, so the two
        kinds cannot collide.
        """
        c, top = self._floor(pts)
        half = self._half
        if top < half:
            return (c.dot(self._powers) + self._offset).tolist()
        rows = c.astype(np.int64).tolist()
        if not half:
            return list(map(tuple, rows))
        fits = (np.abs(c).max(axis=1) < half).tolist()
        nums = (c.dot(self._powers) + self._offset).tolist()
        return [k if ok else tuple(r) for k, ok, r in zip(nums, fits, rows, strict=True)]

    def _trim(self) -> None:
        """Drop the entries that would be popped last until ``capacity`` remain."""
        entries = self._entries
        while len(entries) > self.capacity:
            e = self._low_top()
            if e is None:  # unreachable: every entry has an item in _low
                break
            key = self._low[0][2]
            heapq.heappop(self._low)
            del entries[key]
            self._total -= e[0]
            self.n_dropped_ += 1

    def _maybe_compact(self) -> None:
        n = len(self._entries)
        if not n:
            self._heap.clear()
            self._low.clear()
            self._total = 0.0
            return
        limit = 2 * n + _COMPACT_SLACK
        if len(self._heap) > limit:
            self._heap = [(-e[0], e[1], k) for k, e in self._entries.items()]
            heapq.heapify(self._heap)
        if len(self._low) > limit:
            self._low = [(e[0], -e[1], k) for k, e in self._entries.items()]
            heapq.heapify(self._low)
