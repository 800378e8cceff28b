"""Progress: one line per finished cell off a terminal, and a time left weighted by cost."""

from __future__ import annotations

import pytest

from lazyrl.experiments.progress import CostModel, Progress, clock, prior_cost
from lazyrl.experiments.runner import prepare
from lazyrl.experiments.tasks import CellTask, TaskResult


@pytest.fixture(scope="module")
def fig3_tasks():
    return [t for t in prepare("fig3-prioritized-sweeping", seeds=2, trials=3).tasks]


def _cells(tasks, label):
    return [t for t in tasks if isinstance(t, CellTask) and t.label == label]


def test_model_based_cells_are_expected_to_cost_more_than_kr_q(fig3_tasks):
    kr, ps, ps100 = (_cells(fig3_tasks, x)[0] for x in ("kr-q", "ps", "ps-100"))
    assert prior_cost(ps) >= 10 * prior_cost(kr)
    assert prior_cost(ps100) >= 10 * prior_cost(ps)  # 100 backups per step, not 10


def test_time_left_weights_the_remaining_cells_by_cost_not_count(fig3_tasks):
    cost = CostModel(fig3_tasks, workers=1)
    assert cost.seconds_left() is None  # nothing measured yet
    cheap = _cells(fig3_tasks, "kr-q")
    for t in cheap:
        cost.finished(TaskResult(t, wall_s=1.0))
    by_count = len(cost.remaining) * 1.0  # 1 s per cell so far
    left = cost.seconds_left()
    assert left is not None and left > 5 * by_count
    # a pair with a finished cell costs what that cell cost
    ps = _cells(fig3_tasks, "ps")
    pair = CostModel([*cheap, *ps], workers=1)
    for t in cheap:
        pair.finished(TaskResult(t, wall_s=1.0))
    pair.finished(TaskResult(ps[0], wall_s=30.0))
    assert pair.seconds_left() == pytest.approx(30.0 * (len(ps) - 1))
    # two workers: half the time
    two = CostModel(fig3_tasks, workers=2)
    for t in cheap:
        two.finished(TaskResult(t, wall_s=1.0))
    assert two.seconds_left() == pytest.approx(left / 2)


def test_lines_name_the_cell_the_elapsed_time_and_the_time_left(fig3_tasks, capsys):
    shown = Progress(fig3_tasks, 2, "fig3", "lines")
    t = _cells(fig3_tasks, "kr-q")[1]
    shown.finished(TaskResult(t, wall_s=2.5))
    shown.finished(TaskResult(_cells(fig3_tasks, "ps")[0], error="boom"))
    lines = capsys.readouterr().err.splitlines()
    n = len(fig3_tasks)
    assert lines[0].startswith(f"[fig3] 1/{n} CartCentering-v0 kr-q seed {t.seed}: 2.5 s; "
                               "elapsed 0:00, about ")
    assert lines[0].endswith(" left")
    assert "ps seed 0: failed (boom)" in lines[1]
    off = Progress(fig3_tasks, 2, "fig3", "off")
    off.finished(TaskResult(t, wall_s=1.0))
    assert capsys.readouterr().err == ""
    assert clock(59.6) == "1:00" and clock(3725) == "1:02:05"
