"""Kernel regression and locally weighted regression as linear smoothers (pure, batched).

docs/design.md §3.3: both predict a linear function of the stored values,
``Q̂(q) = Σ_i g_i(q) Q_i + (1 − Σ_i g_i(q)) Q₀`` over the neighbours i of the query q, so a
smoother returns, per query, coefficients ``g`` over its neighbours. The prediction is
:func:`predict_linear`; the TD gradient ``∇_{Q_i} Q̂`` of paper §2 is exactly ``g_i``.

Shapes: ``m`` queries, ``k`` neighbour slots per query (padding slots carry weight 0),
``D`` dimensions of scaled ψ.

How the prior Q₀ enters: KR and LWR coefficients sum to 1 whenever a query has a neighbour
with positive weight, and are all 0 when it has none, so the prediction is Q₀ exactly for an
empty neighbourhood and ignores Q₀ otherwise. With ``prior_weight = w₀ > 0``
(:func:`blend_prior`) Q₀ also acts as a pseudo-neighbour of weight w₀ everywhere, which
pulls thinly supported predictions toward Q₀ (an option beyond the paper; off by default).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from lazyrl.memory.kernels import get_kernel
from lazyrl.types import FloatArray

SMOOTHERS = ("kr", "lwr")


def kernel_weights(d2: ArrayLike, kernel: str, tau: float) -> FloatArray:
    """Kernel weights ``(m, k)`` from squared distances; ``inf`` (padding) gives weight 0."""
    d2a = np.asarray(d2, dtype=np.float64)
    return get_kernel(kernel, squared=True)(d2a, tau)  # exp(−inf) = 0; epanechnikov 0 too


def kr_coefficients(w: ArrayLike) -> FloatArray:
    """Kernel-regression coefficients ``g_i = w_i / Σ_j w_j`` (rows of zeros stay zero).

    .. math:: \\hat Q(q) = \\frac{\\sum_i w_i Q_i}{\\sum_j w_j}

    Notes
    -----
    Paper §2 ("kernel regression ... a weighted average"), and its TD gradient
    ``∇_{Q_i} Q̂ = w_i / Σ_j w_j``.
    """
    wa = np.asarray(w, dtype=np.float64)
    total = wa.sum(axis=-1, keepdims=True)
    return wa / np.where(total > 0, total, 1.0)


def lwr_coefficients(
    z_q: ArrayLike, z_nb: ArrayLike, w: ArrayLike, *, ridge: float = 1e-3, tau: float = 0.1
) -> FloatArray:
    """Locally weighted (linear) regression coefficients, ``(m, k)``.

    Fits ``Q ≈ b_0 + bᵀ(z − z_q)`` to the neighbours with weights ``w`` (the kernel weights
    themselves, not squared) and returns ``g`` with ``Q̂(z_q) = b_0 = Σ_i g_i Q_i``:

    .. math:: g = W X (X^T W X + \\lambda D)^{-1} e_1, \\quad X_i = [1, z_i - z_q],
              \\quad D = \\mathrm{diag}(0, 1, \\dots, 1), \\quad
              \\lambda = \\lambda_{rel} \\sum_i w_i \\tau^2

    The ridge regularises the slopes only and is relative to the slope block's own scale, so
    the shrinkage does not depend on units; with ``ridge = 0`` any linear function of z is
    reproduced exactly. Rows with fewer positive weights than the ``D + 1`` columns, and (with
    ``ridge = 0``) rows whose neighbours do not span the space, fall back to
    :func:`kr_coefficients`.

    Parameters
    ----------
    z_q : (m, D) array
        Scaled queries.
    z_nb : (m, k, D) array
        Scaled neighbours (any finite value in padding slots).
    w : (m, k) array
        Kernel weights, 0 in padding slots.
    ridge : float
        λ_rel ≥ 0.
    tau : float
        Kernel width (scaled units).

    Notes
    -----
    Paper §2 (LWR and its TD gradient ``w_i Σ_j q_j G_ji``, here in the weighted form
    of docs/design.md §3.5); defaults in docs/domains.md §6.2–§6.3.
    """
    zq = np.asarray(z_q, dtype=np.float64)
    zn = np.asarray(z_nb, dtype=np.float64)
    wa = np.asarray(w, dtype=np.float64)
    if float(ridge) < 0 or not np.isfinite(ridge):
        raise ValueError(f"ridge must be a finite number >= 0, got {ridge!r}")
    _, k, dim = zn.shape
    g = kr_coefficients(wa)
    enough = (wa > 0).sum(axis=-1) >= dim + 1
    if not np.any(enough):
        return g
    rows = np.flatnonzero(enough)
    wr = wa[rows]
    dz = np.where(wr[..., None] > 0, zn[rows] - zq[rows, None, :], 0.0)
    x = np.concatenate([np.ones((rows.size, k, 1)), dz], axis=2)  # (r, k, D+1)
    a = np.einsum("rki,rk,rkj->rij", x, wr, x)
    lam = float(ridge) * wr.sum(axis=1) * float(tau) ** 2
    diag = np.arange(1, dim + 1)
    a[:, diag, diag] += lam[:, None]
    e1 = np.zeros((rows.size, dim + 1, 1))
    e1[:, 0, 0] = 1.0
    try:
        c = np.linalg.solve(a, e1)[..., 0]
        ok = np.ones(rows.size, dtype=bool)
    except np.linalg.LinAlgError:
        c = np.zeros((rows.size, dim + 1))
        ok = np.zeros(rows.size, dtype=bool)
        for j in range(rows.size):  # rare: a singular system with ridge = 0
            try:
                c[j] = np.linalg.solve(a[j], e1[j])[:, 0]
                ok[j] = True
            except np.linalg.LinAlgError:
                pass
    ok &= np.all(np.isfinite(c), axis=1)
    g_lwr = wr * np.einsum("rkj,rj->rk", x, c)
    g[rows[ok]] = g_lwr[ok]
    return g


def blend_prior(g: ArrayLike, w: ArrayLike, prior_weight: float) -> FloatArray:
    """Scale coefficients so that the prior Q₀ counts as a pseudo-neighbour of weight w₀.

    ``g ← g · Σw / (Σw + w₀)``: the prediction becomes
    ``(Σw · Q̂ + w₀ Q₀) / (Σw + w₀)``. ``w₀ = 0`` returns ``g`` unchanged.
    """
    ga = np.asarray(g, dtype=np.float64)
    if prior_weight == 0:
        return ga
    total = np.asarray(w, dtype=np.float64).sum(axis=-1, keepdims=True)
    return ga * (total / (total + float(prior_weight)))


def smoother_coefficients(
    smoother: str,
    z_q: ArrayLike,
    z_nb: ArrayLike,
    d2: ArrayLike,
    *,
    kernel: str = "gaussian",
    tau: float = 0.1,
    ridge: float = 1e-3,
    prior_weight: float = 0.0,
) -> FloatArray:
    """Coefficients ``g (m, k)`` of the chosen smoother from neighbour squared distances.

    ``d2`` is ``inf`` in padding slots. See :func:`kr_coefficients`,
    :func:`lwr_coefficients` and :func:`blend_prior`.
    """
    w = kernel_weights(d2, kernel, tau)
    if smoother == "kr":
        g = kr_coefficients(w)
    elif smoother == "lwr":
        g = lwr_coefficients(z_q, z_nb, w, ridge=ridge, tau=tau)
    else:
        raise ValueError(f"smoother must be one of {SMOOTHERS}, got {smoother!r}")
    return blend_prior(g, w, prior_weight)


def predict_linear(g: ArrayLike, q_nb: ArrayLike, q0: float) -> FloatArray:
    """Prediction ``Σ_i g_i Q_i + (1 − Σ_i g_i) Q₀`` for each row, ``(m,)``.

    ``q_nb`` holds the neighbours' stored values (any finite value in padding slots, whose
    coefficient is 0).
    """
    ga = np.asarray(g, dtype=np.float64)
    qa = np.asarray(q_nb, dtype=np.float64)
    return np.einsum("...k,...k->...", ga, qa - q0) + q0


def dense_select(
    d2: FloatArray, k: int, r2: float, bound2: FloatArray
) -> tuple[FloatArray, NDArray[np.bool_]]:
    """Keep the ``k`` smallest of each row of ``d2 (..., K)`` within ``r2``; flag exactness.

    ``d2`` is modified in place: entries that are not among the k nearest within ``r2`` become
    ``inf``. ``bound2 (...)`` says up to which squared distance the row's candidates are
    complete; a row is exact when its reach (the k-th distance, or ``r2``) lies inside it and
    no tie straddles the k-th place (the index breaks those by id).
    """
    exact: NDArray[np.bool_]
    if d2.shape[-1] > k:
        part = np.partition(d2, (k - 1, k), axis=-1)
        kth, nxt = part[..., k - 1], part[..., k]
        reach = np.minimum(kth, r2)
        exact = (reach <= bound2) & ((nxt > kth) | (kth > r2))
    else:
        reach = np.full(d2.shape[:-1], r2)
        exact = np.broadcast_to(r2 <= bound2, d2.shape[:-1])
    d2[d2 > reach[..., None]] = np.inf
    return d2, exact
