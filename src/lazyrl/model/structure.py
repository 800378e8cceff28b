"""DPN structures as data: nodes, their kinds and features; validation; JSON (paper §3.1).

A structure is a DAG over next-step nodes (docs/design.md §4.1). Current-state
variables carry the env's ``state_names``, action variables its ``action_names``; the
nodes are ``next_<name>`` for every state variable, ``reward`` (Gaussian) and
``terminated`` (Bernoulli: 1 when the step ends the episode in failure, docs/domains.md §1.8).
A node's features may use current-state variables, action variables and other nodes,
as long as the node graph stays acyclic; a bias is always added by the model.

Examples
--------
>>> s = Structure(
...     state_names=("x", "v"), action_names=("a",),
...     nodes=(Node("next_x", ("x", "v", "a")), Node("next_v", ("v", "a")),
...            Node("terminated", ("next_x**2", "next_v**2"), kind="bernoulli"),
...            Node("reward", ("terminated", "x**2", "a**2"))))
>>> s.order
('next_x', 'next_v', 'terminated', 'reward')
>>> Structure.from_json(s.to_json()) == s
True
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym

from lazyrl.model.expressions import RESERVED_NAMES, FeatureLike, feature_inputs, feature_label

NODE_KINDS: tuple[str, ...] = ("gaussian", "bernoulli")
"""The conditional distributions a node may have (docs/design.md §4.1)."""
REWARD = "reward"
"""Name of the reward node."""
TERMINATED = "terminated"
"""Name of the Bernoulli failure-indicator node (docs/domains.md §1.8)."""
NEXT_PREFIX = "next_"
"""Prefix of the next-step node of each state variable."""


def next_name(state_name: str) -> str:
    """Return the node name of a state variable at the next step (``x -> next_x``)."""
    return NEXT_PREFIX + state_name


@dataclass(frozen=True)
class Node:
    """One DPN node: ``Y ~ N(θᵀ[1, φ(parents)], σ²)`` or ``Bernoulli(sigmoid(θᵀ[1, φ]))``.

    Parameters
    ----------
    name : str
        ``next_<state name>``, ``"reward"`` or ``"terminated"``.
    features : sequence of str or callable
        The features φ (the paper's sufficient statistics); the bias is implicit.
    kind : {"gaussian", "bernoulli"}
        The node's conditional distribution.
    """

    name: str
    features: tuple[FeatureLike, ...]
    kind: str = "gaussian"

    def __post_init__(self) -> None:
        if isinstance(self.features, (str, bytes)) or callable(self.features):
            raise TypeError(
                f"node {self.name!r}: features must be a sequence of features, "
                f"got the single value {self.features!r}; wrap it in a list"
            )
        object.__setattr__(self, "features", tuple(self.features))
        if self.kind not in NODE_KINDS:
            raise ValueError(
                f"node {self.name!r}: kind must be one of {NODE_KINDS}, got {self.kind!r}"
            )
        texts = [f.strip() for f in self.features if isinstance(f, str)]
        dup = sorted({t for t in texts if texts.count(t) > 1})
        if dup:
            raise ValueError(f"node {self.name!r}: duplicate features {dup}")

    @property
    def feature_labels(self) -> tuple[str, ...]:
        """Readable names of the coefficients: ``("1", *features)``."""
        return ("1", *(feature_label(f) for f in self.features))


@dataclass(frozen=True)
class Structure:
    """A validated DPN structure (paper §3.1; docs/design.md §4.1).

    Parameters
    ----------
    state_names : sequence of str
        The observation's variable names, in order.
    action_names : sequence of str
        The action's variable names, in order.
    nodes : sequence of Node
        One node per state variable (``next_<name>``), plus ``reward`` and ``terminated``.
    name : str
        A label (e.g. the env id it was written for).

    Raises
    ------
    ValueError
        Naming the problem: a bad or duplicate variable name, a state variable without a
        node, a missing ``reward`` or ``terminated`` node, a node of the wrong kind, an
        unknown node, a feature using an unknown variable, or a cycle among the nodes.
    """

    state_names: tuple[str, ...]
    action_names: tuple[str, ...]
    nodes: tuple[Node, ...]
    name: str = ""
    _order: tuple[str, ...] = field(default=(), init=False, repr=False, compare=False)
    _parents: dict[str, tuple[str, ...]] = field(
        default_factory=dict, init=False, repr=False, compare=False
    )

    def __post_init__(self) -> None:
        for attr in ("state_names", "action_names", "nodes"):
            value = getattr(self, attr)
            if isinstance(value, (str, bytes)):
                raise TypeError(f"{attr} must be a sequence, got the string {value!r}")
            object.__setattr__(self, attr, tuple(value))
        self._check_names()
        by_name = self._check_nodes()
        variables = self.variables
        parents: dict[str, tuple[str, ...]] = {}
        for node in self.nodes:
            used: dict[str, None] = {}
            for feat in node.features:
                try:
                    used.update(dict.fromkeys(feature_inputs(feat, variables)))
                except ValueError as exc:
                    raise ValueError(f"node {node.name!r}: {exc}") from None
            parents[node.name] = tuple(used)
        object.__setattr__(self, "_parents", parents)
        object.__setattr__(self, "_order", _topological_order(self.nodes, parents, by_name))

    def _check_names(self) -> None:
        names = (*self.state_names, *self.action_names)
        if not self.state_names:
            raise ValueError("state_names must name at least one state variable")
        for n in names:
            if not isinstance(n, str) or not n.isidentifier():
                raise ValueError(f"variable names must be identifiers, got {n!r}")
            if n in RESERVED_NAMES or n in (REWARD, TERMINATED) or n.startswith(NEXT_PREFIX):
                raise ValueError(
                    f"variable name {n!r} is reserved (a function, a constant, a node name "
                    f"or the {NEXT_PREFIX!r} prefix)"
                )
        if len(set(names)) != len(names):
            dup = sorted({n for n in names if names.count(n) > 1})
            raise ValueError(f"state and action names must be unique, repeated: {dup}")

    def _check_nodes(self) -> dict[str, Node]:
        by_name: dict[str, Node] = {}
        expected = {next_name(s) for s in self.state_names} | {REWARD, TERMINATED}
        for node in self.nodes:
            if not isinstance(node, Node):
                raise TypeError(f"nodes must be Node instances, got {node!r}")
            if node.name in by_name:
                raise ValueError(f"node {node.name!r} is defined twice")
            if node.name not in expected:
                raise ValueError(
                    f"unknown node {node.name!r}: nodes are next_<state name> for the state "
                    f"variables {list(self.state_names)}, {REWARD!r} and {TERMINATED!r}"
                )
            by_name[node.name] = node
        for s in self.state_names:
            if next_name(s) not in by_name:
                raise ValueError(f"state variable {s!r} has no node {next_name(s)!r}")
        for required, kind in ((REWARD, "gaussian"), (TERMINATED, "bernoulli")):
            if required not in by_name:
                raise ValueError(f"the structure has no {required!r} node ({kind})")
        for node in by_name.values():
            want = "bernoulli" if node.name == TERMINATED else "gaussian"
            if node.kind != want:
                raise ValueError(f"node {node.name!r} must be {want}, got kind {node.kind!r}")
        return by_name

    # -- derived views -----------------------------------------------------------

    @property
    def variables(self) -> tuple[str, ...]:
        """Every name a feature may use: state, action, then node names."""
        return (*self.state_names, *self.action_names, *(n.name for n in self.nodes))

    @property
    def order(self) -> tuple[str, ...]:
        """Node names in a topological order (declaration order among independent nodes)."""
        return self._order

    @property
    def next_state_nodes(self) -> tuple[str, ...]:
        """The ``next_<name>`` nodes in ``state_names`` order."""
        return tuple(next_name(s) for s in self.state_names)

    def node(self, name: str) -> Node:
        """Return the node called ``name``."""
        for n in self.nodes:
            if n.name == name:
                return n
        raise KeyError(f"no node {name!r}; nodes are {[n.name for n in self.nodes]}")

    def parents(self, name: str) -> tuple[str, ...]:
        """The variables node ``name``'s features use (its parents in the DAG)."""
        if name not in self._parents:
            raise KeyError(f"no node {name!r}; nodes are {list(self._parents)}")
        return self._parents[name]

    def node_parents(self, name: str) -> tuple[str, ...]:
        """The parents of node ``name`` that are themselves nodes (earlier next-step nodes)."""
        nodes = set(self._parents)
        return tuple(p for p in self.parents(name) if p in nodes)

    # -- serialization -------------------------------------------------------------

    def to_dict(self) -> dict[str, Any]:
        """Return a JSON-ready dict; raises ``TypeError`` if a feature is a callable."""
        nodes = []
        for node in self.nodes:
            for f in node.features:
                if not isinstance(f, str):
                    raise TypeError(
                        f"node {node.name!r}: the callable feature {feature_label(f)!r} cannot "
                        "be serialized; write it as an expression string"
                    )
            nodes.append({"name": node.name, "kind": node.kind, "features": list(node.features)})
        return {
            "name": self.name,
            "state_names": list(self.state_names),
            "action_names": list(self.action_names),
            "nodes": nodes,
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Structure:
        """Build a structure from :meth:`to_dict`'s output (validated)."""
        if not isinstance(data, Mapping):
            raise TypeError(f"a structure dict must be a mapping, got {type(data).__name__}")
        unknown = set(data) - {"name", "state_names", "action_names", "nodes"}
        missing = {"state_names", "action_names", "nodes"} - set(data)
        if unknown or missing:
            raise ValueError(
                f"bad structure dict: unknown keys {sorted(unknown)}, "
                f"missing keys {sorted(missing)}"
            )
        nodes = []
        for nd in data["nodes"]:
            extra = set(nd) - {"name", "kind", "features"}
            if extra or "name" not in nd or "features" not in nd:
                raise ValueError(f"bad node dict {nd!r}: keys are name, kind, features")
            nodes.append(Node(nd["name"], tuple(nd["features"]), nd.get("kind", "gaussian")))
        return cls(
            tuple(data["state_names"]), tuple(data["action_names"]), tuple(nodes),
            name=str(data.get("name", "")),
        )

    def to_json(self, indent: int | None = 2) -> str:
        """Return the structure as a JSON string."""
        return json.dumps(self.to_dict(), indent=indent)

    @classmethod
    def from_json(cls, text: str) -> Structure:
        """Parse a structure from a JSON string (validated)."""
        return cls.from_dict(json.loads(text))


def _topological_order(
    nodes: Sequence[Node], parents: Mapping[str, tuple[str, ...]], by_name: Mapping[str, Node]
) -> tuple[str, ...]:
    """Kahn's algorithm, stable in declaration order; a cycle raises naming its nodes."""
    deps = {n.name: {p for p in parents[n.name] if p in by_name} for n in nodes}
    order: list[str] = []
    done: set[str] = set()
    while len(order) < len(nodes):
        ready = [n.name for n in nodes if n.name not in done and deps[n.name] <= done]
        if not ready:
            raise ValueError(f"the nodes form a cycle: {' -> '.join(_find_cycle(deps, done))}")
        order.append(ready[0])
        done.add(ready[0])
    return tuple(order)


def _find_cycle(deps: Mapping[str, set[str]], done: set[str]) -> list[str]:
    # every remaining node has a remaining parent: walk parents until a node repeats
    start = next(n for n in deps if n not in done)
    path = [start]
    while True:
        nxt = sorted(deps[path[-1]] - done)[0]
        if nxt in path:
            cycle = [*path[path.index(nxt):], nxt]
            return cycle[::-1]  # child -> parent walk reversed: parent -> child order
        path.append(nxt)


def generic_structure(
    state_names: Sequence[str], action_names: Sequence[str], name: str = "generic"
) -> Structure:
    """A default structure for an env without expert knowledge (docs/design.md §4.7).

    Every next-state node and the reward use all current-state and action variables
    through linear terms, squares and pairwise products (a full quadratic); ``terminated``
    is a Bernoulli node on the next-state variables and their squares (a box-like failure
    region approximated by an ellipse, docs/domains.md §1.8).

    Parameters
    ----------
    state_names, action_names : sequence of str
        Variable names, e.g. ``("x0", "x1")`` and ``("a0",)`` for an env that is not lazyrl's.
    name : str
        The structure's label.
    """
    inputs = (*state_names, *action_names)
    quad: list[str] = list(inputs) + [f"{u}**2" for u in inputs]
    quad += [f"{u}*{w}" for i, u in enumerate(inputs) for w in inputs[i + 1:]]
    nodes = [Node(next_name(s), tuple(quad)) for s in state_names]
    term = [next_name(s) for s in state_names] + [f"{next_name(s)}**2" for s in state_names]
    nodes.append(Node(TERMINATED, tuple(term), kind="bernoulli"))
    nodes.append(Node(REWARD, (*quad, TERMINATED)))
    return Structure(tuple(state_names), tuple(action_names), tuple(nodes), name=name)


def generic_structure_for(env: gym.Env) -> Structure:
    """:func:`generic_structure` over an env's variables: any env with one-dimensional Box
    observation and action spaces.

    The variables take the env's ``state_names`` and ``action_names`` when it has them (as
    lazyrl's envs do) and they fit the spaces, else ``x0, x1, …`` and ``a0, …``; the name
    is the env's id, or ``generic:<class name>``. Wrappers are not looked through: pass
    ``env.unwrapped`` for the names of a wrapped env.

    Raises
    ------
    TypeError
        For an env whose spaces are not one-dimensional Boxes.
    """
    sizes = []
    for what, space in (("observation", env.observation_space), ("action", env.action_space)):
        if not isinstance(space, gym.spaces.Box) or len(space.shape) != 1:
            raise TypeError(
                f"a generic DPN structure needs one-dimensional Box spaces; the {what} space of "
                f"{type(env).__name__} is {space!r}"
            )
        sizes.append(int(space.shape[0]))
    n_obs, n_act = sizes
    state: Any = getattr(env, "state_names", ())
    action: Any = getattr(env, "action_names", ())
    state_names = tuple(state) if len(state) == n_obs else tuple(f"x{i}" for i in range(n_obs))
    action_names = tuple(action) if len(action) == n_act else tuple(f"a{i}" for i in range(n_act))
    spec = getattr(env, "spec", None)
    return generic_structure(state_names, action_names, name=getattr(spec, "id", None) or
                             f"generic:{type(env).__name__}")


__all__ = [
    "NEXT_PREFIX",
    "NODE_KINDS",
    "REWARD",
    "TERMINATED",
    "Node",
    "Structure",
    "generic_structure",
    "generic_structure_for",
    "next_name",
]
