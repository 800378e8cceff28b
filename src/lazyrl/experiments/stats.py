"""Statistics over seeds: means with 95 % intervals, and the ``summary.json`` blocks.

Every figure of a run is a mean over seeds with a 95 % interval of the mean
(docs/design.md §7.3, docs/domains.md §7.3): :func:`mean_ci`, the t-interval of one value
per seed (for differences and other unbounded figures); :func:`bootstrap_ci`, the
percentile bootstrap interval, which stays within the values' range (for failure rates,
and the plots' bands of returns and scores through :func:`band` of a seeds × trials array,
:func:`matrix`); and the ``summary.json`` of a run (:func:`run_summary`) built of one
:func:`agent_summary` per (env, agent).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike
from scipy import stats

from lazyrl.experiments.config import ExperimentConfig
from lazyrl.types import FloatArray


def mean_ci(values: ArrayLike, level: float = 0.95) -> dict[str, Any]:
    """Mean, sample standard deviation and the t-interval of the mean over seeds.

    Returns
    -------
    dict
        ``{"mean", "std", "ci95": [low, high], "n"}``; ``std`` and ``ci95`` are ``None``
        with fewer than two values, everything ``None`` with none (NaNs are dropped).
    """
    x = np.asarray(values, dtype=np.float64).ravel()
    x = x[np.isfinite(x)]
    n = int(x.size)
    if n == 0:
        return {"mean": None, "std": None, "ci95": None, "n": 0}
    mean = float(x.mean())
    if n < 2:
        return {"mean": mean, "std": None, "ci95": None, "n": 1}
    std = float(x.std(ddof=1))
    half = float(stats.t.ppf(0.5 + level / 2, n - 1)) * std / math.sqrt(n)
    return {"mean": mean, "std": std, "ci95": [mean - half, mean + half], "n": n}


BOOTSTRAP_RESAMPLES = 2000
"""Resamples of the seeds behind :func:`bootstrap_ci` (a fixed stream: the same data give
the same interval)."""
BAND_LABEL = "band: 95 % bootstrap CI of the mean over seeds"
"""What the plots' bands are, as their captions say."""


def bootstrap_ci(values: ArrayLike, level: float = 0.95) -> dict[str, Any]:
    """Mean over seeds with the percentile bootstrap interval of the mean.

    The seeds are resampled with replacement :data:`BOOTSTRAP_RESAMPLES` times (a fixed
    random stream, so the interval is a function of the values). Each resample's mean is a
    mean of observed values, so the interval never leaves the range the values can take: a
    failure rate's stays in [0, 1], a return that is never positive keeps a band below 0 —
    which a t-interval over 2–3 seeds does not (``0.33 [−3.9, 4.6]`` for a rate). With two
    seeds it is the two values' range: few seeds say little, and the interval shows it.

    Returns
    -------
    dict
        As :func:`mean_ci`: ``{"mean", "std", "ci95": [low, high], "n"}``.
    """
    x = np.asarray(values, dtype=np.float64).ravel()
    x = x[np.isfinite(x)]
    out = mean_ci(x, level)
    if x.size < 2:
        return out
    rng = np.random.default_rng(0)
    means = x[rng.integers(0, x.size, size=(BOOTSTRAP_RESAMPLES, x.size))].mean(axis=1)
    lo, hi = np.quantile(means, [0.5 - level / 2, 0.5 + level / 2])
    out["ci95"] = [float(lo), float(hi)]
    return out


def band(matrix: ArrayLike, level: float = 0.95) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Per-column mean and :func:`bootstrap_ci` interval over rows (seeds), ignoring NaNs.

    Parameters
    ----------
    matrix : array_like, shape (n_seeds, n_trials)

    Returns
    -------
    mean, low, high : ndarray, shape (n_trials,)
        ``low == high == mean`` where fewer than two seeds have a value; NaN where none.
        ``low`` and ``high`` lie within the column's values.
    """
    m = np.asarray(matrix, dtype=np.float64)
    if m.ndim != 2:
        raise ValueError(f"matrix must be 2-D (n_seeds, n_trials), got shape {m.shape}")
    out = np.full((3, m.shape[1]), np.nan)
    for j in range(m.shape[1]):
        s = bootstrap_ci(m[:, j], level)
        if s["mean"] is not None:
            lo, hi = s["ci95"] if s["ci95"] is not None else (s["mean"], s["mean"])
            out[:, j] = (s["mean"], lo, hi)
    return out[0], out[1], out[2]


def agent_summary(
    rows: Sequence[Mapping[str, Any]], last_trials: int, events: Sequence[str] = ()
) -> dict[str, Any]:
    """The ``summary.json`` block of one (env, agent): statistics over its seeds.

    Parameters
    ----------
    rows : the ``trials.csv`` rows of one env and one agent (all seeds)
    last_trials : int
        ``return_last`` is over each seed's mean return of its last this many trials.
    events : the env's domain event names (their totals are reported)

    Returns
    -------
    dict
        ``seeds``, ``trials`` (per seed), ``return_all`` and ``return_last`` (each
        :func:`mean_ci` over seeds of the per-seed mean), ``failures`` (total),
        ``events`` (totals), ``learn_wall_s`` (sum of trial wall times) and, when
        evaluation ran, ``eval_return_final`` and ``eval_score_final`` (over seeds of
        each seed's last evaluation).
    """
    by_seed: dict[int, list[Mapping[str, Any]]] = {}
    for r in rows:
        by_seed.setdefault(int(r["seed"]), []).append(r)
    seeds = sorted(by_seed)
    last_trials = min(last_trials, max((len(v) for v in by_seed.values()), default=1))
    per_all, per_last, final_ret, final_score = [], [], [], []
    for s in seeds:
        trial_rows = sorted(by_seed[s], key=lambda r: int(r["trial"]))
        ret = [float(r["return"]) for r in trial_rows]
        per_all.append(float(np.mean(ret)))
        per_last.append(float(np.mean(ret[-last_trials:])))
        evals = [r for r in trial_rows if r.get("eval_return") is not None]
        if evals:
            final_ret.append(float(evals[-1]["eval_return"]))
            score = evals[-1].get("eval_score")
            final_score.append(np.nan if score is None else float(score))
    out: dict[str, Any] = {
        "seeds": seeds,
        "trials": {str(s): len(by_seed[s]) for s in seeds},
        "return_all": mean_ci(per_all),
        "return_last": mean_ci(per_last),
        "last_trials": last_trials,
        "failures": int(sum(int(r.get("failure") or 0) for r in rows)),
        "events": {e: int(sum(int(r.get(e) or 0) for r in rows)) for e in events},
        "learn_wall_s": float(sum(float(r.get("wall_s") or 0.0) for r in rows)),
    }
    if final_ret:
        out["eval_return_final"] = mean_ci(final_ret)
        out["eval_score_final"] = mean_ci(final_score)
    return out


def run_summary(
    cfg: ExperimentConfig,
    rows: Sequence[Mapping[str, Any]],
    line_rows: Sequence[Mapping[str, Any]],
    baselines: Mapping[str, Mapping[str, Any]],
    events: Mapping[str, Sequence[str]],
    cell_wall: Mapping[tuple[str, str], float],
    wall_s: float,
) -> dict[str, Any]:
    """The ``summary.json`` of a run (before the analysis hook adds its claims).

    Parameters
    ----------
    cfg : the resolved experiment
    rows : the ``trials.csv`` rows; ``line_rows`` the reference lines' trial rows
    baselines : per env, the evaluation baseline (``r_zero``, ``r_ref``, their episodes)
    events : per env, its domain event names
    cell_wall : per (env, agent label), the wall time of its cells summed over seeds
    wall_s : the run's wall time
    """
    envs: dict[str, Any] = {}
    for e in cfg.envs:
        lab = str(e.label)
        agents = {}
        for a in cfg.agents_for(lab):
            sel = [r for r in rows if r["env"] == lab and r["agent"] == a.label]
            s = agent_summary(sel, cfg.last_trials, events.get(lab, ()))
            agents[a.label] = {"agent": a.agent, **s, "cell_wall_s": cell_wall.get((lab, a.label))}
        lines = {}
        for ref in e.reference_lines:
            _, m = matrix(line_rows, lab, str(ref.label))
            per_trial = band(m)[0] if m.size else np.zeros(0)
            lines[str(ref.label)] = {
                "agent": ref.agent,
                "return_per_trial": per_trial,
                "return_all": mean_ci(np.nanmean(m, axis=1) if m.size else []),
            }
        envs[lab] = {
            "id": e.id,
            "kwargs": e.kwargs,
            "trials": cfg.trials_for(lab),
            "events": list(events.get(lab, ())),
            "eval": dict(baselines[lab]) if baselines.get(lab) else None,
            "agents": agents,
            "reference_lines": lines,
        }
    return {
        "experiment": cfg.name,
        "seeds": list(cfg.seed_list),
        "last_trials": cfg.last_trials,
        "eval_every": cfg.eval_every,
        "wall_s": wall_s,
        "envs": envs,
    }


def matrix(
    rows: Sequence[Mapping[str, Any]], env: str, agent: str, column: str = "return"
) -> tuple[list[int], FloatArray]:
    """One column of one (env, agent) as a seeds × trials array (NaN where missing).

    Returns
    -------
    seeds : list of int
        The seeds, sorted (the array's rows).
    values : ndarray, shape (n_seeds, max_trial)
        ``values[i, t - 1]`` is ``column`` at trial ``t`` of ``seeds[i]``.
    """
    sel = [r for r in rows if r["env"] == env and r["agent"] == agent]
    seeds = sorted({int(r["seed"]) for r in sel})
    n_trials = max((int(r["trial"]) for r in sel), default=0)
    out = np.full((len(seeds), n_trials), np.nan)
    where = {s: i for i, s in enumerate(seeds)}
    for r in sel:
        v = r.get(column)
        if v is not None:
            out[where[int(r["seed"])], int(r["trial"]) - 1] = float(v)
    return seeds, out
