"""The compiled LWR coefficients against the numpy smoother (paper §2; docs/design.md §3.5)."""

from __future__ import annotations

import numpy as np
import pytest

from lazyrl.memory import InstanceQ
from lazyrl.memory.lwr_kernels import KERNEL_CODES, kernel_weight, lwr_coefficients_into
from lazyrl.memory.smoothers import kernel_weights, lwr_coefficients


def _both(z: np.ndarray, pts: np.ndarray, kernel: str, tau: float, ridge: float
          ) -> tuple[np.ndarray, np.ndarray]:
    d2 = ((pts - z) ** 2).sum(axis=1)
    ids = np.arange(pts.shape[0], dtype=np.int64)
    g = np.empty(pts.shape[0])
    lwr_coefficients_into(pts, ids, d2, pts.shape[0], z, KERNEL_CODES[kernel], tau, ridge, g)
    w = kernel_weights(d2[None, :], kernel, tau)
    ref = lwr_coefficients(z[None, :], pts[None, :, :], w, ridge=ridge, tau=tau)[0]
    return g, ref


@pytest.mark.parametrize("kernel", sorted(KERNEL_CODES))
def test_the_kernels_weigh_as_the_numpy_kernels(kernel: str) -> None:
    d2 = np.array([0.0, 1e-4, 0.003, 0.01, 0.0099, 0.04, 0.2, np.inf])
    ours = [kernel_weight(x, KERNEL_CODES[kernel], 0.1) for x in d2]
    # to the last bit or two: numba's exp is the C library's, numpy's its own vectorised one
    np.testing.assert_allclose(ours, kernel_weights(d2[None, :], kernel, 0.1)[0], rtol=1e-15,
                               atol=0)


@pytest.mark.parametrize("kernel", sorted(KERNEL_CODES))
@pytest.mark.parametrize("dim", [2, 3, 5])
@pytest.mark.parametrize("ridge", [1e-3, 0.0])
def test_coefficients_equal_the_numpy_smoother(kernel: str, dim: int, ridge: float) -> None:
    rng = np.random.default_rng(dim)
    worst = 0.0
    for _ in range(40):
        n = int(rng.integers(1, 25))  # fewer than dim + 1 rows fall back to KR
        z = rng.random(dim)
        tau = 0.3
        pts = z + rng.normal(scale=0.15, size=(n, dim))
        g, ref = _both(z, pts, kernel, tau, ridge)
        worst = max(worst, float(np.max(np.abs(g - ref))))
        # the local fit reproduces a linear function of z wherever it is determined
        if ridge == 0 and np.count_nonzero(kernel_weights(((pts - z) ** 2).sum(axis=1)[None],
                                                          kernel, tau)) > dim + 2:
            slope = rng.normal(size=dim)
            assert abs(g @ (pts @ slope) - z @ slope) < 1e-9 * max(1.0, np.abs(pts @ slope).max())
    assert worst <= 1e-12


def test_a_singular_system_falls_back_to_kernel_regression() -> None:
    z = np.array([0.5, 0.5])
    pts = np.array([[0.5, 0.6]] * 4)  # every neighbour at one point: the slopes are free
    g, ref = _both(z, pts, "gaussian", 0.1, 0.0)
    np.testing.assert_allclose(g, ref, rtol=0, atol=1e-12)
    np.testing.assert_allclose(g, np.full(4, 0.25), rtol=0, atol=1e-15)


def _lwr_memory(seed: int, n: int, kernel: str) -> InstanceQ:
    rng = np.random.default_rng(seed)
    mem = InstanceQ([-1.0, -1.0], [1.0, 1.0], [-2.0], [2.0], smoother="lwr", kernel=kernel,
                    rng=seed)
    centre = rng.uniform(-1.0, 1.0, (1, 2))
    obs = np.clip(np.vstack([centre + 0.1 * rng.standard_normal((n // 2, 2)),
                             rng.uniform(-1.0, 1.0, (n - n // 2, 2))]), -1.0, 1.0)
    act = rng.uniform(-2.0, 2.0, (n, 1))
    q = np.sin(3 * obs[:, 0]) - obs[:, 1] ** 2 + 0.3 * act[:, 0] - 0.2 * act[:, 0] ** 2
    mem.add_instances(np.hstack([obs, act]), q)
    return mem


def _numpy_path(mem: InstanceQ) -> InstanceQ:
    """The same memory answering by the numpy smoother and search (the oracle)."""
    mem.smoothing.lwr = None
    mem.smoothing.compiled_search = None
    return mem


@pytest.mark.parametrize("kernel", ["gaussian", "exponential"])
def test_lwr_search_and_updates_equal_the_numpy_path(kernel: str) -> None:
    for seed in range(2):
        fast = _lwr_memory(seed, 1500, kernel)
        slow = _numpy_path(_lwr_memory(seed, 1500, kernel))
        rng = np.random.default_rng(seed + 10)
        for _ in range(20):
            s = rng.uniform(-1.0, 1.0, 2)
            (a_f, v_f), (a_s, v_s) = fast.greedy_action(s), slow.greedy_action(s)
            assert abs(v_f - v_s) <= 1e-12 and abs(a_f[0] - a_s[0]) <= 1e-12
            target = float(rng.normal())
            r_f, r_s = fast.update(s, a_f, target), slow.update(s, a_s, target)
            assert r_f.inserted == r_s.inserted
        np.testing.assert_allclose(fast.values_, slow.values_, rtol=0, atol=1e-12)
