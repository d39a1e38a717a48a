"""The bridges' shared mapping (services/bridges/core.py), on rosbags' ROS 2 message objects, and the
command's refusals; no processes except where the command itself is run."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest

from conftest import REPO
from rlnav.messages import Twist
from rlnav.profile import get_profile
from services.bridges import core
from services.bridges.ros2 import wire

T = wire.Codec("jazzy").types


def hdr(frame, t=12.5):
    return T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=int(t), nanosec=int(t % 1 * 1e9)),
                                    frame_id=frame)


def scan(ranges, frame="base_scan"):
    r = np.asarray(ranges, dtype=np.float32)
    return T[wire.SCAN](header=hdr(frame), angle_min=-math.pi, angle_max=math.pi, angle_increment=2 * math.pi / max(len(r), 1),
                        time_increment=0.0, scan_time=0.1, range_min=0.12, range_max=3.5, ranges=r,
                        intensities=np.zeros(0, dtype=np.float32))


def pose_stamped(x, y, frame, yaw=0.0):
    P, Q = T["geometry_msgs/msg/Point"], T["geometry_msgs/msg/Quaternion"]
    return T[wire.POSE](header=hdr(frame), pose=T["geometry_msgs/msg/Pose"](
        position=P(x=x, y=y, z=0.0), orientation=Q(x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2))))


def test_scan_rep117_and_nan_threshold():
    m = core.Mapper(core.BridgeConfig(max_nan_fraction=0.25))
    r = [1.0, math.inf, -math.inf, 0.0, math.nan, 3.6, 0.5, 2.0]
    s = m.scan(scan(r))
    assert s.stamp == pytest.approx(12.5)
    assert s.ranges[0] == 1.0 and math.isinf(s.ranges[1])
    assert s.ranges[2] == pytest.approx(0.12)            # -inf: too close
    assert math.isinf(s.ranges[3]) and math.isinf(s.ranges[4])  # under range_min, one NaN of 8: no return
    assert s.clean_ranges()[5] == pytest.approx(3.5)
    with pytest.raises(core.MappingError, match="NaN"):
        m.scan(scan([math.nan, math.nan, math.nan, 1.0]))
    with pytest.raises(core.MappingError):
        m.scan(scan([]))
    strict = core.Mapper(core.BridgeConfig(scan_frames=("base_scan",)))
    strict.scan(scan([1.0], frame="/base_scan"))            # tf1's leading slash is the same frame
    with pytest.raises(core.MappingError, match="frame"):
        strict.scan(scan([1.0], frame="camera"))


def test_frames_and_map_to_odom():
    m = core.Mapper(core.BridgeConfig())
    pts = np.array([[1.0, 2.0], [3.0, 4.0]])
    np.testing.assert_allclose(m.to_odom("odom", pts), pts)
    with pytest.raises(core.MappingError, match="none seen"):
        m.to_odom("map", pts)                               # no /tf yet
    with pytest.raises(core.MappingError, match="neither"):
        m.to_odom("base_link", pts)
    m.map_to_odom = core.Transform2D(1.0, 2.0, math.pi / 2)
    np.testing.assert_allclose(m.to_odom("/map", [[1.0, 2.0], [1.0, 3.0]]), [[0.0, 0.0], [1.0, 0.0]], atol=1e-12)
    t = core.Transform2D(0.3, -1.2, 0.7)
    np.testing.assert_allclose(t.inverse().apply(t.apply(pts)), pts, atol=1e-12)
    assert m.yaw_to_odom("map", math.pi / 2) == pytest.approx(0.0)


def test_core_plan_goal_status_and_commands():
    c = core.BridgeCore(core.BridgeConfig(profile=get_profile("turtlebot3_burger")))
    path = T[wire.PATH](header=hdr("odom"), poses=[pose_stamped(0.0, 0.0, "odom"), pose_stamped(2.0, 1.0, "odom")])
    assert c.set_plan(path, now=0.0) == "active"            # move_base style: the plan's end is the goal
    assert c.set_plan(path, now=1.0) is None                # the same plan again (replanning): same goal
    p, g = c.plan_goal_in_odom()
    assert (g.x, g.y) == (2.0, 1.0) and len(p.points) == 2
    assert c.set_goal(pose_stamped(5.0, 0.0, "odom", yaw=0.5), now=2.0) == "active"
    assert c.plan_goal_in_odom()[1].yaw == pytest.approx(0.5)
    assert c.tracker.planner("driving", 3.0) is None
    assert c.tracker.planner("arrived", 2.5) is None        # sent before the planner had this goal
    assert c.tracker.planner("arrived", 4.0) == "reached"
    c.set_goal(pose_stamped(6.0, 0.0, "odom"), now=5.0)
    assert c.tracker.planner("plugin_error", 6.0) == "failed"
    c.set_goal(pose_stamped(6.0, 0.0, "odom"), now=10.0)
    assert c.tracker.tick(10.0 + c.tracker.timeout_s + 1) == "failed"
    with pytest.raises(core.MappingError, match="empty"):
        c.set_plan(T[wire.PATH](header=hdr("odom"), poses=[]), now=11.0)
    # commands: clamped into the real Burger's limits; non-finite stops; silence trips the watchdog
    assert c.command(Twist(1.0, 5.0), now=20.0) == (0.22, 2.84)
    assert c.command(Twist(math.nan, 0.1), now=20.0) == (0.0, 0.0)
    assert not c.watchdog(20.2)
    assert c.watchdog(20.0 + core.CMD_TIMEOUT_S + 0.05)
    assert not c.watchdog(20.0 + core.CMD_TIMEOUT_S + core.STOP_REPEAT_S + 0.1)


def test_status_decoding():
    from rlnav.messages import pack
    assert core.decode_status(pack({"status": "arrived", "cmd": [0, 0]})) == "arrived"
    with pytest.raises(ValueError):
        core.decode_status(pack({"cmd": [0, 0]}))
    with pytest.raises(ValueError):
        core.decode_status(b"\xc1junk")


def test_ros1_command_without_rospy_says_why():
    """Where the system Python has no rospy, `rlnav bridge ros1` says so and exits 2 (no traceback)."""
    r = subprocess.run([sys.executable, "-m", "rlnav.cli", "bridge", "ros1"], cwd=REPO, capture_output=True,
                       text=True, timeout=60, env={"PATH": "/usr/bin:/bin", "RLNAV_ROS_PYTHON": "/nonexistent/python3"})
    assert r.returncode == 2, r.stderr
    assert "cannot import rospy" in r.stderr and "Traceback" not in r.stderr


def test_ros2_bridge_waits_for_a_router_that_comes_later(procs):
    from conftest import free_port, wait_port
    from rlnav import messages as msg
    from rlnav.bus import Bus
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    bridge = procs.start("bridge", "ros2", "--connect", ep)
    import time
    time.sleep(2.0)
    assert bridge.poll() is None, bridge.stdout.read()
    procs.start("router", "--listen", ep)
    wait_port(port)
    bus = Bus(connect=[ep])
    try:
        got = []
        bus.session.declare_subscriber("rlnav/robot0/bridge/status", lambda s: got.append(s.payload.to_bytes()))
        end = time.time() + 20
        while time.time() < end and not got:
            time.sleep(0.1)
        assert got and msg.unpack(got[-1])["bridge"] == "ros2"
    finally:
        bus.close()
