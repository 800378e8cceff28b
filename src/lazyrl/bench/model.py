"""Benchmark of the DPN model on the cart-pole and cart-centering structures (paper §3.1;
docs/design.md §8.5).

Measures, in one run, side by side:

* ``partial_fit`` of single transitions — lazyrl's :class:`~lazyrl.model.DPN` (all nodes:
  the compiled one-transition path of :mod:`lazyrl.model.one_step`), the same transitions
  through its general numpy path (batches of one), and, on cart-pole, a plain numpy
  baseline that accumulates the normal equations ``A += φφᵀ, b += φy`` of the five
  Gaussian nodes and solves each with ``numpy.linalg.solve`` (no Bernoulli node, no
  validation);
* batched ``mean_next`` predictions at batch sizes 1, 10 (a planning round), 100 and
  10,000 — lazyrl against hand-written numpy features and one matrix product per node;
  and lazyrl's at 10 rows on cart-centering.

The targets: at most 50 µs per cart-pole ``partial_fit`` of one transition, and at least
100k batched predictions per second.
"""

from __future__ import annotations

import time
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
TARGET_FIT_US = 50.0
"""Issue targets: batched predictions per second, µs per one-transition update."""
BLOCK = 50
"""Updates per timed block: a block is the unit of "best of", as in :func:`timeit`."""
LABELS = {"lazyrl/CartPole-v0": "cart-pole", "lazyrl/CartCentering-v0": "cart-centering"}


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


def _cart_centering_transitions(n: int, rng: np.random.Generator) -> tuple[Any, ...]:
    """Random CC transitions: Euler steps of the double integrator (docs/domains.md §2.7)."""
    state = rng.uniform(-1.0, 1.0, (n, 2))
    accel = rng.uniform(-1.0, 1.0, (n, 1))
    nxt = state + 0.05 * np.column_stack([state[:, 1], accel[:, 0]])
    term = np.abs(nxt[:, 0]) > 0.9
    return state, accel, -0.05 * (state[:, 0] ** 2 + accel[:, 0] ** 2) - term, nxt, term


def _fit_rows(structure_name: str, data: tuple[Any, ...], repeat: int,
              baseline: Callable[[], Any] | None) -> list[dict[str, Any]]:
    """``partial_fit`` of one transition at a time: the compiled path (``obs (obs_dim,)``),
    the general numpy path (the same transition as a batch of one, ``obs (1, obs_dim)``:
    the feature program in numpy, as every update ran before the compiled path), and the
    hand-written baseline if any; microseconds per transition, best of ``repeat`` runs,
    the model built outside the clock."""
    structure = structure_for(structure_name)
    n = data[0].shape[0]
    single = [tuple(arr[k] for arr in data) for k in range(n)]
    batch = [tuple(arr[k : k + 1] for arr in data) for k in range(n)]

    def fit(steps: list[tuple[Any, ...]]) -> Callable[[], Any]:
        def run_once() -> float:
            """Seconds per update: the best block of ``BLOCK`` updates of one stream."""
            model, best = DPN(structure), np.inf
            for k in range(0, len(steps), BLOCK):
                start = time.perf_counter()
                for step in steps[k : k + BLOCK]:
                    model.partial_fit(*step)
                best = min(best, (time.perf_counter() - start) / len(steps[k : k + BLOCK]))
            return float(best)
        return run_once

    impls: list[tuple[str, Callable[[], Any]]] = [("lazyrl DPN", fit(single)),
                                                  ("lazyrl, numpy path", fit(batch))]
    if baseline is not None:
        impls.append(("numpy normal equations", baseline))
    rows = []
    for impl, fn in impls:
        best = min(fn() for _ in range(repeat))
        rows.append({"operation": "partial_fit", "structure": LABELS[structure_name],
                     "impl": impl, "batch": 1, "per_s": 1.0 / best, "us_per_call": 1e6 * best})
    return rows


def run(quick: bool = False) -> dict[str, Any]:
    """Run the model benchmark; ``quick`` shortens every measurement.

    Returns
    -------
    dict
        ``{"name": "model", "rows": [...], "notes": [...]}``; each row has
        ``operation``, ``structure``, ``impl``, ``batch``, ``per_s`` (transitions or
        predictions per second, best of the repeats) and ``us_per_call``. The cart-pole
        ``partial_fit`` rows come last (``lazyrl bench summary`` reads them by ``impl``).
    """
    rng = np.random.default_rng(0)
    n_fit = 200 if quick else 2000
    repeat = 3 if quick else 5
    structure = structure_for("lazyrl/CartPole-v0")
    ratio = cp.MASSPOLE / (cp.MASSCART + cp.MASSPOLE)
    data = _transitions(n_fit, rng)
    cc_data = _cart_centering_transitions(n_fit, rng)

    def fit_baseline() -> float:
        base, best = _BaselineUpdate(ratio), np.inf
        for k0 in range(0, n_fit, BLOCK):
            start = time.perf_counter()
            for k in range(k0, min(k0 + BLOCK, n_fit)):
                base.update(*(arr[k] for arr in data))
            best = min(best, (time.perf_counter() - start) / (min(k0 + BLOCK, n_fit) - k0))
        return float(best)

    rows = _fit_rows("lazyrl/CartCentering-v0", cc_data, repeat, None)
    rows += _fit_rows("lazyrl/CartPole-v0", data, repeat, fit_baseline)
    fit_us = rows[-3]["us_per_call"]

    model = DPN(structure)
    model.partial_fit(*data)
    coef = model.coef_
    fast_target_met = True
    for batch in (1, 10, 100, 10_000):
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
            rows.append({"operation": "mean_next", "structure": "cart-pole", "impl": impl,
                         "batch": batch, "per_s": per_s, "us_per_call": 1e6 * t.best,
                         "max_abs_diff": agree})
            if impl == "lazyrl DPN" and batch >= 100 and per_s < TARGET_PREDICTIONS_PER_S:
                fast_target_met = False
    cc_model = DPN(structure_for("lazyrl/CartCentering-v0"))
    cc_model.partial_fit(*cc_data)
    t = timeit(partial(cc_model.mean_next, cc_data[0][:10], cc_data[1][:10]), repeat=repeat,
               number=200 if quick else 2000)
    rows.append({"operation": "mean_next", "structure": "cart-centering", "impl": "lazyrl DPN",
                 "batch": 10, "per_s": 10 / t.best, "us_per_call": 1e6 * t.best})

    notes = [
        f"{n_fit} random transitions per structure; cart-pole (docs/domains.md §3.4): 6 nodes,",
        "  31 coefficients, theta within ±1 rad; cart-centering (docs/domains.md §2.7): 4 nodes",
        f"partial_fit: best block of {BLOCK} updates; 'lazyrl DPN' is the compiled path, "
        "'lazyrl,",
        "  numpy path' the same transitions as batches of one (the feature program in numpy)",
        "the numpy update baseline fits only the 5 Gaussian nodes and skips input validation;",
        "  the numpy mean baseline is hand-written for cart-pole",
        f"target ≤ {TARGET_FIT_US:g} µs per cart-pole partial_fit: "
        + (f"met ({fit_us:.1f} µs)" if fit_us <= TARGET_FIT_US else f"MISSED ({fit_us:.1f} µs)"),
        f"target ≥ {TARGET_PREDICTIONS_PER_S:,} batched predictions/s (batch ≥ 100): "
        + ("met" if fast_target_met else "MISSED"),
    ]
    return {"name": "model", "rows": rows, "notes": notes}


__all__ = ["run"]
