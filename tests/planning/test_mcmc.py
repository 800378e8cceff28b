"""The generic Metropolis–Hastings sampler against closed-form posteriors (paper §4).

Kolmogorov–Smirnov tests against the analytic Gaussian posterior of the linear-Gaussian toy
(:mod:`planning_toy`), with power checks (a shifted posterior and the prior are rejected); the
burn-in adaptation toward the 0.2–0.5 band; the mechanics (all chains as one array, a frozen
kernel after burn-in, chain-major output, NaN as zero density, the acceptance rule). The
predecessor target on the same toy is tested in ``test_predecessors.py``.
"""

from __future__ import annotations

import numpy as np
import pytest
from planning_toy import LEVEL, M0, SD0, check_moments, gaussian_posterior
from scipy import stats

from lazyrl.planning.mcmc import AcceptanceStats, adapt_log_scale, metropolis_hastings, mh_step

MU, COV = gaussian_posterior(0.7)
PREC = np.linalg.inv(COV)


def gaussian_log_target(psi: np.ndarray) -> np.ndarray:
    """The toy's Gaussian posterior (action prior N(0, 0.7²)), up to a constant."""
    z = psi - MU
    return -0.5 * np.einsum("ij,jk,ik->i", z, PREC, z)


# ---------------------------------------------------------------- closed-form posteriors
def test_generic_sampler_matches_gaussian_posterior() -> None:
    """Gaussian action prior: the posterior is Gaussian; 1000 independent chains, one draw each."""
    mu, cov, log_target = MU, COV, gaussian_log_target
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


# ---------------------------------------------------------------- adaptation
@pytest.mark.parametrize("factor", [0.01, 100.0])
def test_adaptation_brings_acceptance_into_band(factor: float) -> None:
    """From a step 100× too small or too large, burn-in brings the acceptance into 0.2–0.5."""
    step = factor * np.sqrt(np.diag(COV))
    rng = np.random.default_rng(2)
    init = MU + rng.normal(0.0, 0.1, (200, 3))
    fixed = metropolis_hastings(gaussian_log_target, init, step, rng, adapt=False)
    tuned = metropolis_hastings(gaussian_log_target, init, step, rng)
    assert fixed.accept_rate > 0.9 if factor < 1 else fixed.accept_rate < 0.05
    assert 0.2 <= tuned.accept_rate <= 0.5
    np.testing.assert_allclose(tuned.step, tuned.scale * step)
    assert (tuned.scale > 10) if factor < 1 else (tuned.scale < 0.1)


def test_adapt_log_scale_moves_toward_the_middle_of_the_band() -> None:
    assert adapt_log_scale(0.0, 0.35, 0) == 0.0  # the middle: no move
    up, down = adapt_log_scale(0.0, 1.0, 0), adapt_log_scale(0.0, 0.0, 0)
    assert up == pytest.approx(3.0) and down == pytest.approx(-3.0)  # normalised: ±rate
    assert adapt_log_scale(0.0, 1.0, 8) == pytest.approx(3.0 / 9)  # the gain decays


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

    def counted(psi: np.ndarray) -> np.ndarray:
        calls.append(len(psi))
        return gaussian_log_target(psi)

    rng = np.random.default_rng(0)
    res = metropolis_hastings(counted, np.tile(MU, (7, 1)), 0.3, rng, n_burn=20, n_keep=5,
                              thin=5)
    assert calls == [7] * (1 + 20 + 25)
    assert res.samples.shape == (35, 3) and res.log_prob.shape == (35,)


def test_samples_are_chain_major() -> None:
    init = np.array([[0.0], [100.0], [200.0]])
    res = metropolis_hastings(lambda x: np.zeros(len(x)), init, 1e-3, np.random.default_rng(0),
                              n_burn=0, n_keep=4, thin=1)
    np.testing.assert_allclose(res.samples[:, 0], np.repeat([0.0, 100.0, 200.0], 4), atol=0.1)
    assert np.isnan(res.burn_accept_rate) and res.scale == 1.0


def test_nan_density_counts_as_zero() -> None:
    def lt(x: np.ndarray) -> np.ndarray:
        return np.where(x[:, 0] > 0.5, np.nan, -0.5 * x[:, 0] ** 2)

    res = metropolis_hastings(lt, np.zeros((100, 1)), 1.0, np.random.default_rng(0))
    assert res.samples.max() <= 0.5 and res.samples.min() < -0.5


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


def test_acceptance_stats_average_the_runs() -> None:
    stats_ = AcceptanceStats()
    assert stats_.n_calls_ == 0 and np.isnan(stats_.accept_rate_)
    stats_._record(0.2)
    stats_._record(0.4)
    assert stats_.n_calls_ == 2 and stats_.accept_rate_ == pytest.approx(0.3)
    stats_.reset_stats()
    assert stats_.n_calls_ == 0 and np.isnan(stats_.accept_rate_)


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
