"""The common frame of lazyrl's environments (docs/domains.md §1.2–§1.5).

Every domain env subclasses :class:`LazyEnv`, which fixes the conventions the
agents, the DPN structures and the runner rely on:

* ``state_names`` / ``action_names`` name the observation and action coordinates
  (the DPN structures refer to them, docs/design.md §4.1);
* ``scale_bounds`` is a finite ``(low, high)`` box over the observation used to scale
  ψ into the unit box (the observation space itself is wider than the world);
* ``events`` lists the domain events reported as booleans in ``info`` every step
  (``"out_of_world"``, ``"collision"``, ...) and ``failure_events`` those that end
  the episode (``terminated`` is true exactly when one of them is);
* actions are validated (NaN/inf or a wrong shape raise ``ValueError``) and clipped
  into the action box;
* ``reset(options={"state": ...})`` sets the start state;
* ``step`` before the first ``reset``, or after a step that terminated the episode, raises
  ``RuntimeError`` (:meth:`LazyEnv._check_running`): the state it would step from is
  undefined or lies past a failure, and a silently continued episode (a car behind a
  collision, say) yields numbers that mean nothing.
"""

from __future__ import annotations

from typing import Any, ClassVar

import gymnasium as gym
import numpy as np

from lazyrl._validation import as_finite_vector, clip_action
from lazyrl.types import FloatArray


class LazyEnv(gym.Env[np.ndarray, np.ndarray]):
    """Base class of lazyrl's domains; see the module docstring for the contract."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}  # noqa: RUF012

    state_names: ClassVar[tuple[str, ...]] = ()
    """Names of the observation coordinates, in order."""
    action_names: ClassVar[tuple[str, ...]] = ()
    """Names of the action coordinates, in order."""
    events: ClassVar[tuple[str, ...]] = ()
    """Domain events reported in ``info`` (as booleans) on every step."""
    failure_events: ClassVar[tuple[str, ...]] = ()
    """The events that end the episode in failure (``terminated=True``); a time-limit
    truncation is never one (docs/domains.md §1.5)."""

    action_space: gym.spaces.Box
    observation_space: gym.spaces.Box

    _scale_bounds: tuple[FloatArray, FloatArray]
    """Set by each domain's ``__init__``: finite ``(low, high)`` over the observation."""

    _running: bool = False
    """Whether an episode is under way: set by ``reset``, cleared by a terminating step."""

    @property
    def scale_bounds(self) -> tuple[FloatArray, FloatArray]:
        """Finite ``(low, high)`` over the observation used to scale ψ (docs/design.md §3.1).

        The world's bounds, or a typical range for unbounded variables such as
        velocities; a copy, so callers cannot change the env's own.
        """
        low, high = self._scale_bounds
        return np.array(low, dtype=np.float64), np.array(high, dtype=np.float64)

    # -- helpers for subclasses -------------------------------------------------

    def _begin_reset(self, seed: int | None, options: dict[str, Any] | None) -> FloatArray | None:
        """The top of every ``reset``: seed ``np_random`` (``gymnasium.Env.reset``), then
        return ``options["state"]`` validated (:meth:`_start_state_option`), or ``None``.

        The option is read before the domain draws its start, so a malformed one fails
        before the env changes (its range is the domain's to check).
        """
        super().reset(seed=seed)
        return self._start_state_option(options)

    def _begin_step(self, action: Any) -> FloatArray:
        """The top of every ``step``: :meth:`_check_running`, then the action validated and
        clipped (:meth:`_clip_action`)."""
        self._check_running()
        return self._clip_action(action)

    def _check_running(self) -> None:
        """Raise ``RuntimeError`` unless an episode is under way (the top of every ``step``).

        Subclasses set ``self._running = True`` in ``reset`` and ``self._running = not
        terminated`` at the end of ``step``.
        """
        if not self._running:
            raise RuntimeError(
                f"{type(self).__name__}: call reset() before step() (and after a terminated "
                "episode)"
            )

    def _clip_action(self, action: Any) -> FloatArray:
        """Validate and clip an action into the action box (shape ``(act_dim,)``, or one
        number for a one-dimensional box; :func:`lazyrl._validation.clip_action`)."""
        low = self.action_space.low.astype(np.float64)
        high = self.action_space.high.astype(np.float64)
        return clip_action(action, low, high)

    def _start_state_option(self, options: dict[str, Any] | None) -> FloatArray | None:
        """Return ``options["state"]`` as a validated state vector, or ``None``.

        Raises
        ------
        ValueError
            On an unknown option key, a wrong number of values or a non-finite value.
        """
        if not options:
            return None
        unknown = set(options) - {"state"}
        if unknown:
            raise ValueError(
                f"unknown reset option(s) {sorted(unknown)} for {type(self).__name__}; "
                "the only option is 'state'"
            )
        return as_finite_vector(options["state"], len(self.state_names), "options['state']")

    def _events_info(self, **flags: bool) -> dict[str, bool]:
        """Build the ``info`` event dict: every declared event present, unknown ones refused."""
        unknown = set(flags) - set(self.events)
        if unknown:  # a programming error in a domain module, not user input
            raise KeyError(f"undeclared event(s) {sorted(unknown)}")
        return {name: bool(flags.get(name, False)) for name in self.events}
