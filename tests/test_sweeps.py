"""The experiment scripts of sweeps/ on the session's learned run (MuJoCo C): their
tables agree with the monitoring files they come from."""

import csv
import os

import pytest

from mjx_standup.monitor import PAPER_FAULTS
from mjx_standup.monitor.store import read_rows

ENDS = ("goal", "fallen", "collided", "far", "cap", "reset")


def _table(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def test_delta_schedules_table_reads_the_monitoring_rows(learned_run, tmp_path):
    from sweeps import delta_schedules

    out = tmp_path / "d"
    delta_schedules.main(
        ["--run", learned_run, "--out", str(out), "--schedules", "total", "0.2",
         "--seeds", "2", "--iterations", "2", "--episodes", "3"]
    )  # fmt: skip
    rows = {r["schedule"]: r for r in _table(out / "table.csv")}
    assert set(rows) == {"total", "0.2"}
    for schedule in ("total", "0.2"):
        last = []
        for seed in (0, 1):
            csv_path = out / "monitor" / f"action-top1__{schedule}__seed{seed}"
            last.append(read_rows(str(csv_path / "iterations.csv"))[-1])
        goal = sum(r["goal"] for r in last) / sum(r[k] for r in last for k in ENDS)
        assert float(rows[schedule]["goal_rate_last"]) == pytest.approx(goal)
        af = sum(r["total_af"] for r in last) / 2
        assert float(rows[schedule]["total_af_last"]) == pytest.approx(af)


def test_seeds_episodes_spreads_over_seeds(learned_run, tmp_path):
    from sweeps import seeds_episodes

    out = tmp_path / "e"
    seeds_episodes.main(
        ["--run", learned_run, "--out", str(out), "--episodes", "2", "4",
         "--seeds", "2", "--iterations", "1", "--fault", "none"]
    )  # fmt: skip
    rows = _table(out / "table.csv")
    assert [int(r["episodes"]) for r in rows] == [2, 4]
    for r in rows:
        assert int(r["seeds"]) == 2
        assert 0 <= float(r["goal_rate_mean"]) <= 1
        assert float(r["goal_rate_sd"]) >= 0


def test_paper_faults_runs_all_nine_cases(learned_run, tmp_path):
    from sweeps import paper_faults

    out = tmp_path / "p"
    paper_faults.main(
        ["--run", learned_run, "--out", str(out), "--seeds", "1", "--iterations", "1"]
    )
    dirs = [d for d in os.listdir(out / "monitor") if "__" in d]
    assert len(dirs) == len(PAPER_FAULTS) == 9
    summary = (out / "monitor" / "summary.md").read_text()
    assert summary.count("\n| ") >= 9
