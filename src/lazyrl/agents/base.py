"""The common frame of every agent: spaces, seeding, the trial loop and checkpoints.

Subclasses implement three hooks and inherit :meth:`BaseAgent.learn`:

* ``_policy(obs, deterministic)`` — the action for one validated observation;
* ``_act(obs)`` — the behaviour (exploration) action while learning (default: the
  stochastic ``_policy``);
* ``_observe(transition, next_action)`` — learn from one real
  :class:`~lazyrl.types.Transition`; ``next_action`` is the action about to be taken at
  its ``next_obs`` (SARSA, paper §2), ``None`` when the step was terminal.

and optionally ``_begin_trial(obs)``, ``_end_trial()`` and ``_trial_stats()``. Each real
step goes through ``_step(transition)``, which calls ``_act`` at the next observation and
then ``_observe``; an agent that does both in one call (kr-q and lwr-q: the memory's fused
SARSA step) overrides it with the same numbers.
"""

from __future__ import annotations

import abc
import os
import time
from pathlib import Path
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np

from lazyrl._validation import (
    as_finite_vector,
    check_bool,
    check_int,
    check_real,
    check_seed,
    describe,
)
from lazyrl.types import FloatArray, Transition, TrialCallback, TrialStats


def _box(space: Any, what: str) -> gym.spaces.Box:
    if not isinstance(space, gym.spaces.Box) or len(space.shape) != 1:
        raise TypeError(f"lazyrl agents need a one-dimensional Box {what} space, got {space!r}")
    return space


class BaseAgent(abc.ABC):
    """Spaces, random streams, the ``learn`` loop and ``save``/``load`` for all agents.

    Parameters
    ----------
    env : gymnasium.Env
        Any env with one-dimensional ``Box`` observation and action spaces; only its
        spaces (and, for lazyrl envs, ``scale_bounds``) are read here.
    seed : int or None
        Seeds the agent's random streams (exploration, planning) and the first
        ``reset`` of each env it learns on, through one ``numpy.random.SeedSequence``
        (docs/design.md §8.2, docs/domains.md §1.7).

    Notes
    -----
    ``predict`` returns the action alone: no lazyrl agent has a recurrent state, so
    there is nothing like Stable-Baselines3's ``(action, state)`` pair.
    """

    def __init__(self, env: gym.Env, seed: int | None = None) -> None:
        self.observation_space = _box(env.observation_space, "observation")
        self.action_space = _box(env.action_space, "action")
        self.obs_dim = int(self.observation_space.shape[0])
        self.act_dim = int(self.action_space.shape[0])
        self.action_low: FloatArray = self.action_space.low.astype(np.float64)
        self.action_high: FloatArray = self.action_space.high.astype(np.float64)
        self.seed = check_seed(seed)
        env_stream, agent_stream, self._spare_stream = np.random.SeedSequence(seed).spawn(3)
        self._env_seed = int(env_stream.generate_state(1)[0])
        self.rng = np.random.default_rng(agent_stream)
        self.history_: list[TrialStats] = []
        self._seeded_envs: set[int] = set()

    agent_name: ClassVar[str | None] = None
    """The registered name (:func:`lazyrl.list_agents`) of this class's agents, where the
    class alone decides it."""

    @property
    def checkpoint_name(self) -> str:
        """The registered name a checkpoint records (``docs/checkpoints.md``): the name
        :func:`~lazyrl.agents.make_agent` made the agent by (a preset such as ``ps-100``),
        else the name its class and settings make it (``kr-q`` or ``lwr-q`` by the smoother,
        ``ps``/``dyna``/``lookahead`` by the planner). A user's agent class sets
        :attr:`agent_name`.

        Raises
        ------
        TypeError
            For an agent whose name cannot be told.
        """
        made = getattr(self, "make_name_", None)
        name = made if isinstance(made, str) else self._registered_name()
        if name is None:
            raise TypeError(f"cannot tell the registered name of a {type(self).__qualname__}: "
                            "give its class an agent_name")
        return name

    def _registered_name(self) -> str | None:
        return self.agent_name

    # -- public API -------------------------------------------------------------

    def predict(self, obs: Any, deterministic: bool = True) -> FloatArray:
        """Return the action for one observation.

        Parameters
        ----------
        obs : array_like, shape (obs_dim,)
            Exactly one observation of real numbers. Nothing is reshaped: a batch such as
            ``(1, obs_dim)`` or a column ``(obs_dim, 1)`` is refused rather than guessed
            at, and so are bools, complex numbers and strings (each is more likely a
            mistake than an observation). Finite values outside the observation space are
            clipped into it — the learning agents also clip to their scale bounds widened
            by 1000 widths (:func:`lazyrl.agents.exploration.observation_box`) — because
            an env never emits them, and beyond them the arithmetic can overflow
            (``nn-q`` returned −1 from an ``inf`` inside its network for ``[1e308, 1e308]``);
            the action is then that of the nearest point of the box.
        deterministic : bool
            ``True`` for the greedy policy, ``False`` for the exploration policy.

        Returns
        -------
        action : ndarray, shape (act_dim,)
            The action alone (no recurrent state), always finite.

        Raises
        ------
        ValueError
            If ``obs`` has another shape than ``(obs_dim,)`` or is not finite.
        TypeError
            If ``obs`` does not hold real numbers, or ``deterministic`` is not a bool.
        """
        deterministic = check_bool(deterministic, "deterministic")
        return self._policy(self._check_obs(obs), deterministic)

    def learn(
        self, env: gym.Env, trials: int = 1, callback: TrialCallback | None = None
    ) -> BaseAgent:
        """Learn for ``trials`` episodes on ``env``; a second call continues.

        Each trial's record (``trial``, ``return``, ``length``, ``wall_s``, ``failure``
        (1 when the trial ended by termination, which lazyrl envs use only for failures),
        one count per domain event and the agent's statistics) is appended to
        ``history_`` and passed to ``callback``; a callback returning ``False`` stops
        learning early.

        Every step is checked before the agent uses it: an observation, reward or
        termination flag from ``env`` that is not what Gymnasium promises (a NaN or
        infinite reward, an observation of the wrong shape or with NaN) stops learning with
        an error naming it, before the agent draws its next action or learns anything from
        the step — the transitions of the trial before it have been learned.

        Returns
        -------
        self

        Raises
        ------
        TypeError, ValueError
            If ``trials`` is not an integer >= 0 or ``callback`` is not callable; or for a
            bad observation, reward or flag from ``env`` (see above).
        """
        trials = check_int(trials, "trials", low=0)
        if callback is not None and not callable(callback):
            raise TypeError(f"callback must be None or callable, got {describe(callback)}")
        self._check_env(env)
        events: tuple[str, ...] = tuple(getattr(env.unwrapped, "events", ()))
        for _ in range(int(trials)):
            record = self._run_trial(env, events)
            self.history_.append(record)
            if callback is not None and callback(record) is False:
                break
        return self

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write a checkpoint (:func:`lazyrl.checkpoint.save_agent`): the agent's whole state
        as JSON and ``.npy`` arrays with a SHA-256, no pickle (``docs/checkpoints.md``).

        The write is atomic: an existing file is replaced only once the new one is complete
        and on disk, so a failure or a kill never loses what was saved before.

        Raises
        ------
        TypeError
            Naming the attribute that cannot be saved (e.g. a model feature given as a
            Python callable), before anything is written.
        """
        from lazyrl.checkpoint import save_agent

        return save_agent(self, path)

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> BaseAgent:
        """Read a checkpoint written by :meth:`save`; an alias of
        :func:`lazyrl.load_agent` that also checks the class.

        Raises
        ------
        ValueError
            If the file is not a lazyrl checkpoint, is damaged or edited (its SHA-256
            fails), is a pickle from lazyrl 0.1 (never read), or
            holds an agent of another class than ``cls``.
        """
        from lazyrl.checkpoint import load_agent

        agent = load_agent(path)
        if not isinstance(agent, cls):
            raise ValueError(f"{path} holds a {type(agent).__qualname__}, not a {cls.__name__}")
        return agent

    # -- hooks ------------------------------------------------------------------

    @abc.abstractmethod
    def _policy(self, obs: FloatArray, deterministic: bool) -> FloatArray:
        """The action for one validated observation."""

    def _act(self, obs: FloatArray) -> FloatArray:
        return self._policy(obs, deterministic=False)

    def _observe(self, t: Transition, next_action: FloatArray | None) -> None:
        """Learn from one real (checked) transition; ``next_action`` is the action about to
        be taken at ``t.next_obs`` (``None`` when the step terminated). The default learns
        nothing."""

    def _step(self, t: Transition) -> FloatArray | None:
        """The next action at ``t.next_obs`` (``None`` when ``t`` terminated), chosen before
        learning from ``t``, as SARSA needs it: :meth:`_act`, then :meth:`_observe`. An agent
        that does both in one call overrides this with the same numbers."""
        next_action = None if t.terminated else self._act(t.next_obs)
        self._observe(t, next_action)
        return next_action

    def _begin_trial(self, obs: FloatArray) -> None:
        """Called after each ``reset``."""

    def _end_trial(self) -> None:
        """Called after the last step of each trial, before its statistics are read."""

    def _trial_stats(self) -> dict[str, Any]:
        """Agent statistics of the trial just ended (instances, updates, ...)."""
        return {}

    # -- internals --------------------------------------------------------------

    def _check_obs(self, obs: Any, name: str = "observation") -> FloatArray:
        """``obs`` as a new float64 ``(obs_dim,)`` vector clipped into the observation
        space, or ``TypeError``/``ValueError`` naming ``name`` (see :meth:`predict`)."""
        arr = as_finite_vector(obs, self.obs_dim, name)
        space = self.observation_space
        return np.clip(arr, space.low.astype(np.float64), space.high.astype(np.float64),
                       out=arr)

    def _check_env(self, env: gym.Env) -> None:
        if env.observation_space.shape != self.observation_space.shape:
            raise ValueError(
                f"env observation shape {env.observation_space.shape} differs from the "
                f"agent's {self.observation_space.shape}"
            )
        if env.action_space.shape != self.action_space.shape:
            raise ValueError(
                f"env action shape {env.action_space.shape} differs from the agent's "
                f"{self.action_space.shape}"
            )

    def _run_trial(self, env: gym.Env, events: tuple[str, ...]) -> TrialStats:
        key = id(env.unwrapped)
        seed = None if key in self._seeded_envs else self._env_seed
        self._seeded_envs.add(key)
        start = time.perf_counter()
        obs_raw, _ = env.reset(seed=seed)
        obs = self._check_obs(obs_raw, "observation from env.reset")
        self._begin_trial(obs)
        action = self._act(obs)
        total, length = 0.0, 0
        counts = dict.fromkeys(events, 0)
        while True:
            next_raw, reward_raw, terminated_raw, truncated_raw, info = env.step(action)
            # checked before _act draws from the agent's random stream and before _observe
            # learns: a refused step leaves the agent as the previous step left it
            next_obs = self._check_obs(next_raw, "observation from env.step")
            reward = check_real(reward_raw, "reward from env.step")
            terminated = check_bool(terminated_raw, "terminated from env.step")
            truncated = check_bool(truncated_raw, "truncated from env.step")
            total += reward
            length += 1
            for name in events:
                counts[name] += int(bool(info.get(name, False)))
            next_action = self._step(Transition(obs, action, reward, next_obs, terminated))
            if terminated or truncated:
                break
            assert next_action is not None  # not terminated, so an action was chosen
            obs, action = next_obs, next_action
        self._end_trial()
        record: TrialStats = {
            "trial": len(self.history_) + 1,
            "return": total,
            "length": length,
            "wall_s": time.perf_counter() - start,
            "failure": int(terminated),
            **counts,
        }
        record.update(self._trial_stats())
        return record
