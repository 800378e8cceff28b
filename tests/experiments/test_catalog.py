"""The experiment registry and the references experiment's definition."""

from __future__ import annotations

import json

import pytest
from lazyrl_testkit import install

from lazyrl.cli import main
from lazyrl.experiments import (
    AgentConfig,
    EnvConfig,
    ExperimentConfig,
    catalog,
    get_experiment,
    list_experiments,
    paper_experiments,
    register_experiment,
)
from lazyrl.experiments.catalog import figure1_starts


@pytest.fixture
def registry(monkeypatch):
    monkeypatch.setattr(catalog, "_EXPERIMENTS", dict(catalog._EXPERIMENTS))


def _tiny(name: str = "tiny") -> ExperimentConfig:
    return ExperimentConfig(
        name, envs=(EnvConfig("Pendulum-v1"),), agents=(AgentConfig("r", "random"),)
    )


def tiny_factory() -> ExperimentConfig:
    return _tiny()


def test_register_get_and_list(registry):
    register_experiment("tiny", _tiny())
    register_experiment("tiny2", lambda: _tiny("tiny2"), paper=True)
    assert get_experiment("tiny") == _tiny()
    assert list_experiments()[-2:] == ["tiny", "tiny2"]
    paper = paper_experiments()
    assert paper[0] == "references" and paper[-1] == "tiny2"  # registration order
    assert "tiny" not in paper
    with pytest.raises(ValueError, match=r"unknown experiment 'zzz'.*references"):
        get_experiment("zzz")
    register_experiment("other", _tiny())  # its config is named "tiny"
    with pytest.raises(ValueError, match="not a config named 'other'"):
        get_experiment("other")
    with pytest.raises(ValueError, match="module:function"):
        register_experiment("x", "no_colon")
    with pytest.raises(ValueError, match="analysis must be 'module:function'"):
        register_experiment("x", _tiny(), analysis="no_colon")
    with pytest.raises(TypeError, match="analysis must be a function"):
        register_experiment("x", _tiny(), analysis=3)  # type: ignore[arg-type]


def test_a_module_function_source_is_imported_when_asked(registry):
    register_experiment("tiny", f"{__name__}:tiny_factory", analysis=f"{__name__}:tiny_analysis")
    assert get_experiment("tiny").agents[0].label == "r"
    assert catalog.get_analysis("tiny") is tiny_analysis
    assert catalog.analysis_name("tiny") == f"{__name__}:tiny_analysis"


def tiny_analysis(run_dir):
    return [], ""


def test_an_analysis_named_in_a_file_is_reported_not_imported(registry):
    notice = catalog.legacy_analysis_notice
    # an older run folder of a built-in experiment names the hook registered with it
    assert notice({"name": "references",
                   "analysis": "lazyrl.experiments.catalog:analyze_references"}, "f") is None
    assert notice({"name": "references"}, "f") is None
    text = notice({"name": "references", "analysis": "site:addsitedir"}, "run/config.json")
    assert text.startswith("run/config.json names the analysis 'site:addsitedir'")
    assert "not imported" in text and "analyze_references" in text
    assert "none runs" in notice({"name": "mine", "analysis": "os:system"}, "f")


def test_references_is_the_first_paper_experiment():
    cfg = get_experiment("references")
    assert paper_experiments()[0] == "references"
    assert (cfg.trials, cfg.seeds, cfg.quick.seeds, cfg.quick.trials) == (5, 5, 2, 2)
    assert [e.id for e in cfg.envs] == [
        "lazyrl/CartCenteringSmall-v0",
        "lazyrl/CartCentering-v0",
        "lazyrl/CartPole-v0",
        "lazyrl/LaneFollowing-v0",
        "lazyrl/Tailgating-v0",
    ]
    on = {e.label: [a.label for a in cfg.agents_for(str(e.label))] for e in cfg.envs}
    assert on["CartPole-v0"] == ["lqr", "random"]
    assert on["Tailgating-v0"] == ["idm", "time-gap", "random"]
    assert catalog.get_analysis("references") is catalog.analyze_references
    assert "2 seed(s) instead of 5" in cfg.describe_quick()


def test_figure1_schedule():
    starts = figure1_starts()
    assert len(starts) == 50
    assert [abs(p) for p, _ in starts] == [1.0] * 20 + [0.5] * 10 + [0.25] * 10 + [0.125] * 10
    assert [p > 0 for p, _ in starts[:4]] == [True, False, True, False]
    assert all(v == 0.0 for _, v in starts)


def test_cli_exits_1_when_a_cell_fails(tmp_path, capsys):
    install()
    exp = ExperimentConfig(
        "failing",
        envs=(EnvConfig("lazyrl-test/Drift-v0"),),
        agents=(AgentConfig("bad", "steady", {"fail_at_trial": 1}),),
        trials=2,
        seeds=1,
    )
    path = tmp_path / "exp.json"
    path.write_text(json.dumps(exp.to_dict()))
    assert main(["run", str(path), "--jobs", "1", "--out", str(tmp_path / "run")]) == 1
    err = capsys.readouterr().err.splitlines()
    # off a terminal, the progress line of the failed cell, then the one error line
    assert err[0].startswith("[failing] 1/1 Drift-v0 bad seed 0: failed (RuntimeError")
    mine = [line for line in err if line.startswith("lazyrl:")]
    assert len(mine) == 1 and "Drift-v0__bad__0" in mine[0] and "planned failure" in mine[0]
    assert (tmp_path / "run" / "errors.txt").exists()
