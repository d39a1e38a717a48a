"""TurtleBot3 models: the profiles and their choice (``--profile``, ``TURTLEBOT3_MODEL``), the laser's
mounting offset taken into the base's frame (from the profile, or ``/tf_static`` read by the ROS 1
bridge against a real roscore), and the Waffle's polygon footprint in the safety layer and the
bridge's contact check."""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from conftest import REPO, wait_for
from rlnav import messages as msg
from rlnav.control.core import CoreParams, safety_limit
from rlnav.messages import Scan
from rlnav.profile import PROFILES, get_profile, profile_name
from services.bridges import core
from services.bridges.ros2 import wire

T = wire.Codec("jazzy").types


def parse(module, argv):
    p = argparse.ArgumentParser()
    module.add_arguments(p)
    return p.parse_args(argv)


def test_profiles_are_robotis_figures():
    b, w, wp = (PROFILES[f"turtlebot3_{m}"] for m in ("burger", "waffle", "waffle_pi"))
    assert (b.max_v, b.max_w, b.radius, b.laser_offset, b.footprint) == (0.22, 2.84, 0.105, (-0.032, 0.0, 0.0), ())
    for p in (w, wp):
        assert (p.max_v, p.min_v, p.max_w, p.laser_offset) == (0.26, -0.26, 1.82, (-0.064, 0.0, 0.0))
        xs, ys = zip(*p.footprint)
        assert (max(xs) - min(xs), max(ys) - min(ys)) == pytest.approx((0.282, 0.310))   # 281 x 306 mm body
        assert p.radius == pytest.approx(max(math.hypot(x, y) for x, y in p.footprint))
    sim = PROFILES["burger_sim"]     # the paper's robot: a circle, laser at its centre, as the sim casts it
    assert (sim.laser_offset, sim.footprint) == ((0.0, 0.0, 0.0), ())
    assert "laser_offset" not in sim.to_dict() and "footprint" not in sim.to_dict()   # model files as before
    assert type(w).from_dict(json.loads(json.dumps(w.to_dict()))) == w


def test_profile_chosen_by_flag_then_turtlebot3_model(monkeypatch):
    from services.bridges import cli as bridge_cli
    from services.planner import service as planner
    monkeypatch.delenv("TURTLEBOT3_MODEL", raising=False)
    assert profile_name(parse(planner, ["--planner", "dwa"])) == "burger_sim"
    assert profile_name(parse(bridge_cli, ["ros1"])) == "turtlebot3_burger"
    for model in ("burger", "waffle", "waffle_pi"):
        monkeypatch.setenv("TURTLEBOT3_MODEL", model)
        assert profile_name(parse(planner, ["--planner", "dwa"])) == f"turtlebot3_{model}"
        assert profile_name(parse(bridge_cli, ["ros2"])) == f"turtlebot3_{model}"
        assert profile_name(parse(planner, ["--planner", "dwa", "--profile", "burger_sim"])) == "burger_sim"
    monkeypatch.setenv("TURTLEBOT3_MODEL", "wafle")
    assert profile_name(parse(bridge_cli, ["ros1", "--profile", "turtlebot3_waffle"])) == "turtlebot3_waffle"
    with pytest.raises(ValueError, match="TURTLEBOT3_MODEL='wafle'"):
        profile_name(parse(planner, ["--planner", "dwa"]))


@pytest.mark.parametrize("command", [["planner", "--planner", "dwa"], ["bridge", "ros2"]])
def test_unknown_turtlebot3_model_is_one_line_and_exit_2(command):
    p = subprocess.run([sys.executable, "-m", "rlnav.cli", *command], cwd=REPO, capture_output=True, text=True,
                       timeout=60, env={**os.environ, "TURTLEBOT3_MODEL": "wafle"})
    assert p.returncode == 2, p.stderr
    assert p.stderr.strip().count("\n") == 0 and "TURTLEBOT3_MODEL='wafle'" in p.stderr, p.stderr


def beams(n=360):
    return -math.pi + np.arange(n) * (2 * math.pi / n)


def laser_scan(ranges, frame="base_scan", rmin=0.12):
    return Scan(stamp=1.0, angle_min=-math.pi, angle_increment=2 * math.pi / len(ranges), range_min=rmin,
                range_max=3.5, ranges=np.asarray(ranges, dtype=np.float32), frame_id=frame)


def test_scan_in_base_moves_known_points():
    r = np.full(360, np.inf)
    r[180], r[270] = 1.0, 0.5                          # laser beams at 0 and +90 degrees
    s = core.scan_in_base(laser_scan(r), core.Transform2D(-0.064, 0.0, 0.0))
    assert s.frame_id == "base_footprint" and s.range_min == pytest.approx(0.056)
    assert s.ranges[180] == pytest.approx(0.936, abs=1e-6)             # 1 m ahead of the laser: 0.936 m ahead
    k = 180 + round(math.degrees(math.atan2(0.5, -0.064)))           # (-0.064, 0.5) from the base's centre
    assert s.ranges[k] == pytest.approx(math.hypot(0.064, 0.5), abs=1e-6)
    assert np.isfinite(s.ranges).sum() == 2
    flipped = core.scan_in_base(laser_scan(r), core.Transform2D(0.0, 0.0, math.pi))   # mounted backwards
    assert flipped.ranges[0] == pytest.approx(1.0)
    same = laser_scan(r)
    assert core.scan_in_base(same, core.Transform2D()) is same          # no offset: the scan itself, bit for bit


def test_scan_in_base_keeps_a_wall_whole():
    """A wall 0.3 m ahead of the base, seen by a laser 6.4 cm behind the centre: every beam of the base
    that meets the wall reads it (no gap where the returns spread apart)."""
    a = beams()
    lx, wall = -0.064, 0.3
    with np.errstate(divide="ignore"):
        r = np.where(np.cos(a) > 0.2, (wall - lx) / np.cos(a), np.inf)
    r = np.where(np.abs(np.tan(a) * (wall - lx)) < 1.0, r, np.inf)     # the wall is 2 m long
    s = core.scan_in_base(laser_scan(r), core.Transform2D(lx, 0.0, 0.0))
    on = np.abs(a) < math.radians(60)
    want = wall / np.cos(a[on])
    got = s.ranges[on].astype(float)
    assert np.isfinite(got).all()
    np.testing.assert_allclose(got, want, rtol=0.02)


def tf_msg(links):
    out = []
    for parent, child, x, z in links:
        hdr = T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=0, nanosec=0), frame_id=parent)
        tr = T["geometry_msgs/msg/Transform"](translation=T["geometry_msgs/msg/Vector3"](x=x, y=0.0, z=z),
                                              rotation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0))
        out.append(T["geometry_msgs/msg/TransformStamped"](header=hdr, child_frame_id=child, transform=tr))
    return T[wire.TF](transforms=out)


def test_laser_from_tf_static_else_the_profile():
    m = core.Mapper(core.BridgeConfig(profile=get_profile("turtlebot3_waffle")))
    t, source = m.laser("base_scan")
    assert (t.x, t.y, t.yaw, source) == (-0.064, 0.0, 0.0, "profile turtlebot3_waffle")
    m.tf_static(tf_msg([("base_footprint", "base_link", 0.0, 0.010)]))    # robot_state_publisher: two links
    m.tf_static(tf_msg([("base_link", "base_scan", -0.05, 0.121)]))
    t, source = m.laser("/base_scan")
    assert (t.x, t.y, source) == (pytest.approx(-0.05), 0.0, "/tf_static base_footprint -> base_scan")
    m.tf_static(tf_msg([("base_scan", "base_footprint", 0.0, 0.0)]))     # a loop: ends, no hang
    m.laser("base_scan")
    zero = core.Mapper(core.BridgeConfig(profile=get_profile("burger_sim")))
    assert zero.laser("base_scan")[0].is_identity()


def test_waffle_footprint_in_safety_layer_and_contact():
    w, p = get_profile("turtlebot3_waffle"), CoreParams()

    def one(x, y):
        a = math.atan2(y, x)
        r = np.full(360, np.inf)
        k = int(np.argmin(np.abs(beams() - a)))
        r[k] = math.hypot(x, y)
        s = laser_scan(r, frame="base_footprint", rmin=0.05)
        return s, beams()[k]

    s, a = one(0.077 + 0.03, 0.15)                 # 3 cm ahead of the front corner: inside the stop zone
    assert safety_limit(0.2, s, w, p) == (0.0, "safety_stop")
    assert safety_limit(0.2, s, get_profile("turtlebot3_burger"), p)[1] == "ok"   # a Burger passes it by
    s, _ = one(0.077 + 0.06, 0.0)                  # 6 cm ahead: slowed to what stops in time, not stopped
    v, zone = safety_limit(0.26, s, w, p)
    assert zone == "slowdown" and 0.0 < v < 0.26
    s, _ = one(0.077 + 0.03, 0.2)                  # beside the corridor
    assert safety_limit(0.2, s, w, p) == (0.2, "ok")
    s, _ = one(-0.205 - 0.03, 0.0)                 # 3 cm behind the back edge: reversing stops, forward goes
    assert safety_limit(-0.1, s, w, p) == (0.0, "safety_stop") and safety_limit(0.2, s, w, p) == (0.2, "ok")

    c = core.BridgeCore(core.BridgeConfig(profile=w))
    c.tracker.new_goal(0.0)
    assert c.contact(one(0.15, 0.0)[0], 1.0) is None            # within the 0.257 m radius, outside the body
    assert c.contact(one(0.06, 0.0)[0], 1.0) == "failed" and "footprint" in c.tracker.reason


# A robot's laser as robot_state_publisher and a driver give it: /tf_static latched, two links; a scan
# with one return 1 m straight ahead of the laser.
TF_ROBOT = textwrap.dedent("""
    import math, time, rospy
    from sensor_msgs.msg import LaserScan
    from geometry_msgs.msg import TransformStamped
    from tf2_msgs.msg import TFMessage
    rospy.init_node("tf_robot", disable_signals=True)
    tf_pub = rospy.Publisher("/tf_static", TFMessage, queue_size=1, latch=True)
    scan_pub = rospy.Publisher("/scan", LaserScan, queue_size=1)
    links = []
    for parent, child, x, z in (("base_footprint", "base_link", 0.0, 0.010), ("base_link", "base_scan", -0.064, 0.121)):
        t = TransformStamped(child_frame_id=child)
        t.header.frame_id, t.transform.translation.x, t.transform.translation.z = parent, x, z
        t.transform.rotation.w = 1.0
        links.append(t)
    tf_pub.publish(TFMessage(links))
    ranges = [float("inf")] * 360
    ranges[180] = 1.0
    end = time.time() + 30
    while time.time() < end and not rospy.is_shutdown():
        m = LaserScan(angle_min=-math.pi, angle_increment=2 * math.pi / 360, range_min=0.12, range_max=3.5, ranges=ranges)
        m.header.stamp, m.header.frame_id = rospy.Time.now(), "base_scan"
        scan_pub.publish(m)
        time.sleep(0.1)
""")


@pytest.mark.ros
@pytest.mark.skipif(shutil.which("roscore") is None, reason="roscore is not installed (Debian's ros-core)")
def test_ros1_bridge_reads_tf_static(procs, router, tmp_path):
    """`rlnav bridge ros1` with a profile whose laser sits at the centre (burger_sim): the 6.4 cm comes
    from /tf_static alone, and the scan on the bus is in base_footprint's frame."""
    from rlnav.bus import Bus
    from test_bridge_ros1 import RosCore, start_py
    from services.bridges import rosenv
    ros = RosCore(tmp_path)
    ros.start()
    try:
        procs.start("bridge", "ros1", "--connect", router, "--profile", "burger_sim", env=ros.env)
        start_py(procs, str(rosenv.ensure()), ["-c", TF_ROBOT], ros.env)
        bus = Bus(connect=[router])
        try:
            got = []
            bus.session.declare_subscriber("rlnav/robot0/scan", lambda s: got.append(msg.decode_scan(s.payload.to_bytes())))
            assert wait_for(lambda: any(s.frame_id == "base_footprint" for s in got), 30), [s.frame_id for s in got]
            s = [s for s in got if s.frame_id == "base_footprint"][-1]
            assert s.ranges[180] == pytest.approx(0.936, abs=1e-6) and np.isfinite(s.ranges).sum() == 1
        finally:
            bus.close()
    finally:
        ros.stop()


def test_ros2_bridge_reads_tf_static(procs, router):
    """The same through `rlnav bridge ros2` (rmw_zenoh's layout), the robot played with rosbags."""
    import time
    from rlnav.bus import Bus
    from test_bridge_ros2 import CODEC, RosSide, collect, scan_msg
    procs.start("bridge", "ros2", "--connect", router, "--layout", "rmw_zenoh", "--profile", "burger_sim")
    bus = Bus(connect=[router])
    try:
        ros = RosSide(bus, wire.Layout("rmw_zenoh", CODEC, zid="ffff"))
        got = collect(bus, "rlnav/robot0/scan")
        ranges = np.full(360, np.inf, dtype=np.float32)
        ranges[180] = 1.0

        def robot_publishes():
            ros.put("/tf_static", wire.TF, tf_msg([("base_footprint", "base_link", 0.0, 0.010),
                                                   ("base_link", "base_scan", -0.064, 0.121)]))
            ros.put("/scan", wire.SCAN, scan_msg(time.time(), ranges))
            return any(msg.decode_scan(g[0]).frame_id == "base_footprint" for g in got)
        assert wait_for(robot_publishes, 20, step=0.1)
        s = [msg.decode_scan(g[0]) for g in got][-1]
        assert s.ranges[180] == pytest.approx(0.936, abs=1e-6) and np.isfinite(s.ranges).sum() == 1
    finally:
        bus.close()


def test_sim_simulates_the_waffle_as_its_footprint():
    """The sim's Waffle is the prism over its polygon (0.077 m ahead of the base, 0.205 m behind), not
    its 0.257 m circle: contact and clearance as the body is, in front and behind."""
    from rlnav.scenario import load_scenario
    from rlnav.sim.world import LidarConfig, World
    w = World(load_scenario("scn2"), get_profile("turtlebot3_waffle"), LidarConfig())
    try:
        w.reset(0)
        face = w.setup.obstacles[0].start[0] - w.setup.obstacles[0].size[0] / 2   # the box's face toward -x
        for reach, yaw in ((0.077, 0.0), (0.205, math.pi)):
            for gap in (0.01, -0.01):
                w.x, w.y, w.yaw = face - reach - gap, w.setup.obstacles[0].start[1], yaw
                w._place()
                assert w._clearance() == pytest.approx(gap, abs=2e-3)    # PyBullet's hull margin: 1 mm
                assert w._touching() == (gap < 0)
                assert w._circle_clearance() < 0                          # the circle would have touched
    finally:
        w.close()
