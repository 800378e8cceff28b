"""Fixtures shared by the test folders."""

from __future__ import annotations

import builtins
from typing import Any

import pytest


@pytest.fixture
def without_bench_extra(monkeypatch: pytest.MonkeyPatch) -> None:
    """Make ``import stable_baselines3`` fail, as where the bench extra is not installed."""
    real_import = builtins.__import__

    def no_sb3(name: str, *args: Any, **kw: Any) -> Any:
        if name.startswith("stable_baselines3"):
            raise ImportError("No module named 'stable_baselines3'")
        return real_import(name, *args, **kw)

    monkeypatch.setattr(builtins, "__import__", no_sb3)
