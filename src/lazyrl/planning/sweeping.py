"""Continuous generalized prioritized sweeping, the ``prioritized`` planner (paper §4).

The paper's loop: after each change to the model or the values, ``update-priorities`` scores
fresh candidates ``W = PickRandomPsi ∪ UseMCMCForPsi(state)`` and places them on a queue; each
planning iteration backs up the top of the queue. Here (``docs/design.md §6``; a
round: ``docs/design.md §6.9``):

* the queue is a :class:`~lazyrl.planning.queue.CellQueue` over cells of the scaled ψ space
  (side τ/2), accumulating the priorities of candidates that fall into a queued cell;
* priorities are :mod:`lazyrl.planning.priority`'s terms for all candidates at once, with the
  paper's cheap â; candidates whose outcome lies beyond the smoother's reach of every changed
  instance have no Q-change term and skip the memory queries;
* **verification**: a round pops ``verify × B`` cells, computes their actual TD errors in the
  same batched smoother call that serves the backups, and backs up the B best by the verified
  priority ``min(priority, |δ|)``, putting the others back with it (:meth:`_select` says
  why the minimum). A priority is an estimate; after one backup its siblings (other
  candidates that lean on the same instances) are overestimates, and without this check the
  queue spends its backups on them (on the chain of the tests, 2× the backups). Popped cells
  whose verified priority is below the threshold are dropped (``stale_pops``), and the next
  pass digs twice as deep;
* **pipelining** (default): the candidates of a change are scored in the next round, in the
  same model and memory calls as that round's backups, so a round costs about one Dyna round
  plus array arithmetic; a round whose pops are all stale pops again and then sees them.
  ``pipeline=False`` scores the real step's candidates before its first round, at the price
  of one more ``cheap_action`` and ``smooth`` call per real step;
* an empty queue falls back to random candidates; that share is reported, since a starving
  queue silently turns prioritized sweeping into Dyna.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
from numpy.typing import NDArray

from lazyrl._validation import check_bool, check_choice, check_int, check_real, describe
from lazyrl.model import MeanNext
from lazyrl.planning.backup import bellman_target, pick_actions
from lazyrl.planning.base import Planner, RealStep
from lazyrl.planning.batches import (
    Changes,
    DenseNeighbours,
    Evaluated,
    Outcomes,
    PendingChanges,
    Reach,
)
from lazyrl.planning.candidates import inside_box
from lazyrl.planning.predecessors import Predecessors, widened_sigma
from lazyrl.planning.priority import (
    MODEL_TERMS,
    priority_terms,
    q_change_term,
    smoothed_values,
)
from lazyrl.planning.queue import CellQueue
from lazyrl.types import FloatArray


class PrioritizedPlanner(Planner):
    """Continuous generalized prioritized sweeping (paper §4; Andre, Friedman & Parr 1997).

    Parameters
    ----------
    *args, **kw
        As :class:`~lazyrl.planning.base.Planner` (memory, model, candidates, gamma,
        rng, batch, next_action, insert).
    n_random : int
        Random candidates per priority update (the paper's NumStates; default 20).
    n_predecessors : int
        Predecessor candidates per priority update, spread over the changed states (default 20).
    predecessors : Predecessors, optional
        How predecessors are drawn (default: the linearised posterior).
    queue_capacity, queue_threshold : int, float
        Of the :class:`~lazyrl.planning.queue.CellQueue` (defaults 1000, 10⁻⁶).
    model_term : {"pathwise", "score"}
        Form of the state-node model term (:mod:`lazyrl.planning.priority`).
    n_score_samples : int
        Sampled outcomes per candidate of the ``"score"`` form.
    verify : int
        Cells popped per backup for verification (1: trust the priorities).
    verify_passes : int
        Most pops per round when the popped cells are stale.
    cell_size : float or (d,) array, optional
        Queue cell side in scaled ψ units (default τ/2).
    pipeline : bool
        Score candidates in the next round's calls (module docstring).
    random_share : float
        Expected share of each round's backups taken from random candidates (Dyna's), on top
        of the fallback.
    own_change : bool
        Count the change of a candidate's own prediction in its priority (the full
        first-order change of its TD error, not only of its target), and add the
        ``n_neighbours`` most changed instances to the candidates.
    n_neighbours : int
    fallback : bool
        Back up random candidates when the queue holds nothing above the threshold (the
        default); False ends the step's planning there instead (measured for the growing
        budget: the fallback's random backups are where heavy planning drifts).
    """

    fallback: bool = True  # what a checkpoint written before the option was added reads

    def __init__(self, *args: Any, n_random: int = 20, n_predecessors: int = 20,
                 predecessors: Predecessors | None = None, queue_capacity: int = 1000,
                 queue_threshold: float = 1e-6, model_term: str = "pathwise",
                 n_score_samples: int = 16, verify: int = 2, verify_passes: int = 3,
                 cell_size: float | FloatArray | None = None, pipeline: bool = True,
                 random_share: float = 0.0, own_change: bool = False, n_neighbours: int = 20,
                 fallback: bool = True, **kw: Any) -> None:
        super().__init__(*args, **kw)
        self.verify = check_int(verify, "verify", low=1)
        self.verify_passes = check_int(verify_passes, "verify_passes", low=1)
        self.pipeline = check_bool(pipeline, "pipeline")
        self.n_random = check_int(n_random, "n_random", low=0)
        self.n_predecessors = check_int(n_predecessors, "n_predecessors", low=0)
        self.random_share = check_real(random_share, "random_share", low=0.0, high=1.0)
        self.fallback = check_bool(fallback, "fallback")
        self.own_change = check_bool(own_change, "own_change")
        self.n_neighbours = check_int(n_neighbours, "n_neighbours", low=1)
        if predecessors is not None and not isinstance(predecessors, Predecessors):
            raise TypeError(f"predecessors must be None or a Predecessors, got "
                            f"{describe(predecessors)}")
        self.predecessors = predecessors if predecessors is not None else Predecessors()
        self.queue = CellQueue(0.5 * self.memory.tau if cell_size is None else cell_size,
                               queue_capacity, queue_threshold)
        self.model_term = check_choice(model_term, "model_term", MODEL_TERMS)
        self.n_score_samples = check_int(n_score_samples, "n_score_samples", low=1)
        self._scaler = self.memory.scaler
        self._od, self._ad = self.memory.obs_dim, self.memory.act_dim
        self._reach2 = (self.memory.radius * self.memory.tau) ** 2
        self._pending = PendingChanges()
        self._last_popped = np.zeros((0, self.memory.dim))
        self._last_priority = np.zeros(0)

    # -- the planning loop -------------------------------------------------------------

    def _begin(self, step: RealStep) -> None:
        """The real step's update-priorities: its ΔQ, its Δθ, predecessors of its state."""
        self._pending.add(step.changed_ids, step.delta_q, step.obs, step.delta_theta)
        if not self.pipeline:
            changes = self._pending.take()
            assert changes is not None  # just added
            self._evaluate(*self._none(), *self._candidates(changes), changes)

    def _round(self, size: int, deadline: float | None) -> int:
        """Score the pending changes' candidates, pop, verify and back up ``size`` ψ."""
        changes = self._pending.take()
        obs_w, act_w = self._candidates(changes) if changes is not None else self._none()
        chosen: list[Evaluated] = []
        n_rand = int(np.count_nonzero(self.rng.random(size) < self.random_share)) \
            if self.random_share else 0
        size_q = size - n_rand
        n_chosen = passes = 0
        while n_chosen < size_q and passes < self.verify_passes and (
                len(self.queue) or changes is not None):
            want = self.verify * (size_q - n_chosen) * 2**passes  # later passes dig deeper
            obs_q, act_q = self._pop(want if len(self.queue) else 0)
            ev = self._evaluate(obs_q, act_q, obs_w, act_w, changes)
            obs_w, act_w = self._none()
            changes = None  # scored once
            keep = self._select(ev.td, size_q - n_chosen)
            chosen.append(ev.take(keep))
            n_chosen += keep.size
            passes += 1
        if changes is not None:  # a round of random backups only: score the candidates
            self._evaluate(*self._none(), obs_w, act_w, changes)
        # the random share, and (unless disabled) the fallback when nothing is queued
        n_fill = size - n_chosen if self.fallback else n_rand
        if n_fill > 0:
            o, a = self._draw(n_fill)
            self.stats.fallback_backups += n_fill - n_rand
            chosen.append(self._evaluate(o, a, *self._none(), None))
        if not chosen or sum(c.obs.shape[0] for c in chosen) == 0:
            return 0  # nothing worth a backup: this step's planning ends
        rows = Evaluated.concat(chosen)
        res = self.backup(rows.obs, rows.act,
                          outcome=MeanNext(rows.next_obs, rows.reward, rows.p_terminated),
                          q_next=rows.q_next, neighbours=rows.neighbours)
        self._pending.add(res.indices, res.delta_q, rows.obs)
        return int(rows.obs.shape[0])

    def _evaluate(self, obs_q: FloatArray, act_q: FloatArray, obs_w: FloatArray,
                  act_w: FloatArray, changes: Changes | None) -> Evaluated:
        """One model call and one memory query of each kind for backup rows and candidates.

        For the ``q`` rows to back up: their outcome, ``Q̂(ŝ′, â′)`` and ``Q̂(ψ)``, so the
        actual TD error is known before the update, and their own dense neighbours, handed
        to their update (no second query). For the ``w`` candidates: their priorities from
        ``changes``, pushed onto the queue (:meth:`_score`).
        """
        t0 = time.perf_counter()
        nq = obs_q.shape[0]
        obs, act = np.concatenate([obs_q, obs_w]), np.concatenate([act_q, act_w])
        if obs.shape[0] == 0:
            return Evaluated.empty(self._od, self._ad)
        out = self.model.mean_next(obs, act)
        nxt = np.atleast_2d(out.next_obs)
        r, p = np.atleast_1d(out.reward), np.atleast_1d(out.p_terminated)
        reach = self._reach(nxt[nq:], obs_w, act_w, changes)
        self.stats.priority_queried += reach.out.size + reach.own.size
        rows = np.concatenate([np.arange(nq), nq + reach.out])
        m = rows.size
        nb = DenseNeighbours.empty()
        a_hat = np.zeros((0, self._ad))
        if m or reach.own.size:
            a_hat = pick_actions(self.memory, nxt[rows], self.next_action) if m else a_hat
            nb = DenseNeighbours(*self.memory.smooth_dense(
                np.concatenate([nxt[rows], obs_q, obs_w[reach.own]]),
                np.concatenate([a_hat, act_q, act_w[reach.own]])))
        # the backup rows' own neighbours go to their update unchanged; the others are read
        # with non-neighbours as empty slots
        own_nb = nb.take(slice(m, m + nq))
        ids, g = np.where(np.isfinite(nb.d2), nb.ids, -1), nb.g
        q_next = smoothed_values(self.memory, ids[:nq], g[:nq])
        td = bellman_target(r[:nq], p[:nq], q_next, self.gamma) - smoothed_values(
            self.memory, ids[m:m + nq], g[m:m + nq])
        t1 = time.perf_counter()
        self.stats.backup_s += t1 - t0
        if changes is not None:
            self._score(obs_w, act_w, changes, reach, Outcomes(
                nxt[rows[nq:]], p[rows[nq:]], a_hat[nq:], ids[nq:m], g[nq:m]),
                ids[m + nq:], g[m + nq:])
            self.stats.priority_s += time.perf_counter() - t1
        return Evaluated(obs_q, act_q, nxt[:nq], r[:nq], p[:nq], q_next, td, own_nb)

    def _reach(self, nxt_w: FloatArray, obs_w: FloatArray, act_w: FloatArray,
               changes: Changes | None) -> Reach:
        """The candidates that get priority terms: those whose outcome is near a changed
        instance or whose model terms may reach the threshold, and (``own_change``) those
        near one themselves."""
        none = np.zeros(0, dtype=np.int64)
        if changes is None:
            return Reach(none, none, None, None)
        near = self._near(nxt_w, None, changes.ids)
        dtheta, change = changes.delta_theta, None
        if dtheta is not None:  # a model change may reach any candidate
            full = self.model.mean_change(dtheta, obs_w, act_w)
            moves = self._model_moves(full)
            near |= moves
            if not moves.any():
                dtheta = None
        out = np.flatnonzero(near)
        if dtheta is not None:
            change = MeanNext(*(np.asarray(x)[out] for x in full))
        own = np.flatnonzero(self._near(obs_w, act_w, changes.ids)) if self.own_change else none
        return Reach(out, own, dtheta, change)

    def _score(self, obs_w: FloatArray, act_w: FloatArray, changes: Changes, reach: Reach,
               outcomes: Outcomes, own_ids: NDArray[np.int64], own_g: FloatArray) -> None:
        """Push the candidates' priorities ``|terms|`` onto the queue."""
        total = np.zeros(obs_w.shape[0])
        if reach.out.size:
            k = reach.out
            total[k] = priority_terms(
                self.memory, self.model, obs_w[k], act_w[k], outcomes.next_obs,
                outcomes.p_terminated, outcomes.a_hat, outcomes.ids, outcomes.g,
                gamma=self.gamma, changed_ids=changes.ids, delta_q=changes.delta_q,
                delta_theta=reach.delta_theta, model_term=self.model_term, rng=self.rng,
                n_samples=self.n_score_samples, change=reach.change).total
        if reach.own.size:
            total[reach.own] -= q_change_term(own_g, own_ids, changes.ids, changes.delta_q, 1.0)
        self._push(obs_w, act_w, np.abs(total))

    def _select(self, td: FloatArray, size: int) -> NDArray[np.int64]:
        """The popped rows to back up, by their verified priority ``min(priority, |δ|)``.

        The queued priority estimates how much the TD error changed since the cell was
        scored; ``|δ|`` is the actual error now. An actual error below the estimate means the
        change was already absorbed (a sibling's backup fixed it): the estimate is stale. An
        actual error above it holds older or irreducible error (a value discontinuity the
        smoother cannot fit), which the recent changes do not explain and more backups will
        not remove: ranking by ``|δ|`` alone would spend the planning there and drag the
        values around it. The ``size`` best at or above the threshold are backed up; the
        other live rows go back with their verified priority; the rest are dropped
        (``stale_pops``).
        """
        mag = np.minimum(np.abs(td), self._last_priority)
        order = np.argsort(-mag, kind="stable")
        live = order[mag[order] >= self.queue.threshold]
        keep, back = live[:size], live[size:]
        self.stats.stale_pops += mag.size - live.size
        if back.size:
            self.queue.push_batch(self._last_popped[back], mag[back])
        out: NDArray[np.int64] = keep
        return out

    def _settled(self, tolerance: float) -> bool:
        """Settled when the last round changed no value by ``tolerance`` and no queued
        priority reaches it (a round of stale or random backups alone does not end a
        growing budget while the queue still holds large changes)."""
        return super()._settled(tolerance) and not (
            len(self.queue) and self.queue.peek_priority() >= tolerance)

    # -- pieces --------------------------------------------------------------------------

    def _none(self) -> tuple[FloatArray, FloatArray]:
        """No ψ: empty ``obs`` and ``act``."""
        return np.zeros((0, self._od)), np.zeros((0, self._ad))

    def _pop(self, n: int) -> tuple[FloatArray, FloatArray]:
        """Pop the top ``n`` queued ψ (their points and priorities are kept for a re-push)."""
        if n == 0:
            self._last_popped, self._last_priority = np.zeros((0, self.memory.dim)), np.zeros(0)
            return self._none()
        pts, self._last_priority = self.queue.pop_batch(n)
        self._last_popped = pts
        self.stats.popped += pts.shape[0]
        self.stats.verify_passes += 1
        psi = self._scaler.inverse_transform(pts)
        return psi[:, : self._od], psi[:, self._od:]

    def _candidates(self, changes: Changes) -> tuple[FloatArray, FloatArray]:
        """``W = PickRandomPsi ∪ UseMCMCForPsi(states)`` of the paper's update-priorities,
        plus (with ``own_change``) the ``n_neighbours`` most changed instances themselves."""
        t0 = time.perf_counter()
        parts = [self.candidates.draw(self.n_random, self.rng)] if self.n_random else []
        if self.n_predecessors and getattr(self.model, "is_fitted", True):
            parts.append(self._predecessors(changes.states))
        if self.own_change and self.n_neighbours and changes.ids.size:
            top = changes.ids[np.argsort(-np.abs(changes.delta_q))[: self.n_neighbours]]
            psi = self._scaler.inverse_transform(self.memory.points_[np.unique(top)])
            parts.append((psi[:, : self._od], psi[:, self._od:]))
        out = self._none()
        if parts:
            obs_parts, act_parts = zip(*parts, strict=True)
            out = (np.concatenate(obs_parts), np.concatenate(act_parts))
        self.stats.candidates_s += time.perf_counter() - t0
        return out

    def _predecessors(self, states: FloatArray) -> tuple[FloatArray, FloatArray]:
        """``UseMCMCForPsi(states)``: likely predecessors inside the state box."""
        model = self.model
        sd = np.sqrt([model.noise_var_[n] for n in model.structure.next_state_nodes])
        sigma = widened_sigma(sd, self.memory.tau, self.candidates.states.range)
        prior = self.candidates.states
        obs, act = self.predecessors.sample(
            states, self.n_predecessors, lambda s, a: model.mean_next(s, a).next_obs, sigma,
            prior.mean, prior.std, self.candidates.act_low, self.candidates.act_high, self.rng)
        # p(ψ) is zero outside the state box: such a "predecessor" is a state the episode
        # has already left (CC-B's x beyond the world's edge). Backed up, it would pull the
        # values of the instances nearest to it, inside the box, toward its own outcome.
        inside = inside_box(obs, prior.low, prior.high)
        self.stats.outside_predecessors += int(inside.size - np.count_nonzero(inside))
        return obs[inside], act[inside]

    def _near(self, obs: FloatArray, act: FloatArray | None,
              changed_ids: NDArray[np.int64]) -> NDArray[np.bool_]:
        """Rows within the smoother's reach of a changed instance: in state coordinates for
        outcomes (``act`` None; a lower bound of the ψ distance), in ψ for candidates'
        own points. Only those rows have a Q-change (or own-change) term."""
        ch = np.unique(changed_ids)
        if ch.size == 0:
            return np.zeros(obs.shape[0], dtype=bool)
        x = obs if act is None else np.concatenate([obs, act], axis=1)
        dims = x.shape[1]
        z = (x - self._scaler.low[:dims]) * self._scaler.scale[:dims]
        pts = self.memory.points_[ch, :dims]
        # |z − p|² = |z|² + |p|² − 2 z·p: one matrix product instead of an (m, c, d) array
        d2 = (z * z).sum(axis=1)[:, None] + (pts * pts).sum(axis=1)[None, :] - 2.0 * z @ pts.T
        out: NDArray[np.bool_] = (d2.min(axis=1) <= self._reach2 * (1.0 + 1e-9) + 1e-12)
        return out

    def _model_moves(self, change: MeanNext) -> NDArray[np.bool_]:
        """Candidates whose model terms may reach the threshold (a screen).

        ``|Δr̂| + γ|Δp|·max|Q| + γ‖Δμ‖·G`` with ``Δμ`` in scaled units and ``G = 2 (max Q −
        min Q)/τ`` (the whole value range over half a kernel width, steeper than the values
        vary in practice) stands in for the model terms, so that a converged model's tiny Δθ
        costs no memory query. ``change`` is the model's mean change at the candidates.
        """
        vals = self.memory.values_
        q_max = float(np.max(np.abs(vals), initial=abs(self.memory.q0)))
        spread = float(np.ptp(vals)) if vals.size else 0.0
        dmu = np.asarray(change.next_obs) * self._scaler.scale[: self._od]
        bound = (np.abs(change.reward) + self.gamma * np.abs(change.p_terminated) * q_max
                 + self.gamma * np.sqrt((dmu**2).sum(axis=1)) * 2.0 * spread / self.memory.tau)
        moves: NDArray[np.bool_] = bound >= self.queue.threshold
        return moves

    def _push(self, obs: FloatArray, act: FloatArray, priority: FloatArray) -> None:
        """Queue the candidates ``(obs, act)`` with ``priority`` (below the threshold: refused)."""
        if priority.size:
            self.queue.push_batch(self._scaler.transform(np.concatenate([obs, act], axis=1)),
                                  priority)
        self.stats.priority_evals += priority.size
        self.stats.queue_pushed += int(np.count_nonzero(priority >= self.queue.threshold))

    def extra_stats(self) -> dict[str, Any]:
        """Queue length and the predecessor sampler's acceptance rate."""
        return {"queue_len": len(self.queue), "mcmc_accept": self.predecessors.accept_rate_}


__all__ = ["PrioritizedPlanner"]
