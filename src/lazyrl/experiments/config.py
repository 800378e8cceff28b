"""An experiment is data: frozen, validated dataclasses with a JSON round-trip.

docs/design.md §7.1: env ids and options (a start-state schedule
applied by a Gymnasium wrapper), agents with their parameters and a label unique in the
experiment, trials and seeds. Frozen dataclasses validated once in ``__post_init__``, a
docstring per field; ``to_dict`` / ``from_dict`` write and read the ``config.json`` of a
run folder; unknown keys, duplicate labels, non-positive counts and unknown agent or env
names raise ``ValueError`` naming them. The parts (:class:`EnvConfig`, :class:`AgentConfig`,
...) are defined in :mod:`lazyrl.experiments.config_parts` and importable from here.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from lazyrl.experiments.config_checks import (
    check_count,
    check_ints,
    check_label,
    check_unique,
    known_keys,
    to_json,
)
from lazyrl.experiments.config_parts import (
    DEFAULT_EVAL_SEEDS,
    AgentConfig,
    EnvConfig,
    EvalConfig,
    QuickConfig,
    ReferenceConfig,
)

LEGACY_KEYS = frozenset({"analysis"})
"""Experiment keys that older files hold and :meth:`ExperimentConfig.from_dict` ignores.
``analysis`` named a ``"module:function"`` hook that the runner imported; a run folder
could thus run any module's code, so the analysis now comes from the experiment registry
by the experiment's name (:func:`lazyrl.experiments.catalog.get_analysis`)."""


@dataclass(frozen=True)
class ExperimentConfig:
    """A whole experiment: envs × agents × seeds, each run for some trials."""

    name: str
    """The experiment's name (the run folder is ``runs/<name>-<timestamp>``)."""
    envs: tuple[EnvConfig, ...]
    """The environments; labels unique."""
    agents: tuple[AgentConfig, ...]
    """The agents; labels unique, each naming the envs it runs on."""
    trials: int = 10
    """Trials (episodes) per run, unless an env sets its own."""
    seeds: int = 5
    """Number of seeds per (env, agent)."""
    seed_values: tuple[int, ...] | None = None
    """The seeds themselves; ``None`` for ``0 .. seeds − 1``."""
    description: str = ""
    """One paragraph for the report: what the experiment shows."""
    eval_every: int | None = None
    """Greedy evaluation after every this many trials (and after the last); ``None`` off."""
    eval_first: int = 0
    """Also evaluate after each of the first this many trials (when evaluation is on):
    "trials until the score first reaches 0.9" needs every early trial, not every k-th."""
    last_trials: int = 10
    """``summary.json`` also summarizes the mean return of each run's last this many trials."""
    quick: QuickConfig = field(default_factory=QuickConfig)
    """What quick mode changes.

    There is no analysis field: an experiment's analysis is the code registered with it
    under its name (:func:`lazyrl.experiments.register_experiment`), because a config is
    what a run folder's ``config.json`` holds, and a file must never name code to run."""

    def __post_init__(self) -> None:
        check_label(self.name, "experiment name")
        if not isinstance(self.description, str):
            raise TypeError(f"description must be a string, got {self.description!r}")
        envs, agents = tuple(self.envs), tuple(self.agents)
        if not envs or not all(isinstance(e, EnvConfig) for e in envs):
            raise ValueError(f"experiment {self.name!r} needs one or more EnvConfig entries")
        if not agents or not all(isinstance(a, AgentConfig) for a in agents):
            raise ValueError(f"experiment {self.name!r} needs one or more AgentConfig entries")
        object.__setattr__(self, "envs", envs)
        object.__setattr__(self, "agents", agents)
        env_labels = [str(e.label) for e in envs]
        check_unique(env_labels, "env")
        check_unique([a.label for a in agents], "agent")
        for a in agents:
            unknown = sorted(set(a.envs or ()) - set(env_labels))
            if unknown:
                raise ValueError(
                    f"agent {a.label!r} names unknown env(s) {unknown}; the envs are {env_labels}"
                )
        check_count(self.trials, "trials")
        check_count(self.seeds, "seeds")
        check_count(self.last_trials, "last_trials")
        check_count(self.eval_every, "eval_every", allow_none=True)
        if (
            isinstance(self.eval_first, bool)
            or not isinstance(self.eval_first, int)
            or (self.eval_first < 0)
        ):
            raise ValueError(f"eval_first must be a non-negative integer, got {self.eval_first!r}")
        values = check_ints(self.seed_values, "seed_values")
        if values is not None and len(values) != self.seeds:
            raise ValueError(f"seed_values has {len(values)} value(s) but seeds is {self.seeds}")
        object.__setattr__(self, "seed_values", values)
        if not isinstance(self.quick, QuickConfig):
            raise TypeError(f"quick must be a QuickConfig, got {self.quick!r}")

    # -- derived ---------------------------------------------------------------

    @property
    def seed_list(self) -> tuple[int, ...]:
        """The seeds run: ``seed_values`` or ``0 .. seeds − 1``."""
        return self.seed_values if self.seed_values is not None else tuple(range(self.seeds))

    def env(self, label: str) -> EnvConfig:
        """The env entry labelled ``label``."""
        for e in self.envs:
            if e.label == label:
                return e
        raise ValueError(f"no env {label!r} in {self.name!r}; envs: {[e.label for e in self.envs]}")

    def trials_for(self, env_label: str) -> int:
        """Trials per run on the env ``env_label``."""
        return self.env(env_label).trials or self.trials

    def agents_for(self, env_label: str) -> tuple[AgentConfig, ...]:
        """The agents that run on ``env_label``, in experiment order."""
        return tuple(a for a in self.agents if a.envs is None or env_label in a.envs)

    def resolve(
        self, seeds: int | None = None, trials: int | None = None, quick: bool = False
    ) -> ExperimentConfig:
        """Apply quick mode, then explicit ``seeds`` / ``trials`` overrides.

        A seed override runs seeds ``0 .. seeds − 1``; a trials override sets every
        env's trials. Returns a new, validated config.
        """
        check_count(seeds, "seeds", allow_none=True)
        check_count(trials, "trials", allow_none=True)
        cfg = self
        if quick:
            q = self.quick
            envs = self.envs
            if q.trials is not None:
                envs = tuple(dataclasses.replace(e, trials=None) for e in envs)
            elif q.trial_fraction is not None:
                envs = tuple(
                    dataclasses.replace(
                        e, trials=math.ceil(q.trial_fraction * self.trials_for(str(e.label)))
                    )
                    for e in envs
                )
            cfg = dataclasses.replace(
                cfg,
                envs=envs,
                trials=q.trials if q.trials is not None else cfg.trials,
                seeds=q.seeds if q.seeds is not None else cfg.seeds,
                seed_values=None if q.seeds is not None else cfg.seed_values,
                eval_every=q.eval_every if q.eval_every is not None else cfg.eval_every,
            )
        if seeds is not None:
            cfg = dataclasses.replace(cfg, seeds=seeds, seed_values=None)
        if trials is not None:
            envs = tuple(dataclasses.replace(e, trials=None) for e in cfg.envs)
            cfg = dataclasses.replace(cfg, envs=envs, trials=trials)
        return cfg

    def select(
        self, envs: Sequence[str] | None = None, agents: Sequence[str] | None = None
    ) -> ExperimentConfig:
        """Keep only some envs and agents (labels, or env ids); unknown names raise."""
        cfg = self
        if envs:
            by_name = {**{e.id: e for e in self.envs}, **{str(e.label): e for e in self.envs}}
            unknown = sorted(set(envs) - set(by_name))
            if unknown:
                raise ValueError(
                    f"unknown env(s) {unknown} in {self.name!r}; "
                    f"envs: {[e.label for e in self.envs]}"
                )
            keep = [e for e in self.envs if e.label in envs or e.id in envs]
            labels = {str(e.label) for e in keep}
            kept_agents = []
            for a in self.agents:
                if a.envs is None:
                    kept_agents.append(a)
                elif set(a.envs) & labels:
                    kept_agents.append(
                        dataclasses.replace(a, envs=tuple(x for x in a.envs if x in labels))
                    )
            cfg = dataclasses.replace(cfg, envs=tuple(keep), agents=tuple(kept_agents))
        if agents:
            known = [a.label for a in cfg.agents]
            unknown = sorted(set(agents) - set(known))
            if unknown:
                raise ValueError(f"unknown agent(s) {unknown} in {self.name!r}; agents: {known}")
            cfg = dataclasses.replace(cfg, agents=tuple(a for a in cfg.agents if a.label in agents))
        return cfg

    # -- JSON ------------------------------------------------------------------

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready dict; :meth:`from_dict` reads it back to an equal config."""
        out: dict[str, Any] = to_json(self)
        return out

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> ExperimentConfig:
        """Build from a ``to_dict`` mapping (e.g. a run's ``config.json``).

        An ``"analysis"`` key (a ``"module:function"`` string that older run folders
        hold) is accepted and ignored: nothing a file names is imported (see
        :data:`LEGACY_KEYS`).

        Raises
        ------
        ValueError
            On an unknown key (naming it), or any invalid value.
        """
        if isinstance(data, Mapping):
            data = {k: v for k, v in data.items() if k not in LEGACY_KEYS}
        kw = known_keys(cls, data, "an experiment")
        kw["envs"] = tuple(EnvConfig.from_dict(e) for e in kw.get("envs", ()))
        kw["agents"] = tuple(AgentConfig.from_dict(a) for a in kw.get("agents", ()))
        if kw.get("quick") is not None:
            kw["quick"] = QuickConfig.from_dict(kw["quick"])
        else:
            kw.pop("quick", None)
        if kw.get("seed_values") is not None:
            kw["seed_values"] = tuple(kw["seed_values"])
        return cls(**kw)

    def describe_quick(self) -> str:
        """One sentence saying what quick mode changes, for the report."""
        q, parts = self.quick, []
        if q.seeds is not None:
            parts.append(f"{q.seeds} seed(s) instead of {self.seeds}")
        if q.trials is not None:
            parts.append(f"{q.trials} trial(s) per run instead of {self.trials}")
        elif q.trial_fraction is not None:
            parts.append(f"{q.trial_fraction:g} of each env's trials (rounded up)")
        if q.eval_every is not None:
            parts.append(f"evaluation every {q.eval_every} trial(s)")
        return ", ".join(parts) or "nothing (quick mode equals the full run)"


__all__ = ["DEFAULT_EVAL_SEEDS", "LEGACY_KEYS", "AgentConfig", "EnvConfig", "EvalConfig",
           "ExperimentConfig", "QuickConfig", "ReferenceConfig"]
