"""Many robots on one bus: ``rlnav up --robots N`` and ``rlnav bench fleet`` (rlnav/up.py, rlnav/fleet.py).

The fast tests check the command line; the slow one runs eight real-time robots (sim and planner
processes each) on one router for a minute, watched from the bus by the bench's own code.
"""

from __future__ import annotations

import argparse
import subprocess

import pytest

from conftest import REPO, RLNAV
from rlnav import fleet, up


@pytest.mark.parametrize("argv", [["up", "--robots", "0"], ["up", "--robots", "x"], ["up", "--robots", "2.5"],
                                  ["bench", "fleet", "--robots", "1,-4"], ["bench", "fleet", "--robots", "1,,4"]])
def test_a_bad_robot_count_is_one_line_and_exit_2(argv, tmp_path):
    r = subprocess.run([*RLNAV, *argv, "--data", str(tmp_path)] if argv[0] == "up" else [*RLNAV, *argv],
                       cwd=REPO, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    # pybullet's C module prints its banner when imported (the bench registry imports the sim's bench)
    lines = [ln for ln in r.stderr.splitlines() if ln and not ln.startswith("pybullet build time")]
    assert len(lines) == 1 and "--robots must be an integer of 1 or more" in lines[0], r.stderr
    assert not any(tmp_path.iterdir())    # nothing started, nothing written


def _up_args(*argv: str) -> argparse.Namespace:
    p = argparse.ArgumentParser()
    up.add_arguments(p)
    return p.parse_args(list(argv))


def test_one_robot_is_started_as_before():
    conn = ["--connect", "tcp/127.0.0.1:7447"]
    args = _up_args()
    model = "models/dqn_default.rlnav"
    scenarios = args.scenarios
    assert up.robot_children(args, conn, model, up.robot_count(args.robots)) == [
        ("sim", ["sim", "--scenario", scenarios, "--robot", "robot0", *conn]),
        ("planner", ["planner", "--planner", "dqn", "--robot", "robot0", *conn, "--model", model])]


def test_each_robot_has_its_own_sim_and_planner_and_starts_at_another_scenario():
    args = _up_args("--robots", "3", "--scenarios", "a,b", "--planner", "dwa", "--lockstep-robot")
    kids = dict(up.robot_children(args, [], None, 3))
    assert list(kids) == ["sim", "planner", "sim-robot1", "planner-robot1", "sim-robot2", "planner-robot2"]
    assert kids["sim-robot1"] == ["sim", "--scenario", "b,a", "--robot", "robot1", "--lockstep"]
    assert kids["sim-robot2"][2] == "a,b"
    assert kids["planner-robot2"] == ["planner", "--planner", "dwa", "--robot", "robot2", "--lockstep"]
    assert fleet.fleet_sizes("1,4,8,16") == [1, 4, 8, 16]


@pytest.mark.slow
def test_eight_robots_for_a_minute_all_drive_and_none_stops_for_stale_data(tmp_path):
    r = fleet.measure(8, seconds=60.0, warmup=5.0, start_timeout=240.0, data=str(tmp_path))
    fleet.print_fleet(r)
    names = up.robot_names(8)
    assert r["dashboard_online"] == names          # the dashboard shows them all
    assert r["bench_overflow"] == 0
    for name, row in r["per_robot"].items():
        # toward its goal: a metre nearer one of its goals, or a goal reached
        assert row["progress_m"] >= 1.0 or row["outcomes"].get("reached"), (name, row)
        assert row["stale_stops"] == 0, (name, row)   # from planner/state: stale_stops, status "stale"
        assert row["cmd_hz"] >= fleet.MIN_RATE_HZ, (name, row)
        assert row["dropped"] == 0, (name, row)
