"""Value propagation with the model: the simulated backup of ``DoModelBasedRL`` (paper §3, §4).

A simulated backup at ψ = (s, a) asks the model for the mean outcome (ŝ′, r̂, p_term), picks
the next action â′ at ŝ′ (the paper's cheap neighbour-weighted action by default, or the greedy
one), and moves the memory toward the Bellman target

.. math:: y = \\hat r + \\gamma\\,(1 - p_\\text{term})\\,\\hat Q(\\hat s', \\hat a')

with the same TD update as a real step (``Q_i += α δ g_i``). It inserts a new instance only
where the memory has no neighbour within its minimum distance (``docs/design.md
§5.2``), so planning refines the memory instead of flooding it. Each backup reports
the changed stored values ΔQ, which the priorities consume.

:func:`bellman_target` is the pure formula; :func:`model_backup` applies it to a batch of ψ on
an :class:`~lazyrl.memory.InstanceQ` with a :class:`~lazyrl.model.DPN` (or anything with the
same ``mean_next``), in a fixed handful of batched calls whatever the batch size.
"""

from __future__ import annotations

from typing import Any, NamedTuple, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from lazyrl.memory.backup_kernels import backup_round, fusable
from lazyrl.types import FloatArray

NEXT_ACTIONS = ("cheap", "best-of", "greedy")
"""How the next action â′ at the predicted outcome is chosen."""


class MeanModel(Protocol):
    """What a backup needs of a model: the batched mean outcome (the DPN's ``mean_next``)."""

    def mean_next(self, obs: ArrayLike, action: ArrayLike) -> Any:
        """``(next_obs (n, obs_dim), reward (n,), p_terminated (n,))``."""
        ...


class BackupResult(NamedTuple):
    """What one batch of simulated backups did.

    Attributes
    ----------
    targets : (b,) array
        The Bellman targets y.
    td_errors : (b,) array
        ``y − Q̂(s, a)`` before the update.
    indices : (c,) int array
        Ids of the changed instances (neighbours, then new instances).
    delta_q : (c,) array
        Their changes (for a new instance: its value minus what the memory predicted there).
    n_inserted : int
        New instances stored by this batch.
    next_obs : (b, obs_dim) array
        The model's mean outcomes ŝ′.
    p_terminated : (b,) array
        The model's termination probabilities.
    """

    targets: FloatArray
    td_errors: FloatArray
    indices: NDArray[np.int64]
    delta_q: FloatArray
    n_inserted: int
    next_obs: FloatArray
    p_terminated: FloatArray


def bellman_target(reward: ArrayLike, p_terminated: ArrayLike, q_next: ArrayLike,
                   gamma: float) -> FloatArray:
    """The simulated SARSA target ``r̂ + γ (1 − p_term) Q̂(ŝ′, â′)`` (paper §3).

    Parameters
    ----------
    reward : (b,) array
        Mean reward r̂ of each ψ.
    p_terminated : (b,) array
        Probability that the step ends the episode (a failure; no bootstrap then).
    q_next : (b,) array
        Q̂ at the mean outcome and the chosen next action.
    gamma : float
        Discount factor.

    Returns
    -------
    (b,) array

    Examples
    --------
    >>> bellman_target([1.0, 1.0], [0.0, 1.0], [10.0, 10.0], 0.9).tolist()
    [10.0, 1.0]
    """
    r = np.asarray(reward, dtype=np.float64)
    p = np.asarray(p_terminated, dtype=np.float64)
    q = np.asarray(q_next, dtype=np.float64)
    out: FloatArray = r + gamma * (1.0 - p) * q
    return out


def pick_actions(memory: Any, next_obs: FloatArray, rule: str) -> FloatArray:
    """â′ at ``next_obs (b, obs_dim)`` by ``rule``: ``"cheap"`` (the paper's neighbour-weighted
    action, paper §4, one state-index query), ``"best-of"`` (:func:`best_of_actions`) or
    ``"greedy"`` (the full search, dearer by the grid and the gradient steps)."""
    if rule == "cheap":
        return np.asarray(memory.cheap_action(next_obs), dtype=np.float64)
    if rule == "best-of":
        return best_of_actions(memory, next_obs)[0]
    if rule == "greedy":
        return np.asarray(memory.greedy_action(next_obs)[0], dtype=np.float64)
    raise ValueError(f"next_action must be one of {NEXT_ACTIONS}, got {rule!r}")


BEST_OF_GRID = 5


def _action_set(low: FloatArray, high: FloatArray, n: int) -> FloatArray:
    """A small fixed action set of the box: ``n`` evenly spaced values per coordinate as a
    product grid for up to two action dimensions, else the centre and each axis's ends."""
    d = low.size
    if d <= 2:
        axes = [np.linspace(low[j], high[j], n) for j in range(d)]
        return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, d)
    centre = 0.5 * (low + high)
    pts = [centre]
    for j in range(d):
        for v in (low[j], high[j]):
            p = centre.copy()
            p[j] = v
            pts.append(p)
    return np.asarray(pts)


def best_of_actions(memory: Any, next_obs: FloatArray,
                    n: int = BEST_OF_GRID) -> tuple[FloatArray, FloatArray]:
    """The best of the paper's cheap â and a small fixed action grid at each state, by Q̂:
    ``(actions (b, act_dim), values (b,))``.

    One batched ``predict`` over ``b × (1 + grid)`` ψ. Between ``"cheap"`` (no Q evaluation)
    and ``"greedy"`` (a search per state): â alone averages the stored actions of the state
    neighbours, weighted by Q values measured at *other* states, so it drifts toward the
    actions the memory happens to hold; backing up with it evaluates that policy, not the
    greedy one (measured on CC-B: greedy scores that fell from 0.96 to 0.27 over 8 trials
    of 100 backups per step, where the greedy rule held 0.98).
    """
    s = np.atleast_2d(np.asarray(next_obs, dtype=np.float64))
    b = s.shape[0]
    box = memory.scaler
    low, high = box.low[memory.obs_dim:], box.high[memory.obs_dim:]
    grid = _action_set(low, high, n)
    a_hat = np.asarray(memory.cheap_action(s), dtype=np.float64).reshape(b, -1)
    cand = np.concatenate([a_hat[:, None, :], np.broadcast_to(grid, (b, *grid.shape))], axis=1)
    c = cand.shape[1]
    q = np.asarray(memory.predict(np.repeat(s, c, axis=0), cand.reshape(b * c, -1)),
                   dtype=np.float64).reshape(b, c)
    best = np.argmax(q, axis=1)
    rows = np.arange(b)
    return cand[rows, best], q[rows, best]


def next_actions(memory: Any, next_obs: FloatArray, rule: str) -> tuple[FloatArray, FloatArray]:
    """â′ at ``next_obs (b, obs_dim)`` (:func:`pick_actions`) and ``Q̂(ŝ′, â′) (b,)``."""
    if rule == "greedy":
        acts, vals = memory.greedy_action(next_obs)
        return np.asarray(acts, dtype=np.float64), np.asarray(vals, dtype=np.float64)
    if rule == "best-of":
        return best_of_actions(memory, next_obs)
    acts = pick_actions(memory, next_obs, rule)
    return acts, np.asarray(memory.predict(next_obs, acts), dtype=np.float64)


def model_backup(memory: Any, model: MeanModel, obs: ArrayLike, actions: ArrayLike,
                 gamma: float, *, next_action: str = "cheap",
                 insert: str = "if_no_neighbour", outcome: Any = None,
                 next_acts: ArrayLike | None = None,
                 q_next: ArrayLike | None = None, alpha: float | None = None,
                 neighbours: Any = None, max_inserts: int | None = None) -> BackupResult:
    """Value-propagate a batch of ψ = (s, a) with the model (paper §3–§4).

    Parameters
    ----------
    memory : InstanceQ
        Updated in place by :meth:`~lazyrl.memory.InstanceQ.update_batch` (simultaneous
        semantics: every row's TD error uses the memory as it was before the batch).
    model : DPN or any object with ``mean_next``
        Gives the mean outcome ``(ŝ′, r̂, p_term)``.
    obs : (b, obs_dim) array
    actions : (b, act_dim) array
    gamma : float
        Discount factor.
    next_action : {"cheap", "best-of", "greedy"}
        How â′ is chosen at ŝ′ (:func:`next_actions`).
    insert : str
        Insertion rule of the update; ``"if_no_neighbour"`` (the default) stores a new
        instance only where none lies within the memory's minimum distance.
    outcome : MeanNext, optional
        The model's mean outcome of these rows when the caller has it already (the lookahead
        planner simulated them): skips the model call.
    next_acts : (b, act_dim) array, optional
        The next actions at the outcomes when already chosen (the lookahead trajectory).
    q_next : (b,) array, optional
        ``Q̂(ŝ′, â′)`` when already evaluated (the prioritized planner shares one smoother
        call between its backups and its priorities).
    alpha : float, optional
        TD step size of these backups (default: the memory's).
    neighbours : (ids, d2, g), optional
        :meth:`~lazyrl.memory.InstanceQ.smooth_dense` at ``(obs, actions)`` on the memory as
        it is (the prioritized planner has it from verifying the rows): saves the update's
        query.
    max_inserts : int, optional
        Store at most this many new instances, the first rows in batch order that pass
        ``insert`` (the planner's per-step allowance).

    Returns
    -------
    BackupResult

    Notes
    -----
    Cost: ``mean_next`` and, for the Gaussian kernel's KR with the ``"cheap"`` or
    ``"best-of"`` rule, one compiled call for the whole round
    (:func:`lazyrl.memory.backup_kernels.backup_round`: next actions, targets and the TD
    updates) plus the insertions; otherwise ``cheap_action``, ``predict`` and
    ``update_batch``, one batched call each, whatever ``b``.
    """
    s = np.atleast_2d(np.asarray(obs, dtype=np.float64))
    a = np.atleast_2d(np.asarray(actions, dtype=np.float64))
    nxt, r, p = model.mean_next(s, a) if outcome is None else outcome
    if fusable(memory, next_action, next_acts, q_next):
        grid = None
        if next_action == "best-of" and next_acts is None and q_next is None:
            box = memory.scaler
            grid = _action_set(box.low[memory.obs_dim:], box.high[memory.obs_dim:],
                               BEST_OF_GRID)
        y, res = backup_round(memory, s, a, (nxt, r, p), gamma, next_action=next_action,
                              grid=grid, next_acts=next_acts, q_next=q_next,
                              neighbours=neighbours, alpha=alpha, insert=insert,
                              max_inserts=max_inserts)
        return BackupResult(y, res.td_errors, res.indices, res.delta_q,
                            int(np.count_nonzero(res.inserted)), np.atleast_2d(nxt),
                            np.atleast_1d(np.asarray(p, dtype=np.float64)))
    nxt = np.atleast_2d(np.asarray(nxt, dtype=np.float64))
    r = np.atleast_1d(np.asarray(r, dtype=np.float64))
    p = np.atleast_1d(np.asarray(p, dtype=np.float64))
    if q_next is not None:
        qn = np.asarray(q_next, dtype=np.float64)
    elif next_acts is None:
        _, qn = next_actions(memory, nxt, next_action)
    else:
        qn = np.asarray(memory.predict(nxt, np.atleast_2d(next_acts)), dtype=np.float64)
    y = bellman_target(r, p, qn, gamma)
    res = memory.update_batch(s, a, y, insert=insert, alpha=alpha, neighbours=neighbours,
                              max_inserts=max_inserts)
    return BackupResult(y, np.asarray(res.td_errors), np.asarray(res.indices, dtype=np.int64),
                        np.asarray(res.delta_q), int(np.count_nonzero(res.inserted)), nxt, p)


__all__ = [
    "NEXT_ACTIONS",
    "BackupResult",
    "MeanModel",
    "bellman_target",
    "best_of_actions",
    "model_backup",
    "next_actions",
    "pick_actions",
]
