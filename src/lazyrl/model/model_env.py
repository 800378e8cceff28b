"""The learned model seen as an environment (docs/design.md §4.6, §8.1; mbrl-lib's model-env idea).

:class:`ModelEnv` wraps a :class:`~lazyrl.model.dpn.DPN` in the Gymnasium interface, so a
planner, a test or an agent can step the model like the world: ``reset(options={"state":
s})`` then ``step(a)``, with the mean outcome (default) or a sampled one, and
:meth:`ModelEnv.step_batch` for many ``(s, a)`` at once (the planners' simulated steps,
paper §4).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import gymnasium as gym
import numpy as np
from numpy.typing import ArrayLike, NDArray

from lazyrl._validation import as_finite_vector, check_bool, check_real, clip_action
from lazyrl.model.dpn import DPN
from lazyrl.types import FloatArray


class ModelStep(NamedTuple):
    """A batch of simulated steps: shapes ``(n, obs_dim)``, ``(n,)``, ``(n,)``, ``(n,)``."""

    next_obs: FloatArray
    reward: FloatArray
    terminated: NDArray[np.bool_]
    p_terminated: FloatArray


def _unbounded(n: int) -> gym.spaces.Box:
    return gym.spaces.Box(-np.inf, np.inf, shape=(n,), dtype=np.float64)


class ModelEnv(gym.Env[np.ndarray, np.ndarray]):
    """Step a DPN like an environment.

    Parameters
    ----------
    model : DPN
        The (possibly still learning) model; it is used, not copied.
    observation_space, action_space : gymnasium.spaces.Box, optional
        Usually the real env's; default unbounded float64 boxes of the model's sizes.
        Actions are clipped into a bounded action space, as the envs do.
    sample : bool
        Draw outcomes by ancestral sampling (from ``np_random``) instead of the mean.
    termination_threshold : float
        With mean outcomes, a step terminates when ``p_terminated`` reaches this.

    Examples
    --------
    >>> from lazyrl.envs import structure_for
    >>> from lazyrl.model import DPN
    >>> env = ModelEnv(DPN(structure_for("lazyrl/CartCentering-v0")))
    >>> obs, info = env.reset(options={"state": (1.0, 0.0)})
    >>> obs, reward, terminated, truncated, info = env.step([0.5])
    >>> info["p_terminated"]  # the unfitted model's prior
    0.5
    """

    metadata = {"render_modes": []}  # noqa: RUF012
    observation_space: gym.spaces.Box
    action_space: gym.spaces.Box

    def __init__(
        self,
        model: DPN,
        observation_space: gym.spaces.Box | None = None,
        action_space: gym.spaces.Box | None = None,
        *,
        sample: bool = False,
        termination_threshold: float = 0.5,
    ) -> None:
        if not isinstance(model, DPN):
            raise TypeError(f"model must be a DPN, got {type(model).__name__}")
        self.model = model
        n_obs = len(model.structure.state_names)
        n_act = len(model.structure.action_names)
        self.observation_space = observation_space or _unbounded(n_obs)
        self.action_space = action_space or _unbounded(n_act)
        for name, space, n in (("observation_space", self.observation_space, n_obs),
                               ("action_space", self.action_space, n_act)):
            if not isinstance(space, gym.spaces.Box) or space.shape != (n,):
                raise ValueError(f"{name} must be a Box of shape ({n},) for this model, "
                                 f"got {space!r}")
        self.sample = check_bool(sample, "sample")
        self.termination_threshold = check_real(termination_threshold, "termination_threshold",
                                                low=0.0, high=1.0, low_open=True)
        self._low = self.action_space.low.astype(np.float64)
        self._high = self.action_space.high.astype(np.float64)
        self.state: FloatArray | None = None
        self._done = False

    def reset(self, *, seed: int | None = None,
              options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        """Start at ``options["state"]``, or uniformly in a bounded observation space."""
        super().reset(seed=seed)
        n = self.observation_space.shape[0]
        options = options or {}
        unknown = set(options) - {"state"}
        if unknown:
            raise ValueError(f"unknown reset option(s) {sorted(unknown)}; the only one is 'state'")
        if "state" in options:
            state = as_finite_vector(options["state"], n, "options['state']")
        elif self.observation_space.is_bounded():
            low = self.observation_space.low.astype(np.float64)
            high = self.observation_space.high.astype(np.float64)
            state = self.np_random.uniform(low, high)
        else:
            raise ValueError("the observation space is unbounded: pass options={'state': s}")
        self.state = state
        self._done = False
        return self._cast(state), {}

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """One simulated step from the current state; ``truncated`` is always ``False``."""
        if self.state is None or self._done:
            raise RuntimeError("call reset() before step() (and after a terminated episode)")
        a = clip_action(action, self._low, self._high)
        out = self.step_batch(self.state[None, :], a[None, :], rng=self.np_random,
                              sample=self.sample)
        self.state = out.next_obs[0]
        self._done = bool(out.terminated[0])
        info = {"p_terminated": float(out.p_terminated[0])}
        return self._cast(self.state), float(out.reward[0]), self._done, False, info

    def step_batch(self, obs: ArrayLike, actions: ArrayLike,
                   rng: np.random.Generator | int | None = None,
                   sample: bool = False) -> ModelStep:
        """Simulate one step for each row of ``obs`` ``(n, obs_dim)`` and ``actions``.

        Actions are clipped into a bounded action space. With ``sample=False`` the outcome
        is the mean and ``terminated`` is ``p_terminated ≥ termination_threshold``; with
        ``sample=True`` everything is drawn from the model using ``rng``.
        """
        a = np.asarray(actions, dtype=np.float64)
        if a.ndim == 1 and a.shape[0] != self._low.shape[0]:
            a = a[:, None]
        a = np.clip(a, self._low, self._high)
        o = np.atleast_2d(np.asarray(obs, dtype=np.float64))
        mean = self.model.mean_next(o, a)
        if not sample:
            return ModelStep(mean.next_obs, mean.reward,
                             mean.p_terminated >= self.termination_threshold, mean.p_terminated)
        draw = self.model.sample_next(o, a, rng)
        return ModelStep(draw.next_obs, draw.reward, draw.terminated, mean.p_terminated)

    def _cast(self, state: FloatArray) -> np.ndarray:
        return np.asarray(state, dtype=self.observation_space.dtype)


__all__ = ["ModelEnv", "ModelStep"]
