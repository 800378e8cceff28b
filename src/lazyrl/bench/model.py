"""Benchmark of the DPN model on the cart-pole structure (paper §3.1; docs/design.md §8.5).

Measures, in one run, side by side:

* ``partial_fit`` of single transitions per second — lazyrl's :class:`~lazyrl.model.DPN`
  (all nodes: the batched QR update of the Gaussian nodes and the online Laplace update of
  ``terminated``) against a plain numpy baseline that accumulates the normal equations
  ``A += φφᵀ, b += φy`` of the five Gaussian nodes and solves each with
  ``numpy.linalg.solve`` (no Bernoulli node, no validation);
* batched ``mean_next`` predictions per second at batch sizes 1, 100 and 10,000 — lazyrl
  against hand-written numpy features and one matrix product per node.

The target: at least 100k batched predictions per second.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import partial
from typing import Any

import numpy as np
from scipy.special import expit

from lazyrl.bench._common import timeit
from lazyrl.envs import cart_pole as cp
from lazyrl.envs import structure_for
from lazyrl.model import DPN
from lazyrl.types import FloatArray

TARGET_PREDICTIONS_PER_S = 100_000


def _transitions(n: int, rng: np.random.Generator) -> tuple[Any, ...]:
    high = np.array([2.4, 3.0, 1.0, 3.5])
    state = rng.uniform(-high, high, (n, 4))
    force = rng.uniform(-10.0, 10.0, (n, 1))
    nxt = cp.transition(state, force)
    reward = cp.reward(state, force, nxt)
    return state, force, reward, nxt, cp.terminal(nxt)


def _baseline_features(state: FloatArray, force: FloatArray, ratio: float) -> dict[str, FloatArray]:
    """The cart-pole structure's feature rows ``(p, n)``, written out by hand in numpy."""
    x, xd, th, thd = state.T
    f = force[:, 0]
    c, s = np.cos(th), np.sin(th)
    d = 4.0 / 3.0 - ratio * c * c
    thd2 = thd * thd
    one = np.ones_like(x)
    return {
        "next_x": np.stack([one, x, xd]),
        "next_x_dot": np.stack([one, xd, f, thd2 * s, s * c / d, f * c * c / d,
                                thd2 * s * c * c / d]),
        "next_theta": np.stack([one, th, thd]),
        "next_theta_dot": np.stack([one, thd, s / d, f * c / d, thd2 * s * c / d]),
        "reward_state": np.stack([x * x, xd * xd, th * th, thd2, f * f]),
    }


def _baseline_mean(state: FloatArray, force: FloatArray, coef: dict[str, FloatArray],
                   ratio: float) -> tuple[FloatArray, FloatArray, FloatArray]:
    phi = _baseline_features(state, force, ratio)
    nx = coef["next_x"] @ phi["next_x"]
    nxd = coef["next_x_dot"] @ phi["next_x_dot"]
    nth = coef["next_theta"] @ phi["next_theta"]
    nthd = coef["next_theta_dot"] @ phi["next_theta_dot"]
    ct = coef["terminated"]
    p = expit(ct[0] + ct[1] * nx * nx + ct[2] * nth * nth)
    cr = coef["reward"]
    r = cr[0] + cr[1] * p + cr[2:] @ phi["reward_state"]
    return np.stack([nx, nxd, nth, nthd], axis=1), r, p


class _BaselineUpdate:
    """Normal equations per Gaussian node, one ``numpy.linalg.solve`` each."""

    def __init__(self, ratio: float, ridge: float = 1e-6) -> None:
        self.ratio, self.ridge = ratio, ridge
        sizes = {"next_x": 3, "next_x_dot": 7, "next_theta": 3, "next_theta_dot": 5, "reward": 7}
        self.a: dict[str, FloatArray] = {k: ridge * np.eye(p) for k, p in sizes.items()}
        self.b: dict[str, FloatArray] = {k: np.zeros(p) for k, p in sizes.items()}
        self.coef: dict[str, FloatArray] = {k: np.zeros(p) for k, p in sizes.items()}

    def update(self, state: FloatArray, force: FloatArray, reward: float, nxt: FloatArray,
               term: bool) -> None:
        phi = _baseline_features(state[None, :], force[None, :], self.ratio)
        rows = {k: v[:, 0] for k, v in phi.items() if k != "reward_state"}
        rows["reward"] = np.concatenate([[1.0, float(term)], phi["reward_state"][:, 0]])
        targets = {"next_x": nxt[0], "next_x_dot": nxt[1], "next_theta": nxt[2],
                   "next_theta_dot": nxt[3], "reward": reward}
        for k, row in rows.items():
            self.a[k] += np.outer(row, row)
            self.b[k] += row * targets[k]
            self.coef[k] = np.asarray(np.linalg.solve(self.a[k], self.b[k]), dtype=np.float64)


def run(quick: bool = False) -> dict[str, Any]:
    """Run the model benchmark; ``quick`` shortens every measurement.

    Returns
    -------
    dict
        ``{"name": "model", "rows": [...], "notes": [...]}``; each row has
        ``operation``, ``impl``, ``batch``, ``per_s`` (transitions or predictions per
        second, best of the repeats) and ``us_per_call``.
    """
    rng = np.random.default_rng(0)
    n_fit = 200 if quick else 2000
    repeat = 3 if quick else 5
    structure = structure_for("lazyrl/CartPole-v0")
    ratio = cp.MASSPOLE / (cp.MASSCART + cp.MASSPOLE)
    data = _transitions(n_fit, rng)
    rows: list[dict[str, Any]] = []

    def fit_lazyrl() -> None:
        model = DPN(structure)
        for k in range(n_fit):
            model.partial_fit(*(arr[k] for arr in data))

    def fit_baseline() -> None:
        base = _BaselineUpdate(ratio)
        for k in range(n_fit):
            base.update(*(arr[k] for arr in data))

    for impl, fn in (("lazyrl DPN", fit_lazyrl), ("numpy normal equations", fit_baseline)):
        t = timeit(fn, repeat=repeat)
        rows.append({"operation": "partial_fit (one transition)", "impl": impl, "batch": 1,
                     "per_s": n_fit / t.best, "us_per_call": 1e6 * t.best / n_fit})

    model = DPN(structure)
    model.partial_fit(*data)
    coef = model.coef_
    fast_target_met = True
    for batch in (1, 100, 10_000):
        state, force, *_ = _transitions(batch, rng)
        number = max(1, (200 if quick else 2000) // max(1, batch // 10))
        ours = model.mean_next(state, force)
        theirs = _baseline_mean(state, force, coef, ratio)
        agree = float(np.max(np.abs(ours.next_obs - theirs[0])))
        calls: tuple[tuple[str, Callable[[], Any]], ...] = (
            ("lazyrl DPN", partial(model.mean_next, state, force)),
            ("numpy baseline", partial(_baseline_mean, state, force, coef, ratio)),
        )
        for impl, call in calls:
            t = timeit(call, repeat=repeat, number=number)
            per_s = batch / t.best
            rows.append({"operation": "mean_next", "impl": impl, "batch": batch,
                         "per_s": per_s, "us_per_call": 1e6 * t.best,
                         "max_abs_diff": agree})
            if impl == "lazyrl DPN" and batch > 1 and per_s < TARGET_PREDICTIONS_PER_S:
                fast_target_met = False

    notes = [
        "cart-pole structure (docs/domains.md §3.4): 6 nodes, 31 coefficients; "
        f"{n_fit} random transitions, theta within ±1 rad",
        "the numpy update baseline fits only the 5 Gaussian nodes (no Bernoulli node) and "
        "skips input validation; the numpy mean baseline is hand-written for this structure",
        f"target ≥ {TARGET_PREDICTIONS_PER_S:,} batched predictions/s (batch ≥ 100): "
        + ("met" if fast_target_met else "MISSED"),
    ]
    return {"name": "model", "rows": rows, "notes": notes}


__all__ = ["run"]
