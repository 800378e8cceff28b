"""The expert DPN structures of the five domains, and :func:`structure_for` (paper §3.1, §5).

Each builder writes the structure an expert would supply for its domain (docs/domains.md §1.8,
§2.7, §3.4, §4.6, §5.6): the features under which every node is linear in its
coefficients — exactly, or up to the domain's process noise and hidden variables. Only the
features are given; the coefficients (which hold Δt, masses, speeds) are learned. Where a
feature itself needs a constant (cart-pole's ``1/d(θ)``, tailgating's safe distance and
speed clip) the builder takes it as an argument: :func:`structure_for` passes the env
instance's constants, or the defaults for an env id.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import partial

import gymnasium as gym

from lazyrl.envs.cart_centering.env import CartCenteringEnv, CartCenteringSmallEnv
from lazyrl.envs.cart_pole.env import ContinuousCartPoleEnv
from lazyrl.envs.lane_following.env import LaneFollowingEnv
from lazyrl.envs.tailgating.env import TailgatingEnv
from lazyrl.model.structure import REWARD, TERMINATED, Node, Structure, generic_structure_for


def _num(value: float) -> str:
    """A float written with full precision for an expression (``repr`` round-trips)."""
    return repr(float(value))


def cart_centering_structure(name: str = "lazyrl/CartCentering-v0") -> Structure:
    """The paper's Figure 2 DPN for cart-centering (paper §5; docs/domains.md §2.7).

    ``next_x`` on {x, v, a} (true: 1, Δt, ½Δt²), ``next_v`` on {v, a} (1, Δt); the paper's
    inWorld as the Bernoulli ``terminated = 1 − inWorld'`` on {next_x², next_v²} (a
    logistic on squares approximates the world's box by an ellipse); ``reward`` on
    {terminated, x², a²} (−c, −Δt, −Δt with the exit penalty c). Both CC-A and CC-B.
    """
    return Structure(
        state_names=("x", "v"),
        action_names=("a",),
        nodes=(
            Node("next_x", ("x", "v", "a")),
            Node("next_v", ("v", "a")),
            Node(TERMINATED, ("next_x**2", "next_v**2"), kind="bernoulli"),
            Node(REWARD, (TERMINATED, "x**2", "a**2")),
        ),
        name=name,
    )


def cart_pole_structure(
    masscart: float = 1.0, masspole: float = 0.1, name: str = "lazyrl/CartPole-v0"
) -> Structure:
    """Cart-pole with the exact ``1/d(θ)`` features of docs/domains.md §3.4.

    With ``M = m_c + m_p`` and ``d(θ) = 4/3 − (m_p/M)·cos²θ`` one Euler step is linear in

    ========================  =================================================================
    ``next_x``                x, ẋ  (1, τ)
    ``next_theta``            θ, θ̇  (1, τ)
    ``next_theta_dot``        θ̇, sinθ/d, F·cosθ/d, θ̇²·sinθ·cosθ/d  (1, τg/l, −τ/(lM), −τm_p/M)
    ``next_x_dot``            ẋ, F, θ̇²·sinθ, sinθ·cosθ/d, F·cos²θ/d, θ̇²·sinθ·cos²θ/d
                              (1, τ/M, τm_pl/M, −τm_pg/M, τm_p/M², τm_p²l/M²)
    ``terminated``            next_x², next_theta²  (Bernoulli)
    ``reward``                terminated, x², ẋ², θ², θ̇², F²  (−100, −cost weights)
    ========================  =================================================================

    Only ``m_p/M`` enters a feature; ``masscart`` and ``masspole`` are the env's.
    """
    ratio = masspole / (masscart + masspole)
    d = f"(1.3333333333333333 - {_num(ratio)}*cos(theta)**2)"
    return Structure(
        state_names=("x", "x_dot", "theta", "theta_dot"),
        action_names=("F",),
        nodes=(
            Node("next_x", ("x", "x_dot")),
            Node("next_x_dot", (
                "x_dot", "F", "theta_dot**2*sin(theta)", f"sin(theta)*cos(theta)/{d}",
                f"F*cos(theta)**2/{d}", f"theta_dot**2*sin(theta)*cos(theta)**2/{d}",
            )),
            Node("next_theta", ("theta", "theta_dot")),
            Node("next_theta_dot", (
                "theta_dot", f"sin(theta)/{d}", f"F*cos(theta)/{d}",
                f"theta_dot**2*sin(theta)*cos(theta)/{d}",
            )),
            Node(TERMINATED, ("next_x**2", "next_theta**2"), kind="bernoulli"),
            Node(REWARD, (TERMINATED, "x**2", "x_dot**2", "theta**2", "theta_dot**2", "F**2")),
        ),
        name=name,
    )


def lane_following_structure(
    steering_lag: bool = False, name: str = "lazyrl/LaneFollowing-v0"
) -> Structure:
    """Lane following in Frenet coordinates (docs/domains.md §4.6).

    ``next_e_y`` on {e_y, sin e_ψ} (1, vΔt); ``next_e_psi`` on {e_ψ, tan δ,
    κ·cos e_ψ/(1 − κ·e_y)} (1, vΔt/L, −vΔt) with δ = u, or the state δ with the steering
    lag, whose node ``next_delta`` is on {δ, u} (1 − Δt/τ_δ, Δt/τ_δ); the road's
    ``next_kappa`` and ``next_kappa_ahead`` on {κ, κ_ahead} (their residual is the road's
    surprise); ``terminated`` on {next_e_y²}; ``reward`` on {terminated, e_y², u²}.
    The process noise stays in the residuals.
    """
    state = ("e_y", "e_psi", "kappa", "kappa_ahead") + (("delta",) if steering_lag else ())
    steer = "delta" if steering_lag else "u"
    nodes = [
        Node("next_e_y", ("e_y", "sin(e_psi)")),
        Node("next_e_psi", ("e_psi", f"tan({steer})", "kappa*cos(e_psi)/(1 - kappa*e_y)")),
        Node("next_kappa", ("kappa", "kappa_ahead")),
        Node("next_kappa_ahead", ("kappa", "kappa_ahead")),
    ]
    if steering_lag:
        nodes.append(Node("next_delta", ("delta", "u")))
    nodes += [
        Node(TERMINATED, ("next_e_y**2",), kind="bernoulli"),
        Node(REWARD, (TERMINATED, "e_y**2", "u**2")),
    ]
    return Structure(state, ("u",), tuple(nodes), name=name)


def tailgating_structure(
    dt: float = 0.1, v_max: float = 33.3, s0: float = 2.0, h_safe: float = 2.0,
    name: str = "lazyrl/Tailgating-v0",
) -> Structure:
    """Car following (docs/domains.md §5.6).

    With ``u = v + Δt·a`` (the ego speed before its clip to [0, v_max]):
    ``next_g`` on {g, Δv, a} (1, Δt, −½Δt²); ``next_v`` on {v, a, max(u − v_max, 0),
    max(−u, 0)} (1, Δt, −1, +1: the hinges make the speed clip exact); ``next_dv`` on
    {Δv, a, the same hinges} (1, −Δt, +1, −1); the hidden lead acceleration stays in the
    residuals of g' and Δv'. ``terminated`` (collision, g' ≤ 0) on {next_g};
    ``reward`` on {v, max(0, 1 − g/d_safe(v)), terminated} (1/v_max, −5, −100) with
    ``d_safe(v) = s₀ + h_safe·v``.
    """
    u = f"(v + {_num(dt)}*a)"
    over, under = f"max({u} - {_num(v_max)}, 0)", f"max(-{u}, 0)"
    intrusion = f"max(0, 1 - g/({_num(s0)} + {_num(h_safe)}*v))"
    return Structure(
        state_names=("g", "v", "dv"),
        action_names=("a",),
        nodes=(
            Node("next_g", ("g", "dv", "a")),
            Node("next_v", ("v", "a", over, under)),
            Node("next_dv", ("dv", "a", over, under)),
            Node(TERMINATED, ("next_g",), kind="bernoulli"),
            Node(REWARD, ("v", intrusion, TERMINATED)),
        ),
        name=name,
    )


_BY_ID: dict[str, Callable[[], Structure]] = {
    "lazyrl/CartCenteringSmall-v0": partial(cart_centering_structure,
                                            "lazyrl/CartCenteringSmall-v0"),
    "lazyrl/CartCentering-v0": partial(cart_centering_structure, "lazyrl/CartCentering-v0"),
    "lazyrl/CartPole-v0": cart_pole_structure,
    "lazyrl/LaneFollowing-v0": lane_following_structure,
    "lazyrl/Tailgating-v0": tailgating_structure,
}


def _from_instance(env: gym.Env) -> Structure | None:
    if isinstance(env, CartCenteringSmallEnv):
        return cart_centering_structure("lazyrl/CartCenteringSmall-v0")
    if isinstance(env, CartCenteringEnv):
        return cart_centering_structure("lazyrl/CartCentering-v0")
    if isinstance(env, ContinuousCartPoleEnv):
        return cart_pole_structure(env.masscart, env.masspole)
    if isinstance(env, LaneFollowingEnv):
        return lane_following_structure(env.steering_lag)
    if isinstance(env, TailgatingEnv):
        return tailgating_structure(env.dt, env.v_max, env.s0, env.h_safe)
    return None


def structure_for(env_or_id: gym.Env | str) -> Structure:
    """The DPN structure for an env: its expert structure, or the generic one
    (docs/design.md §4.7); the default structure of the model-based agents.

    Parameters
    ----------
    env_or_id : gymnasium.Env or str
        An env instance (wrappers are looked through): the shipped expert structure of
        lazyrl's five domains with that instance's constants (masses, Δt, bounds, the
        steering-lag option), or, for any other env with one-dimensional Box spaces, the
        generic full-quadratic structure of
        :func:`~lazyrl.model.structure.generic_structure_for` (the env's ``state_names`` and
        ``action_names`` when it has them, else ``x0, x1, …``, ``a0, …``). An id: the
        expert structure with the domain's default constants; an unknown id is made with
        :func:`gymnasium.make` to read its spaces.

    Returns
    -------
    Structure

    Raises
    ------
    TypeError
        For an env whose spaces are not one-dimensional Boxes.
    """
    if isinstance(env_or_id, str):
        if env_or_id in _BY_ID:
            return _BY_ID[env_or_id]()
        env = gym.make(env_or_id)
        try:
            return structure_for(env)
        finally:
            env.close()
    if not isinstance(env_or_id, gym.Env):
        raise TypeError(f"structure_for needs a gymnasium.Env or an env id, got {env_or_id!r}")
    base = env_or_id.unwrapped
    known = _from_instance(base)
    return known if known is not None else generic_structure_for(base)


__all__ = [
    "cart_centering_structure",
    "cart_pole_structure",
    "lane_following_structure",
    "structure_for",
    "tailgating_structure",
]
