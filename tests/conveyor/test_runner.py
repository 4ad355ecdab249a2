"""The conveyor runner in one process, on a small table: delivered, no collision, placed."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from fadm_control.conveyor import Conveyor, main
from fadm_core.conveyor_setup import ConveyorSetup

KEYS = (
    "delivered",
    "per_hour",
    "objects_max_simultaneous",
    "collisions",
    "deadlocks",
    "min_gap_m",
    "placement_error_mm_p99",
    "placement_error_deg_p99",
    "controller_ms_p99",
)


@pytest.mark.parametrize("dead", [0.0, 0.05])
def test_a_few_objects_are_delivered_without_collision(dead: float) -> None:
    setup = ConveyorSetup(
        rows=16,
        cols=16,
        in_feeds=2,
        out_feeds=3,
        rate_per_hour=3000,
        seconds=15,
        warmup=0,
        dead_fraction=dead,
    )
    conveyor = Conveyor(setup)
    result = conveyor.run()
    summary = result.summary()
    assert summary["delivered"] >= 3
    assert summary["collisions"] == 0 and summary["shared_cell_steps"] == 0
    assert summary["controller_conflicts"] == 0 and summary["deadlocks"] == 0
    assert summary["unsupported_steps"] == 0
    assert summary["min_gap_m"] is None or summary["min_gap_m"] > setup.pitch / 2
    closer = summary["min_gap_m"] is not None and summary["min_gap_m"] < setup.pitch
    assert (summary["steps_closer_than_pitch"] > 0) == closer
    assert summary["placement_error_mm_p99"] <= 2.0 and summary["placement_error_deg_p99"] <= 0.5
    # Every parcel that came is accounted for: delivered, refused, on the table or still queued.
    accounted = (
        summary["delivered"] + summary["refused"] + len(conveyor.parcels) + summary["waiting_at_in_feeds"]
    )
    assert summary["arrived"] == accounted
    # Each in-feed's parcels (no warm-up here): those delivered and those still on the table.
    assert sum(result.in_feed_placed) == summary["delivered"] + len(conveyor.parcels)
    assert len(summary["per_hour_by_in_feed"]) == len(summary["in_feed_passing_share"]) == 2
    assert all(0.0 <= share < 1.0 for share in summary["in_feed_passing_share"])
    if dead:
        assert summary["dead_cells"] == round(dead * 256)


def test_the_command_line_writes_the_figures_and_pictures(tmp_path: Path) -> None:
    out = tmp_path / "run.json"
    argv = ["--table", "12x16", "--in-feeds", "1", "--out-feeds", "2", "--rate", "2000", "--seconds", "3"]
    assert (
        main([*argv, "--json", str(out), "--png", str(tmp_path / "t.png"), "--gif", str(tmp_path / "t.gif")])
        == 0
    )
    figures = json.loads(out.read_text())
    assert all(key in figures for key in KEYS)
    assert figures["in_feed_passing_share"] == [0.0]  # one in-feed: no parcel passes through it
    assert (tmp_path / "t.png").stat().st_size > 0 and (tmp_path / "t.gif").stat().st_size > 0


def test_the_physics_shared_among_processes_gives_the_same_run(tmp_path: Path) -> None:
    argv = ["--table", "16x16", "--in-feeds", "2", "--out-feeds", "3", "--rate", "4000", "--seconds", "8"]
    timings = {"controller_ms_p99", "traffic_ms_p99", "physics_ms_mean", "real_time_factor"}
    runs = []
    for processes in ("1", "3"):
        out = tmp_path / f"{processes}.json"
        assert main([*argv, "--physics-processes", processes, "--json", str(out)]) == 0
        runs.append({k: v for k, v in json.loads(out.read_text()).items() if k not in timings})
    assert runs[0]["objects_max_simultaneous"] >= 3  # several parcels, in both shards
    assert runs[0] == runs[1]


def test_no_physics_processes_are_refused(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as ended:
        main(["--physics-processes", "0"])
    assert ended.value.code == 2
    assert "at least 1" in capsys.readouterr().err
