"""Experiments as data, the parallel runner, results files, plots and the report.

An experiment (:class:`ExperimentConfig`) names envs, agents, trials and seeds;
:func:`run_experiment` runs every (env, agent, seed) cell and writes a run folder
(``config.json``, ``trials.csv``, ``summary.json``, PNG plots); :func:`plot_run` redraws
the plots from those files; :func:`reproduce` runs the paper's experiments and writes
``report.md`` (docs/design.md §7).

The runner, plots and report import joblib and matplotlib: they load on first use.
"""

from __future__ import annotations

from typing import Any

from lazyrl.experiments.analysis import Analysis
from lazyrl.experiments.catalog import (
    get_analysis,
    get_experiment,
    list_experiments,
    paper_experiments,
    register_experiment,
)
from lazyrl.experiments.config import (
    AgentConfig,
    EnvConfig,
    EvalConfig,
    ExperimentConfig,
    QuickConfig,
    ReferenceConfig,
)
from lazyrl.experiments.evaluation import evaluate, normalized_score, zero_action_return
from lazyrl.experiments.runfiles import load_run
from lazyrl.experiments.wrappers import StartSchedule

__all__ = [
    "AgentConfig",
    "Analysis",
    "EnvConfig",
    "EvalConfig",
    "ExperimentConfig",
    "QuickConfig",
    "ReferenceConfig",
    "RunFailedError",
    "StartSchedule",
    "evaluate",
    "get_analysis",
    "get_experiment",
    "list_experiments",
    "load_run",
    "normalized_score",
    "paper_experiments",
    "plot_run",
    "reanalyze",
    "register_experiment",
    "reproduce",
    "resume_run",
    "run_experiment",
    "zero_action_return",
]

_LAZY = {
    "run_experiment": "lazyrl.experiments.runner",
    "resume_run": "lazyrl.experiments.runner",
    "reanalyze": "lazyrl.experiments.runner",
    "RunFailedError": "lazyrl.experiments.runner",
    "plot_run": "lazyrl.experiments.plots",
    "reproduce": "lazyrl.experiments.report",
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'lazyrl.experiments' has no attribute {name!r}")
