"""The learning agents' settings: one frozen dataclass per component, one table of flat names.

An agent is made of components, each with its settings dataclass — the instance memory
(:class:`~lazyrl.memory.config.MemoryConfig`), the exploration noise
(:class:`ExplorationConfig`), the neural network (:class:`NetworkConfig`), the DPN model
(:class:`ModelConfig`) and the planner (:class:`PlannerConfig`). Each setting is declared
and documented once, in its dataclass, and checked when the dataclass is made.

Settings reach an agent three ways, which may be mixed::

    ModelBasedAgent(env, planning=PlannerConfig(backups_per_step=100))
    make_agent("ps", env, planning={"backups_per_step": 100})
    make_agent("ps", env, backups_per_step=100)          # a flat name

Flat names are the fields' own names, except where two components share one (the memory's
``alpha`` and the planner's, the memory's ``ridge`` and the model's) or a name reads better
with its component: :data:`RENAMES` lists those. :func:`flat_names` gives the table of an
agent's components; :func:`resolve` turns flat and nested settings into the dataclasses.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from lazyrl._validation import (
    check_bool,
    check_choice,
    check_config,
    check_int,
    check_positive,
    check_real,
    describe,
)
from lazyrl.action_search import DEFAULT_GRAD_STEPS
from lazyrl.memory.config import MemoryConfig

__all__ = [
    "COMPONENTS",
    "RENAMES",
    "ExplorationConfig",
    "MemoryConfig",
    "ModelConfig",
    "NetworkConfig",
    "PlannerConfig",
    "flat_names",
    "nest",
    "resolve",
]

PLANNERS = ("prioritized", "random", "lookahead")
"""The planners of paper §4: prioritized sweeping, Dyna-random and N-step lookahead."""

ACT_BY = ("q", "model")
"""How a model-based agent chooses its real action: greedily on Q̂, or through the model."""


def _set(obj: Any, checked: Mapping[str, Any]) -> None:
    for name, value in checked.items():  # numpy scalars become Python numbers
        object.__setattr__(obj, name, value)


@dataclass(frozen=True)
class ExplorationConfig:
    """Gaussian exploration noise of the learning agents (``docs/design.md §3.18``)."""

    scale: float = 0.1
    """Initial noise standard deviation, a fraction of each action range."""
    decay: float = 0.99
    """Multiplier of the noise width after every trial, in (0, 1] (1: no decay)."""
    min_scale: float = 0.0
    """Floor of the noise width, a fraction of each action range (at most ``scale``)."""

    def __post_init__(self) -> None:
        scale = check_real(self.scale, "exploration_scale", low=0.0)
        _set(self, {
            "scale": scale,
            "decay": check_real(self.decay, "exploration_decay", low=0.0, high=1.0,
                                low_open=True),
            "min_scale": check_real(self.min_scale, "exploration_min_scale", low=0.0,
                                    high=scale)})


@dataclass(frozen=True)
class NetworkConfig:
    """The one-hidden-layer tanh network of ``nn-q``, the Figure 1 baseline (paper §2)."""

    learning_rate: float = 0.002
    """α of the semi-gradient step ``w ← w + α δ ∇_w Q``."""
    n_hidden: int = 20
    """Hidden tanh units."""
    init_scale: float = 1.0
    """Initial weight standard deviation times √fan-in."""
    q0: float = 0.0
    """Initial output bias: the network's initial prediction."""
    n_grid: int = 21
    """Actions per dimension of the greedy search's grid."""
    grad_steps: int = DEFAULT_GRAD_STEPS
    """Projected gradient-ascent steps refining the grid's best action."""

    def __post_init__(self) -> None:
        _set(self, {
            "learning_rate": check_positive(self.learning_rate, "learning_rate"),
            "n_hidden": check_int(self.n_hidden, "n_hidden", low=1),
            "init_scale": check_positive(self.init_scale, "init_scale", allow_zero=True),
            "q0": check_real(self.q0, "q0"),
            "n_grid": check_int(self.n_grid, "n_grid", low=2),
            "grad_steps": check_int(self.grad_steps, "grad_steps", low=0)})


@dataclass(frozen=True)
class ModelConfig:
    """The learned DPN model of the model-based agents (paper §3; ``docs/design.md §4``)."""

    structure: Any = None
    """The DPN :class:`~lazyrl.model.Structure`; ``None``: the expert structure of a lazyrl
    env, the generic quadratic one for any other."""
    ridge: float = 1e-6
    """Ridge λ of the Gaussian nodes' least squares."""

    def __post_init__(self) -> None:
        from lazyrl.model import Structure

        if self.structure is not None and not isinstance(self.structure, Structure):
            raise TypeError(f"structure must be None or a lazyrl.model.Structure, got "
                            f"{describe(self.structure)}")
        _set(self, {"ridge": check_positive(self.ridge, "model_ridge")})


@dataclass(frozen=True)
class PlannerConfig:
    """The planning of the model-based agents: which backups, how many (paper §4;
    ``docs/design.md §5–§6``)."""

    kind: str = "prioritized"
    """``"prioritized"`` (prioritized sweeping), ``"random"`` (Dyna) or ``"lookahead"``."""
    backups_per_step: int | None = 10
    """Simulated backups after each real step (0: ``kr-q`` plus a model)."""
    ms_per_step: float | None = None
    """Wall-clock planning budget per real step [ms], checked between rounds; with
    ``backups_per_step`` too, planning stops at whichever ends first. Not bit-reproducible."""
    max_backups_per_step: int | None = None
    """A budget that grows: past ``backups_per_step``, planning goes on while the last
    round changed a stored value by at least ``plan_tolerance``, up to this many backups."""
    plan_tolerance: float = 0.05
    """The ``|ΔQ|`` below which a growing budget stops."""
    batch_backups: int = 1
    """Backups per planning round: the top B of the queue (prioritized), B random
    candidates (random) or B trajectories side by side (lookahead)."""
    lookahead_depth: int = 10
    """Steps per lookahead trajectory."""
    n_random: int = 20
    """Random candidates per priority update."""
    n_predecessors: int = 20
    """Predecessor candidates per priority update, spread over the changed states."""
    mcmc_chains: int = 4
    """Chains per target of the ``"mcmc"`` predecessor sampler."""
    predecessors: str = "linear"
    """``"linear"`` (draws from the linearised model's posterior) or ``"mcmc"`` (the paper's
    random-walk Metropolis)."""
    mh_steps: int = 0
    """Metropolis refinement steps after the linearised draws."""
    queue_capacity: int = 1000
    """Cells the priority queue holds."""
    queue_threshold: float = 1e-6
    """Priorities below this are not queued."""
    uniform_fraction: float = 0.5
    """Share of the random candidates drawn uniform over the scale bounds (the rest from
    the running Gaussian over visited states)."""
    next_action: str = "cheap"
    """â′ at a simulated outcome: the paper's neighbour-weighted ``"cheap"`` action, the
    ``"best-of"`` â and a 5-point grid by Q̂, or a full ``"greedy"`` search."""
    model_term: str = "pathwise"
    """Form of the priorities' model term: ``"pathwise"`` or the sampled ``"score"``."""
    plan_after: int = 10
    """Real transitions the model learns from before planning starts."""
    verify: int = 2
    """Prioritized: queue cells popped per backup, the backups going to the largest actual
    TD errors (1: trust the priorities)."""
    random_share: float = 0.0
    """Prioritized: expected share of backups taken from random candidates."""
    own_change: bool = False
    """Prioritized: count the change of a candidate's own prediction in its priority."""
    pipeline: bool = True
    """Prioritized: score a change's candidates in the next round's calls."""
    fallback: bool = True
    """Prioritized: back up random candidates when the queue is empty (or end planning)."""
    alpha: float | None = None
    """TD step size of the simulated backups (``None``: the memory's α)."""
    inserts_per_step: int | None = None
    """Most new instances one real step's simulated backups may store (``None``: no limit;
    each still needs no neighbour within ``min_distance · τ``)."""
    act_by: str = "q"
    """How the real action is chosen: ``"q"`` greedily on Q̂(s, ·) (paper §2), or
    ``"model"`` by looking through the learned model (:mod:`lazyrl.planning.shooting`;
    beyond the paper)."""
    act_horizon: int | None = None
    """``act_by="model"``: steps per sampled action sequence (``None``: ``10 × act_hold``,
    ten held actions)."""
    act_samples: int = 64
    """``act_by="model"``: sequences sampled per CEM iteration."""
    act_iters: int = 3
    """``act_by="model"``: CEM iterations per action."""
    act_elites: int = 8
    """``act_by="model"``: the elite set CEM refits its Gaussian to."""
    act_hold: int | None = None
    """``act_by="model"``: steps each sampled action is held within a sequence (``None``:
    about 0.1 s of the env's decision step ``dt``, at least 1; 1 for an env without
    ``dt``)."""
    act_prior: bool = False
    """``act_by="model"``: CEM starts from the memory's own policy (the cheap action â,
    rolled through the model) instead of the action box's middle."""
    act_leaf: str = "q"
    """``act_by="model"``: a sequence's return ends with Q̂ at the cheap action (``"q"``) or
    with nothing (``"none"``)."""

    def __post_init__(self) -> None:
        from lazyrl.planning.backup import NEXT_ACTIONS
        from lazyrl.planning.predecessors import PREDECESSOR_METHODS
        from lazyrl.planning.priority import MODEL_TERMS
        from lazyrl.planning.shooting import LEAVES

        ints = {name: check_int(getattr(self, name), flat(name), low=low) for name, low in (
            ("batch_backups", 1), ("lookahead_depth", 1), ("n_random", 0),
            ("n_predecessors", 0), ("mcmc_chains", 1), ("mh_steps", 0),
            ("queue_capacity", 1), ("plan_after", 0), ("verify", 1), ("act_samples", 1),
            ("act_iters", 1), ("act_elites", 1))}
        optional = {name: check_int(getattr(self, name), flat(name), low=0, allow_none=True)
                    for name in ("backups_per_step", "max_backups_per_step", "inserts_per_step")}
        optional.update({name: check_int(getattr(self, name), name, low=1, allow_none=True)
                         for name in ("act_horizon", "act_hold")})
        _set(self, {
            **ints, **optional,
            "kind": check_choice(self.kind, "planner", PLANNERS),
            "act_by": check_choice(self.act_by, "act_by", ACT_BY),
            "act_leaf": check_choice(self.act_leaf, "act_leaf", LEAVES),
            "next_action": check_choice(self.next_action, "next_action", NEXT_ACTIONS),
            "model_term": check_choice(self.model_term, "model_term", MODEL_TERMS),
            "predecessors": check_choice(self.predecessors, "predecessors",
                                         PREDECESSOR_METHODS),
            "ms_per_step": check_positive(self.ms_per_step, "ms_per_step", allow_zero=True,
                                          allow_none=True),
            "plan_tolerance": check_positive(self.plan_tolerance, "plan_tolerance",
                                             allow_zero=True),
            "queue_threshold": check_positive(self.queue_threshold, "queue_threshold",
                                              allow_zero=True),
            "uniform_fraction": check_real(self.uniform_fraction, "uniform_fraction",
                                           low=0.0, high=1.0),
            "random_share": check_real(self.random_share, "random_share", low=0.0, high=1.0),
            "alpha": check_real(self.alpha, "plan_alpha", low=0.0, high=1.0, low_open=True,
                                allow_none=True),
            **{name: check_bool(getattr(self, name), name)
               for name in ("own_change", "pipeline", "fallback", "act_prior")}})
        if self.backups_per_step is None and self.ms_per_step is None:
            raise ValueError("give backups_per_step or ms_per_step (or both): planning needs "
                             "a budget")


COMPONENTS: dict[str, type[Any]] = {
    "memory": MemoryConfig,
    "exploration": ExplorationConfig,
    "network": NetworkConfig,
    "model": ModelConfig,
    "planning": PlannerConfig,
}
"""Every component's settings dataclass, by the keyword an agent takes it as."""

RENAMES: dict[tuple[str, str], str] = {
    ("exploration", "scale"): "exploration_scale",
    ("exploration", "decay"): "exploration_decay",
    ("exploration", "min_scale"): "exploration_min_scale",
    ("model", "ridge"): "model_ridge",
    ("planning", "kind"): "planner",
    ("planning", "alpha"): "plan_alpha",
    ("planning", "inserts_per_step"): "plan_inserts_per_step",
}
"""``(component, field) -> flat name`` where the flat name is not the field's own."""


def flat(field: str, component: str = "planning") -> str:
    """The flat name of ``component``'s ``field``."""
    return RENAMES.get((component, field), field)


def flat_names(components: Sequence[str]) -> dict[str, tuple[str, str]]:
    """``flat name -> (component, field)`` for an agent made of ``components``.

    Raises
    ------
    RuntimeError
        If two of the components would share a flat name (a missing :data:`RENAMES` entry).
    """
    table: dict[str, tuple[str, str]] = {}
    for component in components:
        for f in dataclasses.fields(COMPONENTS[component]):
            name = flat(f.name, component)
            if name in table:
                raise RuntimeError(f"flat name {name!r} of {component} is also "
                                   f"{table[name][0]}'s")
            table[name] = (component, f.name)
    return table


def nest(params: Mapping[str, Any], components: Sequence[str],
         top: Sequence[str] = ()) -> dict[str, Any]:
    """Sort keyword settings into ``{component: {field: value}}`` and the agent's own
    ``top`` keywords.

    ``params`` may hold flat names and, per component, a mapping of its fields or its
    dataclass. A setting given both ways, or one no component has, is refused.

    Raises
    ------
    ValueError
        Naming the unknown or twice-given setting and listing the known ones.
    """
    table = flat_names(components)
    out: dict[str, Any] = {}
    unknown = sorted(set(params) - set(top) - set(components) - set(table))
    if unknown:
        known = sorted([*top, *components, *table])
        raise ValueError(f"no parameter(s) {unknown}; it takes: {', '.join(known)}")
    for name, value in params.items():
        if name in top:
            out[name] = value
        elif name in components:
            if isinstance(value, COMPONENTS[name]):
                value = {f.name: getattr(value, f.name) for f in dataclasses.fields(value)}
            elif not isinstance(value, Mapping):
                raise TypeError(f"{name} must be a {COMPONENTS[name].__name__} or a mapping "
                                f"of its fields, got {describe(value)}")
            _merge_into(out.setdefault(name, {}), value, name)
        else:
            component, field = table[name]
            _merge_into(out.setdefault(component, {}), {field: value}, name)
    return out


def _merge_into(target: dict[str, Any], new: Mapping[str, Any], name: str) -> None:
    twice = sorted(set(target) & set(new))
    if twice:
        raise ValueError(f"{name}: {twice} given twice (flat and nested)")
    target.update(new)


def merged(base: Mapping[str, Any], over: Mapping[str, Any]) -> dict[str, Any]:
    """Nested settings ``over`` on top of ``base`` (both from :func:`nest`): a component's
    fields merge, the rest is replaced."""
    out = {k: (dict(v) if isinstance(v, Mapping) else v) for k, v in base.items()}
    for key, value in over.items():
        if isinstance(value, Mapping) and isinstance(out.get(key), dict):
            out[key].update(value)
        else:
            out[key] = value
    return out


def resolve(given: Mapping[str, Any], overrides: Mapping[str, Any],
            defaults: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The settings dataclasses of an agent's components.

    Parameters
    ----------
    given : mapping
        ``component -> value`` as the agent's constructor was given it: a dataclass (used as
        it is), a mapping of some of its fields (applied on top of the default) or ``None``
        (the default).
    overrides : mapping
        Flat names or nested component settings applied on top of that (:func:`nest`).
    defaults : mapping, optional
        ``component -> dataclass`` where an agent's default is not the dataclass's own.

    Returns
    -------
    dict
        ``component -> dataclass``.
    """
    defaults = defaults or {}
    nested = nest(overrides, tuple(given))
    configs: dict[str, Any] = {}
    for name, value in given.items():
        base = defaults.get(name)
        config: Any
        if isinstance(value, Mapping):
            config = check_config(COMPONENTS[name], base, name, **value)
        else:
            config = check_config(COMPONENTS[name], base if value is None else value, name)
        configs[name] = check_config(COMPONENTS[name], config, name, **nested.get(name, {}))
    return configs
