"""``lazyrl train`` and ``lazyrl evaluate``: one agent on one env, for a user who wants a
trained agent rather than an experiment.

``train`` makes an agent (a registered name or one of its presets, with ``--set key=value``
settings), lets it learn an env for some trials, and saves it as a checkpoint
(docs/checkpoints.md: no pickle, checked on load). ``evaluate`` loads a checkpoint and runs
greedy episodes on the env it was trained on (or another with the same spaces), printing
each episode's return, length and whether it failed; ``--gif`` writes the first episode,
rendered from the env's ``rgb_array`` frames, as an animated GIF.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from lazyrl.experiments.evaluation import EVAL_SEED_BASE, Episode, run_greedy_episode

GIF_MAX_FRAMES = 600
"""The most frames a GIF holds (a longer episode is cut: the file says so on stdout)."""


def env_id(name: str) -> str:
    """A registered env id: ``lazyrl/<name>`` where lazyrl has such a domain
    (``CartPole-v0`` is lazyrl's continuous cart-pole, not Gymnasium's discrete one), else
    ``name`` itself."""
    import lazyrl  # noqa: F401  (registers the lazyrl/ envs)

    registry = gym.envs.registry
    if "/" not in name and f"lazyrl/{name}" in registry:  # lazyrl's own, before Gymnasium's
        return f"lazyrl/{name}"
    if name in registry:
        return name
    close = sorted(k for k in registry if name.lower() in k.lower())[:5]
    hint = f"; did you mean {', '.join(close)}?" if close else ""
    raise ValueError(f"unknown env {name!r}{hint}")


def parse_settings(pairs: Sequence[str]) -> dict[str, Any]:
    """``key=value`` pairs as settings: the value read as JSON (``3``, ``0.5``, ``true``,
    ``"text"``, ``[1, 2]``), else taken as a string. ``ValueError`` names a pair without
    ``=`` or a key given twice."""
    out: dict[str, Any] = {}
    for pair in pairs:
        key, sep, text = pair.partition("=")
        key = key.strip()
        if not sep or not key:
            raise ValueError(f"--set takes key=value, got {pair!r}")
        if key in out:
            raise ValueError(f"--set gives {key!r} twice")
        try:
            value = json.loads(text)
        except json.JSONDecodeError:
            value = text
        if isinstance(value, float) and not math.isfinite(value):
            raise ValueError(f"--set {key}: {text!r} is not a finite number")
        out[key] = value
    return out


def agent_name(agent: str, preset: str | None) -> str:
    """The registered name to make: ``preset`` (one of ``agent``'s presets) or ``agent``."""
    from lazyrl.agents.registry import agent_spec

    if preset is None:
        agent_spec(agent)
        return agent
    spec = agent_spec(preset)
    if spec.name != agent and not spec.name.startswith(f"{agent}-"):
        raise ValueError(f"{preset!r} is not a preset of {agent!r} (presets of {agent!r} are "
                         f"named {agent}-...; lazyrl list shows them)")
    return preset


def train(env_name: str, agent: str, save: str, preset: str | None = None,
          trials: int = 10, seed: int = 0, settings: Sequence[str] = ()) -> list[str]:
    """Make, train and save one agent; return the lines to print.

    Raises
    ------
    ValueError
        On an unknown env or agent, a bad setting, or a ``save`` path that exists (a
        checkpoint is never overwritten) or whose folder does not.
    """
    from lazyrl.agents.registry import make_agent
    from lazyrl.checkpoint import save_agent

    path = Path(save)
    if path.exists():
        raise ValueError(f"--save {save!r} exists; give a new path (nothing is overwritten)")
    if not path.parent.is_dir():
        raise ValueError(f"--save {save!r}: the folder {str(path.parent)!r} does not exist")
    env = gym.make(env_id(env_name))
    name = agent_name(agent, preset)
    learner = make_agent(name, env, seed=seed, **parse_settings(settings))

    def report(rec: dict[str, Any]) -> None:
        print(f"trial {rec['trial']}: return {rec['return']:.4g}, {rec['length']} steps"
              + (", failed" if rec.get("failure") else ""), flush=True)

    learner.learn(env, trials=trials, callback=report)
    env.close()
    save_agent(learner, path)
    fails = sum(int(r.get("failure") or 0) for r in learner.history_)
    return [f"{name} on {env.spec.id if env.spec else env_name}: {trials} trials, "
            f"{fails} failed; saved to {path}"]


def evaluate_checkpoint(path: str, env_name: str | None = None, episodes: int = 5,
                        gif: str | None = None) -> list[str]:
    """Greedy episodes of a saved agent (env seeds 1000, 1001, ...); return the lines to
    print.

    Raises
    ------
    ValueError
        On a file that is not a valid checkpoint, a checkpoint that names no env and no
        ``env_name``, an env whose spaces differ from the agent's, or a ``gif`` path that
        exists or an env that cannot render ``rgb_array`` frames.
    """
    from lazyrl.checkpoint import checkpoint_info, load_agent

    info = checkpoint_info(path)
    name = env_name or info.get("env")
    if not name:
        raise ValueError(f"{path} does not say which env it was trained on; give --env")
    if gif is not None and Path(gif).exists():
        raise ValueError(f"--gif {gif!r} exists; give a new path (nothing is overwritten)")
    agent = load_agent(path)
    registered = env_id(name)
    env = gym.make(registered)
    _check_spaces(agent, env)
    results: list[Episode] = [run_greedy_episode(agent, env, seed=EVAL_SEED_BASE + i)
                              for i in range(episodes)]
    lines = [f"episode {i + 1} (seed {EVAL_SEED_BASE + i}): return {e.ret:.4g}, "
             f"{e.length} steps" + (", failed" if e.terminated else "")
             for i, e in enumerate(results)]
    rets = [e.ret for e in results]
    lines.append(f"{info.get('agent')} on {env.spec.id if env.spec else name}: mean return "
                 f"{np.mean(rets):.4g} over {episodes} episodes (min {min(rets):.4g}, max "
                 f"{max(rets):.4g}); {sum(e.terminated for e in results)} failed")
    if gif is not None:
        lines.append(write_gif(agent, registered, gif, seed=EVAL_SEED_BASE))
    return lines


def _check_spaces(agent: Any, env: gym.Env[Any, Any]) -> None:
    for what in ("observation_space", "action_space"):
        mine, theirs = getattr(agent, what, None), getattr(env, what)
        if mine is not None and mine.shape != theirs.shape:
            raise ValueError(f"the agent's {what} has shape {mine.shape}, the env's "
                             f"{theirs.shape}: give the env it was trained on")


def write_gif(agent: Any, env_name: str, out: str, seed: int) -> str:
    """Render one greedy episode to an animated GIF at ``out``; return a line saying so."""
    from PIL import Image  # matplotlib's own dependency

    try:
        env = gym.make(env_name, render_mode="rgb_array")
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{env_name} cannot render frames for a GIF: {exc}") from None
    obs, _ = env.reset(seed=seed)
    frames = [env.render()]
    if frames[0] is None or not isinstance(frames[0], np.ndarray):
        raise ValueError(f"{env_name} gives no rgb_array frames to put in a GIF")
    done, n = False, 0
    while not done and len(frames) < GIF_MAX_FRAMES:
        obs, _, terminated, truncated, _ = env.step(agent.predict(obs, deterministic=True))
        done, n = terminated or truncated, n + 1
        frames.append(env.render())
    dt = getattr(env.unwrapped, "dt", None)  # real time where the env says its step
    fps = min(50.0, 1.0 / dt) if isinstance(dt, (int, float)) and dt > 0 else float(
        env.metadata.get("render_fps") or 10)
    env.close()
    images = [Image.fromarray(np.asarray(f, dtype=np.uint8)) for f in frames]
    tmp = Path(f"{out}.partial")
    images[0].save(tmp, format="GIF", save_all=True, append_images=images[1:],
                   duration=max(20, round(1000 / fps)), loop=0)
    tmp.replace(out)
    cut = "" if done else f" (cut at {GIF_MAX_FRAMES} frames)"
    return f"wrote {out}: {len(frames)} frames, {n} steps{cut}"


__all__ = ["GIF_MAX_FRAMES", "agent_name", "env_id", "evaluate_checkpoint", "parse_settings",
           "train", "write_gif"]
