"""Settings: one dataclass per component, flat names mapped by one table, presets by name."""

from __future__ import annotations

import dataclasses

import gymnasium as gym
import numpy as np
import pytest

import lazyrl  # noqa: F401  (registers the envs)
from lazyrl.agents import agent_spec, list_agents, make_agent
from lazyrl.agents.instance_sarsa import LEARNER_MEMORY, InstanceSarsa
from lazyrl.agents.model_based import ModelBasedAgent
from lazyrl.agents.neural_q import NeuralQ
from lazyrl.agents.presets import DEFAULTS, EQUAL_BACKUPS, PS_LARGE
from lazyrl.agents.settings import (
    COMPONENTS,
    ExplorationConfig,
    MemoryConfig,
    PlannerConfig,
    flat_names,
    nest,
)

CC = "lazyrl/CartCentering-v0"


def test_flat_names_are_one_table_without_clashes() -> None:
    for agent in (InstanceSarsa, NeuralQ, ModelBasedAgent):
        flat_names(agent.COMPONENTS)  # raises if two of its components shared a flat name
    table = flat_names(ModelBasedAgent.COMPONENTS)
    assert table["plan_alpha"] == ("planning", "alpha")
    assert table["alpha"] == ("memory", "alpha")
    assert table["model_ridge"] == ("model", "ridge")
    assert table["exploration_scale"] == ("exploration", "scale")
    assert table["n_predecessors"] == ("planning", "n_predecessors")
    assert "n_mcmc" not in table  # one name per setting, in every layer
    fields = sum(len(dataclasses.fields(COMPONENTS[c])) for c in ModelBasedAgent.COMPONENTS)
    assert len(table) == fields


def test_flat_nested_and_dataclass_settings_give_the_same_agent() -> None:
    env = gym.make(CC)
    flat = make_agent("ps", env, seed=1, backups_per_step=4, tau=0.2, exploration_scale=0.3)
    nested = make_agent("ps", env, seed=1, planning={"backups_per_step": 4},
                        memory={"tau": 0.2}, exploration={"scale": 0.3})
    ps = nest(DEFAULTS["ps"], ModelBasedAgent.COMPONENTS)  # what the name "ps" applies
    direct = ModelBasedAgent(env, 1, planning=PlannerConfig(**{**ps["planning"],
                                                                "backups_per_step": 4}),
                             memory=dataclasses.replace(LEARNER_MEMORY, tau=0.2,
                                                        **ps.get("memory", {})),
                             exploration=ExplorationConfig(scale=0.3))
    for agent in (flat, nested, direct):
        assert agent.planning.backups_per_step == 4 and agent.budget.backups == 4
        assert agent.memory.tau == 0.2 and agent.memory.config.tau == 0.2
        assert agent.memory.ridge == 1.0  # a partial memory mapping keeps the learners' ridge
        assert agent.exploration.scale == 0.3
    histories = []
    for agent in (flat, nested, direct):
        agent.learn(gym.make(CC), 2)
        histories.append([r["return"] for r in agent.history_])
    assert histories[0] == histories[1] == histories[2]


def test_kr_q_can_set_batch_update_now() -> None:
    agent = make_agent("kr-q", gym.make(CC), seed=0, batch_update="averager")
    assert agent.memory.batch_update == "averager"


def test_bad_settings_name_the_problem() -> None:
    env = gym.make(CC)
    with pytest.raises(ValueError, match=r"agent 'ps' has no parameter\(s\) \['backups'\]"):
        make_agent("ps", env, backups=3)
    with pytest.raises(ValueError, match=r"\['tau'\] given twice"):
        make_agent("ps", env, tau=0.2, memory={"tau": 0.3})
    with pytest.raises(ValueError, match="memory has no setting"):
        make_agent("kr-q", env, memory={"speed": 1})
    with pytest.raises(TypeError, match="planning must be a PlannerConfig"):
        make_agent("ps", env, planning=3)
    with pytest.raises(ValueError, match=r"the ps agent fixes \['planner'\]"):
        make_agent("ps", env, planner="random")
    with pytest.raises(ValueError, match=r"the kr-q agent fixes \['smoother'\]"):
        make_agent("kr-q", env, memory={"smoother": "lwr"})
    with pytest.raises(ValueError, match="planning needs a budget"):
        make_agent("ps", env, backups_per_step=None)
    with pytest.raises(TypeError, match="plan_alpha must be"):
        make_agent("ps", env, planning={"alpha": "fast"})


def test_nest_sorts_flat_names_into_components() -> None:
    assert nest({"tau": 0.2, "plan_alpha": 0.3, "gamma": 0.9},
                ("memory", "planning"), ("gamma",)) == {
        "memory": {"tau": 0.2}, "planning": {"alpha": 0.3}, "gamma": 0.9}


def test_presets_apply_their_settings_on_the_class_defaults() -> None:
    env = gym.make(CC)
    large = make_agent("ps-100", env, seed=0)
    assert large.planning.backups_per_step == PS_LARGE["backups_per_step"]
    assert large.planning.fallback is False and large.memory.batch_update == "averager"
    # a user's setting goes on top of the preset's
    assert make_agent("ps-100", env, seed=0, backups_per_step=50).planning.backups_per_step == 50
    ten = make_agent("dyna-10", env, seed=0)
    assert ten.planner_name == "random"
    assert (ten.planning.backups_per_step, ten.planning.batch_backups, ten.planning.alpha) == (
        EQUAL_BACKUPS["backups_per_step"], EQUAL_BACKUPS["batch_backups"],
        EQUAL_BACKUPS["plan_alpha"])
    paper = make_agent("ps-paper", env, seed=0)
    assert paper.memory.kernel == "exponential" and paper.planning.predecessors == "mcmc"
    for name in list_agents():
        spec = agent_spec(name)
        assert set(spec.fixed) <= set(spec.defaults), name


def test_a_checkpoint_of_a_preset_names_the_preset(tmp_path) -> None:
    from lazyrl.checkpoint import checkpoint_info, load_agent, same_state

    env = gym.make(CC)
    agent = make_agent("dyna-10", env, seed=0)
    agent.learn(env, 1)
    path = agent.save(tmp_path / "a.ckpt")
    assert checkpoint_info(path)["agent"] == "dyna-10"
    assert same_state(load_agent(path), agent)


def test_the_memory_config_is_checked_once_where_it_is_declared() -> None:
    with pytest.raises(TypeError, match=r"k must be an integer >= 1, got 2\.7"):
        MemoryConfig(k=2.7)
    with pytest.raises(ValueError, match="averager"):
        MemoryConfig(smoother="lwr", batch_update="averager")
    agent = InstanceSarsa(gym.make(CC), 0, tau=0.25)
    assert agent.memory.config == dataclasses.replace(LEARNER_MEMORY, tau=0.25)
    assert np.isclose(agent.memory._r2, (3.0 * 0.25) ** 2)
