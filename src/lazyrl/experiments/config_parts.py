"""The parts of an experiment: envs with their evaluation and references, agents, quick mode.

Frozen dataclasses validated once in ``__post_init__``, a docstring per field, each with a
``from_dict`` that reads what :meth:`ExperimentConfig.to_dict
<lazyrl.experiments.config.ExperimentConfig.to_dict>` writes and refuses unknown keys
(docs/design.md §7.1).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from lazyrl.experiments.config_checks import (
    check_agent_name,
    check_count,
    check_env_id,
    check_ints,
    check_label,
    check_params,
    check_states,
    check_unique,
    known_keys,
)

DEFAULT_EVAL_SEEDS: tuple[int, ...] = (1000, 1001, 1002, 1003, 1004)
"""Evaluation env seeds when an env gives neither starts nor seeds."""


@dataclass(frozen=True)
class ReferenceConfig:
    """A non-learning reference controller: a plot line or the top of the normalized score."""

    agent: str
    """A registered agent name (``lqr``, ``idm``, ``time-gap``, ``random``, ...)."""
    params: dict[str, Any] = field(default_factory=dict)
    """Its constructor parameters (JSON values)."""
    label: str | None = None
    """The name shown on plots and in ``summary.json``; defaults to ``agent``."""

    def __post_init__(self) -> None:
        check_agent_name(self.agent, "a reference")
        object.__setattr__(self, "params", check_params(self.params, f"params of {self.agent!r}"))
        object.__setattr__(self, "label", check_label(self.label or self.agent, "label"))

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> ReferenceConfig:
        """Build from a ``to_dict`` mapping; unknown keys raise ``ValueError``."""
        return cls(**known_keys(cls, data, "a reference"))


@dataclass(frozen=True)
class EvalConfig:
    """Greedy evaluation episodes of one env."""

    starts: tuple[tuple[float, ...], ...] | None = None
    """Fixed start states, one episode each (env seeds 1000, 1001, ... for any noise)."""
    seeds: tuple[int, ...] | None = None
    """Fixed env seeds, one episode each; default 1000–1004 when ``starts`` is not given."""
    reference: ReferenceConfig | None = None
    """The controller whose return is the top (score 1) of the normalized score; without
    one only the mean eval return is recorded."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "starts", check_states(self.starts, "evaluation starts"))
        seeds = check_ints(self.seeds, "evaluation seeds")
        if self.starts is not None and seeds is not None and len(seeds) != len(self.starts):
            raise ValueError(
                f"evaluation seeds ({len(seeds)}) and starts ({len(self.starts)}) must "
                "have the same length"
            )
        if self.starts is None and seeds is None:
            seeds = DEFAULT_EVAL_SEEDS
        object.__setattr__(self, "seeds", seeds)
        if self.reference is not None and not isinstance(self.reference, ReferenceConfig):
            raise TypeError(
                f"evaluation reference must be a ReferenceConfig, got {self.reference!r}"
            )

    @property
    def episodes(self) -> int:
        """The number of evaluation episodes."""
        return len(self.starts) if self.starts is not None else len(self.seeds or ())

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> EvalConfig:
        """Build from a ``to_dict`` mapping; unknown keys raise ``ValueError``."""
        kw = known_keys(cls, data, "an evaluation")
        if kw.get("reference") is not None:
            kw["reference"] = ReferenceConfig.from_dict(kw["reference"])
        return cls(**kw)


@dataclass(frozen=True)
class EnvConfig:
    """One environment of an experiment."""

    id: str
    """A registered Gymnasium id, e.g. ``"lazyrl/CartCenteringSmall-v0"``."""
    kwargs: dict[str, Any] = field(default_factory=dict)
    """Keyword arguments of :func:`gymnasium.make` (``dt=0.05``, ``max_episode_steps=200``)."""
    label: str | None = None
    """The name in ``trials.csv`` and run names; defaults to the id after its namespace."""
    start_states: tuple[tuple[float, ...], ...] | None = None
    """Start states applied trial by trial, in order and cycling (:class:`StartSchedule`)."""
    trials: int | None = None
    """Trials per run on this env; ``None`` takes the experiment's ``trials``."""
    evaluation: EvalConfig | None = None
    """Its greedy evaluation episodes; ``None`` uses seeds 1000–1004 and no reference."""
    reference_lines: tuple[ReferenceConfig, ...] = ()
    """Reference controllers run through the same start schedule and drawn as lines."""

    def __post_init__(self) -> None:
        if not isinstance(self.id, str) or not self.id:
            raise ValueError(f"env id must be a non-empty string, got {self.id!r}")
        check_env_id(self.id)
        object.__setattr__(self, "kwargs", check_params(self.kwargs, f"kwargs of env {self.id!r}"))
        label = self.label if self.label is not None else self.id.rsplit("/", 1)[-1]
        object.__setattr__(self, "label", check_label(label, "env label"))
        object.__setattr__(
            self, "start_states", check_states(self.start_states, f"start_states of {label!r}")
        )
        check_count(self.trials, f"trials of env {label!r}", allow_none=True)
        lines = tuple(self.reference_lines)
        if not all(isinstance(r, ReferenceConfig) for r in lines):
            raise TypeError(f"reference_lines of {label!r} must be ReferenceConfig objects")
        check_unique([str(r.label) for r in lines], f"reference line (env {label!r})")
        object.__setattr__(self, "reference_lines", lines)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> EnvConfig:
        """Build from a ``to_dict`` mapping; unknown keys raise ``ValueError``."""
        kw = known_keys(cls, data, "an env entry")
        if kw.get("evaluation") is not None:
            kw["evaluation"] = EvalConfig.from_dict(kw["evaluation"])
        kw["reference_lines"] = tuple(
            ReferenceConfig.from_dict(r) for r in kw.get("reference_lines", ())
        )
        return cls(**kw)


@dataclass(frozen=True)
class AgentConfig:
    """One agent of an experiment."""

    label: str
    """Its name in the experiment (the ``agent`` column of ``trials.csv``); unique."""
    agent: str
    """A registered agent name (:func:`lazyrl.list_agents`)."""
    params: dict[str, Any] = field(default_factory=dict)
    """Its constructor parameters (JSON values); record tuned values here."""
    envs: tuple[str, ...] | None = None
    """Labels of the envs it runs on; ``None`` for every env of the experiment."""

    def __post_init__(self) -> None:
        check_label(self.label, "agent label")
        check_agent_name(self.agent, f"agent {self.label!r}")
        object.__setattr__(self, "params", check_params(self.params, f"params of {self.label!r}"))
        if self.envs is not None:
            if isinstance(self.envs, str) or not self.envs:
                raise ValueError(
                    f"envs of agent {self.label!r} must be a non-empty list of env labels, "
                    f"got {self.envs!r}"
                )
            object.__setattr__(self, "envs", tuple(self.envs))

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> AgentConfig:
        """Build from a ``to_dict`` mapping; unknown keys raise ``ValueError``."""
        kw = known_keys(cls, data, "an agent entry")
        if kw.get("envs") is not None:
            kw["envs"] = tuple(kw["envs"])
        return cls(**kw)


@dataclass(frozen=True)
class QuickConfig:
    """What ``--quick`` changes: fewer seeds and trials."""

    seeds: int | None = 2
    """Seeds in quick mode (``None``: unchanged)."""
    trials: int | None = None
    """Trials per run in quick mode, every env (``None``: see ``trial_fraction``)."""
    trial_fraction: float | None = None
    """Else this fraction of each env's trials, rounded up (``None``: unchanged)."""
    eval_every: int | None = None
    """Evaluation interval in quick mode (``None``: unchanged)."""

    def __post_init__(self) -> None:
        check_count(self.seeds, "quick seeds", allow_none=True)
        check_count(self.trials, "quick trials", allow_none=True)
        check_count(self.eval_every, "quick eval_every", allow_none=True)
        f = self.trial_fraction
        if f is not None and (
            isinstance(f, bool) or not isinstance(f, (int, float)) or not 0 < f <= 1
        ):
            raise ValueError(f"quick trial_fraction must lie in (0, 1], got {f!r}")

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> QuickConfig:
        """Build from a ``to_dict`` mapping; unknown keys raise ``ValueError``."""
        return cls(**known_keys(cls, data, "the quick overrides"))
