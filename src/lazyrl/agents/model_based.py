"""``ps``, ``dyna`` and ``lookahead``: the paper's model-based agent, ``DoModelBasedRL`` (§4).

::

    loop
      (2) perform an action a in the environment from state s, end up in state t
      (3) update the model; let Δθ_M be the change in the model
      (4) perform value-propagation for Ψ(s, a); let Δθ_V be the change in the Q function
      (5) while there is available computation time
        (6) choose a state/action pair ψ
        (7) perform value-propagation for ψ, update Δθ_V

:class:`ModelBasedAgent` is :class:`~lazyrl.agents.instance_sarsa.InstanceSarsa` (the same
memory, SARSA update of the real step and exploration as ``kr-q``) plus a
:class:`~lazyrl.model.DPN` model and a planner (:mod:`lazyrl.planning.planners`). Its
``_observe`` is the loop body above. The three registered agents differ only in the planner.

One departure from the pseudo-code's order: the agent loop of
:class:`~lazyrl.agents.base.BaseAgent` chooses the next action a′ before ``_observe`` (the
SARSA target needs it), so the planning of a step first shows in the action after next.
"""

from __future__ import annotations

import inspect
import time
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np

from lazyrl._validation import (
    check_bool,
    check_choice,
    check_int,
    check_positive,
    check_real,
    describe,
)
from lazyrl.action_search import DEFAULT_GRAD_STEPS
from lazyrl.agents.exploration import DEFAULT_DECAY, DEFAULT_MIN_SCALE, DEFAULT_SCALE
from lazyrl.agents.instance_sarsa import LWR_RIDGE, InstanceSarsa
from lazyrl.envs import structure_for
from lazyrl.memory.learning import check_batch_update
from lazyrl.model import DPN, Structure
from lazyrl.planning.backup import NEXT_ACTIONS
from lazyrl.planning.base import Budget, RealStep
from lazyrl.planning.candidates import RandomCandidates
from lazyrl.planning.planners import PLANNERS, make_planner
from lazyrl.planning.predecessors import PREDECESSOR_METHODS, Predecessors
from lazyrl.planning.priority import MODEL_TERMS
from lazyrl.types import FloatArray


class ModelBasedAgent(InstanceSarsa):
    """Instance-based SARSA with a learned DPN model and planning (paper §3–§4).

    Parameters
    ----------
    env, seed
        As :class:`~lazyrl.agents.instance_sarsa.InstanceSarsa`.
    planner : {"prioritized", "random", "lookahead"}
        Prioritized sweeping, Dyna-random or N-step lookahead (§4).
    backups_per_step : int or None
        Simulated backups after each real step (DOMAINS.md §8.13; 0 gives ``kr-q`` plus a
        model).
    ms_per_step : float or None
        Wall-clock planning budget per real step, checked between rounds (anytime); with
        ``backups_per_step`` too, planning stops at whichever ends first.
    max_backups_per_step : int or None
        A budget that grows while the values change fast (:class:`~lazyrl.planning.planners.
        Budget`): past ``backups_per_step``, planning goes on while the last round changed a
        stored value by at least ``plan_tolerance``, up to this many backups per real step.
        None (default): a fixed budget.
    plan_tolerance : float
        The ``|ΔQ|`` below which a growing budget stops at ``backups_per_step`` (0.05).
    structure : Structure, optional
        The DPN structure; default :func:`lazyrl.envs.structure_for` (the expert structure
        of a lazyrl env, the generic one otherwise).
    smoother, gamma, kernel, tau, k, radius, alpha, epsilon, min_distance, q0, ridge, \
max_instances, n_grid, grad_steps, prior_weight, n_extra, obs_bounds, exploration_scale, \
exploration_decay, exploration_min_scale
        As :class:`~lazyrl.agents.instance_sarsa.InstanceSarsa`.
    batch_backups : int
        Backups per planning round: the top B of the queue at once (prioritized), B random
        candidates (random) or B trajectories side by side (lookahead).
    lookahead_depth : int
        Steps per lookahead trajectory (N).
    n_random : int
        Random candidates per priority update (DOMAINS.md §8.12: 20).
    n_mcmc : int
        Predecessor candidates per priority update (20), spread over the changed states.
    mcmc_chains : int
        Chains per target of the ``"mcmc"`` predecessor sampler (4).
    predecessors : {"linear", "mcmc"}
        :class:`~lazyrl.planning.candidates.Predecessors`: draws from the linearised model's
        posterior (default) or the paper's random-walk Metropolis.
    mh_steps : int
        Metropolis refinement steps after the linearised draws (0: none).
    queue_capacity, queue_threshold : int, float
        Of the priority queue (DOMAINS.md §8.12: 1000, 10⁻⁶).
    uniform_fraction : float
        Share of random candidates drawn uniform over ``scale_bounds`` (0.5).
    next_action : {"cheap", "best-of", "greedy"}
        â′ at the model's outcome in simulated backups and priorities: the paper's
        neighbour-weighted â (§4, default), the best by Q̂ of â and a 5-point action grid
        (:func:`lazyrl.planning.backup.best_of_actions`: one batched prediction; it keeps
        heavy planning from drifting toward â's policy), or the full greedy search.
    model_term : {"pathwise", "score"}
        Form of the priorities' model term (DOMAINS.md §8.11).
    plan_after : int
        Real transitions the model learns from before planning starts (an unfitted model
        predicts its prior).
    model_ridge : float
        Ridge of the DPN's Gaussian nodes (DOMAINS.md §8.10).
    verify : int
        Prioritized: queue cells popped per backup, the backups going to the largest actual
        TD errors (1: trust the priorities; :mod:`lazyrl.planning.sweeping`).
    random_share : float
        Prioritized: expected share of backups taken from random candidates.
    own_change : bool
        Prioritized: count the change of a candidate's own prediction in its priority.
    pipeline : bool
        Prioritized: score the candidates of a change in the next round's calls (cheaper)
        instead of before it.
    fallback : bool
        Prioritized: back up random candidates when the queue is empty (default), or end
        the step's planning there.
    plan_alpha : float, optional
        TD step size of the simulated backups (default: ``alpha``, the real step's).
    plan_inserts_per_step : int, optional
        Most new instances the simulated backups of one real step may store (default: no
        limit; each still needs no neighbour within ``min_distance · τ``). Beyond the paper:
        in four or more dimensions nearly every simulated backup is that far from the
        memory, and without a limit the memory grows by about one instance per backup.
        The limit has a price, measured on LaneFollowing-v0 (10 backups per step, 20
        trials, seeds 0 and 1): at 1 per step the memory after 20 trials fell from
        66–74k instances to 0.8–12.6k, but lane departures rose from 10 and 9 to 10 and 20
        (ps) and from 7 and 9 to 19 and 15 (dyna): the simulated inserts are how the model's
        values reach states the car has not visited.
    batch_update : {"sum", "mean", "averager"}
        How a round's simulated backups change the instances they share
        (:class:`~lazyrl.memory.InstanceQ`'s ``batch_update``): ``"sum"`` (the paper's rule
        on all rows at once, the default), ``"mean"`` (a shared instance moves as for one
        row), ``"averager"`` (each instance moves toward the targets: no value can leave
        their range; it stabilises heavy planning but ruins lookahead, see there).

    Attributes
    ----------
    model : DPN
    planner : Planner
    n_backups_ : int
        Simulated backups over the agent's life.
    """

    def __init__(
        self,
        env: gym.Env,
        seed: int | None = None,
        *,
        planner: str = "prioritized",
        backups_per_step: int | None = 10,
        ms_per_step: float | None = None,
        max_backups_per_step: int | None = None,
        plan_tolerance: float = 0.05,
        structure: Structure | None = None,
        smoother: str = "kr",
        gamma: float = 0.99,
        kernel: str = "gaussian",
        tau: float = 0.1,
        k: int = 20,
        radius: float = 3.0,
        alpha: float = 0.8,
        epsilon: float = 0.02,
        min_distance: float = 0.5,
        q0: float = 0.0,
        ridge: float = LWR_RIDGE,
        max_instances: int | None = None,
        n_grid: int = 21,
        grad_steps: int = DEFAULT_GRAD_STEPS,
        prior_weight: float = 0.0,
        n_extra: int = 5,
        obs_bounds: Any = None,
        exploration_scale: float = DEFAULT_SCALE,
        exploration_decay: float = DEFAULT_DECAY,
        exploration_min_scale: float = DEFAULT_MIN_SCALE,
        batch_backups: int = 1,
        lookahead_depth: int = 10,
        n_random: int = 20,
        n_mcmc: int = 20,
        mcmc_chains: int = 4,
        predecessors: str = "linear",
        mh_steps: int = 0,
        queue_capacity: int = 1000,
        queue_threshold: float = 1e-6,
        uniform_fraction: float = 0.5,
        next_action: str = "cheap",
        model_term: str = "pathwise",
        plan_after: int = 10,
        model_ridge: float = 1e-6,
        verify: int = 2,
        random_share: float = 0.0,
        own_change: bool = False,
        pipeline: bool = True,
        fallback: bool = True,
        plan_alpha: float | None = None,
        plan_inserts_per_step: int | None = None,
        batch_update: str = "sum",
    ) -> None:
        # every setting is checked whichever planner uses it, so a mistyped setting of
        # another planner (n_random=2.7 for dyna) is refused rather than ignored
        ints = {name: check_int(value, name, low=low) for name, value, low in (
            ("batch_backups", batch_backups, 1), ("lookahead_depth", lookahead_depth, 1),
            ("n_random", n_random, 0), ("n_mcmc", n_mcmc, 0), ("mcmc_chains", mcmc_chains, 1),
            ("mh_steps", mh_steps, 0), ("queue_capacity", queue_capacity, 1),
            ("plan_after", plan_after, 0), ("verify", verify, 1))}
        flags = {name: check_bool(value, name) for name, value in (
            ("own_change", own_change), ("pipeline", pipeline), ("fallback", fallback))}
        check_choice(planner, "planner", PLANNERS)
        check_choice(next_action, "next_action", NEXT_ACTIONS)
        check_choice(model_term, "model_term", MODEL_TERMS)
        check_choice(predecessors, "predecessors", PREDECESSOR_METHODS)
        queue_threshold = check_positive(queue_threshold, "queue_threshold", allow_zero=True)
        random_share = check_real(random_share, "random_share", low=0.0, high=1.0)
        uniform_fraction = check_real(uniform_fraction, "uniform_fraction", low=0.0, high=1.0)
        model_ridge = check_positive(model_ridge, "model_ridge")
        plan_alpha = check_real(plan_alpha, "plan_alpha", low=0.0, high=1.0, low_open=True,
                                allow_none=True)
        plan_inserts_per_step = check_int(plan_inserts_per_step, "plan_inserts_per_step",
                                          low=0, allow_none=True)
        ms = check_positive(ms_per_step, "ms_per_step", allow_zero=True, allow_none=True)
        budget = Budget(
            check_int(backups_per_step, "backups_per_step", low=0, allow_none=True),
            None if ms is None else ms / 1000.0,
            check_int(max_backups_per_step, "max_backups_per_step", low=0, allow_none=True),
            check_positive(plan_tolerance, "plan_tolerance", allow_zero=True))
        if structure is not None and not isinstance(structure, Structure):
            raise TypeError(f"structure must be None or a lazyrl.model.Structure, got "
                            f"{describe(structure)}")
        super().__init__(
            env, seed, smoother=smoother, gamma=gamma, kernel=kernel, tau=tau, k=k,
            radius=radius, alpha=alpha, epsilon=epsilon, min_distance=min_distance, q0=q0,
            ridge=ridge, max_instances=max_instances, n_grid=n_grid, grad_steps=grad_steps,
            prior_weight=prior_weight, n_extra=n_extra, obs_bounds=obs_bounds,
            exploration_scale=exploration_scale, exploration_decay=exploration_decay,
            exploration_min_scale=exploration_min_scale,
        )
        self.memory.batch_update = check_batch_update(batch_update, self.memory.smoother)
        self.budget = budget
        self.planner_name = planner
        self.plan_after = ints["plan_after"]
        self.model = DPN(structure if structure is not None else structure_for(env),
                         ridge=model_ridge)
        self.candidates = RandomCandidates(self.obs_low, self.obs_high, self.action_low,
                                           self.action_high, uniform_fraction)
        plan_rng = np.random.default_rng(self._spare_stream.spawn(1)[0])
        common: dict[str, Any] = {
            "gamma": self.gamma, "rng": plan_rng, "batch": ints["batch_backups"],
            "next_action": next_action, "alpha": plan_alpha,
            "inserts_per_step": plan_inserts_per_step}
        if planner == "lookahead":
            common.update(depth=ints["lookahead_depth"], state_box=self._obs_box)
        elif planner == "prioritized":
            common.update(
                n_random=ints["n_random"], n_predecessors=ints["n_mcmc"],
                predecessors=Predecessors(predecessors, ints["mcmc_chains"], ints["mh_steps"]),
                queue_capacity=ints["queue_capacity"], queue_threshold=queue_threshold,
                model_term=model_term, verify=ints["verify"], random_share=random_share,
                **flags)
        self.planner = make_planner(planner, self.memory, self.model, self.candidates, **common)
        self.n_backups_ = 0
        self._reset_model_counters()

    def _reset_model_counters(self) -> None:
        self._act_s = 0.0
        self._model_s = 0.0
        self._real_steps = 0
        self.planner.stats.reset()
        if hasattr(self.planner, "predecessors"):
            self.planner.predecessors.reset_stats()

    # -- DoModelBasedRL -------------------------------------------------------------------

    def _observe(
        self,
        obs: FloatArray,
        action: FloatArray,
        reward: float,
        next_obs: FloatArray,
        terminated: bool,
        next_action: FloatArray | None,
    ) -> None:
        # (2) the real step (s, a) -> (r, s') is given; its states feed the random candidates
        self.candidates.observe(next_obs)
        # (3) update the model; Δθ_M is the change in the model
        t0 = time.perf_counter()
        delta_theta = self.model.partial_fit(obs, action, reward, next_obs, terminated)
        self._model_s += time.perf_counter() - t0
        # (4) value-propagate the real transition (kr-q's SARSA target) -> ΔQ
        result = self._update(obs, action, reward, next_obs, terminated, next_action)
        self._real_steps += 1
        if self.model.n_updates_ < self.plan_after:
            return
        # (5)-(7) plan while the budget lasts
        step = RealStep(obs, action, next_obs, terminated, next_action, delta_theta,
                        result.indices, result.delta_q)
        before = self.planner.stats.backups
        self.planner.plan(step, self.budget)
        self.n_backups_ += self.planner.stats.backups - before

    def _act(self, obs: FloatArray) -> FloatArray:
        t0 = time.perf_counter()
        out = self._policy(obs, deterministic=False)
        self._act_s += time.perf_counter() - t0
        return out

    def _begin_trial(self, obs: FloatArray) -> None:
        super()._begin_trial(obs)
        self.candidates.observe(obs)
        self._reset_model_counters()

    def _trial_stats(self) -> dict[str, Any]:
        st = self.planner.stats
        steps = max(self._real_steps, 1)
        record = super()._trial_stats()
        record.update({
            "backups": st.backups,
            "grown_steps": st.grown_steps,
            "outside_predecessors": st.outside_predecessors,
            "fallback_backups": st.fallback_backups,
            "fallback_share": st.fallback_backups / st.backups if st.backups else 0.0,
            "plan_inserts": st.plan_inserts,
            "priority_evals": st.priority_evals,
            "priority_queried": st.priority_queried,
            "queue_pushed": st.queue_pushed,
            "popped": st.popped,
            "stale_pops": st.stale_pops,
            "verify_passes": st.verify_passes,
            "plan_s": st.plan_s,
            "backup_s": st.backup_s,
            "priority_s": st.priority_s,
            "candidates_s": st.candidates_s,
            "act_s": self._act_s,
            "model_s": self._model_s,
            "plan_ms_per_step": 1000.0 * st.plan_s / steps,
            **self.planner.extra_stats(),
        })
        return record


def _preset_factory(planner: str, agent: str) -> Callable[..., ModelBasedAgent]:
    """A :func:`~lazyrl.agents.make_agent` factory with the planner fixed; its signature is
    :class:`ModelBasedAgent`'s without ``planner`` (make_agent checks names by it)."""

    def factory(env: gym.Env, seed: int | None = None, **params: Any) -> ModelBasedAgent:
        if "planner" in params:
            raise ValueError(f"the {agent} agent fixes planner={planner!r}; use the agent "
                             "name (ps / dyna / lookahead) to choose the planner")
        return ModelBasedAgent(env, seed, planner=planner, **params)

    signature = inspect.signature(ModelBasedAgent)
    factory.__signature__ = signature.replace(  # type: ignore[attr-defined]
        parameters=[p for p in signature.parameters.values() if p.name != "planner"],
        return_annotation=ModelBasedAgent,
    )
    factory.__name__ = factory.__qualname__ = f"make_{agent}"
    factory.__doc__ = f"Build :class:`ModelBasedAgent` with ``planner={planner!r}`` ({agent})."
    return factory


make_ps = _preset_factory("prioritized", "ps")
"""``ps``: :class:`ModelBasedAgent` with prioritized sweeping (§4)."""
make_dyna = _preset_factory("random", "dyna")
"""``dyna``: :class:`ModelBasedAgent` with random (Dyna) planning (§4, DOMAINS.md §6.3)."""
make_lookahead = _preset_factory("lookahead", "lookahead")
"""``lookahead``: :class:`ModelBasedAgent` with N-step forward simulation (§4)."""

__all__ = ["ModelBasedAgent", "make_dyna", "make_lookahead", "make_ps"]
