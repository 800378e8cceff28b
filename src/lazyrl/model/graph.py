"""A DPN structure compiled for batched evaluation (paper §3.1; docs/design.md §4.2).

:class:`CompiledGraph` turns a :class:`~lazyrl.model.structure.Structure` into one shared
:class:`~lazyrl.model.features.FeatureProgram` (common subexpressions computed once per
batch) and groups the nodes into *levels*: a node's level is one more than its deepest
node parent, so all nodes of a level can be evaluated together — their feature rows
stacked into one matrix and multiplied by one block coefficient matrix. The DPN holds the
coefficients; this module holds the bookkeeping and the input checks shared by its queries.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from lazyrl.model.features import FeatureProgram
from lazyrl.model.interpreter import Code, CompiledProgram
from lazyrl.model.structure import Structure, next_name
from lazyrl.types import FloatArray


def as_batch(obs: ArrayLike, action: ArrayLike, n_obs: int, n_act: int,
             broadcast: bool = True) -> tuple[FloatArray, FloatArray, bool]:
    """Return ``(obs (n, n_obs), action (n, n_act), single)``.

    An ``(n_act,)`` action is one action; for a scalar action space an ``(n,)`` action is
    one action per row. With ``broadcast``, one row of either broadcasts against many of
    the other. ``single`` is true for one ``(n_obs,)`` query with one action.

    Raises
    ------
    ValueError
        Naming ``obs`` or ``action`` and the shape expected.
    """
    o = np.asarray(obs, dtype=np.float64)
    a = np.asarray(action, dtype=np.float64)
    single = o.ndim == 1
    if single:
        o = o[None, :]
    if o.ndim != 2 or o.shape[1] != n_obs:
        raise ValueError(f"obs must have shape (n, {n_obs}) or ({n_obs},), got {np.shape(obs)}")
    if a.ndim == 0:
        a = a.reshape(1, 1)
    elif a.ndim == 1:
        a = a[None, :] if a.shape[0] == n_act else a[:, None]
    if a.ndim != 2 or a.shape[1] != n_act:
        raise ValueError(f"action must have shape (n, {n_act}) or ({n_act},), "
                         f"got {np.shape(action)}")
    if a.shape[0] != o.shape[0]:
        if not broadcast:
            raise ValueError(f"obs and action must hold the same number of rows, got "
                             f"{o.shape[0]} and {a.shape[0]}")
        if o.shape[0] == 1:
            o = np.broadcast_to(o, (a.shape[0], n_obs))
            single = False
        elif a.shape[0] == 1:
            a = np.broadcast_to(a, (o.shape[0], n_act))
        else:
            raise ValueError(f"obs and action have different batch sizes: {o.shape[0]} "
                             f"and {a.shape[0]}")
    return o, a, single


def as_column(value: ArrayLike, n: int, name: str) -> FloatArray:
    """``value`` (a scalar or ``(n,)``) as an ``(n,)`` float64 array, or ``ValueError``."""
    arr = np.asarray(value, dtype=np.float64)
    if arr.size not in (1, n) or arr.ndim > 1:
        raise ValueError(f"{name} must hold {n} value(s), got shape {np.shape(value)}")
    return np.broadcast_to(arr.reshape(-1), (n,))


def as_transitions(
    obs: ArrayLike, action: ArrayLike, reward: ArrayLike, next_obs: ArrayLike,
    terminated: ArrayLike, n_obs: int, n_act: int,
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
    """Validate a transition or a batch: ``(obs, action, reward, next_obs, terminated)``.

    Returns 2-D ``obs``/``action``/``next_obs`` and 1-D ``reward``/``terminated`` (as 0/1
    floats) with the same number of rows, no broadcasting.

    Raises
    ------
    ValueError
        On an empty batch, a shape mismatch, a non-finite value (it would poison the
        model's statistics) or a ``terminated`` other than 0/1 — naming the argument.
    """
    o, a, _ = as_batch(obs, action, n_obs, n_act, broadcast=False)
    n = o.shape[0]
    if n == 0:
        raise ValueError("partial_fit needs at least one transition, got an empty batch")
    nxt = np.asarray(next_obs, dtype=np.float64)
    if nxt.size != n * n_obs or nxt.shape[-1] != n_obs:
        raise ValueError(f"next_obs must hold {n} row(s) of {n_obs}, "
                         f"got shape {np.shape(next_obs)}")
    nxt = nxt.reshape(n, n_obs)
    r = as_column(reward, n, "reward")
    t = as_column(np.asarray(terminated, dtype=np.float64), n, "terminated")
    for name, arr in (("obs", o), ("action", a), ("reward", r), ("next_obs", nxt)):
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"{name} must be finite, got {np.asarray(arr).tolist()}")
    if not np.all((t == 0) | (t == 1)):
        raise ValueError(f"terminated must be boolean (0/1), got {np.asarray(terminated)}")
    return o, a, r, nxt, t


class CompiledGraph:
    """The structure's features as slots of one program, its nodes grouped in levels.

    Parameters
    ----------
    structure : Structure

    Attributes
    ----------
    program : FeatureProgram
        Slots ``0..`` are the variables (state, action, node names), then the features.
    slots : dict of str to list of int
        Each node's feature slots (the bias is implicit).
    var_slot : dict of str to int
        The slot of each variable, node names included.
    size : dict of str to int
        Each node's number of coefficients, ``1 + len(features)``.
    levels : list of list of str
        Nodes grouped by level, each in topological order.
    rows : dict of str to slice
        Each node's rows in its level's stacked feature matrix.
    weights : list of (n_nodes_in_level, level_width) arrays
        Block coefficient matrices, written by :meth:`set_coef`.
    """

    def __init__(self, structure: Structure) -> None:
        st = structure
        self.n_obs, self.n_act = len(st.state_names), len(st.action_names)
        prog = FeatureProgram(st.variables)
        self.program = prog
        self.slots = {n: [prog.add(f) for f in st.node(n).features] for n in st.order}
        self.var_slot = {name: i for i, name in enumerate(st.variables)}
        self.size = {n: 1 + len(self.slots[n]) for n in st.order}
        level: dict[str, int] = {}
        for n in st.order:
            level[n] = 1 + max((level[p] for p in st.node_parents(n)), default=-1)
        self.levels = [[n for n in st.order if level[n] == k]
                       for k in range(1 + max(level.values()))]
        done: set[int] = set()
        self.level_order: list[list[int]] = []
        """Per level, the program slots first needed there, in evaluation order."""
        self.rows: dict[str, slice] = {}
        self.level_of: dict[str, tuple[int, int]] = {}
        widths = []
        for k, nodes in enumerate(self.levels):
            needed = prog.dependencies([s for n in nodes for s in self.slots[n]])
            self.level_order.append([s for s in needed if s not in done])
            done.update(needed)
            start = 0
            for j, n in enumerate(nodes):
                self.rows[n] = slice(start, start + self.size[n])
                self.level_of[n] = (k, j)
                start += self.size[n]
            widths.append(start)
        self.all_order = prog.dependencies([s for n in st.order for s in self.slots[n]])
        """Every feature slot, for evaluation with all outcomes observed."""
        self.weights = [np.zeros((len(nodes), w)) for nodes, w in
                        zip(self.levels, widths, strict=True)]
        self._compile()

    _TRANSIENT = ("compiled", "level_codes", "all_code", "level_gather", "next_rows")
    """Attributes derived from the others, never saved: :meth:`__setstate__` rebuilds them,
    so no index array read from a file reaches the compiled interpreter."""

    def _compile(self) -> None:
        """The program for :mod:`lazyrl.model.interpreter`: one code per level (the first
        writes the constants) and one for every feature, and each level's stacked rows."""
        self.compiled = CompiledProgram(self.program)
        self.level_codes: list[Code] = [self.compiled.code(order, constants=k == 0)
                                        for k, order in enumerate(self.level_order)]
        self.all_code = self.compiled.code(self.all_order, constants=True)
        self.level_gather = [self.gather(nodes) for nodes in self.levels]
        states = list(self.var_slot)[: self.n_obs]  # the variables begin with the state's
        self.next_rows = np.array([self.var_slot[next_name(x)] for x in states], dtype=np.intp)
        """The store rows of the next-state nodes, in state order."""

    def __getstate__(self) -> dict[str, Any]:
        return {k: v for k, v in self.__dict__.items() if k not in self._TRANSIENT}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._compile()

    def gather(self, nodes: list[str]) -> NDArray[np.intp]:
        """The store rows of :meth:`fill`'s matrix for ``nodes`` (the bias row is the
        store's constant 1), checked to lie inside the store."""
        rows = []
        for m in nodes:
            rows.append(self.compiled.one)
            rows.extend(self.slots[m])
        out = np.array(rows, dtype=np.intp)
        if out.size and not (out.min() >= 0 and out.max() < self.compiled.n_slots):
            raise ValueError(f"the feature slots of {nodes} lie outside the program")
        return out

    def set_coef(self, node: str, theta: FloatArray) -> None:
        """Write node ``node``'s coefficients into its level's block matrix."""
        k, j = self.level_of[node]
        self.weights[k][j, self.rows[node]] = theta

    def block_weights(self, coef: Mapping[str, FloatArray]) -> list[FloatArray]:
        """New block matrices holding ``coef`` (a node → θ mapping covering every node)."""
        out = [np.zeros_like(w) for w in self.weights]
        for node, (k, j) in self.level_of.items():
            out[k][j, self.rows[node]] = coef[node]
        return out

    def inputs(self, obs: FloatArray, action: FloatArray) -> list[Any]:
        """A fresh slot list holding the constants, ``obs`` and ``action`` columns."""
        values = self.program.new_values()
        for i in range(self.n_obs):
            values[i] = obs[:, i]
        for j in range(self.n_act):
            values[self.n_obs + j] = action[:, j]
        return values

    def fill(self, values: list[Any], nodes: list[str], n: int) -> FloatArray:
        """Stack the feature rows of ``nodes`` into a ``(width, n)`` matrix (bias rows 1)."""
        phi = np.empty((sum(self.size[m] for m in nodes), n))
        row = 0
        for m in nodes:
            phi[row] = 1.0
            for s in self.slots[m]:
                row += 1
                phi[row] = values[s]
            row += 1
        return phi


__all__ = ["CompiledGraph", "as_batch", "as_column", "as_transitions"]
