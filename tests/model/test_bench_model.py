"""The model benchmark runs and reports what it promises (no timing assertions)."""

from __future__ import annotations

import math

from lazyrl.bench._common import format_table
from lazyrl.bench.model import run


def test_quick_run_reports_fit_and_prediction_rows():
    result = run(quick=True)
    assert result["name"] == "model"
    rows = result["rows"]
    fits = [r for r in rows if r["operation"].startswith("partial_fit")]
    preds = [r for r in rows if r["operation"] == "mean_next"]
    assert {(r["structure"], r["impl"]) for r in fits} == {
        ("cart-pole", "lazyrl DPN"), ("cart-pole", "lazyrl, numpy path"),
        ("cart-pole", "numpy normal equations"), ("cart-centering", "lazyrl DPN"),
        ("cart-centering", "lazyrl, numpy path")}
    # lazyrl bench summary reads the cart-pole rows by impl: they come last
    assert [r["structure"] for r in fits][-3:] == ["cart-pole"] * 3
    cart_pole = [r for r in preds if r["structure"] == "cart-pole"]
    assert sorted({r["batch"] for r in cart_pole}) == [1, 10, 100, 10_000]
    assert {r["impl"] for r in cart_pole} == {"lazyrl DPN", "numpy baseline"}
    assert any(r["structure"] == "cart-centering" and r["batch"] == 10 for r in preds)
    for r in rows:
        assert r["per_s"] > 0 and math.isfinite(r["per_s"])
    # the hand-written numpy baseline computes the same predictions
    assert all(r["max_abs_diff"] < 1e-10 for r in cart_pole)
    assert any("target ≤ 50 µs" in n for n in result["notes"])
    assert any("predictions/s" in n for n in result["notes"])
    assert max(len(line) for line in format_table(rows).splitlines()) <= 100
    assert max(len(n) for n in result["notes"]) <= 94  # "note: " + note fits 100 columns
