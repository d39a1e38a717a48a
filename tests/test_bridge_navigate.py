"""The bridges' own global path for an action's goal (navfn on an OccupancyGrid, or the straight
line) and the goal's end with its reason (no plan, timeout, collision), on rosbags' real message types."""

from __future__ import annotations

import math

import numpy as np
import pytest
from rosbags.typesys import Stores, get_typestore

from rlnav.global_planner import NoPathError
from rlnav.messages import Odom, Scan
from services.bridges import core
from services.bridges.navigate import GoalPlanner

T = get_typestore(Stores.ROS2_JAZZY).types


def header(frame):
    return T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=1, nanosec=0), frame_id=frame)


def grid(walls, bounds=((-1.0, -1.5), (3.0, 1.5)), res=0.05, yaw=0.0, frame="map"):
    (x0, y0), (x1, y1) = bounds
    w, h = round((x1 - x0) / res), round((y1 - y0) / res)
    cx, cy = np.meshgrid(x0 + (np.arange(w) + 0.5) * res, y0 + (np.arange(h) + 0.5) * res)
    data = np.zeros((h, w), dtype=np.int8)
    for (a, b), (c, d) in walls:
        data[(cx >= a) & (cx <= c) & (cy >= b) & (cy <= d)] = 100
    data[0, 0] = -1                                           # unknown: free
    P = T["geometry_msgs/msg/Pose"]
    origin = P(position=T["geometry_msgs/msg/Point"](x=x0, y=y0, z=0.0),
               orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2)))
    info = T["nav_msgs/msg/MapMetaData"](map_load_time=T["builtin_interfaces/msg/Time"](sec=0, nanosec=0),
                                         resolution=res, width=w, height=h, origin=origin)
    return T["nav_msgs/msg/OccupancyGrid"](header=header(frame), info=info, data=data.ravel())


def planner(map_to_odom=(0.0, 0.0, 0.0)):
    c = core.BridgeCore(core.BridgeConfig())
    c.mapper.map_to_odom = core.Transform2D(*map_to_odom)
    c.odom = Odom(stamp=1.0, x=0.0, y=0.0, yaw=0.0, v=0.0, w=0.0)
    return GoalPlanner(c)


def test_navfn_on_the_map_keeps_off_its_walls_and_refuses_what_it_cannot_reach():
    g = planner()
    frame, pts = g.plan("odom", 2.0, 0.0)                      # no map: the straight line
    assert frame == "odom" and np.allclose(pts[[0, -1]], [[0, 0], [2, 0]]) and np.allclose(pts[:, 1], 0)
    g.set_map(grid([((1.5, -1.0), (1.7, 1.5))]))               # a wall with a gap below it
    frame, pts = g.plan("map", 2.5, 0.0)
    assert frame == "map" and np.allclose(pts[-1], [2.5, 0.0])
    through = pts[(pts[:, 0] > 1.5 - 0.105) & (pts[:, 0] < 1.7 + 0.105)]
    assert len(through) and (through[:, 1] < -1.0 - 0.105).all()    # round the wall's end, clear of it
    g.set_map(grid([((1.5, -1.5), (1.7, 1.5))]))               # across the whole map
    with pytest.raises(NoPathError, match="no path"):
        g.plan("map", 2.5, 0.0)
    with pytest.raises(NoPathError, match="off the map"):
        g.plan("map", 0.5, 4.0)
    with pytest.raises(NoPathError, match="inside a wall"):
        g.plan("map", 1.6, 0.0)


def test_a_map_in_the_map_frame_plans_from_the_robot_moved_into_it():
    g = planner(map_to_odom=(1.0, 0.5, 0.0))                  # the robot at odom's origin is at (1, 0.5) in map
    g.set_map(grid([], bounds=((-2.0, -2.0), (4.0, 3.0))))
    frame, pts = g.plan("odom", 1.0, 0.0)
    assert frame == "map" and np.allclose(pts[[0, -1]], [[1.0, 0.5], [2.0, 0.5]])
    g.core.odom = None
    with pytest.raises(core.MappingError, match="no odometry"):
        g.plan("odom", 1.0, 0.0)
    with pytest.raises(core.MappingError, match="neither"):
        g.set_map(grid([], frame="camera"))


def test_rotated_map_cells_become_rotated_walls():
    g = planner()
    # turned a quarter about its origin (-1, -1.5): the map covers x -4..-1, y -1.5..2.5, and the
    # wall runs across it along x at y 1.0..1.2
    g.set_map(grid([((1.5, -1.5), (1.7, 1.5))], yaw=math.pi / 2))
    g.core.odom = Odom(stamp=1.0, x=-2.5, y=0.0, yaw=0.0, v=0.0, w=0.0)
    frame, pts = g.plan("map", -2.0, 0.5)
    assert np.allclose(pts[-1], [-2.0, 0.5])
    with pytest.raises(NoPathError, match="no path"):
        g.plan("map", -2.0, 2.0)


def test_goal_ends_with_its_reason():
    t = core.GoalTracker(timeout_s=5.0, grace_s=1.0)
    assert t.new_goal(0.0) == "active"
    assert t.planner("no_plan", 0.5, "stale reason") is None          # within the grace: before the goal
    assert t.planner("no_plan", 2.0, "no path to goal (1, 0)") == "failed"
    assert t.reason == "no_plan: no path to goal (1, 0)"
    t.new_goal(10.0)
    assert t.tick(14.0) is None and t.tick(15.5) == "failed" and t.reason.startswith("timeout")
    t.new_goal(20.0)
    assert t.planner("arrived", 21.5) == "reached" and t.reason is None
    t.new_goal(30.0)
    assert t.cancel() == "canceled" and t.planner("arrived", 40.0) is None
    c = core.BridgeCore(core.BridgeConfig())
    scan = Scan(stamp=0.0, angle_min=-math.pi, angle_increment=math.pi / 2, range_min=0.05, range_max=3.5,
                ranges=np.array([np.inf, 0.5, 0.08, np.inf], dtype=np.float32))
    assert c.contact(scan, 0.0) is None                               # no goal: nothing to end
    c.tracker.new_goal(0.0)
    assert c.contact(scan, 0.1) == "failed" and c.tracker.reason.startswith("collision: an obstacle 0.080 m")


def test_planner_local_is_checked():
    from rlnav.messages import pack
    ok = {"stamp": 1.0, "frame_id": "odom", "pose": [0, 0, 0], "cmd": [0.1, 0.0], "status": "driving",
          "plan": [[0, 0], [0.1, 0]], "obstacles": []}
    d = core.decode_local(pack(ok))
    assert d["plan"].shape == (2, 2) and d["obstacles"].shape == (0, 2)
    for bad in ({"plan": [[0, 0, 0]]}, {"pose": [0, 0]}, {"cmd": [float("nan"), 0]}, {"stamp": None}):
        with pytest.raises(core.MappingError):
            core.decode_local(pack({**ok, **bad}))
