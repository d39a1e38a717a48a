"""ROS 1 bridge against a real `roscore`: rospy processes on the robot's side (a probe, and a stand-in
robot driving the PyBullet world), `rlnav bridge ros1` and rlnav-side clients on Zenoh."""

from __future__ import annotations

import json
import math
import os
import shutil
import signal
import subprocess
import textwrap
import time

import numpy as np
import pytest

from conftest import REPO, Procs, free_port, wait_for, wait_port
from rlnav import messages as msg
from rlnav.bus import Bus

pytestmark = [pytest.mark.ros,
              pytest.mark.skipif(shutil.which("roscore") is None,
                                 reason="roscore is not installed (Debian's ros-core; CI installs it)")]


@pytest.fixture(scope="session")
def ros_python():
    """The Python where rospy, zenoh and pybullet import (made on first use, as the command does)."""
    from services.bridges import rosenv
    return str(rosenv.ensure())


class RosCore:
    def __init__(self, tmp):
        self.port = free_port()
        self.env = {"ROS_MASTER_URI": f"http://127.0.0.1:{self.port}", "ROS_HOME": str(tmp),
                    "ROS_IP": "127.0.0.1"}
        self.proc = None

    def start(self):
        self.proc = subprocess.Popen(["roscore", "-p", str(self.port)], env={**os.environ, **self.env},
                                     stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
        wait_port(self.port, timeout=30)
        time.sleep(0.5)  # rosout and /run_id come just after the port opens

    def stop(self):
        if self.proc and self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGINT)
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait()


@pytest.fixture
def roscore(tmp_path):
    core = RosCore(tmp_path)
    core.start()
    try:
        yield core
    finally:
        core.stop()


def start_py(procs: Procs, python: str, args: list[str], env: dict) -> subprocess.Popen:
    p = subprocess.Popen([python, *args], cwd=REPO, env={**os.environ, "PYTHONUNBUFFERED": "1", **env},
                         start_new_session=True, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    procs.procs.append(p)
    return p


def collect(bus: Bus, key: str) -> list:
    got = []
    bus.session.declare_subscriber(key, lambda s: got.append(s.payload.to_bytes()))
    return got


# The robot's side of the mapping test, under rospy: good messages, then bad ones; records what
# comes back on /cmd_vel and on the goal-status topic, and prints it as JSON.
PROBE = textwrap.dedent("""
    import json, math, sys, time, rospy
    from sensor_msgs.msg import LaserScan
    from nav_msgs.msg import Odometry, Path
    from geometry_msgs.msg import PoseStamped, Twist, TransformStamped, Quaternion
    from tf2_msgs.msg import TFMessage
    from std_msgs.msg import String
    rospy.init_node("probe", disable_signals=True)
    P = {n: rospy.Publisher(t, c, queue_size=10) for n, t, c in [
        ("scan", "/scan", LaserScan), ("odom", "/odom", Odometry), ("plan", "/move_base/NavfnROS/plan", Path),
        ("goal", "/move_base_simple/goal", PoseStamped), ("tf", "/tf", TFMessage)]}
    cmds, statuses = [], []
    rospy.Subscriber("/cmd_vel", Twist, lambda m: cmds.append((m.linear.x, m.angular.z)))
    rospy.Subscriber("/rlnav/goal_status", String, lambda m: statuses.append(m.data))
    end = time.time() + 20
    while time.time() < end and not all(p.get_num_connections() for p in P.values()):
        time.sleep(0.05)
    def q(yaw): return Quaternion(0, 0, math.sin(yaw / 2), math.cos(yaw / 2))
    def scan(ranges, frame="base_scan"):
        m = LaserScan(angle_min=-math.pi, angle_increment=2 * math.pi / len(ranges), range_min=0.12,
                      range_max=3.5, ranges=ranges)
        m.header.stamp, m.header.frame_id = rospy.Time.now(), frame
        return m
    def odom(frame="odom"):
        m = Odometry(child_frame_id="base_footprint")
        m.header.stamp, m.header.frame_id = rospy.Time.now(), frame
        m.pose.pose.position.x, m.pose.pose.position.y, m.pose.pose.orientation = 1.5, -0.5, q(0.3)
        m.twist.twist.linear.x, m.twist.twist.angular.z = 0.2, -0.1
        return m
    def path(pts, frame="map"):
        m = Path()
        m.header.stamp, m.header.frame_id = rospy.Time.now(), frame
        for x, y in pts:
            ps = PoseStamped()
            ps.header = m.header
            ps.pose.position.x, ps.pose.position.y, ps.pose.orientation = x, y, q(0)
            m.poses.append(ps)
        return m
    def goal(x, y, frame):
        m = PoseStamped()
        m.header.stamp, m.header.frame_id = rospy.Time.now(), frame
        m.pose.position.x, m.pose.position.y, m.pose.orientation = x, y, q(1.0)
        return m
    tf = TransformStamped(child_frame_id="odom")
    tf.header.frame_id = "map"
    tf.transform.translation.x, tf.transform.translation.y, tf.transform.rotation = 1.0, 2.0, q(math.pi / 2)
    ranges = [float("inf")] * 360
    ranges[180], ranges[10], ranges[20], ranges[30] = 1.25, 0.0, float("-inf"), float("nan")
    phase_end = time.time() + 3
    while time.time() < phase_end:
        tf.header.stamp = rospy.Time.now()
        P["tf"].publish(TFMessage([tf]))
        P["scan"].publish(scan(ranges))
        P["odom"].publish(odom())
        P["plan"].publish(path([(1.0, 2.0), (1.0, 3.0), (0.0, 3.0)]))
        time.sleep(0.1)
    P["goal"].publish(goal(4.0, -1.0, "/odom"))        # tf1-style frame name: accepted
    time.sleep(0.5)
    for _ in range(3):                                 # bad input, each kind
        P["scan"].publish(scan([float("nan")] * 360))
        P["odom"].publish(odom("base_link"))
        P["plan"].publish(path([]))
        P["goal"].publish(goal(1.0, 1.0, "camera"))
        time.sleep(0.1)
    end = time.time() + 10
    while time.time() < end and not ("reached" in statuses and cmds):
        time.sleep(0.1)
    time.sleep(0.3)
    print("PROBE " + json.dumps({"cmds": cmds, "statuses": statuses}), flush=True)
""")


def test_ros1_bridge_maps_both_ways(procs, router, roscore, ros_python):
    bridge = procs.start("bridge", "ros1", "--connect", router, "--profile", "burger_sim", env=roscore.env)
    probe = start_py(procs, ros_python, ["-c", PROBE], roscore.env)
    bus = Bus(connect=[router])
    try:
        out = {k: collect(bus, f"rlnav/robot0/{k}") for k in ("scan", "odom", "plan", "goal", "bridge/status")}
        assert wait_for(lambda: out["scan"] and out["odom"] and out["plan"], 60), \
            (bridge.poll(), probe.poll())
        s = msg.decode_scan(out["scan"][-1])
        assert s.ranges[180] == pytest.approx(1.25) and math.isinf(s.ranges[10]) and math.isinf(s.ranges[30])
        assert s.ranges[20] == pytest.approx(0.12)          # -inf: too close (REP-117)
        o = msg.decode_odom(out["odom"][-1])
        assert (o.x, o.y, o.yaw, o.v, o.w) == pytest.approx((1.5, -0.5, 0.3, 0.2, -0.1), abs=1e-6)
        p = msg.decode_path(out["plan"][-1])
        assert p.frame_id == "odom"           # moved from map with map -> odom = (1, 2, 90 deg) from /tf
        np.testing.assert_allclose(p.points, [[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]], atol=1e-6)
        assert wait_for(lambda: out["goal"] and msg.decode_goal(out["goal"][-1]).x == pytest.approx(4.0), 10)
        for _ in range(10):
            bus.put("rlnav/robot0/cmd_vel", msg.encode_twist(msg.Twist(0.4, -0.7)))
            time.sleep(0.05)
        for _ in range(25):     # the planner's state comes at 2 Hz; after the 1 s grace it counts
            bus.put("rlnav/robot0/planner/state", msg.pack({"status": "arrived"}))
            time.sleep(0.1)
        probe_out, _ = probe.communicate(timeout=30)
        line = [ln for ln in probe_out.splitlines() if ln.startswith("PROBE ")]
        assert line, probe_out
        got = json.loads(line[-1][6:])
        assert [0.4, -0.7] in [pytest.approx(c) for c in got["cmds"]]
        assert got["statuses"][:1] == ["active"] and "reached" in got["statuses"]
        st = msg.unpack(out["bridge/status"][-1])
        assert all(st["dropped"].get(k, 0) >= 3 for k in ("scan", "odom", "plan", "goal")), st
        assert bridge.poll() is None
    finally:
        bus.close()


@pytest.mark.slow     # a fault test
def test_ros1_bridge_survives_router_and_master_restarts(procs, tmp_path, roscore, ros_python):
    """The bridge starts before the ROS master; then the Zenoh router and the master restart; the
    bridge carries scans again each time."""
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    router = procs.start("router", "--listen", ep)
    wait_port(port)
    roscore.stop()              # 0. the bridge starts before the master: rospy keeps trying to register
    bridge = procs.start("bridge", "ros1", "--connect", ep, "--profile", "burger_sim", env=roscore.env)
    time.sleep(3.0)
    assert bridge.poll() is None
    roscore.start()
    robot = start_py(procs, ros_python, ["-m", "services.bridges.ros1.standin", "--scenario", "scn1b"], roscore.env)
    bus = Bus(connect=[ep])
    try:
        scans = collect(bus, "rlnav/robot0/scan")
        assert wait_for(lambda: len(scans) > 5, 60)
        # 1. the router restarts (same endpoint): bridge and this client reconnect by themselves
        os.killpg(router.pid, signal.SIGTERM)
        router.wait(10)
        time.sleep(1.0)
        procs.start("router", "--listen", ep)
        wait_port(port)
        n = len(scans)
        assert wait_for(lambda: len(scans) > n + 5, 30), "no scans after the router restarted"
        # 2. the ROS master restarts: the bridge registers anew, and so does a new robot
        os.killpg(robot.pid, signal.SIGTERM)
        robot.wait(10)
        roscore.stop()
        roscore.start()
        start_py(procs, ros_python, ["-m", "services.bridges.ros1.standin", "--scenario", "scn1b"], roscore.env)
        n = len(scans)
        assert wait_for(lambda: len(scans) > n + 5, 60), "no scans after the ROS master restarted"
    finally:
        bus.close()


def test_ros1_drive_scn1b_through_ros_topics(procs, router, roscore, ros_python, tmp_path):
    """A rospy stand-in robot (PyBullet world, /scan, /odom, /cmd_vel; move_base's plan and goal in
    map, with map -> odom on /tf) + `rlnav bridge ros1` + the planner reach scn1b's goal.

    The shipped DQN (DWA does not pass scn1b: the paper's Table 3, and ours), in lockstep: one period per
    command, each command answering the scan before it, whatever the load (the robot repeats a scan
    only after 2 s without a command, so a planner that answers repeats cannot double a step unless
    the whole loop stalls that long). map -> odom is a translation; the bridge's rotation is checked
    in the mapping test."""
    out_file = tmp_path / "outcome.json"
    # The bridge's own stop must not step the lockstep robot while a slow planner thinks.
    procs.start("bridge", "ros1", "--connect", router, "--profile", "burger_sim", "--cmd-timeout", "60",
                env=roscore.env)
    robot = start_py(procs, ros_python, ["-m", "services.bridges.ros1.standin", "--scenario", "scn1b",
                                         "--map-offset", "0.5", "-0.3", "0.0", "--lockstep", "--idle-repeat", "2",
                                         "--outcome-file", str(out_file)],
                     roscore.env)
    procs.start("planner", "--planner", "dqn", "--lockstep", "--profile", "burger_sim", "--connect", router)
    bus = Bus(connect=[router])
    states = collect(bus, "rlnav/robot0/planner/state")
    try:
        text, _ = robot.communicate(timeout=240)
    except subprocess.TimeoutExpired:
        os.killpg(robot.pid, signal.SIGTERM)
        text, _ = robot.communicate(timeout=10)
    finally:
        bus.close()
    statuses = msg.unpack(states[-1]) if states else {}
    statuses = {k: statuses.get(k) for k in ("status", "commands", "recoveries", "dropped")}
    res = json.loads(out_file.read_text())
    assert res["outcome"] == "reached", (res, statuses, text[-2000:])
    assert res["record"]["min_clearance_m"] > 0.0 and res["time_s"] < 120.0
    print(f"scn1b over ROS 1: {res['outcome']} in {res['time_s']:.1f} s, path {res['path_length_m']:.2f} m, "
          f"min clearance {res['min_clearance_m']:.3f} m, statuses {statuses}")


@pytest.mark.slow
def test_ros1_drive_scn1b_real_time_turtlebot3_limits(procs, router, roscore, ros_python, tmp_path):
    """The same drive in real time, as on the robot: the real Burger's limits (turtlebot3_burger,
    0.22 m/s), the planner at its 10 Hz rate, the bridge's default watchdog. Slow (a minute or more),
    and it needs a machine where TEB keeps up with its period."""
    out_file = tmp_path / "outcome.json"
    procs.start("bridge", "ros1", "--connect", router, "--profile", "turtlebot3_burger", env=roscore.env)
    robot = start_py(procs, ros_python, ["-m", "services.bridges.ros1.standin", "--scenario", "scn1b",
                                         "--profile", "turtlebot3_burger", "--outcome-file", str(out_file)],
                     roscore.env)
    procs.start("planner", "--planner", "teb", "--profile", "turtlebot3_burger", "--connect", router)
    text, _ = robot.communicate(timeout=200)
    res = json.loads(out_file.read_text())
    assert res["outcome"] == "reached", (res["outcome"], text[-2000:])
    print(f"scn1b over ROS 1, real time, turtlebot3_burger: {res['outcome']} in {res['time_s']:.1f} s, "
          f"path {res['path_length_m']:.2f} m, min clearance {res['min_clearance_m']:.3f} m")
