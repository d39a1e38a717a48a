"""Many robots on one bus: ``rlnav up --robots N`` and ``rlnav bench fleet`` (rlnav/up.py, rlnav/fleet.py).

The fast tests check the command line and the robot-facing endpoint's access control (a real TLS
router); the slow one runs eight real-time robots (sim and planner processes each) on one router for a
minute, watched from the bus by the bench's own code.
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import time

import pytest

from conftest import REPO, RLNAV, free_port, wait_port
from rlnav import fleet, up
from rlnav.bus import Bus
from rlnav.protocol import RobotKeys
from test_reliability_security import DEPLOY, with_cert_dir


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
        ("planner", ["planner", "--planner", "dqn", "--robot", "robot0", "--profile", "burger_sim", *conn,
                     "--model", model])]


def test_each_robot_has_its_own_sim_and_planner_and_starts_at_another_scenario():
    args = _up_args("--robots", "3", "--scenarios", "a,b", "--planner", "dwa", "--lockstep-robot")
    kids = dict(up.robot_children(args, [], None, 3))
    assert list(kids) == ["sim", "planner", "sim-robot1", "planner-robot1", "sim-robot2", "planner-robot2"]
    assert kids["sim-robot1"] == ["sim", "--scenario", "b,a", "--robot", "robot1", "--lockstep"]
    assert kids["sim-robot2"][2] == "a,b"
    assert kids["planner-robot2"] == ["planner", "--planner", "dwa", "--robot", "robot2", "--profile", "burger_sim",
                                      "--lockstep"]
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


@pytest.mark.skipif(shutil.which("openssl") is None, reason="needs openssl")
def test_on_the_robots_endpoint_a_robots_planner_drives_that_robot_only(procs, tmp_path):
    """deploy/zenoh/router.json5 over a real TLS router: planner-robot<k> (its certificate's CN) may put
    on robot<k>'s cmd_vel only; a plain local router stays open."""
    subprocess.run(["sh", str(DEPLOY / "make-certs.sh"), str(tmp_path / "tls"), "127.0.0.1", "router",
                    "planner-robot0", "planner-robot1", "sim"], check=True, capture_output=True)
    (tmp_path / "router.json5").write_text(with_cert_dir((DEPLOY / "router.json5").read_text(), tmp_path / "tls"))
    client = with_cert_dir((DEPLOY / "client.json5").read_text(), tmp_path / "tls")
    for cn in ("planner-robot0", "planner-robot1", "sim"):
        (tmp_path / f"{cn}.json5").write_text(client.replace("/planner", f"/{cn}"))
    tls, plain = free_port(), free_port()
    procs.start("router", "--listen", f"tls/127.0.0.1:{tls}", env={"RLNAV_ZENOH_CONFIG": str(tmp_path / "router.json5")})
    procs.start("router", "--listen", f"tcp/127.0.0.1:{plain}")
    wait_port(tls)
    wait_port(plain)
    robots = up.robot_names(2)

    def delivered(ep, configs) -> dict[str, list[bytes]]:
        """What the sim receives on each robot's cmd_vel when every planner puts on every robot's."""
        with Bus(connect=[ep], config_file=configs.get("sim")) as sim, \
                Bus(connect=[ep], config_file=configs.get("planner-robot0")) as p0, \
                Bus(connect=[ep], config_file=configs.get("planner-robot1")) as p1:
            boxes = {r: sim.inbox(RobotKeys(r).cmd_vel, maxsize=64, keep_latest=False) for r in robots}
            time.sleep(0.5)
            for bus, sender in ((p0, b"p0"), (p1, b"p1")):
                for r in robots:    # reliable: every payload is counted, on a loaded machine too
                    bus.put(RobotKeys(r).cmd_vel, sender, reliable=True)
            time.sleep(1.0)
            return {r: sorted(p for _, p in boxes[r].drain()) for r in robots}

    configs = {cn: str(tmp_path / f"{cn}.json5") for cn in ("planner-robot0", "planner-robot1", "sim")}
    assert delivered(f"tls/127.0.0.1:{tls}", configs) == {"robot0": [b"p0"], "robot1": [b"p1"]}
    assert delivered(f"tcp/127.0.0.1:{plain}", {}) == {"robot0": [b"p0", b"p1"], "robot1": [b"p0", b"p1"]}
