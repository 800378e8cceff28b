"""``lazyrl bench planning`` runs and reports every figure its docstring lists."""

from __future__ import annotations

from lazyrl.bench import planning


def test_quick_run_reports_the_planning_figures():
    result = planning.run(quick=True)
    rows = {r["agent"]: r for r in result["rows"]}
    assert set(rows) >= {"kr-q (no planning)", "dyna, 10 backups", "ps, 10 backups"}
    ps = rows["ps, 10 backups"]
    assert ps["instances"] >= 1000 and ps["real_steps"] > 0
    assert 0.0 < ps["priority_share"] < 1.0 and ps["priority_evals_per_s"] > 0
    assert ps["backups_per_s"] > 0 and rows["kr-q (no planning)"]["plan_ms_per_step"] == 0
    assert any("priorities" in n for n in result["notes"])
    # the time outside planning is reported too, and the floor note is built from it
    assert ps["act_ms_per_step"] > 0 and ps["model_ms_per_step"] > 0
    assert ps["act_ms_per_step"] + ps["model_ms_per_step"] + ps["plan_ms_per_step"] \
        <= ps["ms_per_real_step"]
    assert any(n.startswith("floor without planning") for n in result["notes"])
