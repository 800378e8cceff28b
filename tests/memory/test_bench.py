"""``lazyrl bench memory`` in quick mode: the dict contract and the in-run correctness check
(numbers themselves are not asserted: performance belongs in the benchmark, not in tests)."""

from __future__ import annotations

import json

from lazyrl.bench.memory import QUICK_SIZES, run


def test_quick_run_returns_rows_for_each_size_and_matches_brute_force():
    result = run(quick=True)
    assert result["name"] == "memory"
    rows = result["rows"]
    assert [r["n"] for r in rows] == list(QUICK_SIZES)
    for r in rows:
        for key in ("single_us", "single_brute_us", "batch_us_per_query",
                    "batch_brute_us_per_query", "greedy_us", "sarsa_step_us", "insert_us"):
            assert r[key] > 0
        assert r["max_abs_diff_vs_brute"] < 1e-9  # the memory's answers equal brute force
    assert any("target sarsa_step" in n for n in result["notes"])
    json.dumps(result)  # JSON-serialisable for the dispatcher
