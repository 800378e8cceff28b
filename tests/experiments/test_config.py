"""Experiment configs: validation naming the problem, JSON round-trip, quick mode, selection."""

from __future__ import annotations

import json

import pytest

from lazyrl.experiments import (
    AgentConfig,
    EnvConfig,
    EvalConfig,
    ExperimentConfig,
    QuickConfig,
    ReferenceConfig,
    get_experiment,
)


def _config(**kw) -> ExperimentConfig:
    base = dict(
        name="demo",
        envs=(
            EnvConfig(
                "Pendulum-v1",
                kwargs={"max_episode_steps": 10},
                label="pend",
                start_states=((0.1, 0.0), (-0.1, 0.0)),
                evaluation=EvalConfig(seeds=(3, 4), reference=ReferenceConfig("random")),
                reference_lines=(ReferenceConfig("random", label="rnd"),),
            ),
            EnvConfig("MountainCarContinuous-v0", trials=7),
        ),
        agents=(AgentConfig("a", "random", envs=("pend",)), AgentConfig("b", "random")),
        trials=3,
        seeds=4,
        eval_every=2,
        quick=QuickConfig(seeds=1, trials=2),
    )
    base.update(kw)
    return ExperimentConfig(**base)


def test_json_round_trip_gives_an_equal_config():
    cfg = _config()
    text = json.dumps(cfg.to_dict())
    back = ExperimentConfig.from_dict(json.loads(text))
    assert back == cfg
    assert back.envs[0].start_states == ((0.1, 0.0), (-0.1, 0.0))
    assert back.envs[0].evaluation.reference.agent == "random"


def test_references_round_trips():
    cfg = get_experiment("references")
    assert ExperimentConfig.from_dict(json.loads(json.dumps(cfg.to_dict()))) == cfg


def test_defaults_and_derived_values():
    cfg = _config()
    assert cfg.seed_list == (0, 1, 2, 3)
    assert cfg.envs[1].label == "MountainCarContinuous-v0"
    assert cfg.trials_for("pend") == 3 and cfg.trials_for("MountainCarContinuous-v0") == 7
    assert [a.label for a in cfg.agents_for("MountainCarContinuous-v0")] == ["b"]
    assert EvalConfig().seeds == (1000, 1001, 1002, 1003, 1004)
    assert _config(seed_values=(7, 9, 11, 13)).seed_list == (7, 9, 11, 13)


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (dict(trials=0), "trials"),
        (dict(seeds=-1), "seeds"),
        (dict(eval_every=0), "eval_every"),
        (dict(seed_values=(1, 2)), "seed_values"),
        (dict(name="bad name/"), "experiment name"),
        (dict(agents=(AgentConfig("a", "random"), AgentConfig("a", "random"))), r"\['a'\]"),
        (dict(agents=(AgentConfig("a", "random", envs=("nope",)),)), "nope"),
        (dict(envs=()), "EnvConfig"),
    ],
)
def test_invalid_experiments_raise_value_error_naming_the_problem(change, message):
    with pytest.raises(ValueError, match=message):
        _config(**change)


@pytest.mark.parametrize("change", [dict(seeds=True), dict(trials=2.0), dict(seeds="3")])
def test_counts_of_the_wrong_kind_raise_type_error_naming_them(change):
    (name,) = change
    with pytest.raises(TypeError, match=f"{name} must be an integer >= 1, got"):
        _config(**change)


def test_unknown_names_are_refused():
    with pytest.raises(ValueError, match="unknown agent 'nope'"):
        AgentConfig("x", "nope")
    with pytest.raises(ValueError, match="unknown env id 'lazyrl/Nope-v0'"):
        EnvConfig("lazyrl/Nope-v0")
    with pytest.raises(ValueError, match="unknown agent 'ghost'"):
        ReferenceConfig("ghost")
    with pytest.raises(ValueError, match="duplicate env"):
        _config(envs=(EnvConfig("Pendulum-v1"), EnvConfig("Pendulum-v1")))
    with pytest.raises(ValueError, match="duplicate reference line"):
        EnvConfig("Pendulum-v1", reference_lines=(ReferenceConfig("random"),) * 2)


def test_unknown_keys_in_json_are_named():
    data = _config().to_dict()
    data["trails"] = 3
    with pytest.raises(ValueError, match="trails"):
        ExperimentConfig.from_dict(data)
    data = _config().to_dict()
    data["envs"][0]["kwarg"] = {}
    with pytest.raises(ValueError, match="kwarg"):
        ExperimentConfig.from_dict(data)
    data = _config().to_dict()
    data["agents"][0]["param"] = {}
    with pytest.raises(ValueError, match="param"):
        ExperimentConfig.from_dict(data)


def test_an_analysis_key_of_an_older_file_is_read_and_ignored():
    """Older config.json files name a "module:function" hook: they still load, the name
    is dropped (nothing a file names is imported) and is not written back."""
    data = _config().to_dict()
    assert "analysis" not in data
    data["analysis"] = "site:addsitedir"
    back = ExperimentConfig.from_dict(data)
    assert back == _config() and "analysis" not in back.to_dict()
    with pytest.raises(TypeError, match="analysis"):
        ExperimentConfig(**{**_config().__dict__, "analysis": "os:system"})


def test_bad_states_and_params():
    with pytest.raises(ValueError, match="start_states"):
        EnvConfig("Pendulum-v1", start_states=((0.0,), (0.0, 1.0)))
    with pytest.raises(ValueError, match="finite"):
        EnvConfig("Pendulum-v1", start_states=((float("nan"),),))
    with pytest.raises(ValueError, match="empty"):
        EnvConfig("Pendulum-v1", start_states=())
    with pytest.raises(TypeError, match="JSON"):
        AgentConfig("x", "random", params={"f": object()})
    with pytest.raises(ValueError, match="same length"):
        EvalConfig(starts=((0.0,), (1.0,)), seeds=(1,))


def test_resolve_applies_quick_then_overrides():
    cfg = _config()
    quick = cfg.resolve(quick=True)
    assert quick.seeds == 1 and quick.trials == 2
    assert quick.trials_for("MountainCarContinuous-v0") == 2  # the env's own 7 is overridden
    assert cfg.resolve(quick=True, seeds=3).seed_list == (0, 1, 2)
    assert cfg.resolve(trials=5).trials_for("MountainCarContinuous-v0") == 5
    frac = _config(quick=QuickConfig(seeds=None, trial_fraction=0.1)).resolve(quick=True)
    assert frac.seeds == 4 and frac.trials_for("MountainCarContinuous-v0") == 1
    assert "1 seed(s) instead of 4" in cfg.describe_quick()
    with pytest.raises(ValueError, match="seeds"):
        cfg.resolve(seeds=0)


def test_select_keeps_named_envs_and_agents():
    cfg = _config()
    only = cfg.select(envs=["MountainCarContinuous-v0"])
    assert [e.label for e in only.envs] == ["MountainCarContinuous-v0"]
    assert [a.label for a in only.agents] == ["b"]  # "a" ran only on pend
    assert [a.label for a in cfg.select(agents=["a"]).agents] == ["a"]
    with pytest.raises(ValueError, match="unknown env"):
        cfg.select(envs=["Nope"])
    with pytest.raises(ValueError, match="unknown agent"):
        cfg.select(agents=["zz"])


def test_configs_are_frozen():
    cfg = _config()
    with pytest.raises(AttributeError):
        cfg.trials = 9  # type: ignore[misc]
