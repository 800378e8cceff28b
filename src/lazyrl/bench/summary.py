"""``lazyrl bench summary``: the hot path's figures in one table, each beside the numpy path
measured in the same run (docs/performance.md).

One row per figure: what the library does now (``compiled``), the plain numpy way of doing
the same work on the same data (``numpy``), their ratio, the target and whether it is met.
The numpy paths are:

* the kr-q real step: :class:`lazyrl.bench.learned.NaiveKR`, the same SARSA step in numpy
  over every instance (its greedy values equal the memory's);
* planning: the same agents with the compiled round switched off
  (:func:`numpy_rounds`), so each round runs ``cheap_action``, ``predict`` and
  ``update_batch`` as separate batched numpy calls over the same compiled index;
* the DPN update: the same transitions through the model's general numpy path, as batches
  of one (:mod:`lazyrl.bench.model`, which also times hand-written normal equations).
* acting through the model (``ps``'s ``act_by="model"``): its rollouts by the loop over
  the model's ``mean_next`` (:func:`looped_rollouts`) instead of the compiled rollout.

The peak RSS of ``lazyrl bench memory`` is measured on a child process. ``lazyrl
reproduce --quick`` is not run here (it takes minutes); docs/performance.md gives its wall
time.
"""

from __future__ import annotations

import contextlib
import functools
import resource
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import gymnasium as gym

from lazyrl.bench import learned, model, planning

TARGETS = {
    "kr-q step, learned 10k": 100.0,
    "model-based step, 10 backups": 1000.0,
    "backups per second": 100_000.0,
    "DPN partial_fit": 50.0,
    "ps-100 real step": 5000.0,
    "dyna-10 on CartPole-v0": 1500.0,
    "bench memory peak RSS": 400.0,
}
"""The targets of the figures (µs, backups per second, or MB for the RSS)."""

SIZES = {"learned": 10_000, "uniform": 1_000_000, "planning": 10_000, "planning_trials": 8,
         "cartpole_trials": 10, "act_trials": 4}
"""The full summary's memory sizes and trial counts."""
QUICK_SIZES = {"learned": 2_000, "uniform": 100_000, "planning": 2_000, "planning_trials": 3,
               "cartpole_trials": 4, "act_trials": 2}
"""``--quick``'s."""


@contextlib.contextmanager
def numpy_rounds() -> Iterator[None]:
    """Planning rounds by the numpy calls instead of the compiled round while inside."""
    from lazyrl.planning import backup

    fused = backup.fusable
    backup.fusable = lambda *args: False
    try:
        yield
    finally:
        backup.fusable = fused


def _fig(x: float | None) -> float | int | None:
    """A figure as printed: whole numbers from 100 up, else three significant digits."""
    if x is None:
        return None
    return round(x) if abs(x) >= 100 else float(f"{x:.3g}")


def _row(figure: str, numpy_value: float | None, compiled: float, unit: str,
         target: float | None, higher_is_better: bool = False) -> dict[str, Any]:
    ratio = None
    if numpy_value:
        ratio = compiled / numpy_value if higher_is_better else numpy_value / compiled
    met = None
    if target is not None:
        met = compiled >= target if higher_is_better else compiled <= target
    return {"figure": figure, "unit": unit, "numpy": _fig(numpy_value),
            "compiled": _fig(compiled), "x": None if ratio is None else round(ratio, 1),
            "target": _fig(target), "met": met}


def _kr_q_rows(sizes: dict[str, int]) -> list[dict[str, Any]]:
    lr = learned._learned_rows("lazyrl/CartCentering-v0", (sizes["learned"],), naive=True)[0]
    rows = [_row(f"kr-q step, learned CC {lr['n']}", lr["naive_us"], lr["step_us"], "µs",
                 TARGETS["kr-q step, learned 10k"])]
    big = sizes["uniform"]
    uni = learned._uniform_rows((10_000, big), naive=False)
    t10, tbig = uni[0]["step_us"], uni[1]["step_us"]
    rows.append(_row(f"kr-q step, uniform {big // 1000}k", None, tbig, "µs", 2 * t10))
    return rows


def _planning(name: str, trials: int, n: int) -> dict[str, Any]:
    """``lazyrl bench planning``'s measure of ``name``, after a short run that compiles
    the kernels it calls (a cold cache would bill seconds of compilation to the figure)."""
    planning._measure(name, name, {}, 1, 500)
    return planning._measure(name, name, {}, trials, n)


def _planning_rows(sizes: dict[str, int]) -> list[dict[str, Any]]:
    n, trials = sizes["planning"], sizes["planning_trials"]
    rows = []
    for name in ("dyna-10", "ps-10", "ps-100"):
        with numpy_rounds():
            slow = _planning(name, trials, n)
        fast = _planning(name, trials, n)
        target = TARGETS["ps-100 real step" if name == "ps-100"
                         else "model-based step, 10 backups"]
        rows.append(_row(f"{name} step, {n // 1000}k uniform", 1e3 * slow["ms_per_real_step"],
                         1e3 * fast["ms_per_real_step"], "µs", target))
        if name != "ps-100":
            rows.append(_row(f"{name} backups/s", slow["backups_per_s"],
                             fast["backups_per_s"], "1/s", TARGETS["backups per second"],
                             higher_is_better=True))
    return rows


@contextlib.contextmanager
def looped_rollouts() -> Iterator[None]:
    """The model-predictive action choice's rollouts by the loop over ``mean_next``
    instead of the compiled rollout while inside."""
    from lazyrl.model.rollout import mean_rollout
    from lazyrl.planning import shooting

    shooting.mean_rollout = functools.partial(mean_rollout, compiled=False)
    try:
        yield
    finally:
        shooting.mean_rollout = mean_rollout


def _cartpole_step(trials: int, name: str = "dyna-10") -> float:
    """µs per real step of ``name`` learning CartPole-v0 (seed 0), trials 2 on."""
    from lazyrl import make_agent

    env = gym.make("lazyrl/CartPole-v0")
    agent: Any = make_agent(name, env, seed=0)
    agent.learn(env, trials=trials)
    hist = agent.history_[1:]  # the first trial also compiles the kernels
    return 1e6 * sum(r["wall_s"] for r in hist) / sum(r["length"] for r in hist)


def _model_row(quick: bool) -> dict[str, Any]:
    result = model.run(quick=quick)
    fit = {r["impl"]: r["us_per_call"] for r in result["rows"]
           if r["operation"].startswith("partial_fit")
           and r.get("structure", "cart-pole") == "cart-pole"}
    return _row("DPN partial_fit, cart-pole", fit["lazyrl, numpy path"],
                fit["lazyrl DPN"], "µs", TARGETS["DPN partial_fit"])


def _memory_rss(quick: bool) -> float:
    """Peak RSS in MB of ``lazyrl bench memory`` run as a child process."""
    with tempfile.TemporaryDirectory() as tmp:
        cmd = [sys.executable, "-m", "lazyrl", "bench", "memory", "--out",
               str(Path(tmp) / "memory.json"), *(["--quick"] if quick else [])]
        subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    # ru_maxrss is in kB on Linux: the largest child so far, which is this one
    return resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024.0


def run(quick: bool = False) -> dict[str, Any]:
    """Every figure of the summary (quick: smaller memories and fewer trials)."""
    t0 = time.perf_counter()
    sizes = QUICK_SIZES if quick else SIZES
    rows = _kr_q_rows(sizes)
    rows += _planning_rows(sizes)
    trials = sizes["cartpole_trials"]
    with numpy_rounds():
        slow = _cartpole_step(trials)
    rows.append(_row("dyna-10 step, CartPole-v0", slow, _cartpole_step(trials), "µs",
                     TARGETS["dyna-10 on CartPole-v0"]))
    act_trials = sizes["act_trials"]
    with looped_rollouts():
        slow = _cartpole_step(act_trials, "ps")
    rows.append(_row("ps step (act_by=model), CartPole-v0", slow,
                     _cartpole_step(act_trials, "ps"), "µs", None))
    rows.append(_model_row(quick))
    rss = _memory_rss(quick)
    rows.append(_row(f"bench memory{' --quick' if quick else ''} peak RSS", None, rss, "MB",
                     TARGETS["bench memory peak RSS"]))
    notes = [
        "numpy = the same work by the numpy path in the same run (module docstring); "
        "x = how many times faster the compiled path is",
        "kr-q: replayed real steps on the memory kr-q filled learning CartCentering-v0 "
        "(seed 0); uniform: 3-D psi in the unit box, target <= 2 x the 10k step",
        "planning rows: CC-B with a memory pre-filled uniformly and a fitted model "
        "(lazyrl bench planning); CartPole-v0: dyna-10 learning from scratch, trials 2 on",
        "ps (act_by=model): learning CartPole-v0 from scratch, trials 2 on; numpy = its "
        "rollouts by the loop over the model's mean_next",
        "not measured here: lazyrl reproduce --quick (docs/performance.md)",
        f"whole summary: {time.perf_counter() - t0:.0f} s",
    ]
    return {"name": "summary", "rows": rows, "notes": notes}


__all__ = ["QUICK_SIZES", "SIZES", "TARGETS", "numpy_rounds", "run"]
