"""experiments/runs_report.py: seed repeats are grouped into arms with their mean and spread."""

from __future__ import annotations

import json

from tests.conftest import REPO, load_script

report = load_script(REPO / "experiments" / "runs_report.py")


def _run(root, name: str, yaw: float, pitch_median: float | None = None) -> str:
    d = root / name
    d.mkdir()
    peer = {} if pitch_median is None else {"peer": {"pitch_median": pitch_median}}
    rows = [{"epoch": 1, "val": {"maev": 30.0}, "aflw-yaw": {"yaw": 99.0}},
            {"epoch": 2, "val": {"maev": 20.0}, "aflw-yaw": {"yaw": yaw, **peer}}]
    (d / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    return str(d)


def test_arm_name_strips_only_a_seed_suffix():
    assert report.arm_name("/w/runs/ab_v9ab_s2") == "ab_v9ab"
    assert report.arm_name("/w/runs/ab_v9ab") == "ab_v9ab"
    assert report.arm_name("ab_v8ab_session13") == "ab_v8ab_session13"


def test_arms_table_means_the_last_epochs_of_each_arm(tmp_path):
    runs = [_run(tmp_path, "ab_a", 10.0, 1.0), _run(tmp_path, "ab_a_s1", 12.0, 3.0),
            _run(tmp_path, "ab_b", 8.0)]
    rows = report.arms_table(runs)
    a = next(r for r in rows if r.startswith("| ab_a |"))
    b = next(r for r in rows if r.startswith("| ab_b |"))
    # Real yaw: mean 11 (10 to 12); pitch median 2 (1 to 3); MAEV of the last epoch.
    assert a == ("| ab_a | 2 | 11.00 (10.00 to 12.00) | 2.00 (1.00 to 3.00) | - | - | - | - "
                 "| 20.00 (20.00 to 20.00) |")
    assert b == "| ab_b | 1 | 8.00 | - | - | - | - | - | 20.00 |"
