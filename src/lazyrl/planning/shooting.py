"""Model-predictive action choice: the real action by looking through the learned model.

Beyond the paper. The paper's agents act greedily on Q̂(s, ·) alone (paper §2). Where the
agent decides often (cart-pole every 0.02 s), one action changes Q̂ by far less than Q̂'s
noise, so the greedy search over actions picks noise. Looking through the learned model turns
that action gap into the model's response: an action sequence held for a few tenths of a
second moves the state far, and the model, whose coefficients it recovers almost exactly on
these domains, predicts how far (``docs/design.md §5.6``).

:func:`shooting_action` chooses the first action of the best of sampled action sequences by
the cross-entropy method (CEM; Rubinstein 1999, as in PETS, Chua et al. 2018). A sequence
``a₀ … a_{H−1}`` from ``s`` is scored through the model's means,

.. math:: G = \\sum_{t<H} \\gamma^t S_t \\hat r_t + \\gamma^H S_H \\hat Q(\\hat s_H, \\hat a_H),
          \\qquad S_0 = 1,\\ S_{t+1} = S_t (1 - \\hat p_t),

with ``p̂_t`` the model's termination probability (a failure ends the return; its penalty is
in ``r̂_t``) and the leaf Q̂ at the paper's cheap action ``â`` (``leaf="q"``) or nothing
(``leaf="none"``: a pure H-step horizon). Each CEM iteration scores all its samples in one
compiled rollout (:func:`lazyrl.model.rollout.mean_rollout`) and one memory query.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np

from lazyrl.model.rollout import mean_rollout
from lazyrl.types import FloatArray

LEAVES = ("q", "none")
"""What the return of a sampled sequence adds after its last step: Q̂ at the cheap action, or
nothing."""

__all__ = ["LEAVES", "ShootingResult", "policy_prior", "sequence_returns", "shooting_action"]


class ShootingResult(NamedTuple):
    """What :func:`shooting_action` found.

    Attributes
    ----------
    action : (act_dim,) array
        The first action of the best sequence scored.
    value : float
        That sequence's return G.
    sequence : (horizon, act_dim) array
        The best sequence.
    """

    action: FloatArray
    value: float
    sequence: FloatArray


def sequence_returns(model: Any, memory: Any, obs: FloatArray, seqs: FloatArray, gamma: float,
                     leaf: str = "q", obs_box: tuple[FloatArray, FloatArray] | None = None
                     ) -> FloatArray:
    """The return G of each action sequence from ``obs`` through the model's means.

    Parameters
    ----------
    model
        Anything with the DPN's batched ``mean_next(obs, act)``.
    memory
        The instance memory (``cheap_action``, ``predict``); unused with ``leaf="none"``.
    obs : (obs_dim,) array
    seqs : (n, horizon, act_dim) array
    gamma : float
    leaf : {"q", "none"}
    obs_box : (low, high), optional
        Predicted states are clipped into it, as the agent clips what it observes.

    Returns
    -------
    (n,) array
    """
    if leaf not in LEAVES:
        raise ValueError(f"leaf must be one of {LEAVES}, got {leaf!r}")
    out = mean_rollout(model, obs, seqs, gamma, obs_box)
    ret = out.returns
    if leaf == "q":
        s = out.final_obs
        a_leaf = np.asarray(memory.cheap_action(s), dtype=np.float64)
        ret = ret + out.weight * np.asarray(memory.predict(s, a_leaf), dtype=np.float64)
    out_ret: FloatArray = np.where(np.isfinite(ret), ret, -np.inf)
    return out_ret


def policy_prior(model: Any, memory: Any, obs: FloatArray, low: FloatArray, high: FloatArray,
                 blocks: int, hold: int,
                 obs_box: tuple[FloatArray, FloatArray] | None = None) -> FloatArray:
    """The plan ``(blocks, act_dim)`` of the memory's own policy: at each block's first state
    the paper's cheap action â (clipped into the box), held for ``hold`` steps through the
    model's means. CEM starts from it, so a sequence search is never worse, by the model,
    than following Q̂."""
    plan = np.empty((blocks, low.size))
    s = np.asarray(obs, dtype=np.float64).reshape(-1)
    for b in range(blocks):
        plan[b] = np.clip(np.asarray(memory.cheap_action(s), dtype=np.float64).reshape(-1),
                          low, high)
        if b + 1 < blocks:
            s = mean_rollout(model, s, np.broadcast_to(plan[b], (1, hold, low.size)),
                             1.0, obs_box).final_obs[0]
            if not np.all(np.isfinite(s)):
                plan[b + 1:] = plan[b]
                break
    return plan


def shooting_action(model: Any, memory: Any, obs: FloatArray, low: FloatArray,
                    high: FloatArray, gamma: float, rng: np.random.Generator, *,
                    horizon: int = 25, samples: int = 64, iters: int = 3, elites: int = 8,
                    hold: int = 1, leaf: str = "q",
                    obs_box: tuple[FloatArray, FloatArray] | None = None,
                    init: FloatArray | None = None) -> ShootingResult:
    """The first action of the best action sequence from ``obs``, by CEM over sequences.

    Each iteration draws ``samples`` sequences from a Gaussian per step and action coordinate
    (the first iteration: centred on ``init`` or the box's middle, half the box wide),
    clipped into the box, plus the current mean itself and (first iteration) the constant
    sequences at the box's ends and middle; scores them with :func:`sequence_returns`; and
    refits the Gaussian to the ``elites`` best. The best sequence scored over all iterations
    is returned, so more iterations never return a worse one.

    Parameters
    ----------
    model, memory, obs, gamma, leaf, obs_box
        As :func:`sequence_returns`.
    low, high : (act_dim,) arrays
        The action box.
    rng : numpy.random.Generator
        The draws (a fixed generator makes the choice a function of ``obs`` alone).
    horizon, samples, iters, elites : int
        Steps per sequence, sequences per iteration, iterations, and the elite set's size.
    hold : int
        Steps each sampled action is held: CEM searches ``⌈horizon/hold⌉`` actions per
        sequence instead of ``horizon`` (a long horizon at a fine decision step without a
        search over hundreds of coordinates).
    init : (⌈horizon/hold⌉, act_dim) array, optional
        The first iteration's mean (e.g. the last step's plan shifted by one).

    Returns
    -------
    ShootingResult
    """
    low = np.asarray(low, dtype=np.float64)
    high = np.asarray(high, dtype=np.float64)
    d = low.size
    blocks = -(-horizon // hold)
    mean = np.broadcast_to(0.5 * (low + high), (blocks, d)).copy() if init is None \
        else np.clip(np.asarray(init, dtype=np.float64).reshape(blocks, d), low, high)
    std = np.broadcast_to(0.5 * (high - low), (blocks, d)).copy()
    best_seq, best_val = np.repeat(mean, hold, axis=0)[:horizon], -np.inf
    n_elite = max(1, min(elites, samples))
    for it in range(iters):
        draws = mean[None] + std[None] * rng.standard_normal((samples, blocks, d))
        extra = [mean[None]]
        if it == 0:
            for v in (low, high, 0.5 * (low + high)):
                extra.append(np.broadcast_to(v, (1, blocks, d)))
        plans = np.clip(np.concatenate([*extra, draws]), low, high)
        seqs = np.repeat(plans, hold, axis=1)[:, :horizon]
        ret = sequence_returns(model, memory, obs, seqs, gamma, leaf, obs_box)
        top = int(np.argmax(ret))
        if ret[top] > best_val:
            best_val, best_seq = float(ret[top]), seqs[top].copy()
        elite = plans[np.argsort(-ret, kind="stable")[:n_elite]]
        mean = elite.mean(axis=0)
        std = elite.std(axis=0) + 1e-3 * (high - low)
    return ShootingResult(best_seq[0].copy(), best_val, best_seq)
