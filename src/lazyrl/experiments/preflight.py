"""Everything checked before a run writes anything: the experiment, envs, agents, folder.

A run or a resume that starts has been checked to the end first, so that a typo fails
in a second with a message naming it, not an hour later in a worker: the experiment is
read and validated (:func:`load_experiment`, :func:`read_run_config`), every env is made
with its keyword arguments and its start states are checked against its state
(:func:`env_specs`), every agent and reference controller is built on its env
(:func:`check_agents`), and the run folder must not hold a run yet (:func:`out_dir`).
"""

from __future__ import annotations

import datetime as _dt
import os
import sys
import warnings
from pathlib import Path
from typing import Any

import gymnasium as gym

from lazyrl.agents.registry import check_params, make_agent
from lazyrl.experiments.catalog import get_experiment, legacy_analysis_notice
from lazyrl.experiments.config import EnvConfig, ExperimentConfig
from lazyrl.experiments.jsonio import read_json
from lazyrl.experiments.runfiles import CONFIG_FILE, RUN_FILES, check_config_shape

EnvSpecs = dict[str, gym.envs.registration.EnvSpec]
"""Per env label, the Gymnasium spec its tasks make the env from."""


def load_experiment(name_or_config: str | os.PathLike[str] | ExperimentConfig) -> ExperimentConfig:
    """A config from a registered name, a ``.json`` file (an experiment or a run's
    ``config.json``), a ``.toml`` file (an experiment with the same schema), or a config
    itself.

    Raises
    ------
    ValueError
        For an unknown name, a missing or unreadable file, or one that does not hold a
        valid experiment (the message names the file).
    """
    if isinstance(name_or_config, ExperimentConfig):
        return name_or_config
    text = os.fspath(name_or_config)
    if text.endswith(".toml"):
        return _experiment_from_toml(Path(text))
    if text.endswith(".json"):
        path = Path(text)
        if not path.is_file():
            raise ValueError(f"experiment file {text!r} does not exist")
        data = read_json(path)
        if not isinstance(data, dict):
            raise ValueError(f"experiment file {text!r} must hold a JSON object")
        return _experiment_from(data.get("config", data), path)
    return get_experiment(text)


def _experiment_from_toml(path: Path) -> ExperimentConfig:
    """An experiment from a TOML file with the JSON configs' schema (top-level keys
    ``name``, ``trials``, ``seeds``, ...; ``[[envs]]`` and ``[[agents]]`` tables); an error
    names the file, the key and its line."""
    if sys.version_info >= (3, 11):
        import tomllib
    else:  # pragma: no cover - Python 3.10
        import tomli as tomllib
    if not path.is_file():
        raise ValueError(f"experiment file {str(path)!r} does not exist")
    try:
        source = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise ValueError(f"{path}: not UTF-8 text ({exc.reason} at byte {exc.start})") from None
    try:
        data = tomllib.loads(source)
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"{path}: not valid TOML: {exc}") from None
    try:
        return ExperimentConfig.from_dict(data)
    except (ValueError, TypeError) as exc:
        line = _line_of(source, str(exc))
        where = f", line {line}" if line is not None else ""
        raise ValueError(f"{path}{where}: not a valid experiment: {exc}") from None


def _line_of(source: str, message: str) -> int | None:
    """The line of the TOML ``source`` that defines the key an error ``message`` is about:
    a quoted unknown key (``['trails']``), else the message's first word (``trials of env
    'CC'``), looked for after the line of a label the message quotes, if any."""
    import re

    lines = source.splitlines()
    quoted = re.findall(r"'([^']+)'", message)
    first = re.match(r"[A-Za-z_][A-Za-z0-9_]*", message)
    keys = [q for q in quoted if re.fullmatch(r"[A-Za-z_][A-Za-z0-9_-]*", q)]
    if first:
        keys.append(first.group(0))
    start = 0
    for q in quoted:  # a label the message names: the key is in its table
        value = re.compile(rf"=\s*[\"'][^\"']*{re.escape(q)}[\"']")
        hit = next((i for i, ln in enumerate(lines) if value.search(ln)), None)
        if hit is not None:
            start = _table_start(lines, hit)
            break
    for key in keys:
        pattern = re.compile(rf"^\s*(?:{re.escape(key)}\s*=|\[\[?\s*{re.escape(key)}\s*\]\]?)")
        for i in range(start, len(lines)):
            if pattern.match(lines[i]):
                return i + 1
    return None


def _table_start(lines: list[str], i: int) -> int:
    """The index of the ``[table]`` or ``[[array]]`` header above line ``i`` (0 if none)."""
    for j in range(i, -1, -1):
        if lines[j].lstrip().startswith("["):
            return j
    return 0


def _experiment_from(data: Any, path: Path) -> ExperimentConfig:
    """The experiment of a file's mapping; errors name the file, and a hook named in it
    (older files) is reported as not imported."""
    try:
        cfg = ExperimentConfig.from_dict(data)
    except (ValueError, TypeError) as exc:
        raise ValueError(f"{path}: not a valid experiment: {exc}") from None
    notice = legacy_analysis_notice(data, str(path))
    if notice:
        warnings.warn(notice, RuntimeWarning, stacklevel=3)
    return cfg


def read_run_config(path: Path) -> tuple[Path, dict[str, Any], ExperimentConfig]:
    """A run folder's ``config.json``: its path, its content and its experiment.

    Raises
    ------
    ValueError
        Naming the file: missing, not UTF-8, not JSON, without a ``"config"`` object, or
        an experiment that does not validate.
    """
    cfg_file = path / CONFIG_FILE
    if not cfg_file.is_file():
        raise ValueError(f"{str(path)!r} holds no run to resume (no {CONFIG_FILE})")
    meta = read_json(cfg_file)
    check_config_shape(meta, cfg_file)
    cfg = _experiment_from(meta["config"], cfg_file)
    return cfg_file, meta, cfg


def check_jobs(jobs: int | None) -> int:
    """The number of worker processes: ``jobs``, or the CPU count for None.

    Raises
    ------
    ValueError
        When ``jobs`` is not a positive integer.
    """
    if jobs is None:
        return max(1, os.cpu_count() or 1)
    if isinstance(jobs, bool) or not isinstance(jobs, int) or jobs < 1:
        raise ValueError(f"jobs must be a positive integer, got {jobs!r}")
    return jobs


def env_specs(cfg: ExperimentConfig) -> EnvSpecs:
    """Make every env of ``cfg`` once; return their specs.

    Raises
    ------
    ValueError
        For an env that cannot be made with its kwargs, or start states (or evaluation
        starts) of the wrong length for its state.
    """
    return {str(e.label): _check_env(e) for e in cfg.envs}


def _check_env(e: EnvConfig) -> gym.envs.registration.EnvSpec:
    spec = gym.spec(e.id)
    try:
        env = gym.make(spec, **e.kwargs)
    except Exception as exc:
        raise ValueError(
            f"env {e.label!r} ({e.id}) cannot be made with {e.kwargs}: {type(exc).__name__}: {exc}"
        ) from exc
    try:
        # only lazyrl envs declare their state; others take what their reset accepts
        size = len(getattr(env.unwrapped, "state_names", ()))
        starts = [("start_states", e.start_states)]
        if e.evaluation is not None:
            starts.append(("evaluation starts", e.evaluation.starts))
        for what, states in starts:
            if size and states is not None and len(states[0]) != size:
                raise ValueError(
                    f"{what} of env {e.label!r} have {len(states[0])} value(s); "
                    f"its state has {size}"
                )
    finally:
        env.close()
    return spec


def check_agents(cfg: ExperimentConfig, specs: EnvSpecs) -> None:
    """Build every agent, reference line and evaluation reference of ``cfg`` on its env.

    Raises
    ------
    ValueError
        Naming the agent and the env, for parameters the agent does not take or refuses.
    """
    for e in cfg.envs:
        lab = str(e.label)
        for a in cfg.agents_for(lab):
            _check_agent(e, specs[lab], a.agent, a.label, dict(a.params))
        refs = list(e.reference_lines)
        if cfg.eval_every and e.evaluation is not None and e.evaluation.reference is not None:
            refs.append(e.evaluation.reference)
        for r in refs:
            _check_agent(e, specs[lab], r.agent, str(r.label), dict(r.params))


def _check_agent(env_cfg: EnvConfig, spec: gym.envs.registration.EnvSpec, name: str,
                 label: str, params: dict[str, Any]) -> None:
    try:
        check_params(name, params)
        env = gym.make(spec, **env_cfg.kwargs)
        try:
            make_agent(name, env, seed=0, **params)
        finally:
            env.close()
    except Exception as exc:
        raise ValueError(
            f"agent {label!r} ({name}) cannot be built on env {env_cfg.label!r}: "
            f"{type(exc).__name__}: {exc}"
        ) from exc


def check_folder(out: str | os.PathLike[str]) -> Path:
    """``out`` as a folder that exists or can be made: ``ValueError`` when it, or a folder
    above it, is a file."""
    path = Path(out)
    for p in (path, *path.parents):
        if p.exists():
            if not p.is_dir():
                where = "" if p == path else f" (its parent {str(p)!r} is a file)"
                raise ValueError(f"out {str(path)!r} is not a folder{where}")
            break
    return path


def out_dir(cfg: ExperimentConfig, out: str | os.PathLike[str] | None,
            base: Path = Path("runs")) -> Path:
    """The run folder: ``out``, which must not hold a run yet, or a new
    ``<base>/<name>-<timestamp>`` (numbered when taken).

    Raises
    ------
    ValueError
        When ``out`` is a file or already holds a run.
    """
    if out is not None:
        path = check_folder(out)
        taken = [f for f in RUN_FILES if (path / f).exists()]
        if taken:
            raise ValueError(f"out {str(path)!r} already holds a run ({', '.join(taken)})")
        return path
    stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    path, k = base / f"{cfg.name}-{stamp}", 1
    while path.exists():
        k += 1
        path = base / f"{cfg.name}-{stamp}-{k}"
    return path
