"""Online estimators of the DPN's nodes (paper §3.1; docs/design.md §4.3–§4.5).

Gaussian nodes — ridge least squares by a QR update
    The paper solves the normal equations from accumulated statistics,
    ``A = λI + Σφφᵀ``, ``b = Σφy`` (docs/design.md §4.3). We keep that estimator with two
    changes. (1) The ridge is relative to each feature's own scale:
    ``A = λ·diag(s²) + Σφφᵀ`` with ``s_j²`` the running mean of ``φ_j²`` (1 for the bias),
    i.e. λ = 10⁻⁶ applied to standardized features. An absolute λ is not unit-free: lane
    following's ``u²`` (u ≤ 0.03 rad, so Σ(u²)² over 2,000 steps is ~10⁻⁵) was shrunk by
    tens of percent and its reward node's held-out error was 4·10⁵ times that of
    ``lstsq``; with the relative ridge every node matches ``lstsq`` (docs/domains.md §6.6).
    (2) We hold a square root instead of ``A``: the upper-triangular ``R`` of ``[Φ, y]``,
    updated by a QR factorization of ``[R; φ_new, y_new]``; ``RᵀR = [A₀, b; bᵀ, Σy²]``, so
    the normal equations are accumulated exactly, θ comes from one more small QR of
    ``[R S⁻¹; √λ I]`` with the conditioning of Φ rather than of ΦᵀΦ, and the residual sum
    of squares falls out without the cancellation of ``Σy² − θᵀb``. (Measured on
    cart-pole's exact features, 2,000 random transitions: κ(A) reaches 2·10⁶ for θ within
    ±12° and 10³ within ±1 rad; Cholesky/LU on ``A`` and this QR route gave the same
    coefficient errors there, both the bias of λ — so the QR route is a margin for
    worse-conditioned user features and buys the exact residual; it was not forced by
    cart-pole.) All Gaussian nodes are updated in one batched ``numpy.linalg.qr`` call,
    padded to a common width with all-zero columns that stay decoupled.

Bernoulli nodes — online Laplace logistic regression
    ``terminated`` is ``Bernoulli(sigmoid(θᵀφ))`` with a Gaussian prior ``N(0, λ_b⁻¹ I)``
    (the L2 penalty). Each observation is absorbed by the sequential Laplace update
    (Chapelle & Li 2011, "An empirical evaluation of Thompson sampling", Alg. 3, with a
    full precision matrix): the new mean is the exact mode of ``N(θ; m, H⁻¹) · p(y | θ)``
    and the precision grows by the curvature at that mode, ``H += σ'(z*) φφᵀ``. For one
    observation the mode lies on the line ``m + t·H⁻¹φ``, so it is found by a safeguarded
    scalar Newton iteration. Why this method: its cost and memory are O(p²) per update,
    independent of the number of transitions (an exact IRLS refit would keep every
    transition and cost O(n p²) per step); it never diverges on the separable data of a
    deterministic failure boundary (the prior precision bounds every step), and in our
    measurements it matches the batch L2-penalized MAP's accuracy on box-shaped failure
    regions. Its price is order dependence: curvature added early is never revisited.
    A batch is absorbed row by row, so a batch update equals the loop of single updates.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import cast

import numba
import numpy as np
from numpy.typing import NDArray

from lazyrl.types import FloatArray

SCALE_FLOOR = 10.0 * float(np.finfo(np.float64).eps)
"""Features whose root mean square is below this (about 2.2e-15) are numerically zero: the
ridge is not scaled to them (their scale counts as 1), as scikit-learn's scalers leave such
features unscaled. Scaled to them, the unit-free ridge let θ grow as 1/scale: one real
transition whose x1 was 1e-113 gave coefficients of 5e111, and the model's means at
ordinary states overflowed to inf and NaN in the planner's backups. Every feature of the
shipped structures has a far larger scale, so their fits are unchanged."""


def qr_update(r: FloatArray, rows: FloatArray) -> FloatArray:
    """Absorb new rows into stacked triangular factors: ``R' = qr([R; rows])``.

    Parameters
    ----------
    r : (k, q, q) array
        Upper-triangular factors of ``k`` augmented least-squares problems.
    rows : (k, m, q) array
        New rows ``[φ, y]`` of each problem.

    Returns
    -------
    (k, q, q) array
        The updated factors: ``R'ᵀR' = RᵀR + rowsᵀrows`` for each problem.
    """
    return cast(FloatArray, np.linalg.qr(np.concatenate([r, rows], axis=1), mode="r"))


def solve_factor(r: FloatArray, ridge: float, n: int) -> tuple[FloatArray, FloatArray]:
    """Return the scaled-ridge solution and the residual sum of squares from data factors.

    Solves ``min ‖Φθ − y‖² + λ Σ_j s_j² θ_j²`` with ``s_j² = Σφ_j²/n`` (each feature's mean
    square; 1 for the bias and for a feature whose root mean square is below
    :data:`SCALE_FLOOR`), by one QR of ``[R_Φ S⁻¹, R_y; √λ I, 0]`` for ``β = Sθ``.

    Parameters
    ----------
    r : (k, p + 1, p + 1) array
        Upper-triangular factors of ``[Φ, y]`` (``RᵀR = [Φ, y]ᵀ[Φ, y]``).
    ridge : float
        λ.
    n : int
        Number of rows absorbed (≥ 1).

    Returns
    -------
    theta : (k, p) array
    rss : (k,) array
        ``‖Φθ − y‖²``, clipped at 0.
    """
    k, q, _ = r.shape
    p = q - 1
    scale = np.sqrt(np.einsum("kij,kij->kj", r[:, :, :p], r[:, :, :p]) / n)
    scale[scale < SCALE_FLOOR] = 1.0
    aug = np.zeros((k, q + p, q))
    aug[:, :q, :p] = r[:, :, :p] / scale[:, None, :]
    aug[:, :q, p] = r[:, :, p]
    idx = np.arange(p)
    aug[:, q + idx, idx] = math.sqrt(ridge)
    rr = cast(FloatArray, np.linalg.qr(aug, mode="r"))
    beta = np.linalg.solve(rr[:, :p, :p], rr[:, :p, p:])[..., 0]
    rss = rr[:, p, p] ** 2 - ridge * np.einsum("ij,ij->i", beta, beta)
    return beta / scale, np.maximum(rss, 0.0)


@numba.njit(cache=True, nogil=True)
def absorb_row(r: FloatArray, row: FloatArray) -> None:
    """Rotate one row into the upper-triangular ``r (q, q)`` in place (Givens), so that
    ``r'ᵀr' = rᵀr + row rowᵀ``; ``row`` is overwritten."""
    q = r.shape[0]
    for j in range(q):
        x = row[j]
        if x == 0.0:
            continue
        d = r[j, j]
        h = math.hypot(d, x)
        c, s = d / h, x / h
        r[j, j] = h
        for m in range(j + 1, q):
            a, b = r[j, m], row[m]
            r[j, m] = c * a + s * b
            row[m] = c * b - s * a


@numba.njit(cache=True, nogil=True)
def _qr_update_compiled(r: FloatArray, rows: FloatArray) -> None:
    work = np.empty(r.shape[2])
    for i in range(r.shape[0]):
        for t in range(rows.shape[1]):
            work[:] = rows[i, t]
            absorb_row(r[i], work)


@numba.njit(cache=True, nogil=True)
def solve_factor_into(r: FloatArray, ridge: float, n: int, floor: float,
                      theta: FloatArray, rss: FloatArray) -> None:
    """The compiled kernel of :func:`solve_factor_compiled`: each node's scaled-ridge
    coefficients and residual sum of squares from its factor ``r[i]``, written into
    ``theta[i]`` and ``rss[i]`` (columns with a scale below ``floor`` are not scaled).
    Kernels that update a factor themselves (:mod:`lazyrl.model.one_step`) call it."""
    k, q = r.shape[0], r.shape[1]
    p = q - 1
    work, row, scale = np.empty((q, q)), np.empty(q), np.empty(p)
    root = math.sqrt(ridge)
    for i in range(k):
        for j in range(p):
            acc = 0.0
            for m in range(q):
                acc += r[i, m, j] * r[i, m, j]
            scale[j] = math.sqrt(acc / n)
            if scale[j] < floor:
                scale[j] = 1.0
        for m in range(q):
            for j in range(p):
                work[m, j] = r[i, m, j] / scale[j]
            work[m, p] = r[i, m, p]
        for j in range(p):  # the ridge rows √λ e_j
            row[:] = 0.0
            row[j] = root
            absorb_row(work, row)
        norm2 = 0.0
        for j in range(p - 1, -1, -1):  # back substitution for β = Sθ
            acc = work[j, p]
            for m in range(j + 1, p):
                acc -= work[j, m] * theta[i, m]
            theta[i, j] = acc / work[j, j] if work[j, j] != 0.0 else 0.0
            norm2 += theta[i, j] * theta[i, j]
        rss[i] = max(work[p, p] * work[p, p] - ridge * norm2, 0.0)
        for j in range(p):
            theta[i, j] /= scale[j]


def qr_update_compiled(r: FloatArray, rows: FloatArray) -> FloatArray:
    """:func:`qr_update` by Givens rotations in one compiled call: the same ``RᵀR`` (the
    factor may differ from LAPACK's in row signs and rounding), on a copy of ``r``."""
    out = np.array(r, dtype=np.float64, copy=True)
    _qr_update_compiled(out, np.ascontiguousarray(rows, dtype=np.float64))
    return out


def solve_factor_compiled(r: FloatArray, ridge: float, n: int) -> tuple[FloatArray, FloatArray]:
    """:func:`solve_factor` in one compiled call (the ridge rows absorbed by Givens
    rotations, then back substitution): equal to it up to rounding."""
    k, q, _ = r.shape
    theta, rss = np.empty((k, q - 1)), np.empty(k)
    solve_factor_into(np.ascontiguousarray(r), float(ridge), int(n), SCALE_FLOOR,
                           theta, rss)
    return theta, rss


class GaussianBank:
    """Scaled-ridge least squares for ``k`` linear-Gaussian nodes, updated together (paper §3.1).

    Parameters
    ----------
    sizes : sequence of int
        Number of coefficients (bias included) of each node.
    ridge : float
        λ > 0 (10⁻⁶ in the DPN, docs/domains.md §6.6), relative to each feature's mean square.

    Attributes
    ----------
    coef_ : (k, p_max) array
        The current θ of each node, zero beyond its own size (all zero before any data).
    rss_ : (k,) array
        The residual sum of squares of each node at its current θ.
    n_ : int
        Rows absorbed.
    """

    def __init__(self, sizes: Sequence[int], ridge: float) -> None:
        self.sizes = tuple(int(s) for s in sizes)
        self.ridge = float(ridge)
        self.width = max(self.sizes, default=0)
        q = self.width + 1
        self._r = np.zeros((len(self.sizes), q, q))
        self.coef_ = np.zeros((len(self.sizes), self.width))
        self.rss_ = np.zeros(len(self.sizes))
        self.n_ = 0

    def rows_buffer(self, n: int) -> FloatArray:
        """A zeroed ``(k, n, p_max + 1)`` array for :meth:`update` to be filled in place."""
        return np.zeros((len(self.sizes), n, self.width + 1))

    def update(self, rows: FloatArray) -> FloatArray:
        """Absorb ``rows`` (``[φ, 0-padding, y]`` per node, n ≥ 1) and return Δθ ``(k, p_max)``."""
        self._r = qr_update_compiled(self._r, rows)
        self.n_ += rows.shape[1]
        theta, self.rss_ = solve_factor_compiled(self._r, self.ridge, self.n_)
        delta = theta - self.coef_
        self.coef_ = theta
        return delta


@numba.njit(cache=True, nogil=True)
def _sigmoid(z: float) -> float:
    if z >= 0:
        return 1.0 / (1.0 + math.exp(-z))
    e = math.exp(z)
    return e / (1.0 + e)


@numba.njit(cache=True, nogil=True)
def laplace_logit_mode(z0: float, s: float, y: float, tol: float = 1e-12) -> float:
    """Solve ``z = z0 − s·(σ(z) − y)`` for the logit at the posterior mode.

    With prior ``N(m, H⁻¹)`` and one observation ``y`` at features φ, the mode is
    ``m − H⁻¹φ·(σ(z*) − y)`` where ``z* = φᵀ(mode)`` solves this equation, ``z0 = φᵀm``
    and ``s = φᵀH⁻¹φ``. The left side minus the right is increasing in ``z``, so the root
    is unique; Newton steps are kept inside a shrinking bracket (bisection fallback).
    Compiled (libm's ``exp``, as Python's); ``laplace_logit_mode.py_func`` is the same
    code run by Python, the tests' oracle.
    """
    lo, hi = z0 - s * (1.0 - y), z0 + s * y  # z − z0 = s·(y − σ) with σ ∈ (0, 1)
    z = z0
    for _ in range(200):
        sig = _sigmoid(z)
        g = z - z0 + s * (sig - y)
        if g > 0:
            hi = z
        else:
            lo = z
        step = g / (1.0 + s * sig * (1.0 - sig))
        if abs(step) <= tol * (1.0 + abs(z)):
            return z - step
        z_new = z - step
        if not lo < z_new < hi:  # Newton left the bracket (it can cycle): bisect
            z_new = 0.5 * (lo + hi)
        if hi - lo <= tol * (1.0 + abs(z)):
            return z_new
        z = z_new
    return z


class LogisticNode:
    """Online L2-penalized logistic regression by sequential Laplace updates.

    See the module docstring for the method and why it was chosen (docs/design.md §4.5).

    Parameters
    ----------
    size : int
        Number of coefficients (bias included).
    l2 : float
        Prior precision λ_b > 0 (the L2 penalty ``½λ_b‖θ‖²``).

    Attributes
    ----------
    coef_ : (size,) array
        The posterior mode θ.
    precision_ : (size, size) array
        The Laplace posterior precision ``H = λ_b I + Σ σ'(z_i*) φ_iφ_iᵀ``.
    """

    def __init__(self, size: int, l2: float) -> None:
        self.size = int(size)
        self.l2 = float(l2)
        self.coef_ = np.zeros(self.size)
        self.precision_ = self.l2 * np.eye(self.size)

    def update(self, phi: FloatArray, y: NDArray[np.floating]) -> FloatArray:
        """Absorb rows ``phi`` ``(n, size)`` with labels ``y`` ``(n,)`` in order; return Δθ.

        Each row is one compiled call, :func:`_laplace_row`.
        """
        old = self.coef_
        m, h = self.coef_, self.precision_
        for row, label in zip(np.asarray(phi, dtype=np.float64),
                              np.asarray(y, dtype=np.float64).tolist(), strict=True):
            m, h = _laplace_row(m, h, np.ascontiguousarray(row), label)
        self.coef_, self.precision_ = m, h
        return self.coef_ - old


@numba.njit(cache=True, nogil=True)
def _laplace_row(m: FloatArray, h: FloatArray, row: FloatArray,
                 label: float) -> tuple[FloatArray, FloatArray]:
    """One sequential Laplace step, as new arrays: the mean ``m − H⁻¹φ·(σ(z*) − y)`` and the
    precision ``H + σ'(z*)·φφᵀ``, ``z*`` from :func:`laplace_logit_mode`.

    ``H⁻¹φ`` and the two dot products are LAPACK's ``gesv`` and BLAS's ``dot`` as numba
    calls them (scipy's OpenBLAS), which gave numpy's bits on every system we tried; the
    rest is elementwise, in numpy's order. The tests hold it to the numpy code it replaced.
    """
    hinv_phi = np.linalg.solve(h, row)
    z = laplace_logit_mode(np.dot(row, m), np.dot(row, hinv_phi), label)
    sig = _sigmoid(z)
    c, w = sig - label, sig * (1.0 - sig)
    p = m.shape[0]
    m_new, h_new = np.empty(p), np.empty((p, p))
    for i in range(p):
        m_new[i] = m[i] - hinv_phi[i] * c
        for j in range(p):
            h_new[i, j] = h[i, j] + w * (row[i] * row[j])
    return m_new, h_new


# -- log-densities (pure, batched) ---------------------------------------------------


def gaussian_log_density(y: FloatArray, mean: FloatArray, var: FloatArray | float) -> FloatArray:
    """``log N(y; mean, var)``, elementwise.

    .. math:: \\log p = -\\tfrac12\\left(\\log(2\\pi\\sigma^2) + (y-\\mu)^2/\\sigma^2\\right)
    """
    var = np.asarray(var, dtype=np.float64)
    return -0.5 * (np.log(2.0 * np.pi * var) + (y - mean) ** 2 / var)


def bernoulli_log_pmf(y: FloatArray, logit: FloatArray) -> FloatArray:
    """``log Bernoulli(y; sigmoid(logit))`` for ``y`` in {0, 1}, stable for large logits.

    .. math:: \\log p = y\\,z - \\log(1 + e^{z})
    """
    return y * logit - np.logaddexp(0.0, logit)


__all__ = [
    "SCALE_FLOOR",
    "GaussianBank",
    "LogisticNode",
    "absorb_row",
    "bernoulli_log_pmf",
    "gaussian_log_density",
    "laplace_logit_mode",
    "qr_update",
    "qr_update_compiled",
    "solve_factor",
    "solve_factor_compiled",
    "solve_factor_into",
]
