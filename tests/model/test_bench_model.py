"""The model benchmark runs and reports what it promises (no timing assertions)."""

from __future__ import annotations

import math

from lazyrl.bench.model import run


def test_quick_run_reports_fit_and_prediction_rows():
    result = run(quick=True)
    assert result["name"] == "model"
    rows = result["rows"]
    fits = [r for r in rows if r["operation"].startswith("partial_fit")]
    preds = [r for r in rows if r["operation"] == "mean_next"]
    assert {r["impl"] for r in fits} == {"lazyrl DPN", "numpy normal equations"}
    assert sorted({r["batch"] for r in preds}) == [1, 100, 10_000]
    assert {r["impl"] for r in preds} == {"lazyrl DPN", "numpy baseline"}
    for r in rows:
        assert r["per_s"] > 0 and math.isfinite(r["per_s"])
    # the hand-written numpy baseline computes the same predictions
    assert all(r["max_abs_diff"] < 1e-10 for r in preds)
    assert any("target" in n for n in result["notes"])
