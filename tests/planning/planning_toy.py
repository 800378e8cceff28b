"""The linear-Gaussian toy of the sampler tests, with its closed-form posteriors.

The toy is the cart-centering shape: ψ = (x, v, a), s' = A_s s + A_a a + b + N(0, diag σ²),
a Gaussian prior on s. With a Gaussian action prior (or none) the posterior of ψ given s' is
Gaussian in closed form; with the uniform action box it is that Gaussian truncated in a, whose
a-marginal is a truncated normal and whose s | a stays Gaussian, so every marginal is still
exact (the s-marginals by a 1-D quadrature over a).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from scipy import stats

A_S = np.array([[1.0, 0.5], [0.0, 1.0]])
A_A = np.array([[0.125], [0.5]])
B = np.array([0.1, -0.05])
J = np.hstack([A_S, A_A])
SIG = np.array([0.3, 0.25])
M0 = np.array([0.2, -0.1])
SD0 = np.array([1.0, 0.8])
S_NEXT = np.array([0.6, -0.4])
LO, HI = -1.0, 1.0
LEVEL = 0.01


def mean_fn(obs: np.ndarray, act: np.ndarray) -> np.ndarray:
    return obs @ A_S.T + act @ A_A.T + B


def gaussian_posterior(action_prior_sd: float | None) -> tuple[np.ndarray, np.ndarray]:
    """Posterior mean and covariance of ψ | s' (no action prior when ``None``)."""
    prec0 = np.diag(np.r_[1 / SD0**2, 0.0 if action_prior_sd is None else action_prior_sd**-2])
    prec = prec0 + J.T @ np.diag(SIG**-2) @ J
    cov = np.linalg.inv(prec)
    return cov @ (prec0 @ np.r_[M0, 0.0] + J.T @ ((S_NEXT - B) / SIG**2)), cov


class TruncatedPosterior:
    """The Gaussian posterior (flat action prior) truncated to a ∈ [LO, HI]: exact marginals."""

    def __init__(self) -> None:
        self.mu, self.cov = gaussian_posterior(None)
        ma, sa = self.mu[2], np.sqrt(self.cov[2, 2])
        self.a = stats.truncnorm((LO - ma) / sa, (HI - ma) / sa, loc=ma, scale=sa)
        self.beta = self.cov[:2, 2] / self.cov[2, 2]  # E[s | a] = mu_s + beta (a - ma)
        self.cond_var = np.diag(self.cov[:2, :2] - np.outer(self.cov[:2, 2], self.cov[:2, 2])
                                / self.cov[2, 2])
        ea, va = self.a.mean(), self.a.var()
        self.mean = np.r_[self.mu[:2] + self.beta * (ea - ma), ea]
        c = np.empty((3, 3))
        c[:2, :2] = (self.cov[:2, :2] - np.outer(self.cov[:2, 2], self.cov[:2, 2])
                     / self.cov[2, 2] + np.outer(self.beta, self.beta) * va)
        c[:2, 2] = c[2, :2] = self.beta * va
        c[2, 2] = va
        self.covariance = c
        self._grid = np.linspace(LO, HI, 4001)
        w = self.a.pdf(self._grid)
        self._w = w / w.sum()

    def cdf(self, j: int) -> Callable[[np.ndarray], np.ndarray]:
        if j == 2:
            return self.a.cdf
        m = self.mu[j] + self.beta[j] * (self._grid - self.mu[2])
        s = np.sqrt(self.cond_var[j])
        return lambda x: stats.norm.cdf((np.asarray(x)[..., None] - m) / s) @ self._w


def check_moments(samples: np.ndarray, mean: np.ndarray, cov: np.ndarray) -> None:
    n = len(samples)
    sd = np.sqrt(np.diag(cov))
    np.testing.assert_array_less(np.abs(samples.mean(0) - mean), 4 * sd / np.sqrt(n))
    ratio = samples.var(0, ddof=1) / np.diag(cov)
    assert np.all((ratio > 0.85) & (ratio < 1.15)), ratio
    corr = cov / np.outer(sd, sd)
    np.testing.assert_allclose(np.corrcoef(samples.T), corr, atol=0.08)
