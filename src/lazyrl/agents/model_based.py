"""``ps``, ``dyna`` and ``lookahead``: the paper's model-based agent, ``DoModelBasedRL`` (paper §4).

::

    loop
      (2) perform an action a in the environment from state s, end up in state t
      (3) update the model; let Δθ_M be the change in the model
      (4) perform value-propagation for Ψ(s, a); let Δθ_V be the change in the Q function
      (5) while there is available computation time
        (6) choose a state/action pair ψ
        (7) perform value-propagation for ψ, update Δθ_V

:class:`ModelBasedAgent` is a :class:`~lazyrl.agents.sarsa.SarsaAgent` over an instance
memory (the same memory, SARSA update of the real step and exploration as ``kr-q``) that also
holds a :class:`~lazyrl.model.DPN` model and a planner (:mod:`lazyrl.planning.planners`). Its
``_observe`` is the loop body above. ``ps``, ``dyna`` and ``lookahead`` differ in the planner,
and the registry's plain names also apply a larger budget than this class's 10 backups per
step (:data:`lazyrl.agents.presets.DEFAULTS` says which, and what it was measured on).

One departure from the pseudo-code's order: the agent loop of
:class:`~lazyrl.agents.base.BaseAgent` chooses the next action a′ before ``_observe`` (the
SARSA target needs it), so the planning of a step first shows in the action after next.
"""

from __future__ import annotations

import time
from typing import Any, ClassVar, cast

import gymnasium as gym
import numpy as np

from lazyrl.agents.instance_sarsa import LEARNER_MEMORY, InstanceLearner, instance_memory
from lazyrl.agents.sarsa import SarsaAgent
from lazyrl.agents.settings import (
    ExplorationConfig,
    MemoryConfig,
    ModelConfig,
    PlannerConfig,
    resolve,
)
from lazyrl.envs import structure_for
from lazyrl.memory import UpdateResult
from lazyrl.model import DPN
from lazyrl.planning.base import Budget, RealStep
from lazyrl.planning.candidates import RandomCandidates
from lazyrl.planning.planners import make_planner
from lazyrl.planning.predecessors import Predecessors
from lazyrl.planning.shooting import policy_prior, shooting_action
from lazyrl.types import FloatArray, Transition

__all__ = ["ACT_BLOCK_S", "ModelBasedAgent"]

ACT_BLOCK_S = 0.1
"""About how long [s] each sampled action of ``act_by="model"`` is held when ``act_hold`` is
not given (``docs/design.md §5.6``)."""


class ModelBasedAgent(SarsaAgent):
    """Instance-based SARSA with a learned DPN model and planning (paper §3–§4).

    Parameters
    ----------
    env : gymnasium.Env
        Any env with one-dimensional Box observation and finite Box action spaces.
    seed : int or None
        Seeds the exploration noise, the memory's and the planner's random streams and the
        first ``reset``.
    planning : PlannerConfig, mapping or None
        The planner and its budget (:class:`~lazyrl.agents.settings.PlannerConfig`).
    memory : MemoryConfig, mapping or None
        The instance memory (:class:`~lazyrl.memory.config.MemoryConfig`); ``None`` for
        :data:`~lazyrl.agents.instance_sarsa.LEARNER_MEMORY`.
    model : ModelConfig, mapping or None
        The DPN's structure and ridge (:class:`~lazyrl.agents.settings.ModelConfig`).
    exploration, gamma, obs_bounds
        As :class:`~lazyrl.agents.sarsa.SarsaAgent` (0.99 for ``gamma``).
    **settings
        Flat names of the settings (``backups_per_step=100``, ``tau=0.2``;
        :mod:`lazyrl.agents.settings`).

    Attributes
    ----------
    memory : InstanceQ
    model : DPN
    planner : Planner
    planning : PlannerConfig
    n_backups_ : int
        Simulated backups over the agent's life.
    """

    COMPONENTS: ClassVar[tuple[str, ...]] = ("memory", "exploration", "model", "planning")
    """The settings components it takes (:mod:`lazyrl.agents.settings`)."""
    TOP: ClassVar[tuple[str, ...]] = ("gamma", "obs_bounds")
    """Its own keywords."""
    decision_dt: float | None = None  # what a checkpoint written before it was added reads

    def __init__(self, env: gym.Env, seed: int | None = None, *,
                 planning: PlannerConfig | dict[str, Any] | None = None,
                 memory: MemoryConfig | dict[str, Any] | None = None,
                 model: ModelConfig | dict[str, Any] | None = None,
                 exploration: ExplorationConfig | dict[str, Any] | None = None,
                 gamma: float = 0.99, obs_bounds: Any = None, **settings: Any) -> None:
        configs = resolve({"memory": memory, "exploration": exploration, "model": model,
                           "planning": planning}, settings, {"memory": LEARNER_MEMORY})
        super().__init__(env, seed, exploration=configs["exploration"], gamma=gamma,
                         obs_bounds=obs_bounds)
        self.memory = instance_memory(self, configs["memory"])
        self.learner = InstanceLearner(self.memory)
        self.planning: PlannerConfig = configs["planning"]
        structure = configs["model"].structure
        self.model = DPN(structure if structure is not None else structure_for(env),
                         ridge=configs["model"].ridge)
        p = self.planning
        self.budget = Budget(p.backups_per_step,
                             None if p.ms_per_step is None else p.ms_per_step / 1000.0,
                             p.max_backups_per_step, p.plan_tolerance)
        self.candidates = RandomCandidates(self.obs_low, self.obs_high, self.action_low,
                                           self.action_high, p.uniform_fraction)
        plan_rng = np.random.default_rng(self._spare_stream.spawn(1)[0])
        self.planner = make_planner(p.kind, self.memory, self.model, self.candidates,
                                    **self._planner_options(plan_rng))
        if p.act_by == "model":  # its own stream: the other streams draw as without it
            self._act_rng = np.random.default_rng(self._spare_stream.spawn(1)[0])
        dt = getattr(env.unwrapped, "dt", None)
        self.decision_dt = float(dt) if isinstance(dt, (int, float)) and dt > 0 else None
        """The env's decision step [s] (its ``dt``), or ``None``."""
        self.n_backups_ = 0
        self._reset_model_counters()

    def _registered_name(self) -> str:
        return {"prioritized": "ps", "random": "dyna", "lookahead": "lookahead"}[
            self.planning.kind]

    @property
    def planner_name(self) -> str:
        """The planner: ``"prioritized"``, ``"random"`` or ``"lookahead"``."""
        return self.planning.kind

    @property
    def plan_after(self) -> int:
        """Real transitions the model learns from before planning starts."""
        return self.planning.plan_after

    def _planner_options(self, rng: np.random.Generator) -> dict[str, Any]:
        """:func:`~lazyrl.planning.planners.make_planner`'s options from :attr:`planning`."""
        p = self.planning
        options: dict[str, Any] = {
            "gamma": self.gamma, "rng": rng, "batch": p.batch_backups,
            "next_action": p.next_action, "alpha": p.alpha,
            "inserts_per_step": p.inserts_per_step}
        if p.kind == "lookahead":
            options.update(depth=p.lookahead_depth, state_box=self._obs_box)
        elif p.kind == "prioritized":
            options.update(
                n_random=p.n_random, n_predecessors=p.n_predecessors,
                predecessors=Predecessors(p.predecessors, p.mcmc_chains, p.mh_steps),
                queue_capacity=p.queue_capacity, queue_threshold=p.queue_threshold,
                model_term=p.model_term, verify=p.verify, random_share=p.random_share,
                own_change=p.own_change, pipeline=p.pipeline, fallback=p.fallback)
        return options

    def _reset_model_counters(self) -> None:
        self._act_s = 0.0
        self._model_s = 0.0
        self._real_steps = 0
        self.planner.stats.reset()
        if hasattr(self.planner, "predecessors"):
            self.planner.predecessors.reset_stats()

    # -- DoModelBasedRL -------------------------------------------------------------------

    def _observe(self, t: Transition, next_action: FloatArray | None) -> None:
        # (2) the real step (s, a) -> (r, s') is given; its states feed the random candidates
        self.candidates.observe(t.next_obs)
        # (3) update the model; Δθ_M is the change in the model
        t0 = time.perf_counter()
        delta_theta = self.model.partial_fit(*t)
        self._model_s += time.perf_counter() - t0
        # (4) value-propagate the real transition (kr-q's SARSA target) -> ΔQ
        result = cast(UpdateResult, self._update(t, next_action))
        self._real_steps += 1
        if self.model.n_updates_ < self.plan_after:
            return
        # (5)-(7) plan while the budget lasts
        step = RealStep(t.obs, t.action, t.next_obs, bool(t.terminated), next_action, delta_theta,
                        result.indices, result.delta_q)
        before = self.planner.stats.backups
        self.planner.plan(step, self.budget)
        self.n_backups_ += self.planner.stats.backups - before

    @property
    def act_steps(self) -> tuple[int, int]:
        """``(horizon, hold)`` of ``act_by="model"``: the settings, or where they are
        ``None`` the ones derived from the env's decision step (``docs/design.md §5.6``)."""
        p = self.planning
        hold = p.act_hold
        if hold is None:
            dt = self.decision_dt
            hold = 1 if dt is None else max(1, round(ACT_BLOCK_S / dt))
        return (10 * hold if p.act_horizon is None else p.act_horizon), hold

    def _policy(self, obs: FloatArray, deterministic: bool) -> FloatArray:
        """Greedy on Q̂ (paper §2), or with ``act_by="model"`` and a fitted model the first
        action of the best sampled action sequence through the model
        (:func:`~lazyrl.planning.shooting.shooting_action`); the greedy choice draws from a
        fixed generator, so it is a function of the observation alone."""
        p = self.planning
        if p.act_by != "model" or self.model.n_updates_ < self.plan_after:
            return super()._policy(obs, deterministic)
        rng = np.random.default_rng(0) if deterministic else self._act_rng
        horizon, hold = self.act_steps
        init = None
        if p.act_prior:
            init = policy_prior(self.model, self.memory, obs, self.action_low, self.action_high,
                                -(-horizon // hold), hold, self._obs_box)
        choice = shooting_action(
            self.model, self.memory, obs, self.action_low, self.action_high, self.gamma, rng,
            horizon=horizon, samples=p.act_samples, iters=p.act_iters, elites=p.act_elites,
            hold=hold, leaf=p.act_leaf, obs_box=self._obs_box, init=init)
        if deterministic:
            return np.clip(choice.action, self.action_low, self.action_high)
        return self._explore(choice.action)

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
