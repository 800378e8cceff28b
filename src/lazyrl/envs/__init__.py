"""The paper's four domains (five environments) as Gymnasium environments (paper §5).

Importing :mod:`lazyrl` registers them under the ``lazyrl/`` namespace; time limits go
through ``register(max_episode_steps=...)`` (docs/domains.md §1.1), so a variant with another
horizon passes ``max_episode_steps`` to :func:`gymnasium.make`.

Each domain is a package — ``cart_centering``, ``cart_pole``, ``lane_following``,
``tailgating`` — of its pure dynamics (``dynamics``), its env (``env``) and its reference
control law (``control``: plain callables, which :mod:`lazyrl.agents.reference` wraps into
agents); :mod:`~lazyrl.envs.control` holds what the laws share. The domains' expert DPN
structures are in :mod:`~lazyrl.envs.structures`, whose :func:`structure_for` picks the
structure of any env (nothing in this package imports :mod:`lazyrl.agents`).
"""

from __future__ import annotations

from gymnasium.envs.registration import register, registry

from lazyrl.envs._base import LazyEnv
from lazyrl.envs.structures import structure_for

ENV_IDS: tuple[str, ...] = (
    "lazyrl/CartCenteringSmall-v0",
    "lazyrl/CartCentering-v0",
    "lazyrl/CartPole-v0",
    "lazyrl/LaneFollowing-v0",
    "lazyrl/Tailgating-v0",
)
"""Every environment lazyrl registers, in the paper's order."""

_SPECS: dict[str, tuple[str, int]] = {
    "lazyrl/CartCenteringSmall-v0": ("lazyrl.envs.cart_centering:CartCenteringSmallEnv", 50),
    "lazyrl/CartCentering-v0": ("lazyrl.envs.cart_centering:CartCenteringEnv", 40),
    "lazyrl/CartPole-v0": ("lazyrl.envs.cart_pole:ContinuousCartPoleEnv", 500),
    "lazyrl/LaneFollowing-v0": ("lazyrl.envs.lane_following:LaneFollowingEnv", 600),
    "lazyrl/Tailgating-v0": ("lazyrl.envs.tailgating:TailgatingEnv", 1200),
}


def _register_all() -> None:
    for env_id, (entry_point, steps) in _SPECS.items():
        if env_id not in registry:
            register(id=env_id, entry_point=entry_point, max_episode_steps=steps)


_register_all()

__all__ = ["ENV_IDS", "LazyEnv", "structure_for"]
