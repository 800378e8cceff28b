"""Tests of the model-based agent, ``DoModelBasedRL`` (paper §4): ps, dyna, lookahead."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import lazyrl  # noqa: F401  (registers the envs)
from lazyrl.agents import make_agent
from lazyrl.agents.base import BaseAgent
from lazyrl.agents.instance_sarsa import LEARNER_MEMORY
from lazyrl.agents.model_based import ModelBasedAgent
from lazyrl.agents.presets import DEFAULTS
from lazyrl.agents.settings import COMPONENTS, flat_names
from lazyrl.envs import structure_for

CC = "lazyrl/CartCentering-v0"


@pytest.fixture
def env() -> gym.Env:
    return gym.make(CC)


def _plain(name: str, env: gym.Env, **params: object) -> ModelBasedAgent:
    """``name`` with the class's own planning settings (10 backups per step, one at a time,
    the paper's combination rule) instead of the larger ones the registry name applies
    (:data:`lazyrl.agents.presets.DEFAULTS`): the mechanism tests below were written, and
    their counts chosen, for those."""
    table = flat_names(ModelBasedAgent.COMPONENTS)
    own = {key: _field_default(*table[key]) for key in DEFAULTS[name]}
    agent = make_agent(name, env, **{**own, **params})
    assert isinstance(agent, ModelBasedAgent)
    return agent


def _field_default(component: str, field: str) -> object:
    defaults = LEARNER_MEMORY if component == "memory" else COMPONENTS[component]()
    return getattr(defaults, field)


@pytest.mark.parametrize(
    ("name", "planner"), [("ps", "prioritized"), ("dyna", "random"), ("lookahead", "lookahead")]
)
def test_registered_agents_preset_the_planner(env: gym.Env, name: str, planner: str) -> None:
    agent = make_agent(name, env, seed=0)
    assert isinstance(agent, ModelBasedAgent) and agent.planner_name == planner
    # the plain names' presets (presets.DEFAULTS): ps acts through its model with 10
    # backups in one round; dyna and lookahead take the large growing budget and best-of
    if name == "ps":
        assert agent.planning.act_by == "model" and agent.budget.backups == 10
        assert agent.planning.batch_backups == 10
    else:
        assert agent.budget.backups == 100 and agent.planning.max_backups_per_step == 400
        assert agent.planning.next_action == "best-of" and agent.planning.act_by == "q"
    with pytest.raises(ValueError, match="planner"):
        make_agent(name, env, seed=0, planner="random")
    with pytest.raises(ValueError, match="no parameter"):
        make_agent(name, env, seed=0, backups=3)


@pytest.mark.parametrize("name", ["ps", "dyna"])
def test_each_real_step_spends_exactly_the_backup_budget(env: gym.Env, name: str) -> None:
    agent = _plain(name, env, seed=1, backups_per_step=7, batch_backups=3, plan_after=4)
    agent.learn(env, 2)
    steps = sum(r["length"] for r in agent.history_)
    planned_steps = steps - 3  # the model learns from 4 transitions before planning starts
    assert sum(r["backups"] for r in agent.history_) == 7 * planned_steps
    assert agent.n_backups_ == 7 * planned_steps


def test_lookahead_never_exceeds_the_budget(env: gym.Env) -> None:
    agent = _plain("lookahead", env, seed=1, backups_per_step=10, lookahead_depth=4)
    agent.learn(env, 2)
    steps = sum(r["length"] for r in agent.history_)
    assert 0 < sum(r["backups"] for r in agent.history_) <= 10 * steps


def test_trial_records_hold_the_planning_statistics(env: gym.Env) -> None:
    agent = _plain("ps", env, seed=2, backups_per_step=5)
    agent.learn(env, 2)
    rec = agent.history_[-1]
    for key in (
        "backups",
        "fallback_share",
        "priority_evals",
        "queue_len",
        "mcmc_accept",
        "plan_s",
        "priority_s",
        "candidates_s",
        "backup_s",
        "act_s",
        "model_s",
        "plan_ms_per_step",
        "instances",
        "stale_pops",
        "grown_steps",
        "outside_predecessors",
    ):
        assert key in rec, key
    assert rec["backups"] > 0 and rec["priority_evals"] > 0 and rec["queue_len"] > 0
    assert 0.0 <= rec["fallback_share"] <= 1.0
    assert rec["plan_s"] >= rec["priority_s"] and rec["plan_s"] > 0


def test_the_mcmc_predecessor_sampler_reports_its_acceptance(env: gym.Env) -> None:
    agent = _plain("ps", env, seed=2, backups_per_step=2, predecessors="mcmc")
    agent.learn(env, 1)
    assert 0.0 < agent.history_[-1]["mcmc_accept"] < 1.0


def test_a_zero_budget_learns_like_kr_q_plus_a_model(env: gym.Env) -> None:
    kr = make_agent("kr-q", env, seed=3)
    mb = _plain("dyna", env, seed=3, backups_per_step=0)
    kr.learn(env, 2)
    mb.learn(env, 2)
    assert [r["return"] for r in kr.history_] == [r["return"] for r in mb.history_]
    np.testing.assert_array_equal(kr.memory.values_, mb.memory.values_)
    assert mb.model.n_updates_ == sum(r["length"] for r in mb.history_)
    assert all(r["backups"] == 0 for r in mb.history_)


def test_a_zero_millisecond_budget_plans_nothing(env: gym.Env) -> None:
    agent = _plain("ps", env, seed=3, backups_per_step=None, ms_per_step=0.0)
    agent.learn(env, 1)
    assert agent.history_[-1]["backups"] == 0


def test_a_growing_budget_spends_more_than_its_base_while_values_change(env: gym.Env) -> None:
    agent = _plain("ps", env, seed=1, backups_per_step=5, max_backups_per_step=60,
                       plan_tolerance=0.05, batch_backups=5, next_action="best-of")
    agent.learn(env, 2)
    hist = agent.history_
    planned = sum(r["length"] for r in hist) - 9  # plan_after = 10
    grown = sum(r["grown_steps"] for r in hist)
    assert 0 < grown <= planned
    assert 5 * planned < sum(r["backups"] for r in hist) <= 60 * planned
    with pytest.raises(ValueError, match="max_backups_per_step"):
        _plain("ps", env, backups_per_step=50, max_backups_per_step=10)
    with pytest.raises(ValueError, match="plan_tolerance"):
        _plain("ps", env, max_backups_per_step=100, plan_tolerance=0.0)


def test_bad_parameters_raise(env: gym.Env) -> None:
    with pytest.raises(ValueError, match="budget"):
        ModelBasedAgent(env, backups_per_step=None, ms_per_step=None)
    with pytest.raises(ValueError, match="planner"):
        ModelBasedAgent(env, planner="greedy")
    with pytest.raises(ValueError, match="next_action"):
        ModelBasedAgent(env, next_action="best")
    with pytest.raises(ValueError, match="model_term"):
        ModelBasedAgent(env, model_term="exact")
    with pytest.raises(ValueError, match="ms_per_step"):
        ModelBasedAgent(env, ms_per_step=-1.0)
    with pytest.raises(TypeError, match="structure"):
        ModelBasedAgent(env, structure="x' = x + v")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="predecessors"):
        ModelBasedAgent(env, predecessors="exact")
    with pytest.raises(ValueError, match="plan_inserts_per_step"):
        ModelBasedAgent(env, plan_inserts_per_step=-2)
    with pytest.raises(ValueError, match="batch_update"):
        ModelBasedAgent(env, batch_update="median")
    assert ModelBasedAgent(env, batch_update="sum").memory.batch_update == "sum"
    with pytest.raises(ValueError, match="averager"):  # the memory's rule, checked here too
        ModelBasedAgent(env, smoother="lwr", batch_update="averager")


@pytest.mark.parametrize("name", ["ps", "dyna"])
def test_an_insert_allowance_bounds_the_memory_growth_from_planning(name: str) -> None:
    """Cart-pole (ψ in five dimensions): unlimited, nearly every simulated backup stores an
    instance; with an allowance of 1 per real step, at most one does."""
    grown = {}
    for cap in (None, 1):
        env = gym.make("lazyrl/CartPole-v0")
        agent = _plain(name, env, seed=0, backups_per_step=10, batch_backups=10,
                           plan_after=5, plan_inserts_per_step=cap)
        recs = agent.learn(env, trials=3).history_
        steps = sum(int(r["length"]) for r in recs)
        plan_inserts = sum(int(r["plan_inserts"]) for r in recs)
        grown[cap] = (plan_inserts, steps)
    free, capped = grown[None], grown[1]
    assert capped[0] <= capped[1]
    assert free[0] > 3 * free[1], free  # the problem the allowance exists for


def test_same_seed_same_learning(env: gym.Env) -> None:
    def run() -> list[float]:
        e = gym.make(CC)
        agent = _plain("ps", e, seed=11, backups_per_step=4)
        agent.learn(e, 3)
        return [r["return"] for r in agent.history_]

    assert run() == run()


def test_checkpoint_round_trip_continues_identically(env: gym.Env, tmp_path: object) -> None:
    from pathlib import Path

    agent = _plain("ps", env, seed=5, backups_per_step=3)
    agent.learn(env, 1)
    path = agent.save(Path(str(tmp_path)) / "ps.pkl")
    twin = ModelBasedAgent.load(path)
    assert isinstance(twin, ModelBasedAgent)
    obs = np.array([0.7, -0.2])
    np.testing.assert_array_equal(twin.predict(obs), agent.predict(obs))
    assert len(twin.planner.queue) == len(agent.planner.queue)


def test_a_checkpoint_from_before_the_newer_planner_options_still_learns(env: gym.Env) -> None:
    """A pickled planner written before ``fallback`` and ``plan_inserts_per_step`` existed
    lacks those attributes (its memory lacks ``batch_update``); loading it gives the
    behaviour of that time (no limit, the fallback on, summed batch changes)."""
    import pickle

    agent = _plain("ps", env, seed=5, backups_per_step=3)
    agent.learn(env, 1)
    blob = pickle.dumps((agent, env))  # the env too: its random stream continues
    (new, env_new), (old, env_old) = pickle.loads(blob), pickle.loads(blob)
    for name in ("fallback", "inserts_per_step", "_insert_room"):
        del old.planner.__dict__[name]  # as an older checkpoint has it
    del old.memory.__dict__["batch_update"]
    assert old.memory.batch_update == "sum"  # what it did then (rounds of 1 here: no matter)
    new.learn(env_new, 2)
    old.learn(env_old, 2)
    assert [r["return"] for r in old.history_] == [r["return"] for r in new.history_]


def test_the_structure_defaults_to_the_env_s_and_a_generic_env_works() -> None:
    env = gym.make(CC)
    agent = make_agent("dyna", env, seed=0)
    assert agent.model.structure == structure_for(env)
    pend = gym.make("Pendulum-v1", max_episode_steps=30)
    ps = _plain("ps", pend, seed=0, backups_per_step=3)
    assert isinstance(ps, BaseAgent)
    ps.learn(pend, 1)
    assert ps.history_[-1]["backups"] > 0
    assert set(ps.model.structure.next_state_nodes) == {"next_x0", "next_x1", "next_x2"}


# -- learning ------------------------------------------------------------------------------

STARTS = [(p, 0.0) for p in (1.5, -1.5, 1.0, -1.0, 0.5, -0.5)]


def _trials_to(name: str, seed: int, limit: int, **params: object) -> int:
    """Trials until the greedy policy's normalized score from the fixed starts reaches 0.9
    (docs/domains.md §7.2); ``limit + 1`` if never."""
    from lazyrl.experiments.evaluation import evaluate, normalized_score, zero_action_return

    ev = gym.make(CC)
    r_zero = float(np.mean(zero_action_return(ev, STARTS)))
    r_lqr = float(np.mean(evaluate(make_agent("lqr", ev), ev, STARTS)))
    env = gym.make(CC)
    agent = make_agent(name, env, seed=seed, **params)
    for t in range(limit):
        agent.learn(env, 1)
        score = normalized_score(np.mean(evaluate(agent, ev, STARTS)), r_zero, r_lqr)
        if score >= 0.9:
            return t + 1
    return limit + 1


@pytest.mark.slow
def test_ps_learns_cart_centering_in_fewer_trials_than_kr_q() -> None:
    """CC-B, ``ps-10``: 10 backups per real step in one batch, simulated backups at α = 0.3
    (measured here: ps 9, > 25, 19 trials against kr-q's 24, 34, 37). Before random
    candidates were kept inside the state box ps took 9, 10, 8 on these seeds; over 8 seeds
    its median went from 9.5 to 14 (two seeds above 25 trials in both): the out-of-box
    candidates taught the edge instances the exit penalty early, by a bias."""
    ps = [_trials_to("ps-10", s, 25) for s in range(3)]
    kr = [_trials_to("kr-q", s, 40) for s in range(3)]
    assert np.median(ps) <= 20, ps
    assert np.median(ps) + 8 <= np.median(kr), (ps, kr)


@pytest.mark.slow
def test_ps_with_its_defaults_scores_0_9_within_two_trials() -> None:
    """``make_agent("ps", env)`` as it comes, on CC-B: 10 backups per real step in one round,
    acting through the model (median over three seeds). With the class's own settings (10
    backups one at a time, greedy on Q̂) it did not reach 0.9 within 40 trials on seeds 0
    and 2."""
    ps = [_trials_to("ps", s, 6) for s in range(3)]
    assert np.median(ps) <= 2, ps
