"""DPN structures: validation with named errors, topological order, JSON round trip."""

from __future__ import annotations

import json

import gymnasium as gym
import pytest

from lazyrl.envs import ENV_IDS, structure_for
from lazyrl.model import Node, Structure, generic_structure, generic_structure_for


def _nodes(**override: Node) -> tuple[Node, ...]:
    base = {
        "next_x": Node("next_x", ("x", "v", "a")),
        "next_v": Node("next_v", ("v", "a")),
        "terminated": Node("terminated", ("next_x**2", "next_v**2"), kind="bernoulli"),
        "reward": Node("reward", ("terminated", "x**2", "a**2")),
    }
    base.update(override)
    return tuple(base.values())


def _make(nodes=None, state=("x", "v"), action=("a",)) -> Structure:
    return Structure(state, action, _nodes() if nodes is None else nodes)


def test_valid_structure_order_and_parents():
    s = _make()
    assert s.order == ("next_x", "next_v", "terminated", "reward")
    assert s.parents("reward") == ("terminated", "x", "a")
    assert s.node_parents("terminated") == ("next_x", "next_v")
    assert s.next_state_nodes == ("next_x", "next_v")
    assert s.node("next_v").feature_labels == ("1", "v", "a")


def test_order_puts_parents_first_whatever_the_declaration_order():
    nodes = tuple(reversed(_nodes(next_v=Node("next_v", ("next_x", "a")))))
    s = _make(nodes)
    order = s.order
    for name in order:
        for parent in s.node_parents(name):
            assert order.index(parent) < order.index(name)
    assert order.index("next_x") < order.index("next_v")


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"nodes": _nodes(next_x=Node("next_x", ("x", "next_v")),
                          next_v=Node("next_v", ("next_x",)))},
         r"cycle: (next_x -> next_v -> next_x|next_v -> next_x -> next_v)"),
        ({"nodes": _nodes(next_x=Node("next_x", ("next_x",)))}, "cycle: next_x -> next_x"),
        ({"nodes": _nodes(next_v=Node("next_v", ("v", "speed")))},
         "node 'next_v'.*unknown name 'speed'"),
        ({"nodes": _nodes(next_v=Node("next_v", ("v", "x.real")))}, "node 'next_v'.*x.real"),
        ({"nodes": tuple(n for n in _nodes() if n.name != "next_v")},
         "state variable 'v' has no node 'next_v'"),
        ({"nodes": tuple(n for n in _nodes() if n.name != "reward")}, "no 'reward' node"),
        ({"nodes": tuple(n for n in _nodes() if n.name != "terminated")},
         "no 'terminated' node"),
        ({"nodes": _nodes(terminated=Node("terminated", ("next_x",)))},
         "'terminated' must be bernoulli"),
        ({"nodes": _nodes(reward=Node("reward", ("x",), kind="bernoulli"))},
         "'reward' must be gaussian"),
        ({"nodes": (*_nodes(), Node("next_y", ("x",)))}, "unknown node 'next_y'"),
        ({"nodes": (*_nodes(), Node("next_x", ("x",)))}, "'next_x' is defined twice"),
        ({"state": ("x", "x")}, "unique"),
        ({"state": ("x", "v"), "action": ("x",)}, "unique"),
        ({"state": ("x", "sin")}, "reserved"),
        ({"state": ("x", "next_v")}, "reserved"),
        ({"state": ("x", "v-1")}, "identifiers"),
        ({"state": ()}, "at least one"),
    ],
)
def test_bad_structures_are_named(kwargs, message):
    with pytest.raises(ValueError, match=message):
        _make(**kwargs)


def test_node_checks_its_own_arguments():
    with pytest.raises(ValueError, match="kind must be one of"):
        Node("next_x", ("x",), kind="poisson")
    with pytest.raises(TypeError, match="wrap it in a list"):
        Node("next_x", "x")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="duplicate features"):
        Node("next_x", ("x", "x"))
    with pytest.raises(TypeError, match="Node instances"):
        Structure(("x",), ("a",), ({"name": "next_x"},))  # type: ignore[arg-type]


def test_json_round_trip_and_dict_errors():
    s = _make()
    again = Structure.from_json(s.to_json())
    assert again == s and again.order == s.order
    data = json.loads(s.to_json())
    assert data["nodes"][2] == {"name": "terminated", "kind": "bernoulli",
                                "features": ["next_x**2", "next_v**2"]}
    with pytest.raises(ValueError, match="unknown keys \\['extra'\\]"):
        Structure.from_dict({**data, "extra": 1})
    with pytest.raises(ValueError, match="missing keys \\['nodes'\\]"):
        Structure.from_dict({k: v for k, v in data.items() if k != "nodes"})
    with pytest.raises(ValueError, match="bad node dict"):
        Structure.from_dict({**data, "nodes": [{"name": "next_x", "feats": ["x"]}]})
    bad = {**data, "nodes": [*data["nodes"][:3], {"name": "reward", "features": ["zz"]}]}
    with pytest.raises(ValueError, match="unknown name 'zz'"):
        Structure.from_dict(bad)


def test_callable_features_validate_but_do_not_serialize():
    def xv(x, v):
        return x * v

    s = _make(_nodes(next_x=Node("next_x", ("x", xv))))
    assert s.parents("next_x") == ("x", "v")
    with pytest.raises(TypeError, match="callable feature 'xv'"):
        s.to_json()


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_shipped_structures_round_trip(env_id):
    s = structure_for(env_id)
    assert s.name == env_id
    assert Structure.from_json(s.to_json()) == s


def test_generic_structure_is_a_full_quadratic():
    s = generic_structure(("x0", "x1", "x2"), ("a0",))
    n_in = 4
    for name in ("next_x0", "next_x1", "next_x2"):
        assert len(s.node(name).features) == 2 * n_in + n_in * (n_in - 1) // 2
    assert "x1*a0" in s.node("next_x0").features
    assert s.node("terminated").kind == "bernoulli"
    assert set(s.node_parents("terminated")) == {"next_x0", "next_x1", "next_x2"}
    assert s.node_parents("reward") == ("terminated",)
    assert Structure.from_json(s.to_json()) == s


def test_generic_structure_for_reads_an_envs_spaces_and_names():
    pendulum = gym.make("Pendulum-v1")
    assert generic_structure_for(pendulum.unwrapped) == generic_structure(
        ("x0", "x1", "x2"), ("a0",), name="Pendulum-v1")
    named = gym.make("lazyrl/CartCentering-v0").unwrapped  # has state_names, action_names
    s = generic_structure_for(named)
    assert (s.state_names, s.action_names, s.name) == (("x", "v"), ("a",),
                                                      "lazyrl/CartCentering-v0")
    assert s == generic_structure(("x", "v"), ("a",), name="lazyrl/CartCentering-v0")
    with pytest.raises(TypeError, match="Box spaces; the action space of CartPoleEnv"):
        generic_structure_for(gym.make("CartPole-v1").unwrapped)
