"""Tests of the simulated backup, the candidates and the three planners (paper §3–§4).

The chain of :class:`ChainModel` is the tiny deterministic problem of docs/design.md §8.6: with a
nearest-neighbour memory (``k = 1``, ``α = 1``) one instance per cell, the dynamics moving
exactly one cell to the right, the planners' backups are tabular Bellman backups, and value
iteration on the same instance set has the closed form ``γ^(N−1−i)``.
"""

from __future__ import annotations

from types import SimpleNamespace
from typing import Any, ClassVar

import numpy as np
import pytest
from scipy import stats

from lazyrl.memory import InstanceQ
from lazyrl.model import MeanNext
from lazyrl.planning.backup import (
    bellman_target,
    best_of_actions,
    model_backup,
    next_actions,
    pick_actions,
)
from lazyrl.planning.base import Budget, RealStep
from lazyrl.planning.batches import DenseNeighbours
from lazyrl.planning.candidates import RandomCandidates, RunningGaussian
from lazyrl.planning.planners import LookaheadPlanner, RandomPlanner, make_planner
from lazyrl.planning.sweeping import PrioritizedPlanner

N, STEP, GAMMA = 10, 0.1, 0.9
XS = 0.05 + STEP * np.arange(N)
TRUTH = GAMMA ** (N - 1 - np.arange(N))


class ChainModel:
    """``x' = x + 0.1`` whatever the action; reaching ``x' ≥ 1`` ends the episode, reward 1."""

    structure = SimpleNamespace(next_state_nodes=("next_x",))
    noise_var_: ClassVar[dict[str, float]] = {"next_x": 0.0}
    is_fitted = True

    def mean_next(self, obs: Any, action: Any) -> MeanNext:
        nxt = np.atleast_2d(obs) + STEP
        out = (nxt[:, 0] >= 1.0).astype(float)
        return MeanNext(nxt, out, out)

    def mean_change(self, delta: Any, obs: Any, action: Any) -> MeanNext:
        m = np.atleast_2d(obs).shape[0]
        return MeanNext(np.zeros((m, 1)), np.zeros(m), np.zeros(m))


def chain_memory() -> InstanceQ:
    mem = InstanceQ([0.0], [1.0], [-1.0], [1.0], k=1, tau=0.02, radius=40.0, alpha=1.0,
                    min_distance=0.0)
    mem.add_instances(np.column_stack([XS, np.zeros(N)]), np.zeros(N))
    return mem


def chain_values(mem: InstanceQ) -> np.ndarray:
    return np.asarray(mem.predict(XS[:, None], np.zeros((N, 1))))


def chain_planner(kind: str, seed: int, mem: InstanceQ, **kw: Any) -> Any:
    cand = RandomCandidates([0.0], [1.0], [-1.0], [1.0])
    return make_planner(kind, mem, ChainModel(), cand, gamma=GAMMA,
                        rng=np.random.default_rng(seed), insert="never", **kw)


def terminal_step(mem: InstanceQ) -> RealStep:
    """The real step that starts it all: the last cell's terminal transition, value 1."""
    res = mem.update(XS[-1:], [0.0], 1.0, insert="never")
    return RealStep(XS[-1:], np.zeros(1), XS[-1:] + STEP, True, None, {}, res.indices,
                    res.delta_q)


def backups_to_converge(kind: str, seed: int, limit: int = 1000) -> int:
    mem = chain_memory()
    planner = chain_planner(kind, seed, mem)
    planner._begin(terminal_step(mem))
    n = 0
    while np.max(np.abs(chain_values(mem) - TRUTH)) > 1e-9:
        if n >= limit:
            return limit
        n += planner._round(1, None)
    return n


# -- the backup --------------------------------------------------------------------------

def test_value_iteration_on_the_instance_set_gives_the_closed_form() -> None:
    mem = chain_memory()
    for _ in range(N + 1):  # synchronous sweeps: value iteration on the instances
        model_backup(mem, ChainModel(), XS[:, None], np.zeros((N, 1)), GAMMA, insert="never")
    np.testing.assert_allclose(chain_values(mem), TRUTH, atol=1e-12)


def test_model_backup_moves_toward_the_bellman_target_and_reports_the_changes() -> None:
    rng = np.random.default_rng(0)
    mem = InstanceQ([0.0], [1.0], [-1.0], [1.0], tau=0.1)
    psi = np.column_stack([rng.random(200), rng.uniform(-1, 1, 200)])
    mem.add_instances(psi, rng.normal(0, 1, 200))
    before = mem.values_.copy()
    obs, act = rng.random((5, 1)) * 0.8, rng.uniform(-1, 1, (5, 1))
    out = ChainModel().mean_next(obs, act)
    _, q_next = next_actions(mem, out.next_obs, "cheap")
    expect = bellman_target(out.reward, out.p_terminated, q_next, 0.95)
    pred = mem.predict(obs, act)
    res = model_backup(mem, ChainModel(), obs, act, 0.95)
    np.testing.assert_allclose(res.targets, expect)
    np.testing.assert_allclose(res.td_errors, expect - pred)
    assert res.n_inserted == 0  # the memory is dense: every row has a near neighbour
    changed = np.zeros_like(before)
    changed[res.indices] = res.delta_q
    np.testing.assert_allclose(mem.values_ - before, changed, atol=1e-12)
    assert np.all(np.abs(mem.predict(obs, act) - expect) < np.abs(pred - expect))


def test_best_of_picks_the_largest_prediction_among_the_cheap_action_and_the_grid() -> None:
    """Q = −(a − 0.6 s)²: â averages stored actions, the grid holds a = 0.5 for s ≈ 0.8; the
    rule returns whichever the memory predicts highest, with that prediction."""
    rng = np.random.default_rng(1)
    mem = InstanceQ([0.0], [1.0], [-1.0], [1.0], tau=0.05, k=10)
    s, a = rng.random(3000), rng.uniform(-1, 1, 3000)
    mem.add_instances(np.column_stack([s, a]), -((a - 0.6 * s) ** 2))
    obs = np.array([[0.1], [0.5], [0.83]])
    acts, vals = best_of_actions(mem, obs)
    grid = np.linspace(-1.0, 1.0, 5)[:, None]
    a_hat = mem.cheap_action(obs)
    for i in range(obs.shape[0]):
        cand = np.vstack([a_hat[i : i + 1], grid])
        q = mem.predict(np.repeat(obs[i : i + 1], cand.shape[0], axis=0), cand)
        assert vals[i] == pytest.approx(q.max(), abs=1e-12)
        np.testing.assert_allclose(acts[i], cand[np.argmax(q)])
    np.testing.assert_allclose(pick_actions(mem, obs, "best-of"), acts)
    _, q_next = next_actions(mem, obs, "best-of")
    np.testing.assert_allclose(q_next, vals)
    # the rule is no worse than â by the memory's own values, strictly better somewhere
    q_hat = mem.predict(obs, a_hat)
    assert np.all(vals >= q_hat - 1e-12) and np.any(vals > q_hat + 1e-3)


def test_model_backup_inserts_only_where_no_neighbour_is_near() -> None:
    mem = InstanceQ([0.0], [1.0], [-1.0], [1.0], tau=0.1)
    mem.add_instances([[0.1, 0.0]], [0.0])
    res = model_backup(mem, ChainModel(), [[0.1], [0.9]], [[0.0], [0.0]], 0.9)
    assert res.n_inserted == 1 and mem.n_instances == 2
    with pytest.raises(ValueError, match="next_action"):
        model_backup(mem, ChainModel(), [[0.5]], [[0.0]], 0.9, next_action="best")


# -- the chain: prioritized sweeping against value iteration --------------------------------

def test_prioritized_reaches_the_value_iteration_values_in_fewer_backups_than_random() -> None:
    ps = [backups_to_converge("prioritized", s) for s in range(5)]
    rnd = [backups_to_converge("random", s) for s in range(5)]
    assert max(ps) < 1000 and max(rnd) < 1000  # both converge
    assert max(ps) < min(rnd), (ps, rnd)
    assert np.median(ps) <= 0.5 * np.median(rnd), (ps, rnd)


@pytest.mark.parametrize("kind", ["prioritized", "random"])
def test_planning_past_convergence_keeps_the_fixed_point(kind: str) -> None:
    """Backups go on after the values are exact, and leave them exact. Before candidates
    were kept inside the state box, the predecessors of the first cell (x = −0.05, a state
    the chain never visits) were backed up with the first cell as their neighbour, pulling
    its value toward γ·itself: 0.387 decayed to 0.005 within 60 backups."""
    mem = chain_memory()
    planner = chain_planner(kind, 0, mem)
    planner._begin(terminal_step(mem))
    for _ in range(400):
        planner._round(1, None)
    np.testing.assert_allclose(chain_values(mem), TRUTH, atol=1e-9)
    if kind == "prioritized":
        assert planner.stats.outside_predecessors > 0  # they were drawn, and dropped


def test_random_candidates_stay_inside_the_box_even_when_the_gaussian_does_not() -> None:
    cand = RandomCandidates([0.0, -1.0], [1.0, 1.0], [-1.0], [1.0], uniform_fraction=0.0)
    for x in ([0.0, 1.0], [0.02, 0.98], [0.0, 1.0]):  # visited states at the box's corner
        cand.observe(x)
    obs, act = cand.draw(5000, np.random.default_rng(0))
    assert np.all((obs >= [0.0, -1.0]) & (obs <= [1.0, 1.0]))
    assert np.all((act >= -1.0) & (act <= 1.0))
    # most rows are still the Gaussian's (near the corner), not the uniform fallback
    assert np.mean(np.hypot(obs[:, 0], obs[:, 1] - 1.0) < 0.2) > 0.9


def test_prioritized_without_verification_wastes_backups_on_stale_siblings() -> None:
    """The priorities of a change's predecessors are estimates; after one is backed up its
    siblings are stale. Verification is what makes prioritized sweeping win here."""
    def run(verify: int) -> int:
        mem = chain_memory()
        planner = chain_planner("prioritized", 0, mem, verify=verify)
        planner._begin(terminal_step(mem))
        n = 0
        while np.max(np.abs(chain_values(mem) - TRUTH)) > 1e-9 and n < 1000:
            n += planner._round(1, None)
        return n

    assert run(2) * 1.5 < run(1)


def test_lookahead_backs_up_from_the_far_end() -> None:
    """One trajectory from the first cell, backed up far end first, solves the chain in N
    backups (near end first would leave the first cell at 0)."""
    mem = chain_memory()
    planner = chain_planner("lookahead", 0, mem, depth=N)
    step = RealStep(XS[:1] - STEP, np.zeros(1), XS[:1], False, np.zeros(1), {},
                    np.zeros(0, np.int64), np.zeros(0))
    planner.plan(step, Budget(backups=N))
    assert planner.stats.backups == N
    np.testing.assert_allclose(chain_values(mem), TRUTH, atol=1e-12)


def test_lookahead_after_a_terminal_step_does_nothing() -> None:
    mem = chain_memory()
    planner = chain_planner("lookahead", 0, mem)
    planner.plan(terminal_step(mem), Budget(backups=10))
    assert planner.stats.backups == 0


# -- the planning loop and its budget ----------------------------------------------------

def test_budget_counts_backups_in_rounds_of_the_batch() -> None:
    mem = chain_memory()
    planner = chain_planner("random", 0, mem, batch=3)
    planner.plan(terminal_step(mem), Budget(backups=7))
    assert planner.stats.backups == 7 and planner.stats.rounds == 3


def test_a_zero_deadline_stops_before_the_first_round() -> None:
    mem = chain_memory()
    planner = chain_planner("prioritized", 0, mem)
    planner.plan(terminal_step(mem), Budget(backups=None, seconds=0.0))
    assert planner.stats.backups == 0


def test_a_growing_budget_plans_until_the_values_settle() -> None:
    """Past its base budget, a growing budget goes on while a round still changes a value by
    the tolerance: on the chain one real step then solves the whole problem, and planning
    stops well before the cap once the values are exact."""
    mem = chain_memory()
    planner = chain_planner("prioritized", 0, mem)
    planner.plan(terminal_step(mem), Budget(backups=1, max_backups=1000, tolerance=1e-9))
    np.testing.assert_allclose(chain_values(mem), TRUTH, atol=1e-9)
    assert planner.stats.grown_steps == 1
    assert N <= planner.stats.backups < 200, planner.stats.backups

    fixed = chain_memory()
    one = chain_planner("prioritized", 0, fixed)
    one.plan(terminal_step(fixed), Budget(backups=1))
    assert one.stats.backups == 1 and one.stats.grown_steps == 0
    assert np.max(np.abs(chain_values(fixed) - TRUTH)) > 0.1


def test_a_growing_budget_stops_at_the_base_when_no_change_reaches_the_tolerance() -> None:
    mem = chain_memory()
    planner = chain_planner("random", 0, mem, batch=2)
    planner.plan(terminal_step(mem), Budget(backups=4, max_backups=100, tolerance=10.0))
    assert planner.stats.backups == 4 and planner.stats.grown_steps == 0


def test_a_growing_budget_never_passes_its_cap() -> None:
    mem = chain_memory()
    planner = chain_planner("random", 0, mem, batch=4)
    planner.plan(terminal_step(mem), Budget(backups=2, max_backups=10, tolerance=1e-300))
    assert planner.stats.backups <= 10


def test_growing_budget_validation() -> None:
    with pytest.raises(ValueError, match="max_backups_per_step"):
        Budget(10, max_backups=5, tolerance=0.1)
    with pytest.raises(ValueError, match="max_backups_per_step"):
        Budget(None, seconds=0.01, max_backups=5, tolerance=0.1)
    with pytest.raises(ValueError, match="plan_tolerance"):
        Budget(10, max_backups=50, tolerance=0.0)
    with pytest.raises(ValueError, match="plan_tolerance"):
        Budget(10, max_backups=50, tolerance=float("nan"))


def test_budget_and_planner_validation() -> None:
    with pytest.raises(ValueError, match="budget"):
        Budget(None, None)
    with pytest.raises(ValueError, match="backups_per_step"):
        Budget(-1)
    with pytest.raises(ValueError, match="planner"):
        make_planner("greedy")
    with pytest.raises(ValueError, match="batch_backups"):
        chain_planner("random", 0, chain_memory(), batch=0)
    with pytest.raises(ValueError, match="verify"):
        chain_planner("prioritized", 0, chain_memory(), verify=0)


@pytest.mark.parametrize("kind", ["prioritized", "random", "lookahead"])
def test_an_insert_allowance_caps_what_one_real_step_s_planning_stores(kind: str) -> None:
    """Simulated backups into an empty stretch of the chain each store an instance; an
    allowance of 2 per real step stores 2 per step and then updates without inserting."""
    def planner(**kw: Any) -> Any:
        mem = InstanceQ([0.0], [1.0], [-1.0], [1.0], k=1, tau=0.02, radius=40.0, alpha=1.0,
                        min_distance=0.5)
        mem.add_instances([[0.95, 0.0]], [0.0])
        cand = RandomCandidates([0.0], [1.0], [-1.0], [1.0])
        return make_planner(kind, mem, ChainModel(), cand, gamma=GAMMA,
                            rng=np.random.default_rng(0), **kw)

    def step(mem: InstanceQ) -> RealStep:  # a real step at the chain's start, not terminal
        res = mem.update([0.05], [0.0], 0.0, insert="never")
        return RealStep(np.array([0.05]), np.zeros(1), np.array([0.15]), False, np.zeros(1),
                        {}, res.indices, res.delta_q)

    free, capped = planner(), planner(inserts_per_step=2)
    for p in (free, capped):
        for _ in range(3):
            p.plan(step(p.memory), Budget(backups=10))
    assert free.stats.plan_inserts > 6, free.stats.plan_inserts
    assert capped.stats.plan_inserts == 6
    assert capped.memory.n_instances == 1 + 6
    assert capped.stats.backups == free.stats.backups  # the backups themselves still run
    with pytest.raises(ValueError, match="plan_inserts_per_step"):
        planner(inserts_per_step=-1)


def test_without_the_fallback_an_empty_queue_ends_the_step_s_planning() -> None:
    mem = chain_memory()
    planner = chain_planner("prioritized", 0, mem, n_random=0, n_predecessors=0,
                            own_change=False, fallback=False)
    planner.plan(terminal_step(mem), Budget(backups=5))
    assert planner.stats.backups == 0 and planner.stats.fallback_backups == 0
    fed = chain_planner("prioritized", 0, chain_memory(), fallback=False)
    fed.plan(terminal_step(fed.memory), Budget(backups=5))
    assert 0 < fed.stats.backups <= 5 and fed.stats.fallback_backups == 0


def test_an_unfed_queue_falls_back_to_random_candidates_and_says_so() -> None:
    mem = chain_memory()
    planner = chain_planner("prioritized", 0, mem, n_random=0, n_predecessors=0,
                            own_change=False)
    planner.plan(terminal_step(mem), Budget(backups=5))
    assert planner.stats.backups == 5 and planner.stats.fallback_backups == 5
    fed = chain_planner("prioritized", 0, chain_memory())
    fed.plan(terminal_step(fed.memory), Budget(backups=5))
    assert fed.stats.fallback_backups < 5 and len(fed.queue) > 0


def test_a_model_change_alone_feeds_the_queue() -> None:
    """The model term: with no value change, a change of the reward model gives priority."""
    mem = chain_memory()
    mem.values_[:] = TRUTH

    class Changed(ChainModel):
        def mean_change(self, delta: Any, obs: Any, action: Any) -> MeanNext:
            m = np.atleast_2d(obs).shape[0]
            return MeanNext(np.zeros((m, 1)), np.full(m, 0.5), np.zeros(m))

    planner = make_planner("prioritized", mem, Changed(), RandomCandidates([0.0], [1.0], [-1.0],
                           [1.0]), gamma=GAMMA, rng=np.random.default_rng(0), insert="never",
                           pipeline=False)
    step = RealStep(XS[:1], np.zeros(1), XS[:1] + STEP, False, np.zeros(1),
                    {"reward": np.ones(2)}, np.zeros(0, np.int64), np.zeros(0))
    planner._begin(step)
    assert len(planner.queue) > 0 and planner.queue.peek_priority() == pytest.approx(0.5)


@pytest.mark.parametrize("kind", ["prioritized", "random", "lookahead"])
def test_planning_sets_no_attribute_the_constructor_did_not(kind: str) -> None:
    """Every attribute of a planner is set in its constructor: planning (with a model change,
    own-change candidates and a random share) only changes their values."""
    mem = chain_memory()
    extra = {"own_change": True, "random_share": 0.5} if kind == "prioritized" else {}
    planner = chain_planner(kind, 0, mem, **extra)
    before = set(vars(planner))
    step = RealStep(XS[:1], np.zeros(1), XS[:1] + STEP, False, np.zeros(1),
                    {"reward": np.ones(2)}, np.zeros(1, np.int64), np.ones(1))
    planner.plan(step, Budget(backups=6))
    planner.plan(terminal_step(mem), Budget(backups=6))
    assert planner.stats.backups > 0
    assert set(vars(planner)) == before


def test_planning_is_deterministic_given_the_seed() -> None:
    def run() -> np.ndarray:
        mem = chain_memory()
        planner = chain_planner("prioritized", 3, mem)
        planner.plan(terminal_step(mem), Budget(backups=12))
        return chain_values(mem)

    np.testing.assert_array_equal(run(), run())


# -- candidates -----------------------------------------------------------------------

def test_running_gaussian_matches_numpy_and_floors_the_std() -> None:
    rng = np.random.default_rng(0)
    x = rng.normal([1.0, -2.0], [0.5, 0.0], (50, 2))
    g = RunningGaussian([-4.0, -4.0], [4.0, 4.0], floor=0.01)
    np.testing.assert_allclose(g.std, 8 / np.sqrt(12))  # before data: the box's uniform
    for row in x:
        g.observe(row)
    np.testing.assert_allclose(g.mean, x.mean(axis=0))
    np.testing.assert_allclose(g.std, [x[:, 0].std(ddof=1), 0.08])


def test_random_candidates_mix_the_running_gaussian_with_the_box() -> None:
    cand = RandomCandidates([-2.0], [2.0], [-1.0], [1.0], uniform_fraction=1.0)
    for x in np.full(20, 0.3) + np.linspace(-0.01, 0.01, 20):
        cand.observe([x])
    rng = np.random.default_rng(0)
    obs, act = cand.draw(4000, rng)
    assert stats.kstest(obs[:, 0], stats.uniform(-2, 4).cdf).pvalue > 0.01
    assert np.all((act >= -1) & (act <= 1))
    cand.uniform_fraction = 0.0
    obs, _ = cand.draw(4000, rng)
    assert abs(obs.mean() - 0.3) < 0.01 and obs.std() < 0.05
    with pytest.raises(ValueError, match="uniform_fraction"):
        RandomCandidates([0.0], [1.0], [0.0], [1.0], uniform_fraction=1.5)


def test_prioritized_planner_is_exported_through_make_planner() -> None:
    mem = chain_memory()
    assert isinstance(chain_planner("prioritized", 0, mem), PrioritizedPlanner)
    assert isinstance(chain_planner("random", 0, mem), RandomPlanner)
    assert isinstance(chain_planner("lookahead", 0, mem), LookaheadPlanner)


def test_plan_alpha_sets_the_step_of_simulated_backups_only() -> None:
    mem = chain_memory()
    planner = chain_planner("lookahead", 0, mem, depth=1, alpha=0.5)
    step = RealStep(XS[-2:-1], np.zeros(1), XS[-1:], False, np.zeros(1), {},
                    np.zeros(0, np.int64), np.zeros(0))
    planner.plan(step, Budget(backups=1))  # one backup of the last cell: target 1
    assert chain_values(mem)[-1] == pytest.approx(0.5)
    assert mem.alpha == 1.0  # the memory's own step is untouched
    with pytest.raises(ValueError, match="plan_alpha"):
        chain_planner("random", 0, mem, alpha=0.0)


def test_neighbour_sets_of_different_widths_stack_with_empty_slots() -> None:
    """Verification passes return dense neighbour sets of different widths; the backup takes
    them row-stacked, padded with non-neighbours that no update can touch."""
    a = DenseNeighbours(np.array([[3, 4]]), np.array([[0.1, 0.2]]), np.array([[0.6, 0.4]]))
    b = DenseNeighbours(np.array([[7, 8, 9], [1, 2, 5]]), np.array([[0.3, 0.1, np.inf]] * 2),
                        np.array([[0.5, 0.5, 0.0]] * 2))
    ids, d2, g = DenseNeighbours.stack([a, b, DenseNeighbours.empty()])
    assert ids.shape == d2.shape == g.shape == (3, 3) and ids.dtype == np.int64
    np.testing.assert_array_equal(ids[0], [3, 4, -1])
    assert d2[0, 2] == np.inf and g[0, 2] == 0.0
    np.testing.assert_array_equal(ids[1:], b.ids)
    np.testing.assert_allclose(g.sum(axis=1), 1.0)
