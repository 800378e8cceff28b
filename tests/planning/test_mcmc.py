"""Metropolis–Hastings predecessors against closed-form posteriors (issue 5, test 1; STYLE.md 18).

The toy is the cart-centering shape: ψ = (x, v, a), s' = A_s s + A_a a + b + N(0, diag σ²),
a Gaussian prior on s. With a Gaussian action prior (or none) the posterior of ψ given s' is
Gaussian in closed form; with the uniform action box it is that Gaussian truncated in a, whose
a-marginal is a truncated normal and whose s | a stays Gaussian, so every marginal is still
exact (the s-marginals by a 1-D quadrature over a).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest
from scipy import stats

from lazyrl.planning import (
    PredecessorSampler,
    linearised_step,
    metropolis_hastings,
    mh_step,
    predecessor_log_target,
    sample_predecessors,
    widened_sigma,
)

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


# ---------------------------------------------------------------- closed-form posteriors
def test_generic_sampler_matches_gaussian_posterior() -> None:
    """Gaussian action prior: the posterior is Gaussian; 1000 independent chains, one draw each."""
    mu, cov = gaussian_posterior(0.7)
    prec = np.linalg.inv(cov)

    def log_target(psi: np.ndarray) -> np.ndarray:
        z = psi - mu
        return -0.5 * np.einsum("ij,jk,ik->i", z, prec, z)

    rng = np.random.default_rng(11)
    init = rng.normal(0.0, 2.0, (1000, 3))
    res = metropolis_hastings(log_target, init, np.full(3, 0.5), rng, n_burn=150, n_keep=1,
                              thin=2)
    sd = np.sqrt(np.diag(cov))
    for j in range(3):
        p = stats.kstest(res.samples[:, j], "norm", args=(mu[j], sd[j])).pvalue
        assert p > LEVEL, (j, p)
        # the test has power: a posterior shifted by a quarter sd is rejected
        assert stats.kstest(res.samples[:, j], "norm", args=(mu[j] + 0.25 * sd[j], sd[j])
                            ).pvalue < LEVEL
    # ... and so is the prior
    assert stats.kstest(res.samples[:, 0], "norm", args=(M0[0], SD0[0])).pvalue < 1e-6
    check_moments(res.samples, mu, cov)
    np.testing.assert_allclose(res.log_prob, log_target(res.samples))


def test_predecessors_match_truncated_posterior() -> None:
    """The whole predecessor path (target, linearised step, init in the box) on the toy."""
    post = TruncatedPosterior()
    rng = np.random.default_rng(5)
    res = sample_predecessors(S_NEXT, mean_fn, SIG, M0, SD0, [LO], [HI], rng, n_chains=1000,
                              n_burn=100, n_keep=1, thin=1)
    for j in range(3):
        p = stats.kstest(res.samples[:, j], post.cdf(j)).pvalue
        assert p > LEVEL, (j, p)
    check_moments(res.samples, post.mean, post.covariance)
    # power: the untruncated Gaussian and the prior are rejected
    assert stats.kstest(res.samples[:, 0], "norm",
                        args=(post.mu[0], np.sqrt(post.cov[0, 0]))).pvalue < LEVEL
    assert stats.kstest(res.samples[:, 2], stats.uniform(LO, HI - LO).cdf).pvalue < LEVEL
    assert np.all((res.samples[:, 2] >= LO) & (res.samples[:, 2] <= HI))
    assert np.mean(res.samples[:, 2] > HI - 0.1) > 0.02  # the box binds: mass at its edge
    assert 0.2 <= res.accept_rate <= 0.5


def test_default_configuration_is_close_to_the_posterior() -> None:
    """DOMAINS.md §8.12 defaults (4 chains, 20 burn-in, every 5th, 5 per chain), pooled.

    Twenty correlated draws from a short burn-in are not exact; pooled over 100 calls the
    bias stays below 0.2 posterior sd and the spread within 15 %.
    """
    post = TruncatedPosterior()
    rng = np.random.default_rng(8)
    pooled = np.vstack([sample_predecessors(S_NEXT, mean_fn, SIG, M0, SD0, [LO], [HI],
                                            rng).samples for _ in range(100)])
    assert pooled.shape == (2000, 3)
    sd = np.sqrt(np.diag(post.covariance))
    np.testing.assert_array_less(np.abs(pooled.mean(0) - post.mean), 0.2 * sd)
    ratio = pooled.std(0) / sd
    assert np.all((ratio > 0.85) & (ratio < 1.15)), ratio


# ---------------------------------------------------------------- adaptation
@pytest.mark.parametrize("factor", [0.01, 100.0])
def test_adaptation_brings_acceptance_into_band(factor: float) -> None:
    log_target = predecessor_log_target(S_NEXT, mean_fn, SIG, M0, SD0, [LO], [HI])
    step = factor * linearised_step(S_NEXT, mean_fn, SIG, SD0, [LO], [HI])
    rng = np.random.default_rng(2)
    init = np.column_stack([S_NEXT + 0.05 * SD0 * rng.standard_normal((200, 2)),
                            rng.uniform(LO, HI, (200, 1))])
    fixed = metropolis_hastings(log_target, init, step, rng, adapt=False)
    tuned = metropolis_hastings(log_target, init, step, rng)
    assert fixed.accept_rate > 0.9 if factor < 1 else fixed.accept_rate < 0.05
    assert 0.2 <= tuned.accept_rate <= 0.5
    np.testing.assert_allclose(tuned.step, tuned.scale * step)
    assert (tuned.scale > 10) if factor < 1 else (tuned.scale < 0.1)
    # with the default 4 chains the 20 burn-in steps still land in the band almost always
    rates = [sample_predecessors(S_NEXT, mean_fn, SIG, M0, SD0, [LO], [HI],
                                 np.random.default_rng(seed), step=step).accept_rate
             for seed in range(40)]
    assert np.mean([0.2 <= r <= 0.5 for r in rates]) >= 0.85


def test_step_is_frozen_after_burn_in() -> None:
    """After burn-in every proposal uses the same step: the kept chain is a fixed kernel."""
    moves: list[np.ndarray] = []
    last: list[np.ndarray] = []

    def log_target(psi: np.ndarray) -> np.ndarray:
        if last:
            moves.append(psi - last[-1])
        return np.zeros(len(psi))  # flat: every move is accepted

    def tracking(psi: np.ndarray) -> np.ndarray:
        out = log_target(psi)
        last.append(psi.copy())
        return out

    rng = np.random.default_rng(0)
    res = metropolis_hastings(tracking, np.zeros((2000, 2)), [1.0, 3.0], rng, n_burn=5,
                              n_keep=2, thin=2)
    assert res.accept_rate == 1.0
    kept_moves = np.stack(moves[5:])  # the 4 post-burn-in steps
    np.testing.assert_allclose(kept_moves.std(axis=1), np.broadcast_to(res.step, (4, 2)),
                               rtol=0.1)
    assert res.scale > 1.5  # acceptance 1 pushed the scale up during burn-in


# ---------------------------------------------------------------- mechanics
def test_chains_advance_as_one_array() -> None:
    calls: list[int] = []
    lt = predecessor_log_target(S_NEXT, mean_fn, SIG, M0, SD0, [LO], [HI])

    def counted(psi: np.ndarray) -> np.ndarray:
        calls.append(len(psi))
        return lt(psi)

    rng = np.random.default_rng(0)
    init = np.column_stack([np.tile(S_NEXT, (7, 1)), np.zeros((7, 1))])
    res = metropolis_hastings(counted, init, 0.3, rng, n_burn=20, n_keep=5, thin=5)
    assert calls == [7] * (1 + 20 + 25)
    assert res.samples.shape == (35, 3) and res.log_prob.shape == (35,)


def test_samples_are_chain_major() -> None:
    init = np.array([[0.0], [100.0], [200.0]])
    res = metropolis_hastings(lambda x: np.zeros(len(x)), init, 1e-3, np.random.default_rng(0),
                              n_burn=0, n_keep=4, thin=1)
    np.testing.assert_allclose(res.samples[:, 0], np.repeat([0.0, 100.0, 200.0], 4), atol=0.1)
    assert np.isnan(res.burn_accept_rate) and res.scale == 1.0


def test_out_of_box_actions_are_never_returned_nor_given_to_the_model() -> None:
    seen: list[np.ndarray] = []

    def recording(obs: np.ndarray, act: np.ndarray) -> np.ndarray:
        seen.append(act.copy())
        return mean_fn(obs, act)

    # a target state whose likely predecessors need a ≈ 4: the box [-1, 0.2] binds hard
    s_next = np.array([1.5, 2.0])
    res = sample_predecessors(s_next, recording, SIG, M0, SD0, [LO], [0.2],
                              np.random.default_rng(3), n_chains=50, n_burn=40)
    acts = res.samples[:, 2]
    assert np.all((acts >= LO) & (acts <= 0.2))
    assert acts.mean() > -0.3  # above the box's middle: the mass leans on the upper edge
    allseen = np.concatenate(seen)
    assert allseen.min() >= LO and allseen.max() <= 0.2
    assert np.mean(allseen == 0.2) > 0.1  # many proposals left the box (and were clipped)


def test_nan_density_counts_as_zero() -> None:
    def lt(x: np.ndarray) -> np.ndarray:
        return np.where(x[:, 0] > 0.5, np.nan, -0.5 * x[:, 0] ** 2)

    res = metropolis_hastings(lt, np.zeros((100, 1)), 1.0, np.random.default_rng(0))
    assert res.samples.max() <= 0.5 and res.samples.min() < -0.5


def test_deterministic_under_a_fixed_seed() -> None:
    def run(seed: int) -> np.ndarray:
        return sample_predecessors(S_NEXT, mean_fn, SIG, M0, SD0, [LO], [HI],
                                   np.random.default_rng(seed)).samples

    np.testing.assert_array_equal(run(4), run(4))
    assert not np.array_equal(run(4), run(5))


def test_mh_step_is_pure_and_follows_the_acceptance_rule() -> None:
    rng = np.random.default_rng(0)
    x = rng.normal(size=(500, 2))

    def lt(p: np.ndarray) -> np.ndarray:
        return -0.5 * np.sum(p**2, axis=1)

    lp = lt(x)
    x0, lp0 = x.copy(), lp.copy()
    out = mh_step(lt, x, lp, np.array([0.5, 0.5]), rng)
    np.testing.assert_array_equal(x, x0)
    np.testing.assert_array_equal(lp, lp0)
    moved = np.any(out.x != x, axis=1)
    np.testing.assert_array_equal(moved, out.accepted)
    np.testing.assert_allclose(out.log_p, lt(out.x))
    # accept_prob is min(1, π(ψ_c)/π(ψ_k)), and the acceptance frequency follows it
    assert np.all(out.accept_prob[out.log_p > lp] == 1.0)
    assert abs(out.accepted.mean() - out.accept_prob.mean()) < 0.06
    flat = mh_step(lambda p: np.zeros(len(p)), x, np.zeros(500), 0.1, rng)
    assert flat.accepted.all()


# ---------------------------------------------------------------- target and step
def test_predecessor_log_target_is_the_stated_density() -> None:
    lt = predecessor_log_target(S_NEXT, mean_fn, SIG, M0, SD0, [LO], [HI], obs_dim=2)
    rng = np.random.default_rng(1)
    psi = np.column_stack([rng.normal(size=(20, 2)), rng.uniform(-1.5, 1.5, (20, 1))])
    mu = mean_fn(psi[:, :2], psi[:, 2:])
    want = (stats.norm.logpdf(S_NEXT, mu, SIG).sum(1)
            + stats.norm.logpdf(psi[:, :2], M0, SD0).sum(1)
            + stats.uniform(LO, HI - LO).logpdf(psi[:, 2]))
    got = lt(psi)
    inside = np.abs(psi[:, 2]) <= 1.0
    assert inside.any() and (~inside).any()
    np.testing.assert_allclose(got[inside], want[inside])
    assert np.all(got[~inside] == -np.inf)
    np.testing.assert_array_equal(got, np.concatenate([lt(row[None]) for row in psi]))


def test_linearised_step_on_a_linear_model() -> None:
    step = linearised_step(S_NEXT, mean_fn, SIG, SD0, [LO], [HI])
    prior_var = np.r_[SD0**2, (HI - LO) ** 2 / 12]
    want = (np.sum((J / SIG[:, None]) ** 2, axis=0) + 1 / prior_var) ** -0.5
    np.testing.assert_allclose(step, want, rtol=1e-6)
    # a model that ignores the action: the action step falls back to its prior scale
    step2 = linearised_step(S_NEXT, lambda o, a: o, SIG, SD0, [LO], [HI])
    np.testing.assert_allclose(step2[2], (HI - LO) / np.sqrt(12), rtol=1e-9)


def test_widened_sigma() -> None:
    np.testing.assert_allclose(widened_sigma([0.0, 0.5], 0.1, [4.0, 2.0]), [0.4, 0.5])
    with pytest.raises(ValueError, match="model_sigma"):
        widened_sigma([-1.0, 0.0], 0.1, [1.0, 1.0])
    with pytest.raises(ValueError, match="tau"):
        widened_sigma([0.0], 0.0, [1.0])
    with pytest.raises(ValueError, match="ranges"):
        widened_sigma([0.0, 0.0], 0.1, [1.0, 0.0])


# ---------------------------------------------------------------- the stateful wrapper
def test_predecessor_sampler_warm_starts_and_reports() -> None:
    sampler = PredecessorSampler()
    rng = np.random.default_rng(0)
    assert np.isnan(sampler.accept_rate_)
    rates = []
    for _ in range(10):
        res = sampler.sample(S_NEXT, mean_fn, SIG, M0, SD0, [LO], [HI], rng)
        rates.append(res.accept_rate)
        assert res.samples.shape == (20, 3)
    assert sampler.n_calls_ == 10
    assert sampler.accept_rate_ == pytest.approx(np.mean(rates))
    assert sampler.step_scale_ != 1.0
    np.testing.assert_allclose(
        res.step, sampler.step_scale_ * linearised_step(S_NEXT, mean_fn, SIG, SD0, [LO], [HI]))
    sampler.reset_stats()
    assert sampler.n_calls_ == 0
    cold = PredecessorSampler(warm_start=False)
    cold.sample(S_NEXT, mean_fn, SIG, M0, SD0, [LO], [HI], rng)
    assert cold.step_scale_ == 1.0


# ---------------------------------------------------------------- input checks
def test_bad_inputs_raise() -> None:
    rng = np.random.default_rng(0)
    ok = np.zeros((3, 2))

    def flat(x: np.ndarray) -> np.ndarray:
        return np.zeros(len(x))

    with pytest.raises(TypeError, match="rng"):
        metropolis_hastings(flat, ok, 0.1, 0)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="init"):
        metropolis_hastings(flat, np.zeros(3), 0.1, rng)
    with pytest.raises(ValueError, match="step"):
        metropolis_hastings(flat, ok, [0.1, -1.0], rng)
    with pytest.raises(ValueError, match="n_keep"):
        metropolis_hastings(flat, ok, 0.1, rng, n_keep=0)
    with pytest.raises(TypeError, match="thin"):
        metropolis_hastings(flat, ok, 0.1, rng, thin=1.5)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="target_accept"):
        metropolis_hastings(flat, ok, 0.1, rng, target_accept=(0.6, 0.4))
    with pytest.raises(ValueError, match="finite"):
        metropolis_hastings(lambda x: np.full(len(x), -np.inf), ok, 0.1, rng)
    with pytest.raises(ValueError, match="shape"):
        metropolis_hastings(lambda x: np.zeros(len(x) + 1), ok, 0.1, rng)
    with pytest.raises(ValueError, match="prior_std"):
        predecessor_log_target(S_NEXT, mean_fn, SIG, M0, [1.0, 0.0], [LO], [HI])
    with pytest.raises(ValueError, match="act_high"):
        predecessor_log_target(S_NEXT, mean_fn, SIG, M0, SD0, [1.0], [1.0])
    with pytest.raises(ValueError, match="sigma"):
        predecessor_log_target(S_NEXT, mean_fn, [0.1], M0, SD0, [LO], [HI])
    lt = predecessor_log_target(S_NEXT, lambda o, a: o[:, :1], SIG, M0, SD0, [LO], [HI])
    with pytest.raises(ValueError, match="mean_fn"):
        lt(np.zeros((2, 3)))
    with pytest.raises(ValueError, match="psi"):
        lt(np.zeros((2, 4)))
    with pytest.raises(ValueError, match="n_chains"):
        sample_predecessors(S_NEXT, mean_fn, SIG, M0, SD0, [LO], [HI], rng, n_chains=0)
    with pytest.raises(ValueError, match="step_scale"):
        sample_predecessors(S_NEXT, mean_fn, SIG, M0, SD0, [LO], [HI], rng, step_scale=0.0)
