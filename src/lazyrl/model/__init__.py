"""The learned world model: a dynamic probabilistic network (paper §3.1; DESIGN.md).

* :mod:`~lazyrl.model.expressions` — the feature-expression language and its parser;
* :mod:`~lazyrl.model.features` — feature expressions compiled into one batched program;
* :mod:`~lazyrl.model.structure` — DPN structures as data (validation, JSON);
* :mod:`~lazyrl.model.estimators` — the online node estimators and log-densities;
* :mod:`~lazyrl.model.graph` — a structure compiled for batched evaluation;
* :mod:`~lazyrl.model.fitting` — the DPN's online learning;
* :mod:`~lazyrl.model.dpn` — :class:`DPN`: learning, mean/sampled outcomes, log-densities;
* :mod:`~lazyrl.model.model_env` — :class:`ModelEnv`, the model stepped like an env;
* :func:`structure_for` — the shipped expert structure of an env (kept beside the envs,
  in :mod:`lazyrl.envs.structures`), or a generic one.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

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
    next_name,
)

if TYPE_CHECKING:
    import gymnasium as gym


def structure_for(env_or_id: gym.Env | str) -> Structure:
    """The DPN structure of an env or env id; see :func:`lazyrl.envs.structures.structure_for`."""
    # imported here: lazyrl.envs.structures imports this package's structure module
    from lazyrl.envs.structures import structure_for as _structure_for

    return _structure_for(env_or_id)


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
    "next_name",
    "parse_expression",
    "structure_for",
]
