"""Learning curves drawn from a run folder's files alone.

``plot_run`` reads ``config.json``, ``trials.csv`` and ``summary.json`` — never the
runner's objects — so any run folder can be re-plotted later, on another machine. Curves
show the mean reward per trial (the undiscounted return, docs/domains.md §7.1) over seeds
with a 95% band (docs/domains.md §7.3) per agent, and the reference agents as dashed lines
(the paper's "optimal policy" line of Figure 1). Rendering uses matplotlib's Agg canvas
directly (no screen and no global backend change); each PNG is written atomically with the
umask's mode (:func:`lazyrl._files.atomic_write`), so a killed redraw leaves the old plot.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.ticker import MaxNLocator

from lazyrl._files import atomic_write
from lazyrl.experiments.runfiles import RunFiles, load_run
from lazyrl.experiments.stats import BAND_LABEL, band, matrix

EVAL_PLOT = "eval_score.png"
FAILURES_PLOT = "failures.png"


def returns_plot_name(env_label: str) -> str:
    """File name of the reward-per-trial plot of one env."""
    return f"returns_{env_label}.png"


def _save(fig: Figure, path: Path) -> Path:
    """Render ``fig`` to a PNG at ``path``, atomically."""
    return atomic_write(path, lambda fh: fig.savefig(fh, format="png", dpi=100))


def _env_agents(config: dict[str, Any], env_label: str) -> list[str]:
    return [
        a["label"]
        for a in config.get("agents", [])
        if a.get("envs") is None or env_label in a["envs"]
    ]


_STYLES = ("-", "--", "-.", ":")
_MARKERS = ("o", "s", "^", "D", "v", "x")
"""Line styles taken in turn, so that curves lying on each other (two reference
controllers with the same returns) stay distinguishable."""


def _colours(run: RunFiles, envs: Sequence[dict[str, Any]]) -> dict[str, str]:
    """One colour per agent label across a figure's panels, so one legend serves them all."""
    labels = dict.fromkeys(a for e in envs for a in _env_agents(run.config, e["label"]))
    return {a: f"C{i % 10}" for i, a in enumerate(labels)}


def _curve(ax: Axes, values: np.ndarray, label: str, points: bool = False, k: int = 0,
           color: str | None = None) -> None:
    """Mean over seeds with its band, the 95 % bootstrap CI of the mean (``points``:
    sparse points with error bars); the ``k``-th curve of its axes takes the ``k``-th line
    style, and a short run (20 trials or fewer) marks each trial."""
    mean, low, high = band(values)
    trials = np.arange(1, values.shape[1] + 1)
    ok = np.isfinite(mean)
    name = f"{label} (mean of {values.shape[0]} seeds)"
    if points:
        err = np.vstack([mean[ok] - low[ok], high[ok] - mean[ok]])
        ax.errorbar(trials[ok], mean[ok], yerr=err, marker="o", capsize=3, label=name,
                    color=color)
        return
    marker = _MARKERS[k % len(_MARKERS)] if values.shape[1] <= 20 else None
    (line,) = ax.plot(trials[ok], mean[ok], label=name, linestyle=_STYLES[k % len(_STYLES)],
                      marker=marker, markersize=4, color=color)
    if values.shape[0] > 1:
        ax.fill_between(trials[ok], low[ok], high[ok], alpha=0.2, color=line.get_color())


SMALL_MULTIPLES_FROM = 6
"""With this many agents or more on one env, its returns plot is a grid of one panel per
agent (the others drawn thin and gray for context): eight curves with their bands on one
axes clump into an unreadable knot."""


_PANEL_COLORS = tuple(f"C{i}" for i in range(10) if i != 7)
"""The default colour cycle without its gray, which the context lines use."""


def _reference_lines(ax: Axes, run: RunFiles, label: str) -> None:
    lines = run.summary.get("envs", {}).get(label, {}).get("reference_lines", {})
    for ref_label, line in lines.items():
        per_trial = np.array(
            [np.nan if v is None else v for v in line.get("return_per_trial", [])], dtype=float
        )
        if per_trial.size:
            ax.plot(np.arange(1, per_trial.size + 1), per_trial, linestyle="--",
                    color="black", alpha=0.7, label=f"{ref_label} (reference)")


def _plot_env(run: RunFiles, env: dict[str, Any]) -> Path:
    label = env["label"]
    curves = [(agent, values) for agent in _env_agents(run.config, label)
              if (values := matrix(run.rows, label, agent, "return")[1]).size]
    env_id = env.get("id", "")
    title = (f"{run.config.get('name', '')}: {label}"
             + (f" ({env_id})" if env_id != label else "") + f"\n{BAND_LABEL}")
    if len(curves) >= SMALL_MULTIPLES_FROM:
        return _plot_env_panels(run, label, curves, title)
    fig = Figure(figsize=(9.0, 4.2), layout="constrained")
    ax = fig.add_subplot()
    for k, (agent, values) in enumerate(curves):
        _curve(ax, values, agent, k=k)
    _reference_lines(ax, run, label)
    ax.set_xlabel("trial")
    ax.set_ylabel("reward per trial")
    ax.set_title(title, fontsize="medium")
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.grid(alpha=0.3)
    if ax.get_legend_handles_labels()[0]:  # beside the axes, never over the curves
        fig.legend(loc="outside right upper", fontsize="small")
    return _save(fig, run.path / returns_plot_name(label))


def _plot_env_panels(run: RunFiles, label: str, curves: list[tuple[str, np.ndarray]],
                     title: str) -> Path:
    """One panel per agent, on shared axes, the other agents' means thin and gray."""
    ncols = 4 if len(curves) > 6 else 3
    nrows = -(-len(curves) // ncols)
    fig = Figure(figsize=(3.6 * ncols, 2.8 * nrows + 0.8), layout="constrained")
    axes = fig.subplots(nrows, ncols, squeeze=False, sharex=True, sharey=True).ravel()
    for ax in axes[len(curves):]:
        ax.set_visible(False)
    means = {agent: band(values)[0] for agent, values in curves}
    for k, (ax, (agent, values)) in enumerate(zip(axes, curves, strict=False)):
        for other, mean in means.items():
            if other != agent:
                ax.plot(np.arange(1, mean.size + 1), mean, color="0.75", linewidth=0.8)
        mean, low, high = band(values)
        trials = np.arange(1, values.shape[1] + 1)
        color = _PANEL_COLORS[k % len(_PANEL_COLORS)]
        ax.plot(trials, mean, color=color)
        if values.shape[0] > 1:
            ax.fill_between(trials, low, high, alpha=0.25, color=color)
        _reference_lines(ax, run, label)
        ax.set_title(f"{agent} (mean of {values.shape[0]} seeds)", fontsize="medium")
        ax.grid(alpha=0.3)
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    fig.suptitle(title + "; gray: the other agents' means; dashed: reference",
                 fontsize="medium")
    fig.supxlabel("trial")
    fig.supylabel("reward per trial")
    return _save(fig, run.path / returns_plot_name(label))


def _eval_column(run: RunFiles, env_label: str) -> str | None:
    """``eval_score`` where the env has a reference, else ``eval_return``, else None."""
    mine = [r for r in run.rows if r["env"] == env_label]
    for column in ("eval_score", "eval_return"):
        if any(r.get(column) is not None for r in mine):
            return column
    return None


def _panels(n: int, height: float) -> tuple[Figure, list[Axes], float]:
    """A figure of ``n`` panels, three to a row (the spare ones hidden), wide enough for a
    shared legend below even one panel; returns the figure, the used axes and its width."""
    ncols = min(3, n)
    nrows = -(-n // ncols)
    width = max(5.0 * ncols, 9.0)
    fig = Figure(figsize=(width, height * nrows + 0.6), layout="constrained")
    axes = fig.subplots(nrows, ncols, squeeze=False).ravel()
    for ax in axes[n:]:
        ax.set_visible(False)
    return fig, list(axes[:n]), width


def _shared_legend(fig: Figure, axes: Sequence[Axes], width: float) -> None:
    """One legend for all panels, below them, never over the data (each label once)."""
    seen: dict[str, Any] = {}
    for ax in axes:
        for handle, name in zip(*ax.get_legend_handles_labels(), strict=True):
            seen.setdefault(name, handle)
    if seen:
        fig.legend(list(seen.values()), list(seen), loc="outside lower center",
                   ncols=min(len(seen), max(1, int(width / 3.0))), fontsize="small")


def _plot_eval(run: RunFiles, envs: Sequence[dict[str, Any]]) -> Path | None:
    with_eval = [(e, c) for e in envs if (c := _eval_column(run, e["label"])) is not None]
    if not with_eval:
        return None
    fig, axes, width = _panels(len(with_eval), 3.8)
    colours = _colours(run, [e for e, _ in with_eval])
    for ax, (env, column) in zip(axes, with_eval, strict=False):
        at: set[int] = set()
        for agent in _env_agents(run.config, env["label"]):
            _, values = matrix(run.rows, env["label"], agent, column)
            if values.size and np.isfinite(values).any():
                _curve(ax, values, agent, points=True, color=colours[agent])
                at |= {int(t) + 1 for t in np.flatnonzero(np.isfinite(values).any(axis=0))}
        if len(at) <= 12:
            ax.set_xticks(sorted(at))
        else:
            ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        if column == "eval_score":
            ax.axhline(1.0, linestyle="--", color="black", alpha=0.5, label="reference")
            ax.axhline(0.0, linestyle=":", color="gray", alpha=0.5, label="zero action")
            ax.set_ylabel("normalized eval score")
        else:
            ax.set_ylabel("mean eval return")
        ax.set_title(f"{env['label']}\nerror bars: 95 % bootstrap CI of the mean over seeds",
                     fontsize="medium")
        ax.set_xlabel("trial")
        ax.grid(alpha=0.3)
    _shared_legend(fig, axes, width)
    return _save(fig, run.path / EVAL_PLOT)


def plot_run(run_dir: str | os.PathLike[str]) -> list[Path]:
    """Draw a run folder's plots from its files and return their paths.

    One ``returns_<env>.png`` per env (reward per trial: mean and 95% band over seeds per
    agent, reference agents as dashed lines), plus ``eval_score.png`` (the normalized
    greedy-evaluation score, or the mean eval return when no reference was set) when
    evaluation ran, and ``failures.png`` (failures so far against the trial) when a
    learner failed.

    Raises
    ------
    ValueError
        If ``run_dir`` lacks a run file (the message names it).
    """
    run = load_run(run_dir)
    envs = run.config.get("envs", [])
    paths = [_plot_env(run, e) for e in envs]
    eval_path = _plot_eval(run, envs)
    if eval_path is not None:
        paths.append(eval_path)
    failures_path = _plot_failures(run, envs)
    if failures_path is not None:
        paths.append(failures_path)
    return paths


def _plot_failures(run: RunFiles, envs: Sequence[dict[str, Any]]) -> Path | None:
    """``failures.png``: per env where a learner failed, the failures so far against the
    trial (mean over seeds of each seed's running count, with its bootstrap band) — the
    paper's measure for the car that must not crash to learn (paper §1)."""
    with_failures = [e for e in envs if any(r["env"] == e["label"] and r["failure"]
                                            for r in run.rows)]
    if not with_failures:
        return None
    fig, axes, width = _panels(len(with_failures), 3.6)
    colours = _colours(run, with_failures)
    for ax, env in zip(axes, with_failures, strict=False):
        for k, agent in enumerate(_env_agents(run.config, env["label"])):
            _, values = matrix(run.rows, env["label"], agent, "failure")
            if values.size:
                _curve(ax, np.cumsum(np.nan_to_num(values), axis=1), agent, k=k,
                       color=colours[agent])
        ax.set_title(f"{env['label']}\n{BAND_LABEL}", fontsize="medium")
        ax.set_xlabel("trial")
        ax.set_ylabel("failures so far")
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        ax.grid(alpha=0.3)
    _shared_legend(fig, axes, width)
    return _save(fig, run.path / FAILURES_PLOT)
