"""The learned world model: a dynamic probabilistic network (paper §3.1; docs/design.md §4).

* :mod:`~lazyrl.model.expressions` — the feature-expression language and its parser;
* :mod:`~lazyrl.model.features` — feature expressions compiled into one batched program;
* :mod:`~lazyrl.model.structure` — DPN structures as data (validation, JSON), and the
  generic full-quadratic structure of any Box env (:func:`generic_structure_for`);
* :mod:`~lazyrl.model.estimators` — the online node estimators and log-densities;
* :mod:`~lazyrl.model.graph` — a structure compiled for batched evaluation;
* :mod:`~lazyrl.model.fitting` — the DPN's online learning;
* :mod:`~lazyrl.model.dpn` — :class:`DPN`: learning, mean/sampled outcomes, log-densities;
* :mod:`~lazyrl.model.model_env` — :class:`ModelEnv`, the model stepped like an env.

The package knows no domain: the expert structures of lazyrl's domains, and
:func:`lazyrl.envs.structure_for` that picks an env's structure, are in
:mod:`lazyrl.envs`.
"""

from __future__ import annotations

from lazyrl.model.dpn import DPN, MeanNext, SampledNext
from lazyrl.model.expressions import parse_expression
from lazyrl.model.features import FeatureProgram, compile_feature
from lazyrl.model.model_env import ModelEnv, ModelStep
from lazyrl.model.structure import (
    REWARD,
    TERMINATED,
    Node,
    Structure,
    generic_structure,
    generic_structure_for,
    next_name,
)

__all__ = [
    "DPN",
    "REWARD",
    "TERMINATED",
    "FeatureProgram",
    "MeanNext",
    "ModelEnv",
    "ModelStep",
    "Node",
    "SampledNext",
    "Structure",
    "compile_feature",
    "generic_structure",
    "generic_structure_for",
    "next_name",
    "parse_expression",
]
