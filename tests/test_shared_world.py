"""Several robots in one PyBullet world (rlnav/sim/shared.py): each a body the others' lidar sees and
their contact test touches; the scenario's ``robots`` section; ``rlnav sim --robots`` and ``rlnav up
--world`` on the command line. The slow test runs four robots in the warehouse for a minute through
real processes, watched from the bus by the fleet bench's code."""

from __future__ import annotations

import argparse
import math
import subprocess
import time

import numpy as np
import pytest

from conftest import REPO, RLNAV, free_port, wait_for, wait_port
from rlnav import fleet, up
from rlnav import messages as m
from rlnav.bus import Bus
from rlnav.protocol import RobotKeys
from rlnav.scenario import ScenarioError, load_scenario, parse_scenario
from rlnav.sim.shared import SharedWorld
from rlnav.sim.world import COLLISION, World

WAREHOUSE = "scenarios/warehouse.yaml"


def open_floor(*places, **extra):
    """A 10 x 10 m hall without walls, one robot at each ``(x, y, yaw)`` of ``places``."""
    return parse_scenario({"name": "hall", "world": {"bounds": [[-5, -5], [5, 5]]}, "global_planner": "straight",
                           "robots": [{"robot": {"start": list(p)}, "goals": [[4.0, 4.0]]} for p in places],
                           **extra})


def ahead(w: World) -> int:
    return int(np.argmin(np.abs(w.beam_angles)))


def test_a_robots_lidar_sees_another_robots_body():
    shared = SharedWorld(open_floor((0, 0, 0), (1.5, 0, math.pi)), 2)
    a, b = shared.robots
    r = a.ranges()          # PyBullet's rayTestBatch
    assert r[ahead(a)] == pytest.approx(1.5 - b.profile.radius, abs=0.005)   # the near side of b's cylinder
    assert np.isinf(r[0])                                                    # nothing behind a
    assert b.ranges()[ahead(b)] == pytest.approx(1.5 - a.profile.radius, abs=0.005)
    # off the line between them, a beam that passes beside b's body sees nothing
    k = ahead(a) + 10                                                        # 10 degrees left: 0.26 m beside b
    assert np.isinf(r[k])
    assert a.clearance == pytest.approx(1.5 - 2 * a.profile.radius, abs=1e-3)
    # the same hall with robot0 alone: nothing ahead
    alone = World(open_floor((0, 0, 0)).for_robot(0))
    alone.reset(0)
    assert np.isinf(alone.ranges()[ahead(alone)])
    shared.close()


def test_two_robots_that_drive_into_each_other_both_collide_and_two_that_pass_do_not():
    shared = SharedWorld(open_floor((0, 0, 0), (1.0, 0, math.pi), (0, 1.0, 0), (1.0, 1.3, math.pi)), 4)
    a, b, c, d = shared.robots
    for _ in range(30):
        shared.step({i: (0.3, 0.0) for i in range(4)})
        if a.outcome or b.outcome:
            break
    assert a.outcome == COLLISION and b.outcome == COLLISION
    assert b.x - a.x < 2 * a.profile.radius                 # PyBullet's contact of the two cylinders
    assert b.x - a.x > 2 * a.profile.radius - 0.061         # found on the first step they overlap (0.06 m a step)
    # c and d, 0.3 m apart sideways, drive past each other: no contact
    assert c.outcome is None and d.outcome is None
    for _ in range(20):
        shared.step({2: (0.3, 0.0), 3: (0.3, 0.0)})
    assert c.outcome is None and d.outcome is None and c.x > d.x
    # a robot whose run has ended stands where it stopped, still a body: its start is now taken
    assert not shared.clear_at(1, a.x, a.y) and shared.clear_at(1, 1.0, -1.0)
    shared.close()


def test_one_robot_in_a_shared_world_drives_as_in_its_own():
    sc = load_scenario(WAREHOUSE)
    shared = SharedWorld(sc, 1)
    alone = World(sc)
    for w in (shared.robots[0], alone):
        w.reset(3)
    for k in range(150):
        v, om = 0.5, 0.6 * math.sin(k / 9)
        shared.step({0: (v, om)})
        alone.step(v, om)
        assert np.array_equal(shared.robots[0].ranges(), alone.ranges())
    assert (shared.robots[0].x, shared.robots[0].y, shared.robots[0].outcome) == (alone.x, alone.y, alone.outcome)


def test_the_robots_section_gives_each_robot_its_place():
    sc = load_scenario(WAREHOUSE)
    assert len(sc.robots) == 8
    # without a top-level robot and goals, one robot alone drives robot0's part (rlnav sim, rlnav eval)
    assert (sc.start, sc.goals) == (sc.robots[0].start, sc.robots[0].goals)
    r3 = sc.for_robot(3)
    assert (r3.start, r3.goals, r3.walls) == (sc.robots[3].start, sc.robots[3].goals, sc.walls)
    # both given: the top level is the one-robot view
    both = parse_scenario({"name": "b", "world": {"bounds": [[0, 0], [4, 4]]}, "robot": {"start": [1, 1, 0]},
                           "goals": [[3, 3]], "robots": [{"robot": {"start": [2, 2, 0]}, "goals": [[1, 3]]}]})
    assert both.start == [1.0, 1.0, 0.0] and both.robots[0].start == [2.0, 2.0, 0.0]
    assert load_scenario("scn1b").robots == []


@pytest.mark.parametrize("robots, error", [
    ([{"goals": [[1, 1]]}], "field 'robots[0].robot': missing"),
    ([{"robot": {"start": [0, 0, 0]}}], "field 'robots[0].goals': missing"),
    ([{"robot": {"start": [0, 0, 0]}, "goals": [[1, 1]]}, {"robot": {"start": [0, 0]}, "goals": [[1, 1]]}],
     "field 'robots[1].robot.start'"),
    ([], "field 'robots'"),
])
def test_a_bad_robots_section_names_the_field(robots, error):
    with pytest.raises(ScenarioError, match=error.replace("[", r"\[").replace("]", r"\]")):
        parse_scenario({"name": "x", "world": {"bounds": [[0, 0], [4, 4]]}, "robots": robots})


def test_a_world_without_places_or_with_boxes_is_refused():
    with pytest.raises(ScenarioError, match="no 'robots' section"):
        load_scenario("scn1b").check_places(2)
    with pytest.raises(ScenarioError, match="places for 8 robots"):
        load_scenario(WAREHOUSE).check_places(9)
    boxes = open_floor((0, 0, 0), (1, 1, 0), obstacles=[{"size": [1, 1, 1], "position": [2, 2]}])
    with pytest.raises(ScenarioError, match="takes no 'obstacles'"):
        SharedWorld(boxes, 2)


def _up_args(*argv: str) -> argparse.Namespace:
    p = argparse.ArgumentParser()
    up.add_arguments(p)
    return p.parse_args(list(argv))


def test_up_with_a_world_starts_one_sim_for_every_robot_and_a_planner_each():
    kids = up.robot_children(_up_args("--robots", "3", "--world", WAREHOUSE), [], None, 3)
    assert kids[0] == ("sim", ["sim", "--scenario", WAREHOUSE, "--robots", "robot0,robot1,robot2"])
    assert [name for name, _ in kids] == ["sim", "planner", "planner-robot1", "planner-robot2"]
    kids = dict(up.robot_children(_up_args("--robots", "2", "--world", WAREHOUSE, "--lockstep-robot"), [], None, 2))
    assert kids["sim"][-1] == "--lockstep" and kids["planner-robot1"][-1] == "--lockstep"


def test_in_lockstep_the_world_steps_once_every_robot_has_answered_its_latest_state(router, procs):
    robots = ["robot0", "robot1"]
    keys = {r: RobotKeys(r) for r in robots}
    with Bus(connect=[router]) as bus:
        odoms = {r: bus.inbox(keys[r].odom, maxsize=64, keep_latest=False) for r in robots}
        status = bus.inbox(keys["robot0"].sim_status, maxsize=4)
        procs.start("sim", "--scenario", WAREHOUSE, "--robots", ",".join(robots), "--lockstep", "--connect", router)

        def next_odom(robot, after: float = -1.0, timeout: float = 60.0):
            """The robot's next state newer than ``after``: published, or asked for as a late joiner does
            (the first one can go out before the router has told the sim of this subscriber)."""
            deadline = time.monotonic() + timeout
            while time.monotonic() < deadline:
                item = odoms[robot].get(timeout=1.0) or next(iter(bus.get_latest(keys[robot].odom)), None)
                if item is not None and (o := m.decode_odom(item[1])).stamp > after:
                    return o
            raise AssertionError(f"no state of {robot} newer than {after} in {timeout} s")

        first = {r: next_odom(r) for r in robots}

        def answer(robot, odom, v=0.5):
            bus.put(keys[robot].cmd_vel, m.encode_twist(m.Twist(v, 0.0, stamp=odom.stamp)), reliable=True)

        answer("robot0", first["robot0"])
        answer("robot0", first["robot0"], v=-0.2)        # a second answer to the same state: ignored
        time.sleep(1.0)
        for r in robots:                                                    # robot1 has not answered
            assert all(m.decode_odom(p).stamp == first[r].stamp for _, p in odoms[r].drain())
        answer("robot1", first["robot1"])
        after = {r: next_odom(r, first[r].stamp, timeout=30) for r in robots}     # a starved sim is slow
        for r in robots:
            assert after[r].stamp == pytest.approx(first[r].stamp + 0.1) and after[r].run == first[r].run
        assert after["robot0"].x > first["robot0"].x                    # the first answer drove it
        assert after["robot1"].x < first["robot1"].x                    # robot1 faces west
        seen = []       # robot0's ignored_cmds, status by status

        def ignored() -> list:
            seen.extend(m.unpack(p).get("ignored_cmds") for _, p in status.drain())
            return seen
        assert wait_for(lambda: 1 in ignored(), timeout=15), seen


@pytest.mark.parametrize("argv, error", [
    (["up", "--robots", "9", "--world", WAREHOUSE], "places for 8 robots"),
    (["up", "--robots", "2", "--world", "scn1b"], "no 'robots' section"),
    (["sim", "--scenario", "scn1b", "--robots", "robot0,robot1"], "no 'robots' section"),
    (["sim", "--scenario", f"{WAREHOUSE},scn1b", "--robots", "robot0,robot1"], "one scenario, not a list"),
])
def test_a_shared_world_that_cannot_run_is_one_line_and_exit_2(argv, error, tmp_path):
    cmd = [*RLNAV, *argv, "--data", str(tmp_path)] if argv[0] == "up" else [*RLNAV, *argv]
    r = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=60)
    lines = [ln for ln in r.stderr.splitlines() if ln and not ln.startswith("pybullet build time")]
    assert r.returncode == 2 and len(lines) == 1 and error in lines[0], r.stderr


@pytest.mark.slow
def test_two_robots_driven_in_lockstep_in_one_world_drive_the_same_twice(procs):
    """Lockstep's point: the runs do not depend on the load or the order in which the answers come."""
    robots = ["robot0", "robot1"]

    def drive() -> dict:
        port = free_port()
        ep = f"tcp/127.0.0.1:{port}"
        procs.start("router", "--listen", ep)
        wait_port(port)
        with Bus(connect=[ep]) as bus:
            episodes = {r: bus.inbox(RobotKeys(r).episode, maxsize=64, keep_latest=False) for r in robots}
            procs.start("sim", "--scenario", WAREHOUSE, "--robots", ",".join(robots), "--lockstep", "--runs", "1",
                        "--connect", ep)
            for r in robots:
                procs.start("planner", "--planner", "dqn", "--robot", r, "--profile", "burger_sim",
                            "--model", str(up.SHIPPED_MODEL), "--lockstep", "--connect", ep)
            records: dict = {}

            def take():
                for r in robots:
                    for _, payload in episodes[r].drain():
                        e = m.decode_episode(payload)
                        if e.event == "outcome":
                            records[r] = e.extra["record"]
                return len(records) == len(robots)
            assert wait_for(take, timeout=240, step=0.5), records.keys()
        procs.stop_all()
        return records

    first, second = drive(), drive()
    for r in robots:
        assert first[r]["trajectory"] == second[r]["trajectory"], r
        assert first[r]["outcome"] == second[r]["outcome"]
        assert len(first[r]["trajectory"]) > 50


@pytest.mark.slow
def test_four_robots_in_the_warehouse_for_a_minute_all_drive_at_rate(tmp_path):
    """Every robot gets nearer a goal (or reaches one) at the control rate, with nothing dropped. Stale
    stops are printed, not held to zero: in one world they come (1 to 6 a robot a minute here, at load
    average 6; docs/reliability.md), untraced, where the eight robots of worlds of their own have none
    (tests/test_fleet.py holds those to zero)."""
    r = fleet.measure(4, seconds=60.0, warmup=5.0, start_timeout=240.0, data=str(tmp_path), world=WAREHOUSE)
    fleet.print_fleet(r)
    assert r["dashboard_online"] == up.robot_names(4)
    assert r["bench_overflow"] == 0
    sims = sorted(p.name for p in (tmp_path / "logs").glob("sim*.log"))
    assert sims == ["sim.log"] and "robots=robot0,robot1,robot2,robot3 in one world" in (tmp_path / "logs/sim.log").read_text()
    for name, row in r["per_robot"].items():
        assert row["progress_m"] >= 1.0 or row["outcomes"].get("reached"), (name, row)
        print(name, "stale stops at", row["stale_at_s"], "s")
        assert row["cmd_hz"] >= fleet.MIN_RATE_HZ, (name, row)
        # the sim's rate is in its stamps: those that reached this process and the gaps between them (a
        # loaded machine loses some best-effort samples on the way to this test's own subscriber)
        assert row["scan_hz"] + row["scan_gaps"] / 60.0 >= fleet.MIN_RATE_HZ, (name, row)
        assert row["scan_gaps"] <= 0.1 * 60.0 * row["scan_hz"], (name, row)
        assert row["dropped"] == 0, (name, row)
