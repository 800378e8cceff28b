"""The compiled round of backups against the numpy path it replaces (paper §3–§4).

``model_backup`` takes one compiled call for the Gaussian kernel's KR
(:mod:`lazyrl.memory.backup_kernels`); with the fused path switched off it runs the numpy
calls (``cheap_action``, ``predict``, ``update_batch``), which stay as the oracle. Both start
from the same memory, and everything they return and every stored value must agree to 1e-12.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from lazyrl.memory import InstanceQ
from lazyrl.planning import backup as backup_mod
from lazyrl.planning.backup import model_backup


class _LinearModel:
    """A fixed linear mean model of a 2-D state and a 1-D action."""

    def mean_next(self, obs: Any, action: Any) -> tuple[Any, Any, Any]:
        s, a = np.atleast_2d(obs), np.atleast_2d(action)
        nxt = np.clip(s + 0.1 * np.hstack([s[:, 1:], a]), -2.0, 2.0)
        r = -(s**2).sum(axis=1) - 0.1 * a[:, 0] ** 2
        p = 1.0 / (1.0 + np.exp(-(np.abs(s[:, 0]) - 1.8) * 20.0))
        return nxt, r, p


def _memory(seed: int, n: int, batch_update: str) -> InstanceQ:
    mem = InstanceQ([-2.0, -2.0], [2.0, 2.0], [-1.0], [1.0], batch_update=batch_update,
                    rng=seed)
    rng = np.random.default_rng(seed)
    # clustered, like a memory an agent filled, plus a uniform background
    centre = rng.uniform(-1.0, 1.0, (1, 2))
    obs = np.vstack([centre + 0.1 * rng.standard_normal((n // 2, 2)),
                     rng.uniform(-2.0, 2.0, (n - n // 2, 2))])
    act = rng.uniform(-1.0, 1.0, (n, 1))
    mem.add_instances(np.hstack([obs, act]), -(obs**2).sum(axis=1) + 0.3 * act[:, 0])
    return mem


def _round(mem: InstanceQ, fused: bool, monkeypatch: pytest.MonkeyPatch, seed: int,
           **kw: Any) -> Any:
    with monkeypatch.context() as m:
        if not fused:
            m.setattr(backup_mod, "fusable", lambda *a: False)
        rng = np.random.default_rng(seed + 100)
        obs = rng.uniform(-2.0, 2.0, (12, 2))
        act = rng.uniform(-1.0, 1.0, (12, 1))
        return model_backup(mem, _LinearModel(), obs, act, 0.95, **kw)


@pytest.mark.parametrize("batch_update", ["sum", "mean", "averager"])
@pytest.mark.parametrize("next_action", ["cheap", "best-of"])
@pytest.mark.parametrize("n", [0, 5, 400, 4000])
def test_the_compiled_round_equals_the_numpy_round(monkeypatch: pytest.MonkeyPatch,
                                                   batch_update: str, next_action: str,
                                                   n: int) -> None:
    for seed in range(3):
        mems = [_memory(seed, n, batch_update) for _ in range(2)]
        res = [_round(mem, fused, monkeypatch, seed, next_action=next_action, alpha=0.3)
               for mem, fused in zip(mems, (True, False), strict=True)]
        fast, slow = res
        np.testing.assert_allclose(fast.targets, slow.targets, rtol=0, atol=1e-12)
        np.testing.assert_allclose(fast.td_errors, slow.td_errors, rtol=0, atol=1e-12)
        np.testing.assert_array_equal(fast.indices, slow.indices)
        np.testing.assert_allclose(fast.delta_q, slow.delta_q, rtol=0, atol=1e-12)
        assert fast.n_inserted == slow.n_inserted
        np.testing.assert_allclose(mems[0].values_, mems[1].values_, rtol=0, atol=1e-12)
        np.testing.assert_array_equal(mems[0].points_, mems[1].points_)


@pytest.mark.parametrize("given", ["next_acts", "q_next", "neighbours"])
def test_given_actions_values_and_neighbours_are_used_as_the_numpy_path_uses_them(
        monkeypatch: pytest.MonkeyPatch, given: str) -> None:
    mems = [_memory(4, 300, "sum") for _ in range(2)]
    rng = np.random.default_rng(9)
    obs = rng.uniform(-2.0, 2.0, (12, 2))
    act = rng.uniform(-1.0, 1.0, (12, 1))
    extra: dict[str, Any] = {}
    if given == "next_acts":
        extra["next_acts"] = rng.uniform(-1.0, 1.0, (12, 1))
    elif given == "q_next":
        extra["q_next"] = rng.normal(size=12)
    else:
        extra["neighbours"] = mems[0].smooth_dense(obs, act)
    out = []
    for mem, fused in zip(mems, (True, False), strict=True):
        with monkeypatch.context() as m:
            if not fused:
                m.setattr(backup_mod, "fusable", lambda *a: False)
            out.append(model_backup(mem, _LinearModel(), obs, act, 0.9, insert="never",
                                    **extra))
    np.testing.assert_allclose(out[0].targets, out[1].targets, rtol=0, atol=1e-12)
    np.testing.assert_allclose(out[0].delta_q, out[1].delta_q, rtol=0, atol=1e-12)
    np.testing.assert_allclose(mems[0].values_, mems[1].values_, rtol=0, atol=1e-12)


def test_a_non_finite_model_outcome_is_refused_and_changes_nothing() -> None:
    mem = _memory(1, 200, "sum")
    before = mem.values_.copy()

    class _Broken(_LinearModel):
        def mean_next(self, obs: Any, action: Any) -> tuple[Any, Any, Any]:
            nxt, r, p = super().mean_next(obs, action)
            r[3] = np.nan
            return nxt, r, p

    with pytest.raises(ValueError, match="finite"):
        model_backup(mem, _Broken(), np.zeros((5, 2)), np.zeros((5, 1)), 0.9)
    np.testing.assert_array_equal(mem.values_, before)


def test_the_fused_path_is_taken_for_the_gaussian_kernel_only() -> None:
    assert backup_mod.fusable(_memory(0, 10, "sum"), "cheap", None, None)
    assert not backup_mod.fusable(_memory(0, 10, "sum"), "greedy", None, None)
    lwr = InstanceQ([-2.0, -2.0], [2.0, 2.0], [-1.0], [1.0], smoother="lwr")
    assert not backup_mod.fusable(lwr, "cheap", None, None)
