"""Predecessor sampling against closed-form posteriors (paper §4).

The predecessor target ``p(s' | ψ) p(ψ)`` and the whole Metropolis path
(:func:`~lazyrl.planning.predecessors.sample_predecessors`) on the linear-Gaussian toy
(:mod:`planning_toy`), whose posterior truncated to the action box has exact marginals
(Kolmogorov–Smirnov tests with power checks); the linearised posterior
(:mod:`lazyrl.planning.linearised`), exact for a linear-Gaussian model; and
:class:`~lazyrl.planning.predecessors.Predecessors`, what the prioritized planner holds.
"""

from __future__ import annotations

import numpy as np
import pytest
from planning_toy import (
    HI,
    LEVEL,
    LO,
    M0,
    S_NEXT,
    SD0,
    SIG,
    J,
    TruncatedPosterior,
    check_moments,
    mean_fn,
)
from scipy import stats

from lazyrl.checkpoint import decode, encode, same_state
from lazyrl.planning.linearised import linearised_predecessors, linearised_step
from lazyrl.planning.predecessors import (
    Predecessors,
    PredecessorSampler,
    predecessor_log_target,
    sample_predecessors,
    widened_sigma,
)


# ---------------------------------------------------------------- closed-form posteriors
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
    """The default configuration (4 chains, 20 burn-in, every 5th, 5 per chain), pooled.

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
def test_predecessor_adaptation_brings_acceptance_into_band(factor: float) -> None:
    """From a linearised step 100× too small or too large, the default 4 chains and 20
    burn-in steps land in the 0.2–0.5 band almost always (the generic adaptation is tested
    in ``test_mcmc.py``)."""
    step = factor * linearised_step(S_NEXT, mean_fn, SIG, SD0, [LO], [HI])
    runs = [sample_predecessors(S_NEXT, mean_fn, SIG, M0, SD0, [LO], [HI],
                                np.random.default_rng(seed), step=step) for seed in range(40)]
    assert np.mean([0.2 <= r.accept_rate <= 0.5 for r in runs]) >= 0.85
    scales = np.array([r.scale for r in runs])
    assert np.all(scales > 1) if factor < 1 else np.all(scales < 1)


# ---------------------------------------------------------------- the path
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


def test_deterministic_under_a_fixed_seed() -> None:
    def run(seed: int) -> np.ndarray:
        return sample_predecessors(S_NEXT, mean_fn, SIG, M0, SD0, [LO], [HI],
                                   np.random.default_rng(seed)).samples

    np.testing.assert_array_equal(run(4), run(4))
    assert not np.array_equal(run(4), run(5))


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


def test_one_target_per_chain_is_each_chain_s_own_density() -> None:
    """Chains with different targets as one array: row i is scored against target i."""
    rng = np.random.default_rng(4)
    targets = S_NEXT + rng.normal(0.0, 0.3, (6, 2))
    psi = np.column_stack([rng.normal(size=(6, 2)), rng.uniform(-1.2, 1.2, (6, 1))])
    many = predecessor_log_target(targets, mean_fn, SIG, M0, SD0, [LO], [HI])(psi)
    one = [predecessor_log_target(t, mean_fn, SIG, M0, SD0, [LO], [HI])(row[None])[0]
           for t, row in zip(targets, psi, strict=True)]
    np.testing.assert_allclose(many, one)
    with pytest.raises(ValueError, match="psi"):
        predecessor_log_target(targets, mean_fn, SIG, M0, SD0, [LO], [HI])(psi[:5])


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


def test_warm_started_samplers_survive_a_checkpoint() -> None:
    """The ``"mcmc"`` method keeps a warm-started sampler per sample count; a checkpoint
    holds them, and the restored object draws the same predecessors."""
    pred = Predecessors("mcmc")
    targets = np.array([S_NEXT, S_NEXT + 0.1])
    pred.sample(targets, 12, mean_fn, SIG, M0, SD0, [LO], [HI], np.random.default_rng(0))
    back = decode(*encode(pred))
    assert same_state(pred, back)
    assert isinstance(back._samplers[1], PredecessorSampler) and back.n_calls_ == 2
    draws = [p.sample(targets, 12, mean_fn, SIG, M0, SD0, [LO], [HI],
                      np.random.default_rng(1)) for p in (pred, back)]
    for a, b in zip(*draws, strict=True):
        np.testing.assert_array_equal(a, b)


# ---------------------------------------------------------------- the linearised posterior
def _linear_posterior(target: np.ndarray, a_mat: np.ndarray, sigma: np.ndarray,
                      prior_mean: np.ndarray, prior_var: np.ndarray) -> tuple[np.ndarray, ...]:
    prec = a_mat.T @ np.diag(sigma**-2.0) @ a_mat + np.diag(1 / prior_var)
    cov = np.linalg.inv(prec)
    mean = cov @ (a_mat.T @ (sigma**-2.0 * target) + prior_mean / prior_var)
    return mean, cov


def test_linearised_predecessors_are_the_exact_posterior_of_a_linear_gaussian_model() -> None:
    a_mat = np.array([[1.0, 0.5, 0.125], [0.0, 1.0, 0.5]])  # CC-B's ZOH, ψ = (x, v, a)

    def mean_fn(s: np.ndarray, a: np.ndarray) -> np.ndarray:
        return np.concatenate([s, a], axis=1) @ a_mat.T

    target = np.array([0.4, -0.2])
    sigma = np.array([0.3, 0.2])
    prior_mean, prior_std = np.array([0.1, 0.0]), np.array([1.0, 0.8])
    lo, hi = np.array([-20.0]), np.array([20.0])  # wide: the reflection never acts
    obs, act, _ = linearised_predecessors(target[None], mean_fn, sigma, prior_mean,
                                          prior_std, lo, hi, 20000, np.random.default_rng(0))
    psi = np.concatenate([obs, act], axis=1)
    mean, cov = _linear_posterior(target, a_mat, sigma, np.array([0.1, 0.0, 0.0]),
                                  np.array([1.0, 0.64, 40.0**2 / 12]))
    np.testing.assert_allclose(psi.mean(axis=0), mean, atol=0.03)
    np.testing.assert_allclose(np.cov(psi.T), cov, rtol=0.05, atol=1e-3)
    z = (psi[:, 0] - mean[0]) / np.sqrt(cov[0, 0])
    assert stats.kstest(z, "norm").pvalue > 0.01


@pytest.mark.parametrize("method", ["linear", "mcmc"])
def test_predecessors_lead_to_the_target(method: str) -> None:
    a_mat = np.array([[1.0, 0.5, 0.125], [0.0, 1.0, 0.5]])

    def mean_fn(s: np.ndarray, a: np.ndarray) -> np.ndarray:
        return np.concatenate([s, a], axis=1) @ a_mat.T

    targets = np.array([[0.5, 0.3], [-1.0, 0.6]])
    sampler = Predecessors(method)
    obs, act = sampler.sample(targets, 40, mean_fn, [0.1, 0.1], [0.0, 0.0], [1.5, 1.5], [-1.0],
                              [1.0], np.random.default_rng(1))
    assert obs.shape == (40, 2) and act.shape == (40, 1)
    assert np.all((act >= -1) & (act <= 1))
    miss = np.abs(mean_fn(obs, act) - np.repeat(targets, 20, axis=0))
    assert np.median(miss) < 0.25  # a few σ of the widened likelihood
    if method == "mcmc":
        assert 0.0 < sampler.accept_rate_ < 1.0


def test_linear_predecessors_with_metropolis_refinement_report_acceptance() -> None:
    def mean_fn(s: np.ndarray, a: np.ndarray) -> np.ndarray:
        return np.column_stack([s[:, 0] + 0.5 * np.sin(s[:, 1]), s[:, 1] + 0.5 * a[:, 0]])

    sampler = Predecessors("linear", mh_steps=5)
    obs, _ = sampler.sample(np.array([[0.2, 0.1]]), 20, mean_fn, [0.1, 0.1], [0.0, 0.0],
                              [1.0, 1.0], [-1.0], [1.0], np.random.default_rng(2))
    assert obs.shape == (20, 2) and 0.0 < sampler.accept_rate_ <= 1.0
    with pytest.raises(ValueError, match="predecessors"):
        Predecessors("exact")


# ---------------------------------------------------------------- input checks
def test_bad_inputs_raise() -> None:
    rng = np.random.default_rng(0)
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
