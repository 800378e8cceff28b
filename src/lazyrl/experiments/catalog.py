"""The experiment registry and the first experiment, ``references``.

An experiment is registered under its name as a config, a factory or a
``"module:function"`` string (imported only when asked for), with its analysis hook
(a function or a ``"module:function"`` string, likewise). Experiments registered with
``paper=True`` are the ones ``lazyrl reproduce`` runs, in registration order; one is added
with a single line at the bottom of this module::

    register_experiment("figure1", "lazyrl.experiments.figure1:config", paper=True,
                        analysis="lazyrl.experiments.figure1:analyze")

The registry is the only place that names code: a run folder's ``config.json`` or an
experiment file names an experiment, and its analysis is the one registered under that
name here (:func:`get_analysis`). A ``"module:function"`` read from a file is never
imported, so a run folder from someone else cannot run code (a ``.pth`` file beside a
config naming ``site:addsitedir`` would otherwise do just that).

``references`` runs every reference controller and ``random`` on all five domains
(docs/domains.md §7.2, §7.4): it checks the envs, the controllers and the runner end to end,
and gives the top (reference) and the bottom (random, zero action) of every score.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

import lazyrl.experiments.config as cfg
from lazyrl.experiments.analysis import Analysis, fmt, markdown_table
from lazyrl.experiments.runfiles import load_run

ExperimentSource = cfg.ExperimentConfig | Callable[[], cfg.ExperimentConfig] | str
AnalysisHook = Callable[[Path], Any]
"""An analysis: called with a run folder, it reads the folder's files and returns an
:class:`~lazyrl.experiments.analysis.Analysis`, a ``(claims, markdown)`` pair or a dict with
those keys."""
AnalysisSource = AnalysisHook | str


@dataclass(frozen=True)
class _Entry:
    name: str
    source: ExperimentSource
    paper: bool
    analysis: AnalysisSource | None = None


_EXPERIMENTS: dict[str, _Entry] = {}


def _check_source(source: object, what: str) -> None:
    if isinstance(source, str) and ":" not in source:
        raise ValueError(f"{what} must be 'module:function', got {source!r}")


def register_experiment(
    name: str,
    source: ExperimentSource,
    *,
    paper: bool = False,
    analysis: AnalysisSource | None = None,
) -> None:
    """Register an experiment under ``name`` (replacing any earlier one).

    Parameters
    ----------
    name : str
        The name given to ``lazyrl run`` and :func:`get_experiment`; it must equal the
        config's ``name``.
    source : ExperimentConfig, callable or str
        The config, a function returning it, or ``"module:function"`` naming one.
    paper : bool
        ``True`` puts it in ``lazyrl reproduce`` (the paper's experiments).
    analysis : callable or str, optional
        The experiment's analysis (:data:`AnalysisHook`), or ``"module:function"`` naming
        it (imported when first needed). Every run folder whose experiment is named
        ``name`` gets it after its run, from ``lazyrl resume`` and from ``lazyrl plot`` —
        in a process that registered it (the built-in experiments are always registered;
        one registered in a script is known only in that script's process).
    """
    if not isinstance(name, str) or not name:
        raise ValueError(f"experiment name must be a non-empty string, got {name!r}")
    _check_source(source, "source")
    if analysis is not None:
        _check_source(analysis, "analysis")
        if not isinstance(analysis, str) and not callable(analysis):
            raise TypeError(f"analysis must be a function or 'module:function', got {analysis!r}")
    _EXPERIMENTS[name] = _Entry(name, source, paper, analysis)


def list_experiments() -> list[str]:
    """Names of every registered experiment, in registration order."""
    return list(_EXPERIMENTS)


def paper_experiments() -> list[str]:
    """The experiments ``lazyrl reproduce`` runs, in registration order."""
    return [e.name for e in _EXPERIMENTS.values() if e.paper]


def get_experiment(name: str) -> cfg.ExperimentConfig:
    """The config of the experiment registered as ``name``.

    Raises
    ------
    ValueError
        For an unknown name (the message lists the known ones).
    """
    entry = _EXPERIMENTS.get(name)
    if entry is None:
        raise ValueError(
            f"unknown experiment {name!r}; known experiments: {', '.join(list_experiments())}"
        )
    source = entry.source
    if isinstance(source, str):
        module, _, attr = source.partition(":")
        source = getattr(importlib.import_module(module), attr)
    config = source if isinstance(source, cfg.ExperimentConfig) else source()
    if not isinstance(config, cfg.ExperimentConfig) or config.name != name:
        raise ValueError(f"experiment {name!r} resolved to {config!r}, not a config named {name!r}")
    return config


def get_analysis(name: str) -> AnalysisHook | None:
    """The analysis registered with the experiment ``name``; None when the name is not
    registered or was registered without one.

    This is how every run folder finds its analysis: by the experiment name in its
    ``config.json``, never by a module named in a file.
    """
    entry = _EXPERIMENTS.get(name) if isinstance(name, str) else None
    if entry is None or entry.analysis is None:
        return None
    hook = entry.analysis
    if isinstance(hook, str):  # a string registered in code, not one read from a file
        module, _, attr = hook.partition(":")
        hook = getattr(importlib.import_module(module), attr)
    return hook


def analysis_name(name: str) -> str | None:
    """``"module:function"`` of the analysis registered with ``name`` (None without one),
    to compare with what an older ``config.json`` names; nothing is imported."""
    entry = _EXPERIMENTS.get(name) if isinstance(name, str) else None
    if entry is None or entry.analysis is None:
        return None
    hook = entry.analysis
    if isinstance(hook, str):
        return hook
    return f"{getattr(hook, '__module__', '?')}:{getattr(hook, '__qualname__', '?')}"


def legacy_analysis_notice(config: Any, where: str) -> str | None:
    """What to tell the user when a config (a mapping read from ``where``) names an
    analysis hook, as files written before analyses moved to the registry do.

    Returns None when it names none, or names the very hook registered with its
    experiment (an older run folder of a built-in experiment); else a sentence saying
    that the name is ignored and which analysis the run gets instead.
    """
    if not isinstance(config, Mapping) or config.get("analysis") is None:
        return None
    named, experiment = config.get("analysis"), config.get("name")
    registered = analysis_name(experiment) if isinstance(experiment, str) else None
    if named == registered:
        return None
    instead = (f"its experiment {experiment!r} gets the analysis registered with it "
               f"({registered})" if registered is not None
               else f"no analysis is registered with its experiment {experiment!r}, so none runs")
    return (f"{where} names the analysis {named!r}: it is not imported (a run folder or "
            f"config file never names code to run; analyses are looked up by experiment "
            f"name in the registry); {instead}")


# -- the references experiment ---------------------------------------------------------

CC_A_LQR_COST = 1.5177
"""CC-A's undiscounted LQR return from (p₀, 0) is −1.5177·p₀² (docs/domains.md §2.8)."""
CC_B_LQR_COST = 1.6861
"""CC-B's undiscounted LQR return from (p₀, 0) is −1.6861·p₀² (docs/domains.md §2.8)."""
REFERENCE_AGENTS = ("lqr", "idm", "time-gap")
"""The non-learning controllers; none may fail (docs/domains.md §7.4)."""


def figure1_starts() -> list[tuple[float, float]]:
    """Figure 1's start schedule: 20 trials at ±1, 10 at ±0.5, 10 at ±0.25, 10 at ±0.125.

    The sign alternates trial by trial, starting with + (docs/domains.md §2.4); the velocity
    is 0. Cycled by :class:`~lazyrl.experiments.wrappers.StartSchedule` it repeats after
    50 trials, as in the paper's caption.
    """
    out: list[tuple[float, float]] = []
    for p0, n in ((1.0, 20), (0.5, 10), (0.25, 10), (0.125, 10)):
        out.extend(((p0 if i % 2 == 0 else -p0), 0.0) for i in range(n))
    return out


def references_config() -> cfg.ExperimentConfig:
    """Every reference agent and ``random`` on the five domains (5 seeds × 5 trials)."""
    lqr, idm = cfg.ReferenceConfig("lqr"), cfg.ReferenceConfig("idm")
    cc_a, cc_b = "CartCenteringSmall-v0", "CartCentering-v0"
    envs = (
        cfg.EnvConfig(
            "lazyrl/CartCenteringSmall-v0",
            start_states=tuple(figure1_starts()),
            evaluation=cfg.EvalConfig(
                starts=((1.0, 0.0), (-1.0, 0.0), (0.5, 0.0), (-0.5, 0.0)), reference=lqr
            ),
        ),
        cfg.EnvConfig(
            "lazyrl/CartCentering-v0",
            evaluation=cfg.EvalConfig(
                starts=tuple((p, 0.0) for p in (1.5, -1.5, 1.0, -1.0, 0.5, -0.5)), reference=lqr
            ),
        ),
        cfg.EnvConfig("lazyrl/CartPole-v0", evaluation=cfg.EvalConfig(reference=lqr)),
        cfg.EnvConfig("lazyrl/LaneFollowing-v0", evaluation=cfg.EvalConfig(reference=lqr)),
        cfg.EnvConfig("lazyrl/Tailgating-v0", evaluation=cfg.EvalConfig(reference=idm)),
    )
    agents = (
        cfg.AgentConfig("lqr", "lqr", envs=(cc_a, cc_b, "CartPole-v0", "LaneFollowing-v0")),
        cfg.AgentConfig("idm", "idm", envs=("Tailgating-v0",)),
        cfg.AgentConfig("time-gap", "time-gap", envs=("Tailgating-v0",)),
        cfg.AgentConfig("random", "random"),
    )
    return cfg.ExperimentConfig(
        name="references",
        description=(
            "Every reference controller and random actions on all five domains. "
            "LQR runs on cart-centering A and B, cart-pole and lane following, IDM and the "
            "constant-time-gap law on tailgating; a greedy evaluation follows the last trial. "
            "It fixes the top (reference, score 1) and bottom (zero action, score 0) of the "
            "normalized score and checks that no reference controller fails "
            "(docs/domains.md §7.2, §7.4). "
            "CC-A follows Figure 1's start schedule."
        ),
        envs=envs,
        agents=agents,
        trials=5,
        seeds=5,
        eval_every=5,
        last_trials=5,
        quick=cfg.QuickConfig(seeds=2, trials=2),
    )


def _claim(claim: str, source: str, expected: Any, measured: Any, holds: bool | None) -> dict:
    return {
        "claim": claim,
        "source": source,
        "expected": expected,
        "measured": measured,
        "holds": holds,
    }


def analyze_references(run_dir: Path) -> Analysis:
    """The ``references`` tables and claims, from the run folder's files.

    Returns
    -------
    Analysis
        Claims: no reference controller fails (docs/domains.md §7.4); CC-A's LQR return per
        trial is −1.5177·p₀² from each scheduled start and CC-B's LQR evaluation return is
        −1.6861·mean(p₀²) (docs/domains.md §2.8, within 1 %); ``random`` earns less than the
        reference on every env. Markdown: a table per env and agent (mean return ± std over seeds,
        failures, event totals, final normalized eval score).
    """
    run = load_run(run_dir)
    envs = run.summary.get("envs", {})
    table, claims = [], []
    for env_label, block in envs.items():
        for agent_label, s in block.get("agents", {}).items():
            r = s["return_all"]
            score = (s.get("eval_score_final") or {}).get("mean")
            events = ", ".join(f"{k}: {v}" for k, v in s.get("events", {}).items()) or "–"
            table.append(
                {
                    "env": env_label,
                    "agent": agent_label,
                    "return (mean ± std over seeds)": f"{fmt(r['mean'])} ± {fmt(r['std'])}",
                    "seeds": r["n"],
                    "failures": s["failures"],
                    "events": events,
                    "eval score": score,
                }
            )
            if s.get("agent") in REFERENCE_AGENTS:
                claims.append(
                    _claim(
                        f"{agent_label} never fails on {env_label}",
                        "docs/domains.md §7.4",
                        0,
                        s["failures"],
                        s["failures"] == 0,
                    )
                )
        ref_means = [
            s["return_all"]["mean"]
            for s in block.get("agents", {}).values()
            if s.get("agent") in REFERENCE_AGENTS and s["return_all"]["mean"] is not None
        ]
        rnd = block.get("agents", {}).get("random", {}).get("return_all", {}).get("mean")
        if ref_means and rnd is not None:
            claims.append(
                _claim(
                    f"random earns less than the reference on {env_label}",
                    "sanity",
                    f"< {fmt(min(ref_means))}",
                    rnd,
                    rnd < min(ref_means),
                )
            )
    claims.extend(_lqr_claims(run))
    md = "#### Returns per env and agent\n\n" + markdown_table(table)
    return Analysis(claims, md)


def _lqr_claims(run: Any) -> list[dict[str, Any]]:
    out = []
    envs = {e["label"]: e for e in run.config.get("envs", [])}
    cc_a = envs.get("CartCenteringSmall-v0")
    if cc_a and cc_a.get("start_states") and not cc_a.get("kwargs"):
        starts = cc_a["start_states"]
        rows = [r for r in run.rows if r["env"] == cc_a["label"] and r["agent"] == "lqr"]
        if rows:
            expected = np.array(
                [-CC_A_LQR_COST * starts[(r["trial"] - 1) % len(starts)][0] ** 2 for r in rows]
            )
            measured = np.array([r["return"] for r in rows], dtype=float)
            err = float(np.max(np.abs(measured / expected - 1.0)))
            out.append(
                _claim(
                    "CC-A LQR return per trial is −1.5177·p₀² from each scheduled start",
                    "docs/domains.md §2.8",
                    f"{fmt(float(np.mean(expected)))} (mean)",
                    f"{fmt(float(np.mean(measured)))} (max rel. error {err:.2%})",
                    err < 0.01,
                )
            )
    cc_b = envs.get("CartCentering-v0")
    ev = (run.summary.get("envs", {}).get("CartCentering-v0") or {}).get("eval") or {}
    if cc_b and not cc_b.get("kwargs") and ev.get("r_ref") is not None:
        starts = (cc_b.get("evaluation") or {}).get("starts") or []
        if starts:
            expected_b = -CC_B_LQR_COST * float(np.mean([s[0] ** 2 for s in starts]))
            rel = abs(ev["r_ref"] / expected_b - 1.0)
            out.append(
                _claim(
                    "CC-B LQR eval return is −1.6861·mean(p₀²) over the eval starts",
                    "docs/domains.md §2.8",
                    expected_b,
                    f"{fmt(ev['r_ref'])} (rel. error {rel:.2%})",
                    rel < 0.01,
                )
            )
    return out


register_experiment("references", references_config, paper=True, analysis=analyze_references)
register_experiment("fig1-forgetting", "lazyrl.experiments.figure1:config", paper=True,
                    analysis="lazyrl.experiments.figure1:analyze")
register_experiment("fig3-prioritized-sweeping", "lazyrl.experiments.figure3:config", paper=True,
                    analysis="lazyrl.experiments.figure3:analyze")
register_experiment("domains", "lazyrl.experiments.figure3:domains_config", paper=True,
                    analysis="lazyrl.experiments.figure3:analyze_domains")
register_experiment("generic-pendulum", "lazyrl.experiments.generic:config",
                    analysis="lazyrl.experiments.generic:analyze")
register_experiment("versus-sac", "lazyrl.experiments.versus_sac:config",
                    analysis="lazyrl.experiments.versus_sac:analyze")
