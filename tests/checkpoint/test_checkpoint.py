"""Checkpoints: no pickle, every bit checked, a round trip changes nothing (docs/checkpoints.md)."""

from __future__ import annotations

import copy
import json
import os
import pickle
import subprocess
import sys
import textwrap
import zipfile
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest

import lazyrl
from lazyrl.agents import make_agent
from lazyrl.agents.base import BaseAgent
from lazyrl.agents.instance_sarsa import InstanceSarsa
from lazyrl.checkpoint import (
    FORMAT_VERSION,
    checkpoint_info,
    load_agent,
    same_state,
    save_agent,
)
from lazyrl.checkpoint.archive import read_archive, write_archive
from lazyrl.checkpoint.state import encode

CC = "lazyrl/CartCentering-v0"
CARTPOLE = "lazyrl/CartPole-v0"
LEARNERS = ("kr-q", "lwr-q", "nn-q", "ps", "dyna", "lookahead")
SMALL = {"ps": {"backups_per_step": 3}, "dyna": {"backups_per_step": 3},
         "lookahead": {"backups_per_step": 3}}
# per-trial timings: the only fields of a trial record that depend on the machine
TIMING = ("wall_s", "plan_s", "backup_s", "candidates_s", "act_s", "model_s", "priority_s",
          "mcmc_s", "plan_ms_per_step")


def _learned(name: str, env_id: str = CC, trials: int = 2, seed: int = 0) -> tuple[Any, gym.Env]:
    env = gym.make(env_id)
    agent = make_agent(name, env, seed=seed, **SMALL.get(name, {}))
    agent.learn(env, trials)
    return agent, env


def _canon(value: Any) -> Any:
    return "nan" if isinstance(value, float) and value != value else value  # NaN == NaN here


def _untimed(history: list[dict[str, Any]]) -> list[dict[str, Any]]:
    return [{k: _canon(v) for k, v in r.items() if k not in TIMING and not k.endswith("_s")}
            for r in history]


class _Marker:
    """A pickle that creates a file when loaded, as a malicious checkpoint would."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self) -> tuple[Any, ...]:
        return (os.system, (f"touch {self.marker}",))


# -- nothing in a file runs code ---------------------------------------------------------


def test_a_malicious_pickle_is_refused_before_anything_runs(tmp_path: Path) -> None:
    marker = tmp_path / "pwned"
    bad = tmp_path / "evil.ckpt"
    blob = pickle.dumps({"magic": "lazyrl-agent-checkpoint", "version": 1,
                         "agent": _Marker(marker)}, protocol=pickle.HIGHEST_PROTOCOL)
    bad.write_bytes(blob)
    for load in (lazyrl.load_agent, BaseAgent.load, InstanceSarsa.load):
        with pytest.raises(ValueError, match=r"pickle checkpoint from lazyrl 0\.1.*never reads"):
            load(bad)
    assert not marker.exists()
    assert bad.read_bytes() == blob  # left as it was


def test_no_command_reads_a_pickle(tmp_path: Path) -> None:
    """lazyrl 0.1 had ``lazyrl convert --trust``, which unpickled an old checkpoint; files
    from users are never unpickled, so the command is gone."""
    agent, _ = _learned("kr-q")
    old = tmp_path / "old.pkl"
    with old.open("wb") as fh:  # what lazyrl 0.1's save wrote
        pickle.dump({"magic": "lazyrl-agent-checkpoint", "version": 1,
                     "class": "lazyrl.agents.instance_sarsa.InstanceSarsa", "agent": agent}, fh)
    run = [sys.executable, "-m", "lazyrl", "convert", str(old), str(tmp_path / "new.ckpt"),
           "--trust"]
    refused = subprocess.run(run, capture_output=True, text=True, check=False)
    assert refused.returncode == 2 and "invalid choice: 'convert'" in refused.stderr
    assert not (tmp_path / "new.ckpt").exists()


def test_the_file_is_json_and_npy_that_numpy_reads_without_pickle(tmp_path: Path) -> None:
    agent, _ = _learned("kr-q")
    path = agent.save(tmp_path / "a.ckpt")
    with zipfile.ZipFile(path) as zf:
        names = zf.namelist()
        document = json.loads(zf.read("checkpoint.json"))
    assert names[0] == "checkpoint.json" and names[-1] == "checksum.sha256"
    with np.load(path, allow_pickle=False) as npz:
        arrays = [npz[n[: -len(".npy")]] for n in names[1:-1]]
    assert len(arrays) == len(names) - 2 > 0
    assert document["format_version"] == FORMAT_VERSION
    assert document["agent"] == "kr-q" and document["seed"] == 0
    assert document["lazyrl_version"] == lazyrl.__version__
    info = checkpoint_info(path)
    assert "state" not in info and info["n_trials"] == 2 and info["config"] == {}
    ps, _ = _learned("ps", trials=1)
    assert checkpoint_info(ps.save(tmp_path / "ps.ckpt"))["config"] == {"backups_per_step": 3}
    # the random streams are plain JSON: the bit generator's name and state
    text = json.dumps(document["state"])
    assert '"bit_generator": "PCG64"' in text


# -- a round trip changes nothing -------------------------------------------------------


@pytest.mark.parametrize("name", [*LEARNERS, "random", "lqr"])
@pytest.mark.parametrize("env_id", [CC, CARTPOLE])
def test_a_round_trip_gives_back_the_same_agent(tmp_path: Path, name: str, env_id: str) -> None:
    agent, _ = _learned(name, env_id)
    loaded = load_agent(agent.save(tmp_path / "a.ckpt"))
    assert type(loaded) is type(agent)
    assert same_state(loaded, agent)
    assert [{k: _canon(v) for k, v in r.items()} for r in loaded.history_] == [
        {k: _canon(v) for k, v in r.items()} for r in agent.history_]
    for obs in np.random.default_rng(1).uniform(-0.5, 0.5, (4, agent.obs_dim)):
        np.testing.assert_array_equal(loaded.predict(obs), agent.predict(obs))


@pytest.mark.parametrize("name", LEARNERS)
def test_learning_continued_from_a_checkpoint_equals_learning_that_never_stopped(
    tmp_path: Path, name: str
) -> None:
    agent, env = _learned(name, trials=1, seed=3)
    twin_env = copy.deepcopy(env)  # the world goes on where it was, for both
    twin = load_agent(agent.save(tmp_path / "a.ckpt"))
    twin._seeded_envs = {id(twin_env.unwrapped)}  # the same env goes on: no fresh seeding
    agent.learn(env, 2)
    twin.learn(twin_env, 2)
    assert _untimed(twin.history_) == _untimed(agent.history_)
    twin._seeded_envs, twin.history_ = agent._seeded_envs, agent.history_
    assert _without_timers(encode(twin)) == _without_timers(encode(agent))


def _without_timers(encoded: tuple[Any, list[np.ndarray]]) -> tuple[Any, list[bytes]]:
    """An encoded state with the seconds the agent has spent (attributes ``*_s``) left out,
    and its arrays as bytes."""

    def strip(node: Any) -> Any:
        if isinstance(node, dict):
            return {k: strip(v) for k, v in node.items()
                    if not (k.endswith("_s") and isinstance(v, float))}
        if isinstance(node, list):
            return [strip(v) for v in node]
        return node

    tree, arrays = encoded
    return strip(tree), [a.dtype.str.encode() + a.tobytes() for a in arrays]


# -- damaged, edited and foreign files ----------------------------------------------------


def test_every_single_bit_flip_is_refused_or_loads_the_same_agent(tmp_path: Path) -> None:
    agent, _ = _learned("kr-q", trials=3)
    path = agent.save(tmp_path / "a.ckpt")
    good = path.read_bytes()
    rng = np.random.default_rng(0)
    # the zip's headers (the first and last kilobyte) and the body, uniformly
    n = len(good)
    positions = np.concatenate([rng.integers(0, min(1024, n), 100),
                                rng.integers(max(0, n - 1024), n, 100),
                                rng.integers(0, n, 200)])
    refused = same = 0
    bad = tmp_path / "flipped.ckpt"
    for pos in positions:
        data = bytearray(good)
        data[pos] ^= 1 << int(rng.integers(8))
        bad.write_bytes(bytes(data))
        try:
            loaded = load_agent(bad)
        except ValueError as exc:
            assert str(bad) in str(exc)
            refused += 1
            continue
        assert same_state(loaded, agent), f"a flip at byte {pos} changed the agent"
        same += 1
    assert refused + same == len(positions)
    assert refused >= 0.75 * len(positions)  # unused zip header fields may flip harmlessly
    for cut in (0, 10, n // 3, n - 30, n - 1):
        bad.write_bytes(good[:cut])
        with pytest.raises(ValueError, match=r"flipped\.ckpt"):
            load_agent(bad)


def _rewrite(path: Path, edit: Any) -> None:
    """Edit a checkpoint's JSON document and write it back with a valid checksum, as
    someone crafting a file would."""
    document, arrays = read_archive(path)
    edit(document, arrays)
    write_archive(path, document, arrays)


def _find(node: Any, cls: str) -> dict[str, Any]:
    if isinstance(node, dict):
        if node.get("cls") == cls:
            return node
        children = list(node.values())
    elif isinstance(node, list):
        children = node
    else:
        children = []
    for child in children:
        found = _find(child, cls)
        if found:
            return found
    return {}


def test_a_crafted_file_with_a_valid_checksum_is_still_checked(tmp_path: Path) -> None:
    agent, _ = _learned("kr-q")
    path = agent.save(tmp_path / "a.ckpt")
    good = path.read_bytes()

    def unknown_class(doc: dict[str, Any], _: list[np.ndarray]) -> None:
        _find(doc["state"], "lazyrl.memory.scaling:UnitBoxScaler")["cls"] = "os:system"

    def unknown_function(doc: dict[str, Any], _: list[np.ndarray]) -> None:
        text = json.dumps(doc["state"]).replace("kernel_sq:gaussian", "builtins:eval")
        doc["state"] = json.loads(text)

    def mask_shorter_than_the_points(doc: dict[str, Any], arrays: list[np.ndarray]) -> None:
        i = _find(doc["state"], "lazyrl.memory.index:NeighbourIndex")["state"]["alive"]["i"]
        arrays[i] = arrays[i][:-1]

    def values_of_another_dtype(doc: dict[str, Any], arrays: list[np.ndarray]) -> None:
        i = _find(doc["state"], "lazyrl.memory.qfunction:InstanceQ")["state"]["_q"]["i"]
        arrays[i] = arrays[i].astype(np.float32)

    def other_name(doc: dict[str, Any], _: list[np.ndarray]) -> None:
        doc["agent"] = "lwr-q"

    cases = [(unknown_class, "not loaded"), (unknown_function, "unknown function"),
             (mask_shorter_than_the_points, "one entry per slot"),
             (other_name, "not 'lwr-q'")]
    for edit, message in cases:
        path.write_bytes(good)
        _rewrite(path, edit)
        with pytest.raises(ValueError, match=message):
            load_agent(path)
    path.write_bytes(good)
    _rewrite(path, lambda doc, _: doc.update(format_version=FORMAT_VERSION + 1))
    with pytest.raises(ValueError, match="upgrade lazyrl"):
        load_agent(path)
    path.write_bytes(good)
    _rewrite(path, lambda doc, _: doc.update(agent="no-such-agent"))
    with pytest.raises(ValueError, match="unknown agent 'no-such-agent'"):
        load_agent(path)
    path.write_bytes(good)
    _rewrite(path, values_of_another_dtype)
    with pytest.raises(ValueError, match="memory values must be float64"):
        load_agent(path)
    (tmp_path / "foreign").write_bytes(b"hello, world")
    with pytest.raises(ValueError, match="not a lazyrl checkpoint"):
        load_agent(tmp_path / "foreign")
    with pytest.raises(FileNotFoundError):
        load_agent(tmp_path / "missing")


def test_an_agent_of_another_class_is_named(tmp_path: Path) -> None:
    agent, _ = _learned("nn-q")
    path = agent.save(tmp_path / "a.ckpt")
    with pytest.raises(ValueError, match="holds a NeuralQ, not a InstanceSarsa"):
        InstanceSarsa.load(path)


# -- saving -------------------------------------------------------------------------------


def test_a_feature_given_as_a_callable_cannot_be_saved_and_nothing_is_lost(
    tmp_path: Path,
) -> None:
    from lazyrl.envs import structure_for
    from lazyrl.model.structure import Node, Structure

    env = gym.make(CC)
    base = structure_for(env.unwrapped)
    nodes = [Node(n.name, (lambda x: x * 1.0, *n.features[1:]), n.kind)
             if n.name == "next_x" else n for n in base.nodes]
    agent = make_agent("ps", env, seed=0, structure=Structure(base.state_names,
                                                              base.action_names, nodes))
    path = tmp_path / "a.ckpt"
    path.write_bytes(b"earlier")
    with pytest.raises(TypeError, match=r"agent\.model\.structure.*expression string"):
        agent.save(path)
    assert path.read_bytes() == b"earlier"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.ckpt"]


def test_a_killed_save_keeps_the_old_checkpoint_and_the_next_save_removes_the_orphan(
    tmp_path: Path,
) -> None:
    agent, _ = _learned("kr-q")
    path = agent.save(tmp_path / "a.ckpt")
    good = path.read_bytes()
    # a child loads the agent, grows its memory, and is killed half-way through saving it
    script = textwrap.dedent(f"""
        import os, signal
        import numpy as np
        import lazyrl.checkpoint.archive as archive
        from lazyrl.checkpoint import load_agent
        agent = load_agent({str(path)!r})
        rng = np.random.default_rng(0)
        agent.memory.add_instances(rng.uniform(size=(200_000, 3)), rng.normal(size=200_000),
                                   scaled=True)
        real, count = archive.np.lib.format.write_array, [0]
        def write_then_die(fh, arr, **kw):
            real(fh, arr, **kw)
            count[0] += 1
            if arr.nbytes > 1_000_000:
                os.kill(os.getpid(), signal.SIGKILL)
        archive.np.lib.format.write_array = write_then_die
        agent.save({str(path)!r})
    """)
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, check=False)
    assert proc.returncode == -9, proc.stderr
    assert path.read_bytes() == good
    orphans = [p for p in tmp_path.iterdir() if p.name != "a.ckpt"]
    assert len(orphans) == 1 and orphans[0].stat().st_size > 1_000_000
    assert same_state(load_agent(path), agent)
    agent.save(path)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.ckpt"]


def test_checkpoint_modes_follow_the_umask(tmp_path: Path) -> None:
    agent, _ = _learned("random")
    old = os.umask(0o022)
    try:
        path = save_agent(agent, tmp_path / "a.ckpt")
    finally:
        os.umask(old)
    assert path.stat().st_mode & 0o777 == 0o644


def test_a_checkpoint_with_the_scipy_tree_index_loads_and_acts_the_same() -> None:
    """``kr-q-scipy-index.ckpt`` was saved (12 trials on CC-B, seed 0) by the code before the
    compiled index, whose state held scipy trees (``lazyrl.memory.trees:TreeSet``); the
    JSON beside it holds what that agent answered. Loading drops the trees and builds new
    ones from the points; the answers stay the same."""
    data = Path(__file__).parent / "data"
    expected = json.loads((data / "kr-q-scipy-index.json").read_text())
    agent = load_agent(data / "kr-q-scipy-index.ckpt")
    assert agent.memory.n_instances == expected["n_instances"]
    for obs, action, value in zip(expected["obs"], expected["actions"], expected["values"],
                                  strict=True):
        np.testing.assert_allclose(agent.predict(np.array(obs)), action, rtol=0, atol=1e-12)
        got = float(np.ravel(agent.memory.predict(np.array(obs), np.array([0.2])))[0])
        assert abs(got - value) <= 1e-12
    env = gym.make(CC)
    agent.learn(env, 1)  # and it goes on learning
    assert agent.memory.n_instances >= expected["n_instances"]
