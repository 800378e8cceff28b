"""Consistency checks of a loaded agent: what the checksum cannot vouch for.

The SHA-256 of :mod:`lazyrl.checkpoint.archive` refuses any file damaged after it was
written. A file written to deceive carries a valid checksum, so the state it rebuilds is
checked too: the spaces and dimensions agree, the instance memory's arrays have the shapes
and ranges its indexes assume (an id past the end would otherwise surface much later as an
``IndexError`` in a query), the model's coefficients match its structure, the network's
weights match its inputs, and every learned value is finite. Each failure is a
``ValueError`` naming the part.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

__all__ = ["check_agent", "check_index", "check_memory"]


def _need(ok: bool, what: str) -> None:
    if not ok:
        raise ValueError(what)


def _array(x: Any, what: str, ndim: int, dtype: str | None = None) -> np.ndarray:
    _need(isinstance(x, np.ndarray) and x.ndim == ndim, f"{what} must be a {ndim}-D array")
    if dtype is not None:
        _need(x.dtype == np.dtype(dtype), f"{what} must be {dtype}, is {x.dtype}")
    return x


def _finite(x: Any, what: str) -> None:
    _need(bool(np.all(np.isfinite(np.asarray(x, dtype=np.float64)))), f"{what} must be finite")


def check_index(index: Any, dim: int, what: str) -> None:
    """A :class:`~lazyrl.memory.index.NeighbourIndex` is internally consistent (its loading
    already checked the saved arrays and rebuilt the trees from them)."""
    from lazyrl.memory.index import NeighbourIndex

    _need(isinstance(index, NeighbourIndex) and index.dim == dim,
          f"{what} must be a {dim}-D NeighbourIndex")
    pts = _array(index._pts, f"{what} points", 2, "float64")
    alive = _array(index._alive, f"{what} alive mask", 1, "bool")
    size = index._size
    _need(pts.shape[1] == dim and alive.size == pts.shape[0], f"{what} arrays disagree in shape")
    _need(type(size) is int and 0 <= size < pts.shape[0], f"{what} size {size!r} is out of range")
    _need(not alive[size:].any(), f"{what} has live slots past its size")
    _need(index._n_alive == int(alive.sum()), f"{what} live count disagrees with its mask")
    _finite(pts[:size][alive[:size]], f"{what} live points")
    # the slots past the size are never read but for the last, the inf sentinel that −1
    # padding gathers (they are left unwritten, so a large memory's spare room costs nothing)
    _need(bool(np.isinf(pts[-1]).all()), f"{what} has no inf sentinel row")


def check_memory(memory: Any, obs_dim: int, act_dim: int) -> None:
    """An :class:`~lazyrl.memory.InstanceQ` matches the agent and is consistent."""
    from lazyrl.memory.qfunction import InstanceQ

    _need(isinstance(memory, InstanceQ), "memory must be an InstanceQ")
    _need((memory.obs_dim, memory.act_dim, memory.dim) == (obs_dim, act_dim, obs_dim + act_dim),
          "memory dimensions do not match the agent's spaces")
    for scaler, n, name in ((memory.obs_scaler, obs_dim, "observation"),
                            (memory.act_scaler, act_dim, "action")):
        _need(scaler.low.shape == (n,) and scaler.high.shape == (n,),
              f"memory {name} bounds have the wrong shape")
        _need(bool(np.all(scaler.high > scaler.low)), f"memory {name} bounds are empty")
        _finite(scaler.scale, f"memory {name} scale")
    psi, state = memory.store.psi, memory.store.state
    check_index(psi, obs_dim + act_dim, "memory ψ index")
    check_index(state, obs_dim, "memory state index")
    _need(psi.size == state.size and bool(np.array_equal(psi.alive, state.alive)),
          "memory ψ and state indexes disagree on their instances")
    _need(bool(np.array_equal(psi.points[psi.alive][:, :obs_dim], state.points[state.alive])),
          "memory ψ and state indexes hold different states")
    q = _array(memory.store.values, "memory values", 1, "float64")
    _need(q.size >= psi.size + 1 and q[-1] == 0.0, "memory values are too few")
    _finite(q[: psi.size][psi.alive], "memory values")
    _need(type(memory.k) is int and memory.k >= 1, "memory k must be a positive integer")
    for name in ("tau", "radius", "alpha", "epsilon", "min_distance", "q0", "ridge"):
        value = getattr(memory, name)
        _need(type(value) is float and np.isfinite(value), f"memory {name} must be a float")
    cap = memory.max_instances
    _need(cap is None or (type(cap) is int and psi.n <= cap),
          "memory holds more instances than its max_instances")


def _check_model(model: Any) -> None:
    from lazyrl.model.dpn import DPN

    _need(isinstance(model, DPN), "model must be a DPN")
    for node in model.structure.order:
        coef = model.coef_.get(node)
        _need(isinstance(coef, np.ndarray) and coef.shape == (model._g.size[node],),
              f"model coefficients of {node!r} do not match its features")
        _finite(coef, f"model coefficients of {node!r}")
    _finite(model._bank.coef_, "model coefficients")
    _finite(model._bank._r, "model statistics")


def _check_network(agent: Any) -> None:
    params = agent.params_
    n_in, n_hidden = agent.obs_dim + agent.act_dim, agent.network.config.n_hidden
    shapes = ((n_hidden, n_in), (n_hidden,), (n_hidden,), ())
    for value, shape, name in zip(params, shapes, ("w1", "b1", "w2", "b2"), strict=True):
        _need(np.shape(value) == shape, f"network weights {name} must have shape {shape}")
        _finite(value, f"network weights {name}")


def check_agent(agent: Any) -> None:
    """Check a freshly loaded agent (see the module docstring); ``ValueError`` naming the
    first inconsistency."""
    for space, name in ((agent.observation_space, "observation"),
                        (agent.action_space, "action")):
        _need(isinstance(space, gym.spaces.Box) and len(space.shape) == 1,
              f"the {name} space must be a one-dimensional Box")
    _need(agent.obs_dim == agent.observation_space.shape[0]
          and agent.act_dim == agent.action_space.shape[0], "agent dimensions disagree")
    for bound in (agent.action_low, agent.action_high):
        _need(np.shape(bound) == (agent.act_dim,), "action bounds have the wrong shape")
        _finite(bound, "action bounds")
    _need(isinstance(agent.rng, np.random.Generator), "agent rng must be a Generator")
    _need(isinstance(agent.history_, list) and all(isinstance(r, dict) for r in agent.history_),
          "agent history must be a list of records")
    memory = getattr(agent, "memory", None)
    if memory is not None:
        check_memory(memory, agent.obs_dim, agent.act_dim)
    model = getattr(agent, "model", None)
    if model is not None:
        _check_model(model)
        planner = getattr(agent, "planner", None)
        _need(planner is None or (planner.memory is memory and planner.model is model),
              "the planner must plan with the agent's own memory and model")
    if getattr(agent, "params_", None) is not None:
        _check_network(agent)
