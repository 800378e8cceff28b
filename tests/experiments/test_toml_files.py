"""Experiment files in TOML: the JSON configs' schema, errors that name the key and its line."""

from __future__ import annotations

import pytest

from lazyrl.cli import main
from lazyrl.experiments.preflight import load_experiment

GOOD = """\
name = "mine"
description = "kr-q against random on CC-B"
trials = 3
seeds = 2

[[envs]]
id = "lazyrl/CartCentering-v0"
trials = 3

[[agents]]
label = "kr-q"
agent = "kr-q"

[[agents]]
label = "random"
agent = "random"
"""


def _file(tmp_path, text, name="exp.toml"):
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


def test_a_toml_file_is_the_same_experiment_as_its_dict(tmp_path):
    from lazyrl.experiments.config import ExperimentConfig

    cfg = load_experiment(_file(tmp_path, GOOD))
    assert cfg == ExperimentConfig.from_dict({
        "name": "mine", "description": "kr-q against random on CC-B", "trials": 3,
        "seeds": 2, "envs": [{"id": "lazyrl/CartCentering-v0", "trials": 3}],
        "agents": [{"label": "kr-q", "agent": "kr-q"}, {"label": "random", "agent": "random"}],
    })
    assert [a.label for a in cfg.agents] == ["kr-q", "random"]


@pytest.mark.parametrize(("edit", "needle"), [
    (("trials = 3\nseeds", "trails = 3\nseeds"), "line 3: not a valid experiment: unknown key(s) "
                                                "['trails']"),
    (('CartCentering-v0"\ntrials = 3', 'CartCentering-v0"\ntrials = -1'),
     "line 8: not a valid experiment: trials of env 'CartCentering-v0'"),
    (('agent = "random"', 'agnt = "random"'), "line 16: not a valid experiment: unknown key(s) "
                                              "['agnt']"),
    (("seeds = 2", "seeds = "), "not valid TOML: Invalid value (at line 4, column 9)"),
])
def test_a_bad_toml_file_names_the_key_and_its_line(tmp_path, capsys, edit, needle):
    old, new = edit
    assert old in GOOD
    path = _file(tmp_path, GOOD.replace(old, new))
    out = tmp_path / "run"
    assert main(["run", str(path), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and needle in err, err
    assert not out.exists()


def test_a_missing_or_binary_toml_file_is_refused(tmp_path):
    with pytest.raises(ValueError, match="does not exist"):
        load_experiment(tmp_path / "none.toml")
    (tmp_path / "bin.toml").write_bytes(b"\xff\xfe name")
    with pytest.raises(ValueError, match="not UTF-8"):
        load_experiment(tmp_path / "bin.toml")
