"""The built-in agents and named presets (``lazyrl list`` shows each with its settings).

A preset is a learning agent with settings applied (:class:`~lazyrl.agents.registry.AgentSpec`):
``ps-100`` is ``ps`` with Figure 3's large budget, ``ps-paper`` the paper's own choices. The
experiments use these names, so a run's ``config.json`` says which preset each agent was and
``lazyrl list`` what that preset is. Every preset's settings are on top of the class's
defaults (those of :mod:`lazyrl.agents.settings`), not of another preset's, so changing what
``ps`` means changes no experiment. Why each preset is what it is: ``docs/results/README.md``.
"""

from __future__ import annotations

from typing import Any

from lazyrl.agents.registry import register_agent

__all__ = ["ACT_BY_MODEL", "DEFAULTS", "EQUAL_BACKUPS", "EQUAL_TIME", "LARGE_BUDGET", "PAPER",
           "PS_LARGE", "register_builtins"]

_INSTANCE = "lazyrl.agents.instance_sarsa:InstanceSarsa"
_MODEL_BASED = "lazyrl.agents.model_based:ModelBasedAgent"
_PLANNERS = {"ps": "prioritized", "dyna": "random", "lookahead": "lookahead"}
_WHAT = {"ps": "continuous prioritized sweeping", "dyna": "random (Dyna) planning backups",
         "lookahead": "N-step lookahead backups"}

PLANNING_ROUNDS: dict[str, Any] = {"batch_backups": 10, "plan_alpha": 0.3}
"""Backups in rounds of 10 (one batched call each) with a TD step of 0.3 for simulated
backups (at the real step's α = 0.8, 100 backups per step let the stored values diverge)."""
EQUAL_BACKUPS: dict[str, Any] = {"backups_per_step": 10, **PLANNING_ROUNDS}
"""Figure 3's equal-budget comparison: 10 backups per real step (``*-10``)."""
EQUAL_TIME: dict[str, Any] = {"backups_per_step": None, "ms_per_step": 3.0, **PLANNING_ROUNDS}
"""Figure 3's equal-time comparison: 3 ms of planning per real step (``*-3ms``), about what
ps spends on 10 backups there; not bit-reproducible."""
LARGE_BUDGET: dict[str, Any] = {
    "backups_per_step": 100, "max_backups_per_step": 400, "plan_tolerance": 0.1,
    "batch_backups": 20, "plan_alpha": 0.3, "next_action": "best-of",
    "batch_update": "averager",
}
"""``dyna-100``: 100 backups per real step, growing to 400 while a round still changes a
stored value by 0.1, in rounds of 20, the best-of next action and the averager combination
of a round's backups."""
PS_LARGE: dict[str, Any] = {**LARGE_BUDGET, "fallback": False}
"""``ps-100``: :data:`LARGE_BUDGET` without the random fallback once the queue is empty."""
PAPER: dict[str, Any] = {
    "kernel": "exponential", "predecessors": "mcmc", "next_action": "cheap", "verify": 1,
    "batch_backups": 1, "fallback": False, "backups_per_step": 10,
}
"""``ps-paper``: the choices paper §2 and §4 make — the exponential kernel ``exp(−d/τ)``,
MCMC (random-walk Metropolis) predecessors, the neighbour-weighted next action â, the
highest-priority candidate backed up one at a time and nothing when the queue is empty — with
lazyrl's defaults where the paper gives none."""

ACT_BY_MODEL: dict[str, Any] = {**EQUAL_BACKUPS, "act_by": "model"}
"""``ps``: 10 backups per real step in one round, and the real action chosen through the
learned model (``act_by="model"``, ``docs/design.md §5.6``)."""

DEFAULTS: dict[str, dict[str, Any]] = {
    "ps": ACT_BY_MODEL,
    "dyna": LARGE_BUDGET,
    "lookahead": {**LARGE_BUDGET, "batch_update": "sum"},
}
"""What the plain names ``ps``, ``dyna`` and ``lookahead`` apply on top of the class's
defaults: the best all-round settings measured (``docs/results/README.md``, "The plain
names' defaults"). ``ps`` acts through its model with Figure 3's equal budget
(:data:`ACT_BY_MODEL`): in ``docs/results/mpc-lever/`` (3 seeds × 10 trials, 25 on
Pendulum-v1) it beat ``ps-10`` acting on Q̂ on all five envs — failures 1/30 against 5/30
on CC-B, 3/30 against 30/30 on cart-pole, 1/30 against 15/30 on tailgating, 0/30 against
25/30 on lane following; final greedy scores 0.98, 0.95–0.96, 1.00, 0.99 against
0.72–0.89, ≤ 0, 0.04–0.23, 0.23–0.71; Pendulum-v1's greedy return −189 against −1,205 —
and the old default (``ps-100``) on CC-B: a 0.9 score after a median 1 trial over 10 seeds
against 11, 2, 2 trials on seeds 0–2; at 7–15 ms per real step. ``dyna`` is ``dyna-100``
(acting through the model not yet measured for it): on CC-B (Figure 3, 10 seeds × 100
trials) it and ``ps-100`` reached a 0.9 greedy score in a median 2 trials and
ended at 0.98–0.99, where the class's 10 backups one at a time did not reach 0.9 within 40
trials on two of three seeds; on LaneFollowing-v0 (2 seeds × 6 trials) ``ps-100`` ended at 0.95 and
0.55 where 10 or 30 backups per step ended at ≤ 0.23; on CartPole-v0 (6 trials) and
Tailgating-v0 (3 trials) no candidate learned, so those runs chose nothing. ``lookahead``
takes the same budget with the paper's combination rule: on CC-B (3 seeds × 30 trials,
greedy score every 5th trial) it reached 0.9 by trial 5, 15 and 10 and ended at 0.97–0.98,
with the averager by 15, 15, 15 (ending at 0.81–0.97), at 10 backups per step on one seed
of three (trial 15)."""

def _register_references() -> None:
    register_agent("random", "lazyrl.agents.reference:RandomAgent",
                   "uniform random actions (any Box env)", learns=False)
    register_agent("lqr", "lazyrl.agents.reference:LQRAgent",
                   "LQR reference: cart-centering, cart-pole (about upright), lane following "
                   "(plus curvature feed-forward)", learns=False)
    register_agent("idm", "lazyrl.agents.reference:IDMAgent",
                   "Intelligent Driver Model reference for tailgating", learns=False)
    register_agent("time-gap", "lazyrl.agents.reference:TimeGapAgent",
                   "constant-time-gap ACC law reference for tailgating", learns=False)


def _register_learners() -> None:
    register_agent("kr-q", _INSTANCE,
                   "instance-based SARSA, kernel-regression Q-function (paper §2)",
                   defaults={"smoother": "kr"}, fixed=("smoother",))
    register_agent("lwr-q", _INSTANCE,
                   "instance-based SARSA, locally-weighted-regression Q-function (paper §2)",
                   defaults={"smoother": "lwr"}, fixed=("smoother",))
    register_agent("nn-q", "lazyrl.agents.neural_q:NeuralQ",
                   "SARSA with a one-hidden-layer tanh network, the Figure 1 baseline (paper §2)")
    for name, planner in _PLANNERS.items():
        fixed = ("planner",)
        register_agent(name, _MODEL_BASED,
                       f"model-based SARSA with a DPN model and {_WHAT[name]} (paper §4)",
                       defaults={"planner": planner, **DEFAULTS[name]}, fixed=fixed)
        register_agent(f"{name}-10", _MODEL_BASED,
                       f"{name} at Figure 3's equal budget: 10 backups per step in one round",
                       defaults={"planner": planner, **EQUAL_BACKUPS}, fixed=fixed)
    for name in ("ps", "dyna"):
        planner = _PLANNERS[name]
        register_agent(f"{name}-3ms", _MODEL_BASED,
                       f"{name} at Figure 3's equal time: 3 ms of planning per step",
                       defaults={"planner": planner, **EQUAL_TIME}, fixed=("planner",))
    register_agent("ps-100", _MODEL_BASED,
                   "ps with Figure 3's large budget: 100-400 backups per step, no fallback",
                   defaults={"planner": "prioritized", **PS_LARGE}, fixed=("planner",))
    register_agent("dyna-100", _MODEL_BASED,
                   "dyna with Figure 3's large budget: 100-400 backups per step",
                   defaults={"planner": "random", **LARGE_BUDGET}, fixed=("planner",))
    register_agent("ps-paper", _MODEL_BASED,
                   "ps with the paper's own choices (exponential kernel, MCMC predecessors, "
                   "one backup at a time)",
                   defaults={"planner": "prioritized", **PAPER}, fixed=("planner",))


def _register_peers() -> None:
    register_agent("sac", "lazyrl.agents.peers:make_sac",
                   "Stable-Baselines3 SAC with SB3's defaults, for comparisons (bench extra)")
    register_agent("td3", "lazyrl.agents.peers:make_td3",
                   "Stable-Baselines3 TD3 with SB3's defaults, for comparisons (bench extra)")


def register_builtins() -> None:
    """Register lazyrl's agents and presets (done once, when :mod:`lazyrl.agents` is
    imported)."""
    _register_references()
    _register_learners()
    _register_peers()
