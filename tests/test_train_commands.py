"""lazyrl train and lazyrl evaluate: one agent, a checkpoint, greedy episodes and a GIF."""

from __future__ import annotations

import pytest

from lazyrl.cli import main
from lazyrl.train_commands import agent_name, env_id, parse_settings


def test_train_then_evaluate_with_a_gif(tmp_path, capsys):
    ckpt, gif = tmp_path / "kr.ckpt", tmp_path / "cc.gif"
    assert main(["train", "CartCentering-v0", "--agent", "kr-q", "--trials", "3", "--seed",
                 "1", "--set", "k=5", "--save", str(ckpt)]) == 0
    out = capsys.readouterr().out
    assert "trial 3:" in out and f"saved to {ckpt}" in out
    from lazyrl.checkpoint import checkpoint_info

    info = checkpoint_info(ckpt)
    assert info["env"] == "lazyrl/CartCentering-v0" and info["config"] == {"k": 5}
    assert main(["evaluate", str(ckpt), "--episodes", "2", "--gif", str(gif)]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith("episode 1 (seed 1000): return ")
    assert "kr-q on lazyrl/CartCentering-v0: mean return" in lines[2]
    assert lines[3].startswith(f"wrote {gif}: ")
    from PIL import Image

    with Image.open(gif) as im:
        assert im.format == "GIF" and im.n_frames > 1 and im.size == (320, 80)
    # nothing is overwritten
    assert main(["train", "CartCentering-v0", "--agent", "kr-q", "--save", str(ckpt)]) == 2
    assert "exists" in capsys.readouterr().err
    assert main(["evaluate", str(ckpt), "--gif", str(gif)]) == 2
    assert "exists" in capsys.readouterr().err


def test_evaluate_refuses_a_damaged_file_and_the_wrong_env(tmp_path, capsys):
    ckpt = tmp_path / "kr.ckpt"
    assert main(["train", "CartCentering-v0", "--agent", "kr-q", "--trials", "1",
                 "--save", str(ckpt)]) == 0
    capsys.readouterr()
    assert main(["evaluate", str(ckpt), "--env", "CartPole-v0"]) == 2
    assert "shape" in capsys.readouterr().err
    bad = tmp_path / "bad.ckpt"
    bad.write_bytes(ckpt.read_bytes()[: ckpt.stat().st_size // 2])  # cut short
    assert main(["evaluate", str(bad)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("lazyrl: error:") and err.count("\n") == 1
    assert main(["evaluate", str(tmp_path / "none.ckpt")]) == 2


def test_settings_envs_and_presets_are_checked():
    assert parse_settings(["k=5", "alpha=0.25", "x=true", "name=abc", 'l=[1, 2]']) == {
        "k": 5, "alpha": 0.25, "x": True, "name": "abc", "l": [1, 2]}
    with pytest.raises(ValueError, match="key=value"):
        parse_settings(["k"])
    with pytest.raises(ValueError, match="twice"):
        parse_settings(["k=1", "k=2"])
    with pytest.raises(ValueError, match="finite"):
        parse_settings(["alpha=NaN"])
    assert env_id("CartPole-v0") == "lazyrl/CartPole-v0"  # lazyrl's, not Gymnasium's
    assert env_id("Pendulum-v1") == "Pendulum-v1"
    with pytest.raises(ValueError, match="unknown env 'Nope-v9'"):
        env_id("Nope-v9")
    assert agent_name("ps", "ps-10") == "ps-10" and agent_name("kr-q", None) == "kr-q"
    with pytest.raises(ValueError, match="not a preset of 'kr-q'"):
        agent_name("kr-q", "ps-10")
