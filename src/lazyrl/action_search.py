"""Batched greedy action search over a box: ``argmax_a Q(s, a)`` for many states at once.

Shared by every agent that maximises a learned Q-function over a continuous action box
(the instance-based agents and the neural-network baseline, docs/domains.md §6.5). The search
is the one of docs/design.md §3.14: evaluate a set of candidate actions for every
observation in one batched call, keep the best, then refine it by a few projected
gradient-ascent steps.

Paper §2 *assumes* Q is unimodal in the action for a fixed state ("we generally assume a
unimodal distribution for the Q-values with respect to a particular state ... we can then use a
gradient ascent strategy"). The candidate grid guards against the assumption failing mildly
(the best of the grid is kept, and a refinement step is accepted only when it improves), but
the result is a local maximum near the best candidate, not a certified global one.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from lazyrl.types import FloatArray

QFunction = Callable[[FloatArray, FloatArray], Any]
"""``q_fn(obs (m, obs_dim), act (m, act_dim)) -> (m,)``: Q for a batch of pairs."""
GradFunction = Callable[[FloatArray, FloatArray], Any]
"""``grad_fn(obs (m, obs_dim), act (m, act_dim)) -> (m, act_dim)``: ∂Q/∂a for a batch."""
ValueGradFunction = Callable[[FloatArray, FloatArray], tuple[Any, Any]]
"""``f(obs, act) -> (Q (m,), ∂Q/∂a (m, act_dim))`` from one evaluation."""

DEFAULT_GRAD_STEPS = 3
"""Refinement steps after the candidate grid (each one batched call)."""


def _as_box(low: ArrayLike, high: ArrayLike) -> tuple[FloatArray, FloatArray]:
    lo = np.atleast_1d(np.asarray(low, dtype=np.float64))
    hi = np.atleast_1d(np.asarray(high, dtype=np.float64))
    if lo.ndim != 1 or lo.shape != hi.shape:
        raise ValueError(f"low and high must be 1-D of one shape, got {lo.shape} and {hi.shape}")
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
        raise ValueError(f"the action box must be finite, got low={lo.tolist()} high={hi.tolist()}")
    if np.any(hi < lo):
        raise ValueError(f"high must be >= low, got low={lo.tolist()} high={hi.tolist()}")
    return lo, hi


def candidate_grid(
    low: ArrayLike, high: ArrayLike, n_grid: int = 21, rng: np.random.Generator | None = None
) -> FloatArray:
    """Return the shared candidate actions, shape ``(n_candidates, act_dim)``.

    Scalar actions: ``n_grid`` evenly spaced actions from ``low`` to ``high`` (both ends
    included, so an optimum on the boundary is a candidate). Vector actions of dimension d:
    a Latin-hypercube set of ``n_grid · d`` points drawn from ``rng`` (a deterministic
    unscrambled Halton set when ``rng`` is None), the box centre, and the ``2^d`` corners
    when ``2^d <= n_grid`` (bang-bang optima are common in control).

    Notes
    -----
    docs/design.md §3.14 (the grid and its extras).
    """
    lo, hi = _as_box(low, high)
    if int(n_grid) < 2:
        raise ValueError(f"n_grid must be >= 2, got {n_grid!r}")
    n_grid = int(n_grid)
    d = lo.size
    if d == 1:
        return np.linspace(lo, hi, n_grid)
    from scipy.stats import qmc

    n_pts = n_grid * d
    if rng is None:
        unit = qmc.Halton(d, scramble=False).random(n_pts + 1)[1:]  # row 0 is the origin
    else:
        unit = qmc.LatinHypercube(d, rng=rng).random(n_pts)
    parts = [unit, np.full((1, d), 0.5)]
    if 2**d <= n_grid:
        corners = (np.arange(2**d)[:, None] >> np.arange(d)[None, :]) & 1
        parts.append(corners.astype(np.float64))
    return lo + np.vstack(parts) * (hi - lo)


def greedy_actions(
    q_fn: QFunction,
    obs: ArrayLike,
    low: ArrayLike,
    high: ArrayLike,
    *,
    n_grid: int = 21,
    extra_candidates: ArrayLike | None = None,
    grad_steps: int = DEFAULT_GRAD_STEPS,
    step_size: float | None = None,
    grad_fn: GradFunction | None = None,
    value_and_grad_fn: ValueGradFunction | None = None,
    rng: np.random.Generator | None = None,
    grid: FloatArray | None = None,
    refine_q_fn: Callable[[FloatArray, FloatArray], QFunction] | None = None,
) -> tuple[FloatArray, FloatArray]:
    """Approximate ``argmax_a Q(s, a)`` over the box ``[low, high]`` for a batch of states.

    1. Evaluate, for every observation in one ``q_fn`` call, the shared candidates
       (:func:`candidate_grid`, or ``grid``) plus the per-observation ``extra_candidates``
       (e.g. the neighbours' actions or the last action); keep the best.
    2. Refine by ``grad_steps`` projected gradient-ascent steps of length ``h`` in unit-box
       coordinates ``u = (a − low)/(high − low)``, with the gradient analytic (``grad_fn``)
       or a central finite difference at scale ``h``. A step is kept only when it improves Q
       (else ``h`` is halved), so the result is never worse than the best candidate.

    Parameters
    ----------
    q_fn : callable
        ``q_fn(obs (m, obs_dim), act (m, act_dim)) -> (m,)``; called once per stage with
        all observations stacked.
    obs : (n, obs_dim) array, or (obs_dim,) for one observation
    low, high : (act_dim,) arrays
        Finite action box.
    n_grid : int
        Grid size (scalar actions) or points per action dimension (vector actions).
    extra_candidates : (n, c, act_dim) or (c, act_dim) array, optional
        More candidates, per observation or shared; rows holding NaN are ignored (padding).
        Values outside the box are clipped onto it.
    grad_steps : int
        Refinement steps; 0 returns the best candidate.
    step_size : float, optional
        First step length in unit-box units; default half the grid spacing
        ``0.5 / (n_grid − 1)``.
    grad_fn : callable, optional
        ``grad_fn(obs, act) -> ∂Q/∂a (m, act_dim)``; then each step is a projected,
        normalised gradient step ``u ← clip(u + h ∇u/‖∇u‖, 0, 1)`` (two calls per step).
        Without it (and without ``value_and_grad_fn``) each step is one ``q_fn`` call on the
        central finite-difference probes ``u ± h e_j`` (plus, for vector actions, the
        normalised-gradient trial from the previous probes), and the best of them is the
        step (:func:`_ascend_probes`).
    value_and_grad_fn : callable, optional
        ``f(obs, act) -> (Q, ∂Q/∂a)`` from one evaluation; when given it replaces both
        ``q_fn`` and ``grad_fn`` (one call per stage).
    rng : numpy.random.Generator, optional
        Draws the Latin-hypercube candidates of vector actions.
    grid : (n_candidates, act_dim) array, optional
        Precomputed shared candidates (callers that search often cache
        :func:`candidate_grid`).
    refine_q_fn : callable, optional
        ``refine_q_fn(obs (n, obs_dim), best (n, act_dim)) -> q_fn`` is called once with the
        best candidates; the function it returns evaluates the derivative-free refinement
        steps instead of ``q_fn`` (e.g. a local model valid near the best candidates).

    Returns
    -------
    actions : (n, act_dim) array
        Inside the box.
    values : (n,) array
        ``Q(obs_i, actions_i)`` as evaluated by ``q_fn``.

    Notes
    -----
    Paper §2 (greedy policy by gradient ascent under unimodality); docs/design.md §3.14;
    docs/domains.md §6.2 (grid of 21 refined by 3 gradient steps).
    """
    lo, hi = _as_box(low, high)
    span = hi - lo
    d = lo.size
    s = np.asarray(obs, dtype=np.float64)
    if s.ndim == 1:
        s = s[None, :]
    if s.ndim != 2:
        raise ValueError(f"obs must be (n, obs_dim) or (obs_dim,), got shape {s.shape}")
    n = s.shape[0]
    if int(grad_steps) < 0:
        raise ValueError(f"grad_steps must be >= 0, got {grad_steps!r}")
    base = candidate_grid(lo, hi, n_grid, rng) if grid is None else np.asarray(grid, float)
    if base.ndim != 2 or base.shape[1] != d:
        raise ValueError(f"grid must be (n_candidates, {d}), got shape {base.shape}")
    cands = np.broadcast_to(base, (n, *base.shape))
    if extra_candidates is not None:
        extra = np.asarray(extra_candidates, dtype=np.float64)
        if extra.ndim == 2:
            extra = np.broadcast_to(extra, (n, *extra.shape))
        if extra.ndim != 3 or extra.shape[0] != n or extra.shape[2] != d:
            raise ValueError(
                f"extra_candidates must be (n={n}, c, {d}) or (c, {d}), got {extra.shape}"
            )
        cands = np.concatenate([cands, np.clip(extra, lo, hi)], axis=1)
    c = cands.shape[1]
    valid: NDArray[np.bool_] = np.logical_not(np.isnan(cands).any(axis=2))
    flat = np.where(valid[..., None], cands, lo).reshape(n * c, d)
    s_rep = np.repeat(s, c, axis=0)
    if value_and_grad_fn is not None:
        qv, gv = value_and_grad_fn(s_rep, flat)
        vals = np.asarray(qv, dtype=np.float64).reshape(n, c)
        grads_all = np.asarray(gv, dtype=np.float64).reshape(n, c, d)
    else:
        vals = np.asarray(q_fn(s_rep, flat), dtype=np.float64).reshape(n, c)
    vals = np.where(valid, vals, -np.inf)
    best = np.argmax(vals, axis=1)
    rows = np.arange(n)
    act = cands[rows, best].copy()
    val = vals[rows, best].copy()
    if grad_steps == 0 or d == 0:
        return act, val

    safe_span = np.where(span > 0, span, 1.0)
    u = (act - lo) / safe_span
    h = np.full(n, 0.5 / max(int(n_grid) - 1, 1) if step_size is None else float(step_size))
    if value_and_grad_fn is not None or grad_fn is not None:
        if value_and_grad_fn is not None:
            grad = grads_all[rows, best]
        else:
            assert grad_fn is not None
            grad = np.asarray(grad_fn(s, act), dtype=np.float64).reshape(n, d)
        return _ascend_analytic(q_fn, grad_fn, value_and_grad_fn, s, lo, span, u, act, val,
                                grad * span, h, int(grad_steps))
    q_refine = q_fn if refine_q_fn is None else refine_q_fn(s, act)
    if n == 1 and d == 1:
        return _ascend_probes_scalar(q_refine, s, lo, span, u, act, val, h, int(grad_steps))
    return _ascend_probes(q_refine, s, lo, span, u, act, val, h, int(grad_steps))


def _ascend_probes_scalar(
    q_fn: QFunction, s: FloatArray, lo: FloatArray, span: FloatArray, u: FloatArray,
    act: FloatArray, val: FloatArray, h: FloatArray, steps: int,
) -> tuple[FloatArray, FloatArray]:
    """:func:`_ascend_probes` for one observation and a scalar action, in Python floats.

    The same arithmetic in the same order (so it returns bit-equal results), without the
    per-step numpy calls that dominate a single search.
    """
    uu, hh, vv = float(u[0, 0]), float(h[0]), float(val[0])
    l0, sp = float(lo[0]), float(span[0])
    best_a = float(act[0, 0])
    s_rep = np.repeat(s, 2, axis=0)
    for _ in range(steps):
        p_plus, p_minus = min(max(uu + hh * 1.0, 0.0), 1.0), min(max(uu + hh * -1.0, 0.0), 1.0)
        a_plus, a_minus = l0 + p_plus * sp, l0 + p_minus * sp
        q_plus, q_minus = np.asarray(q_fn(s_rep, np.array([[a_plus], [a_minus]]))).tolist()
        if q_plus >= q_minus:
            qb, pb, ab = q_plus, p_plus, a_plus
        else:
            qb, pb, ab = q_minus, p_minus, a_minus
        if qb > vv:
            uu, vv, best_a = pb, qb, ab
        else:
            hh *= 0.5
    return np.array([[best_a]]), np.array([vv])


def _ascend_probes(
    q_fn: QFunction, s: FloatArray, lo: FloatArray, span: FloatArray, u: FloatArray,
    act: FloatArray, val: FloatArray, h: FloatArray, steps: int,
) -> tuple[FloatArray, FloatArray]:
    """Derivative-free refinement: one ``q_fn`` call per step.

    Each step evaluates the 2d coordinate probes ``u ± h e_j`` (a central finite-difference
    gradient at scale h) and, for d > 1, the normalised-gradient trial ``u + h ∇/‖∇‖`` from
    the previous probes; the best of them replaces u if it improves, else h halves. In 1-D
    the two probes are the two gradient-ascent steps of length h (the sign of the gradient
    at scale h decides between them).
    """
    n, d = u.shape
    rows = np.arange(n)
    offs = np.concatenate([np.eye(d), -np.eye(d)])  # (2d, d)
    n_pts = 2 * d + (1 if d > 1 else 0)
    s_rep = np.repeat(s, n_pts, axis=0)
    grad = np.zeros((n, d))
    for _ in range(steps):
        pts = np.minimum(np.maximum(u[:, None, :] + h[:, None, None] * offs, 0.0), 1.0)
        if d > 1:
            norm = np.sqrt(np.einsum("nj,nj->n", grad, grad))
            step = grad * (h / np.where(norm > 0, norm, 1.0))[:, None]
            pts = np.concatenate([pts, np.clip(u + step, 0.0, 1.0)[:, None, :]], axis=1)
        a_pts = lo + pts * span
        q = np.asarray(q_fn(s_rep, a_pts.reshape(n * n_pts, d)), dtype=np.float64)
        q = q.reshape(n, n_pts)
        if d > 1:
            width = np.einsum("njj->nj", pts[:, :d] - pts[:, d : 2 * d])
            grad = (q[:, :d] - q[:, d : 2 * d]) / np.where(width > 0, width, 1.0)
        b = np.argmax(q, axis=1)
        qb = q[rows, b]
        better = qb > val
        u = np.where(better[:, None], pts[rows, b], u)
        act = np.where(better[:, None], a_pts[rows, b], act)
        val = np.where(better, qb, val)
        h = np.where(better, h, 0.5 * h)
    return act, val


def _ascend_analytic(
    q_fn: QFunction, grad_fn: GradFunction | None, value_and_grad_fn: ValueGradFunction | None,
    s: FloatArray, lo: FloatArray, span: FloatArray, u: FloatArray, act: FloatArray,
    val: FloatArray, grad: FloatArray, h: FloatArray, steps: int,
) -> tuple[FloatArray, FloatArray]:
    """Projected, normalised gradient ascent with a given ∂Q/∂a (``grad`` in unit-box units).

    ``u ← clip(u + h ∇u/‖∇u‖, 0, 1)``, kept when Q improves, else h halves.
    """
    n, d = u.shape
    fixed = span <= 0
    for _ in range(steps):
        g = np.where(fixed, 0.0, grad)
        # project the gradient onto the feasible directions at the box faces
        g = np.where(((u <= 0.0) & (g < 0)) | ((u >= 1.0) & (g > 0)), 0.0, g)
        norm = np.sqrt(np.einsum("nj,nj->n", g, g))
        moving = norm > 0
        if not np.any(moving):
            break
        u_trial = np.clip(u + (h / np.where(moving, norm, 1.0))[:, None] * g, 0.0, 1.0)
        a_trial = lo + u_trial * span
        if value_and_grad_fn is not None:
            qv, gv = value_and_grad_fn(s, a_trial)
            q_trial = np.asarray(qv, dtype=np.float64).reshape(n)
            g_trial = np.asarray(gv, dtype=np.float64).reshape(n, d) * span
        else:
            assert grad_fn is not None
            q_trial = np.asarray(q_fn(s, a_trial), dtype=np.float64).reshape(n)
            g_trial = np.asarray(grad_fn(s, a_trial), dtype=np.float64).reshape(n, d) * span
        better = moving & (q_trial > val)
        u = np.where(better[:, None], u_trial, u)
        act = np.where(better[:, None], a_trial, act)
        val = np.where(better, q_trial, val)
        grad = np.where(better[:, None], g_trial, grad)
        h = np.where(better, h, 0.5 * h)
    return act, val
