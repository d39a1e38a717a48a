import math

import numpy as np
import pytest

from rlnav.scenario import Motion, MovingBox, parse_scenario
from rlnav import global_planner
from rlnav.sim.world import COLLISION, OUT_OF_BOUNDS, REACHED, TIMEOUT, LidarConfig, World


def scenario(obstacles=(), goals=((10.0, 0.0),), start=(0.0, 0.0, 0.0), walls=(), time_limit=60.0,
             planner="straight"):
    return parse_scenario({
        "name": "t", "world": {"bounds": [[-6, -6], [14, 6]], "walls": list(walls)},
        "robot": {"start": list(start)}, "goals": [list(g) for g in goals], "global_planner": planner,
        "obstacles": list(obstacles), "runs": 1, "time_limit": time_limit})


def test_straight_drive_moves_v_times_t():
    w = World(scenario())
    w.reset(0)
    for _ in range(50):
        w.step(0.5, 0.0)
    # acceleration limit 2.5 m/s^2: 0.5 m/s reached within the first 0.1 s period
    assert w.x == pytest.approx(0.5 * 5.0 - 0.5 * 0.1 / 2, abs=0.03)
    assert abs(w.y) < 1e-9 and w.t == pytest.approx(5.0)


def test_turning_in_place_and_arc():
    w = World(scenario())
    w.reset(0)
    for _ in range(10):
        w.step(0.0, 1.0)
    # the motors ramp w by max_acc_w * dt per period, then hold each period's rate for the period
    expected = sum(min(1.0, 3.2 * 0.1 * k) for k in range(1, 11)) * 0.1
    assert math.hypot(w.x, w.y) < 1e-9 and w.yaw == pytest.approx(expected, abs=1e-9)


def test_driving_into_a_box_is_a_collision():
    w = World(scenario(obstacles=[{"size": [1, 3, 1], "position": [3, 0]}]))
    w.reset(0)
    while w.outcome is None:
        w.step(1.0, 0.0)
    assert w.outcome == COLLISION and 2.3 < w.x < 2.5 + 0.105


def test_reach_timeout_and_bounds():
    w = World(scenario(goals=[(1.0, 0.0)]))
    w.reset(0)
    while w.outcome is None:
        w.step(0.5, 0.0)
    assert w.outcome == REACHED and abs(w.x - 1.0) <= 0.2
    w = World(scenario(time_limit=2.0))
    w.reset(0)
    while w.outcome is None:
        w.step(0.0, 0.0)
    assert w.outcome == TIMEOUT and w.t == pytest.approx(2.0)
    w = World(scenario(start=(0, 5.8, math.pi / 2)))
    w.reset(0)
    while w.outcome is None:
        w.step(1.0, 0.0)
    assert w.outcome == OUT_OF_BOUNDS


def test_non_finite_command_stops_and_limits_clamp():
    w = World(scenario())
    w.reset(0)
    for _ in range(20):
        w.step(50.0, 0.0)
    assert w.v == pytest.approx(w.profile.max_v)
    w.step(float("nan"), 1.0)
    assert w.v == pytest.approx(w.profile.max_v - w.profile.max_acc_v * 0.1) and w.w == 0.0


def test_lidar_range_to_box_within_1cm():
    w = World(scenario(obstacles=[{"size": [1, 3, 1], "position": [2.5, 0]}]), lidar=LidarConfig())
    w.reset(0)
    r = w.ranges()
    i0 = int(np.argmin(np.abs(w.beam_angles)))  # the beam straight ahead
    assert r[i0] == pytest.approx(2.0, abs=0.01)
    # a beam at angle a hits the face x=2 at 2/cos(a)
    for k in (5, 20):
        assert r[i0 + k] == pytest.approx(2.0 / math.cos(w.beam_angles[i0 + k]), abs=0.01)
    assert np.isinf(r[i0 + 180 - 1])  # behind: nothing within 3.5 m
    # rotating the robot rotates the scan
    w.yaw = math.pi / 2
    r2 = w.ranges()
    assert r2[i0 - 90] == pytest.approx(2.0, abs=0.01)


def test_moving_box_follows_its_law_first_included():
    m = Motion(axis="x", range=(-2.0, 8.0), speed=0.1, first="away")
    b = MovingBox(size=(1, 3, 1), start=(3.0, 0.0), motion=m, direction=+1)
    assert b.position(10.0)[0] == pytest.approx(4.0)
    assert b.position(50.0)[0] == pytest.approx(8.0)           # reaches the far end...
    assert b.position(60.0)[0] == pytest.approx(7.0)           # ...and turns back
    assert b.position(50.0 + 100.0)[0] == pytest.approx(-2.0)  # full sweep to the other end
    # scn4: starts beyond the end it heads for -> turns at once
    m4 = Motion(axis="x", range=(0.0, 8.0), speed=0.1, first="toward")
    b4 = MovingBox(size=(1, 3, 1), start=(-1.0, 0.0), motion=m4, direction=-1)
    assert b4.position(10.0)[0] == pytest.approx(0.0)
    assert b4.position(20.0)[0] == pytest.approx(1.0)
    # drawn from a scenario: 'away' / 'toward' relative to the robot
    sc = scenario(start=(-3.9, 0, 0), obstacles=[{"size": [1, 3, 1], "position": [2.0, 0.0],
                                                  "motion": {"axis": "x", "range": [-2, 8], "speed": 0.1,
                                                             "first": "toward"}}])
    box = sc.draw(0).obstacles[0]
    assert box.direction == -1 and box.position(10.0)[0] == pytest.approx(1.0)
    # and the world moves its PyBullet body with it: the lidar sees it
    w = World(sc)
    w.reset(0)
    i0 = int(np.argmin(np.abs(w.beam_angles)))
    w.x = -0.5  # 2.0 m in front of the box's face at t=0 (face at 1.5)
    d0 = w.ranges()[i0]
    w.t = 5.0
    w._place()
    assert d0 == pytest.approx(2.0, abs=0.01) and w.ranges()[i0] == pytest.approx(1.5, abs=0.01)


def test_global_planners_space_waypoints_and_avoid_walls():
    p = global_planner.straight([(0, 0), (4, 0)])
    assert np.allclose(np.linalg.norm(np.diff(p, axis=0), axis=1), 0.2)
    wall = [{"size": [0.4, 4.0, 1.0], "position": [2.0, 0.0], "yaw": 0.0}]
    sc = scenario(walls=wall, goals=[(4.0, 0.0)], planner="navfn")
    path = global_planner.plan("navfn", sc.bounds, sc.walls, [(0, 0), (4, 0)], inflation=0.105)
    assert np.allclose(path[0], (0, 0)) and np.allclose(path[-1], (4, 0))
    assert np.all(np.linalg.norm(np.diff(path, axis=0), axis=1) <= 0.2 + 1e-9)
    near = path[np.abs(path[:, 0] - 2.0) < 0.3]
    assert np.all(np.abs(near[:, 1]) > 2.0)  # went around the wall's end
    free = global_planner.plan("navfn", sc.bounds, [], [(0, 0), (3, 1)], inflation=0.105)
    assert np.allclose(free, global_planner.straight([(0, 0), (3, 1)]))


def test_one_world_loads_scenarios_in_turn_as_fresh_worlds_would():
    from rlnav.scenario import load_scenario

    def drive(w, seed):
        w.reset(seed)
        out = []
        for k in range(60):
            w.step(1.0, 0.3 * math.sin(k / 5))
            out.append((w.x, w.y, w.clearance, w.outcome, w.ranges().tobytes()))
        return out

    a, b = load_scenario("scn3"), load_scenario("train_stage2")
    fresh = [drive(World(sc), seed) for sc, seed in ((a, 0), (b, 1), (a, 2))]
    w = World(a)
    loaded = []
    for sc, seed in ((a, 0), (b, 1), (a, 2)):
        if w.scenario is not sc:
            w.load(sc)
        loaded.append(drive(w, seed))
    assert loaded == fresh


def test_a_runs_record_tracks_what_moves_and_places_what_stands_still():
    """Each period for a box that moves, one place for one that stands still: a long run among the
    hundreds of cells of a BARN world stays far below what a message may carry."""
    from rlnav import messages as msg
    from rlnav.sim.run import RunRecorder
    cells = [{"size": [0.15, 0.15, 1.0], "position": [4.0 + 0.3 * (k % 20), -4.5 + 0.45 * (k // 20)]}
             for k in range(300)]
    walker = {"size": [0.4, 0.4, 1.0], "position": [2.0, 0.0],
              "motion": {"axis": "y", "range": [-3, 3], "speed": 0.8, "first": "increasing"}}
    w = World(scenario(obstacles=[walker] + cells, goals=((-5.0, 0.0),), time_limit=120.0))
    w.reset(0)
    rec = RunRecorder(w)
    while w.outcome is None:
        w.step(0.0, 0.3)
        rec.sample()
    r = rec.record()
    assert r["outcome"] == TIMEOUT and len(r["trajectory"]) == 1201
    track = r["obstacles"][0]["track"]
    assert len(track) == 1201 and track[10][2] == pytest.approx(0.8, abs=1e-6)   # 1 s at 0.8 m/s
    assert all(o["track"] == [[0.0, *c["position"]]] for o, c in zip(r["obstacles"][1:], cells))
    assert len(msg.pack(r)) < msg.MAX_PAYLOAD_BYTES / 20
