"""A run builds each agent with its registry entry's settings, in the parent and in workers.

A worker process re-registers the agents its parent's registry held. When that
re-registration kept only the factory, ``dyna`` (the model-based class with
``planner="random"`` as its registry default) silently became prioritized sweeping inside
runs while ``make_agent("dyna", env)`` was right: a sweep's "dyna" cells were ps cells. These
tests run real cells, in-process and on loky workers, and read the planner back from the
planning statistics each trial records.
"""

from __future__ import annotations

import pytest

from lazyrl.agents.registry import agent_spec
from lazyrl.experiments import AgentConfig, EnvConfig, ExperimentConfig, run_experiment
from lazyrl.experiments.results import read_trials
from lazyrl.experiments.tasks import AgentRun


def _config() -> ExperimentConfig:
    return ExperimentConfig(
        name="planners",
        envs=(EnvConfig("lazyrl/CartCentering-v0"),),
        agents=(
            AgentConfig("ps", "ps", params={"backups_per_step": 5}),
            AgentConfig("dyna", "dyna", params={"backups_per_step": 5}),
        ),
        trials=2,
        seeds=1,
    )


@pytest.mark.parametrize("jobs", [1, 2])
def test_each_run_agent_plans_with_its_registry_planner(tmp_path, jobs):
    run = run_experiment(_config(), out=tmp_path / "run", jobs=jobs)
    _, rows = read_trials(run / "trials.csv")
    by_agent = {a: [r for r in rows if r["agent"] == a] for a in ("ps", "dyna")}
    # prioritized sweeping evaluates priorities and fills its queue; random planning never does
    assert all(r["backups"] > 0 for r in rows)
    assert sum(r["priority_evals"] for r in by_agent["ps"]) > 0
    assert sum(r["queue_pushed"] for r in by_agent["ps"]) > 0
    assert all(r["priority_evals"] == 0 for r in by_agent["dyna"])
    assert all(r["queue_pushed"] == 0 for r in by_agent["dyna"])


def test_agent_run_keeps_a_presets_settings():
    import gymnasium as gym

    env = gym.make("lazyrl/CartCentering-v0")
    agent = AgentRun(agent_spec("dyna-100"), {}).make(env, seed=0)
    assert type(agent.planner).__name__ == "RandomPlanner"
    assert agent.budget.backups == 100
