"""An experiment is data: frozen, validated dataclasses with a JSON round-trip.

DESIGN.md "Experiments and results": env ids and options (a start-state schedule applied
by a Gymnasium wrapper), agents with their parameters and a label unique in the
experiment, trials and seeds; STYLE.md 12: frozen dataclasses validated once in
``__post_init__``, a docstring per field. ``to_dict`` / ``from_dict`` write and read the
``config.json`` of a run folder; unknown keys, duplicate labels, non-positive counts and
unknown agent or env names raise ``ValueError`` naming them.
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, TypeVar

from lazyrl._validation import check_int

_LABEL = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._+@-]*$")
DEFAULT_EVAL_SEEDS: tuple[int, ...] = (1000, 1001, 1002, 1003, 1004)
"""Evaluation env seeds when an env gives neither starts nor seeds (DOMAINS.md §8.4)."""

_T = TypeVar("_T")

LEGACY_KEYS = frozenset({"analysis"})
"""Experiment keys that older files hold and :meth:`ExperimentConfig.from_dict` ignores.
``analysis`` named a ``"module:function"`` hook that the runner imported; a run folder
could thus run any module's code, so the analysis now comes from the experiment registry
by the experiment's name (:func:`lazyrl.experiments.catalog.get_analysis`)."""


def _check_label(value: Any, what: str) -> str:
    if not isinstance(value, str) or not _LABEL.match(value):
        raise ValueError(
            f"{what} must be a non-empty name of letters, digits and ._+-@ "
            f"(it names files), got {value!r}"
        )
    return value


def _check_count(value: Any, what: str, *, allow_none: bool = False) -> None:
    if not (allow_none and value is None):
        check_int(value, what, low=1)


def _params(value: Any, what: str) -> dict[str, Any]:
    if not isinstance(value, Mapping):
        raise TypeError(f"{what} must be a mapping of names to values, got {value!r}")
    out = {str(k): v for k, v in value.items()}
    try:
        json.dumps(out)
    except (TypeError, ValueError) as exc:
        raise TypeError(f"{what} must hold JSON values only ({exc})") from exc
    return out


def _states(value: Any, what: str) -> tuple[tuple[float, ...], ...] | None:
    if value is None:
        return None
    try:
        rows = tuple(tuple(float(x) for x in row) for row in value)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{what} must be a list of state vectors, got {value!r}") from exc
    if not rows:
        raise ValueError(f"{what} must hold at least one state, got an empty list")
    if len({len(r) for r in rows}) != 1 or len(rows[0]) == 0:
        raise ValueError(f"{what} must be state vectors of one non-zero length, got {value!r}")
    if not all(math.isfinite(x) for r in rows for x in r):
        raise ValueError(f"{what} must be finite, got {value!r}")
    return rows


def _ints(value: Any, what: str) -> tuple[int, ...] | None:
    if value is None:
        return None
    if isinstance(value, (str, bytes)) or not isinstance(value, Sequence):
        raise ValueError(f"{what} must be a list of integers, got {value!r}")
    out = tuple(value)
    if not out or not all(isinstance(v, int) and not isinstance(v, bool) for v in out):
        raise ValueError(f"{what} must be a non-empty list of integers, got {value!r}")
    if len(set(out)) != len(out):
        raise ValueError(f"{what} must not repeat a value, got {list(out)}")
    return out


def _unique(labels: Sequence[str], what: str) -> None:
    dupes = sorted({x for x in labels if list(labels).count(x) > 1})
    if dupes:
        raise ValueError(f"duplicate {what} label(s) {dupes}; each label must be unique")


def _from_mapping(cls: type[_T], data: Any, what: str) -> dict[str, Any]:
    if not isinstance(data, Mapping):
        raise TypeError(f"{what} must be a mapping, got {data!r}")
    names = {f.name for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    unknown = sorted(set(data) - names)
    if unknown:
        raise ValueError(f"unknown key(s) {unknown} in {what}; known keys: {sorted(names)}")
    return dict(data)


def _to_json(value: Any) -> Any:
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: _to_json(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, tuple):
        return [_to_json(v) for v in value]
    if isinstance(value, dict):
        return {k: _to_json(v) for k, v in value.items()}
    return value


def _known_agents() -> list[str]:
    from lazyrl.agents.registry import list_agents

    return list_agents()


def _check_agent_name(name: Any, what: str) -> str:
    if not isinstance(name, str) or name not in _known_agents():
        raise ValueError(f"unknown agent {name!r} in {what}; known agents: {_known_agents()}")
    return name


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
        _check_agent_name(self.agent, "a reference")
        object.__setattr__(self, "params", _params(self.params, f"params of {self.agent!r}"))
        object.__setattr__(self, "label", _check_label(self.label or self.agent, "label"))

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> ReferenceConfig:
        """Build from a ``to_dict`` mapping; unknown keys raise ``ValueError``."""
        return cls(**_from_mapping(cls, data, "a reference"))


@dataclass(frozen=True)
class EvalConfig:
    """Greedy evaluation episodes of one env (DOMAINS.md §8.4)."""

    starts: tuple[tuple[float, ...], ...] | None = None
    """Fixed start states, one episode each (env seeds 1000, 1001, ... for any noise)."""
    seeds: tuple[int, ...] | None = None
    """Fixed env seeds, one episode each; default 1000–1004 when ``starts`` is not given."""
    reference: ReferenceConfig | None = None
    """The controller whose return is the top (score 1) of the normalized score; without
    one only the mean eval return is recorded."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "starts", _states(self.starts, "evaluation starts"))
        seeds = _ints(self.seeds, "evaluation seeds")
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
        kw = _from_mapping(cls, data, "an evaluation")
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
        _check_env_id(self.id)
        object.__setattr__(self, "kwargs", _params(self.kwargs, f"kwargs of env {self.id!r}"))
        label = self.label if self.label is not None else self.id.rsplit("/", 1)[-1]
        object.__setattr__(self, "label", _check_label(label, "env label"))
        object.__setattr__(
            self, "start_states", _states(self.start_states, f"start_states of {label!r}")
        )
        _check_count(self.trials, f"trials of env {label!r}", allow_none=True)
        lines = tuple(self.reference_lines)
        if not all(isinstance(r, ReferenceConfig) for r in lines):
            raise TypeError(f"reference_lines of {label!r} must be ReferenceConfig objects")
        _unique([str(r.label) for r in lines], f"reference line (env {label!r})")
        object.__setattr__(self, "reference_lines", lines)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> EnvConfig:
        """Build from a ``to_dict`` mapping; unknown keys raise ``ValueError``."""
        kw = _from_mapping(cls, data, "an env entry")
        if kw.get("evaluation") is not None:
            kw["evaluation"] = EvalConfig.from_dict(kw["evaluation"])
        kw["reference_lines"] = tuple(
            ReferenceConfig.from_dict(r) for r in kw.get("reference_lines", ())
        )
        return cls(**kw)


def _check_env_id(env_id: str) -> None:
    import gymnasium as gym

    import lazyrl.envs  # noqa: F401  (registers the lazyrl ids)

    if env_id not in gym.registry:
        lazy = sorted(k for k in gym.registry if k.startswith("lazyrl/"))
        raise ValueError(f"unknown env id {env_id!r}; lazyrl's envs: {lazy}")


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
        _check_label(self.label, "agent label")
        _check_agent_name(self.agent, f"agent {self.label!r}")
        object.__setattr__(self, "params", _params(self.params, f"params of {self.label!r}"))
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
        kw = _from_mapping(cls, data, "an agent entry")
        if kw.get("envs") is not None:
            kw["envs"] = tuple(kw["envs"])
        return cls(**kw)


@dataclass(frozen=True)
class QuickConfig:
    """What ``--quick`` changes: fewer seeds and trials (DOMAINS.md §8.15)."""

    seeds: int | None = 2
    """Seeds in quick mode (``None``: unchanged)."""
    trials: int | None = None
    """Trials per run in quick mode, every env (``None``: see ``trial_fraction``)."""
    trial_fraction: float | None = None
    """Else this fraction of each env's trials, rounded up (``None``: unchanged)."""
    eval_every: int | None = None
    """Evaluation interval in quick mode (``None``: unchanged)."""

    def __post_init__(self) -> None:
        _check_count(self.seeds, "quick seeds", allow_none=True)
        _check_count(self.trials, "quick trials", allow_none=True)
        _check_count(self.eval_every, "quick eval_every", allow_none=True)
        f = self.trial_fraction
        if f is not None and (
            isinstance(f, bool) or not isinstance(f, (int, float)) or not 0 < f <= 1
        ):
            raise ValueError(f"quick trial_fraction must lie in (0, 1], got {f!r}")

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> QuickConfig:
        """Build from a ``to_dict`` mapping; unknown keys raise ``ValueError``."""
        return cls(**_from_mapping(cls, data, "the quick overrides"))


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
        _check_label(self.name, "experiment name")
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
        _unique(env_labels, "env")
        _unique([a.label for a in agents], "agent")
        for a in agents:
            unknown = sorted(set(a.envs or ()) - set(env_labels))
            if unknown:
                raise ValueError(
                    f"agent {a.label!r} names unknown env(s) {unknown}; the envs are {env_labels}"
                )
        _check_count(self.trials, "trials")
        _check_count(self.seeds, "seeds")
        _check_count(self.last_trials, "last_trials")
        _check_count(self.eval_every, "eval_every", allow_none=True)
        if (
            isinstance(self.eval_first, bool)
            or not isinstance(self.eval_first, int)
            or (self.eval_first < 0)
        ):
            raise ValueError(f"eval_first must be a non-negative integer, got {self.eval_first!r}")
        values = _ints(self.seed_values, "seed_values")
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
        _check_count(seeds, "seeds", allow_none=True)
        _check_count(trials, "trials", allow_none=True)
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
        out: dict[str, Any] = _to_json(self)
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
        kw = _from_mapping(cls, data, "an experiment")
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
