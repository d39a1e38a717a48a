"""Many robots on one rlnav bus: each bridge with its robot's ROS namespace (``--namespace bot0``:
``/bot0/scan``, ``/bot0/cmd_vel`` ...) and TF prefix (``--tf-prefix bot0``: ``bot0/odom``,
``bot0/base_footprint`` ...), each robot's data on its own ``rlnav/<robot>/...`` keys only.

The mapping in-process; then two real ``rlnav bridge ros2`` processes on one router, this test playing
both ROS 2 robots on each key layout; then two real ``rlnav bridge ros1`` processes on one real roscore,
a rospy node playing both robots; and the bad names refused."""

from __future__ import annotations

import argparse
import json
import math
import shutil
import subprocess
import textwrap
import time

import numpy as np
import pytest

from conftest import RLNAV, REPO, wait_for
from rlnav import messages as msg
from rlnav.bus import Bus
from services.bridges import core
from services.bridges.ros2 import wire
from test_bridge_ros1 import RosCore, roscore, ros_python, start_py  # noqa: F401  (fixtures)
from test_bridge_ros2 import CODEC, T, RosSide, collect, header, odom_msg, path_msg, pose, scan_msg


# Each robot: its odometry's x, its laser's offset ahead of the base (on /tf_static), its map -> odom.
ROBOTS = {"bot0": {"rlnav": "robot0", "x": 1.0, "laser": -0.1, "map_odom": (1.0, 0.0)},
          "bot1": {"rlnav": "robot1", "x": -2.0, "laser": 0.2, "map_odom": (0.0, 2.0)}}
RETURN_M = 1.5            # one return straight ahead of the laser: RETURN_M + laser from the base
PLAN_IN_MAP = [(1.0, 0.0), (2.0, 0.0)]


def payloads(bus: Bus, key: str) -> list[bytes]:
    got = []
    bus.session.declare_subscriber(key, lambda s: got.append(s.payload.to_bytes()))
    return got


def bridge_args(bot: str) -> list[str]:
    return ["--robot", ROBOTS[bot]["rlnav"], "--namespace", bot, "--tf-prefix", bot, "--scan-frame", "base_scan",
            "--profile", "burger_sim"]


# ------------------------------------------------------------------ the mapping


def test_ros_names_and_tf_prefix():
    assert core.ros_name("", "scan") == "/scan" and core.ros_name("", "/scan") == "/scan"      # no namespace: as before
    assert core.ros_name("bot1", "scan") == "/bot1/scan"
    assert core.ros_name("/bot1/", "rlnav/markers") == "/bot1/rlnav/markers"
    assert core.ros_name("bot1", "/map") == "/map"                      # absolute: outside the namespace
    assert core.prefixed("bot1", "odom") == "bot1/odom" and core.prefixed("", "odom") == "odom"
    assert core.check_name("--namespace", "/fleet/bot1/") == "fleet/bot1" and core.check_name("--tf-prefix", "") == ""
    for bad in ("bot 1", "bot-1", "1bot", "bot//1", "bot1/~x", "bøt"):
        with pytest.raises(ValueError, match="not a valid ROS name"):
            core.check_name("--namespace", bad)


def test_frames_with_a_tf_prefix():
    """odom, the scan's and the base's frames carry the prefix; the map frame does not; another
    robot's transforms on a shared /tf are not taken."""
    args = argparse.Namespace(tf_prefix="bot1", odom_frame="odom", map_frame="map", scan_frame=["base_scan"],
                              max_nan_fraction=0.25, cmd_timeout=0.5, profile="burger_sim")
    cfg = core.config_from_args(args)
    assert (cfg.odom_frame, cfg.map_frame, cfg.scan_frames) == ("bot1/odom", "map", ("bot1/base_scan",))
    assert cfg.base_frames == ("bot1/base_footprint", "bot1/base_link")
    m = core.Mapper(cfg)

    def tf(parent, child, x, y):
        return T[wire.TF](transforms=[T["geometry_msgs/msg/TransformStamped"](
            header=header(0.0, parent), child_frame_id=child, transform=T["geometry_msgs/msg/Transform"](
                translation=T["geometry_msgs/msg/Vector3"](x=x, y=y, z=0.0),
                rotation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0)))])
    assert not m.tf(tf("map", "bot0/odom", 5.0, 5.0)) and not m.tf(tf("map", "odom", 5.0, 5.0))
    assert m.tf(tf("map", "bot1/odom", 1.0, 2.0))
    np.testing.assert_allclose(m.to_odom("map", [[1.0, 2.0]]), [[0.0, 0.0]])
    with pytest.raises(core.MappingError, match="neither 'bot1/odom'"):
        m.to_odom("odom", [[0.0, 0.0]])
    m.tf_static(tf("bot1/base_footprint", "bot1/base_scan", -0.1, 0.0))
    m.tf_static(tf("base_footprint", "base_scan", 0.7, 0.0))          # no robot's base: not taken
    laser, source = m.laser("/bot1/base_scan")
    assert laser.x == pytest.approx(-0.1) and source == "/tf_static bot1/base_footprint -> bot1/base_scan"
    s = m.scan(scan_msg(0.0, np.full(360, 2.0), frame="bot1/base_scan"))
    assert m.scan_in_base(s)[0].frame_id == "bot1/base_footprint"
    with pytest.raises(core.MappingError, match="not one of"):
        m.scan(scan_msg(0.0, np.full(360, 2.0), frame="bot0/base_scan"))
    o = m.odom(odom_msg(0.0, 1.0, 0.0, 0.0, 0.0, 0.0, frame="bot1/odom"))
    assert o.frame_id == "bot1/odom"


# ------------------------------------------------------------------ bad names


@pytest.mark.parametrize("bridge,option,value", [("ros1", "--namespace", "bot 1"), ("ros2", "--namespace", "1bot"),
                                                 ("ros1", "--tf-prefix", "bot-1"), ("ros2", "--tf-prefix", "bot//1")])
def test_bad_namespace_or_prefix_is_one_line_and_exit_2(bridge, option, value):
    r = subprocess.run([*RLNAV, "bridge", bridge, option, value], cwd=REPO, capture_output=True, text=True, timeout=60)
    lines = (r.stdout + r.stderr).strip().splitlines()
    assert r.returncode == 2 and len(lines) == 1, (r.returncode, lines)
    assert lines[0].startswith("rlnav bridge:") and option in lines[0] and "not a valid ROS name" in lines[0]


# ------------------------------------------------------------------ ROS 2: two bridges on one router


def tf_msg(t, parent, child, x, y):
    V3, Q = T["geometry_msgs/msg/Vector3"], T["geometry_msgs/msg/Quaternion"]
    tr = T["geometry_msgs/msg/Transform"](translation=V3(x=x, y=y, z=0.0), rotation=Q(x=0.0, y=0.0, z=0.0, w=1.0))
    return T[wire.TF](transforms=[T["geometry_msgs/msg/TransformStamped"](
        header=header(t, parent), child_frame_id=child, transform=tr)])


def ros2_odom(t, bot):
    m = odom_msg(t, ROBOTS[bot]["x"], 0.0, 0.0, 0.0, 0.0, frame=f"{bot}/odom")
    m.child_frame_id = f"{bot}/base_footprint"
    return m


def expect_robot_data(out: dict, bot: str) -> None:
    """What ``bot`` published, on its own rlnav keys, in its own frames, and nothing of the other's."""
    r = ROBOTS[bot]
    scans = [msg.decode_scan(p) for p in out["scan"]]
    # before /tf_static the profile's zero offset leaves a scan in the laser's frame
    assert {s.frame_id for s in scans} <= {f"{bot}/base_footprint", f"{bot}/base_scan"}
    ahead = [(s.frame_id, round(float(s.ranges[180]), 4)) for s in scans]
    assert all(d == pytest.approx(RETURN_M + r["laser"] if f.endswith("base_footprint") else RETURN_M, abs=1e-3)
               for f, d in ahead), ahead
    assert scans[-1].frame_id == f"{bot}/base_footprint"
    odoms = [msg.decode_odom(p) for p in out["odom"]]
    assert all((o.x, o.frame_id, o.child_frame_id) == (r["x"], f"{bot}/odom", f"{bot}/base_footprint") for o in odoms)
    p = msg.decode_path(out["plan"][-1])
    mx, my = r["map_odom"]
    assert p.frame_id == f"{bot}/odom"
    np.testing.assert_allclose(p.points, [(x - mx, y - my) for x, y in PLAN_IN_MAP], atol=1e-6)


@pytest.mark.parametrize("layout_name", wire.LAYOUTS)
def test_ros2_two_robots_on_one_bus(procs, router, layout_name):
    """bot0 and bot1, each a ROS 2 robot in its namespace with its TF prefix (tf in its namespace, as
    Nav2's multi-robot launch remaps it), bridged to robot0 and robot1: scans, odometry and plans reach
    only their own robot's keys, moved with their own /tf_static and map -> odom; each robot's
    cmd_vel (TwistStamped in its base_link) comes from its own robot's key; its own actions are served."""
    for bot in ROBOTS:
        procs.start("bridge", "ros2", "--connect", router, "--layout", layout_name, "--twist-stamped", *bridge_args(bot))
    bus = Bus(connect=[router])
    try:
        sides, outs, cmds = {}, {}, {}
        for bot, r in ROBOTS.items():
            layout = wire.Layout(layout_name, CODEC, namespace=bot, zid="ffff", node="robot")
            sides[bot] = RosSide(bus, layout)
            outs[bot] = {k: payloads(bus, f"rlnav/{r['rlnav']}/{k}") for k in ("scan", "odom", "plan", "bridge/status")}
            cmds[bot] = collect(bus, layout.subscribe_key(layout.endpoint("cmd_vel", wire.TWIST_STAMPED, "MS")))
        assert wait_for(lambda: all(o["bridge/status"] for o in outs.values()), 20)

        ranges = np.full(360, np.inf, dtype=np.float32)
        ranges[180] = RETURN_M

        def robots_publish():
            now = time.time()
            for bot, side in sides.items():
                r = ROBOTS[bot]
                side.put("tf_static", wire.TF, tf_msg(now, f"{bot}/base_footprint", f"{bot}/base_scan", r["laser"], 0.0))
                side.put("tf", wire.TF, tf_msg(now, "map", f"{bot}/odom", *r["map_odom"]))
                side.put("scan", wire.SCAN, scan_msg(now, ranges, frame=f"{bot}/base_scan"))
                side.put("odom", wire.ODOM, ros2_odom(now, bot))
                side.put("plan", wire.PATH, path_msg(now, PLAN_IN_MAP, frame="map"))
                side.put("odom", wire.ODOM, odom_msg(now, 9.0, 9.0, 0.0, 0.0, 0.0, frame="odom"))   # no prefix: dropped
                side.put("scan", wire.SCAN, scan_msg(now, ranges, frame="base_scan"))              # no prefix: dropped
            return all(len(o["scan"]) > 3 and o["odom"] and o["plan"] for o in outs.values())
        assert wait_for(robots_publish, 15, step=0.1)
        time.sleep(0.3)
        for bot in ROBOTS:
            expect_robot_data(outs[bot], bot)

        # rlnav -> ROS: each robot's command on its own cmd_vel, stamped in its own base_link
        speeds = {"bot0": 0.1, "bot1": 0.2}

        def planners_command():
            for bot, v in speeds.items():
                bus.put(f"rlnav/{ROBOTS[bot]['rlnav']}/cmd_vel", msg.encode_twist(msg.Twist(v, 0.0)))
            return all(cmds.values())
        assert wait_for(planners_command, 10, step=0.1)
        time.sleep(0.3)
        for bot, v in speeds.items():
            got = [CODEC.deserialize(c[0], wire.TWIST_STAMPED) for c in cmds[bot]]
            speeds_seen = {round(c.twist.linear.x, 6) for c in got}
            assert v in speeds_seen and speeds_seen <= {v, 0.0}, speeds_seen       # never the other robot's
            assert {c.header.frame_id for c in got} == {f"{bot}/base_link"}

        for bot, r in ROBOTS.items():
            st = msg.unpack(outs[bot]["bridge/status"][-1])
            assert st["dropped"].get("odom", 0) >= 1 and st["dropped"].get("scan", 0) >= 1, st
            assert st["actions"] == [f"/{bot}/follow_path", f"/{bot}/navigate_to_pose"]
            want = {"zenoh-bridge-ros2dds": f"{bot}/scan",
                    "rmw_zenoh": f"0/{bot}/scan/sensor_msgs::msg::dds_::LaserScan_/*"}[layout_name]
            want_tf = {"zenoh-bridge-ros2dds": f"{bot}/tf", "rmw_zenoh": f"0/{bot}/tf/tf2_msgs::msg::dds_::TFMessage_/*"}
            assert st["inputs"]["scan"] == want and st["inputs"]["tf"] == want_tf[layout_name]
        if layout_name == "rmw_zenoh":      # two nodes named rlnav_bridge, one in each namespace
            tokens = [str(r.ok.key_expr) for r in bus.session.liveliness().get("@ros2_lv/0/**", timeout=3)]
            for bot in ROBOTS:
                assert any(t.endswith(f"/NN/%/%{bot}/rlnav_bridge") for t in tokens), tokens
                assert any(f"/SS/%/%{bot}/rlnav_bridge/%{bot}%follow_path%_action%send_goal/" in t for t in tokens)
                assert any(f"/MP/%/%{bot}/rlnav_bridge/%{bot}%cmd_vel/geometry_msgs::msg::dds_::TwistStamped_/" in t
                           for t in tokens)
    finally:
        bus.close()


# ------------------------------------------------------------------ ROS 1: two bridges on one master

# Both robots under rospy, as multi-robot TurtleBot3 launch files lay them out: each robot's topics
# in its namespace, its frames with its tf_prefix, one /tf and /tf_static for all. Records what comes
# back to each robot and what the master knows, and prints it as JSON.
TWO_ROBOTS = textwrap.dedent("""
    import json, sys, time, rospy, rosgraph
    from sensor_msgs.msg import LaserScan
    from nav_msgs.msg import Odometry, Path
    from geometry_msgs.msg import PoseStamped, Twist, TransformStamped
    from tf2_msgs.msg import TFMessage
    from std_msgs.msg import String
    ROBOTS, RETURN_M, PLAN = json.loads(sys.argv[1])
    rospy.init_node("two_robots", disable_signals=True)
    tf_pub = rospy.Publisher("/tf", TFMessage, queue_size=10)
    static_pub = rospy.Publisher("/tf_static", TFMessage, queue_size=1, latch=True)
    P, seen = {}, {}
    for b in ROBOTS:
        P[b] = {"scan": rospy.Publisher(f"/{b}/scan", LaserScan, queue_size=10),
                "odom": rospy.Publisher(f"/{b}/odom", Odometry, queue_size=10),
                "plan": rospy.Publisher(f"/{b}/move_base/NavfnROS/plan", Path, queue_size=10)}
        seen[b] = {"cmds": [], "statuses": [], "local_frames": []}
        rospy.Subscriber(f"/{b}/cmd_vel", Twist, lambda m, b=b: seen[b]["cmds"].append(m.linear.x))
        rospy.Subscriber(f"/{b}/rlnav/goal_status", String, lambda m, b=b: seen[b]["statuses"].append(m.data))
        rospy.Subscriber(f"/{b}/rlnav/local_plan", Path, lambda m, b=b: seen[b]["local_frames"].append(m.header.frame_id))
    def tf(parent, child, x, y):
        t = TransformStamped(child_frame_id=child)
        t.header.stamp, t.header.frame_id = rospy.Time.now(), parent
        t.transform.translation.x, t.transform.translation.y, t.transform.rotation.w = x, y, 1.0
        return t
    def scan(frame):
        ranges = [float("inf")] * 360
        ranges[180] = RETURN_M
        m = LaserScan(angle_min=-3.141592653589793, angle_increment=2 * 3.141592653589793 / 360, range_min=0.12,
                      range_max=3.5, ranges=ranges)
        m.header.stamp, m.header.frame_id = rospy.Time.now(), frame
        return m
    def odom(frame, x):
        m = Odometry(child_frame_id=frame.replace("odom", "base_footprint"))
        m.header.stamp, m.header.frame_id = rospy.Time.now(), frame
        m.pose.pose.position.x, m.pose.pose.orientation.w = x, 1.0
        return m
    def path():
        m = Path()
        m.header.stamp, m.header.frame_id = rospy.Time.now(), "map"
        for x, y in PLAN:
            ps = PoseStamped(header=m.header)
            ps.pose.position.x, ps.pose.position.y, ps.pose.orientation.w = x, y, 1.0
            m.poses.append(ps)
        return m
    static_pub.publish(TFMessage([tf(f"{b}/base_footprint", f"{b}/base_scan", r["laser"], 0.0)
                                  for b, r in ROBOTS.items()]))
    end = time.time() + 60
    while time.time() < end and not all(s["cmds"] and s["local_frames"] and s["statuses"] for s in seen.values()):
        tf_pub.publish(TFMessage([tf("map", f"{b}/odom", *r["map_odom"]) for b, r in ROBOTS.items()]))
        for b, r in ROBOTS.items():
            P[b]["scan"].publish(scan(f"{b}/base_scan"))
            P[b]["odom"].publish(odom(f"{b}/odom", r["x"]))
            P[b]["plan"].publish(path())
            P[b]["odom"].publish(odom("odom", 9.0))          # no prefix: dropped
            P[b]["scan"].publish(scan("base_scan"))          # no prefix: dropped
        time.sleep(0.1)
    time.sleep(0.3)
    pubs, subs, _ = rosgraph.Master("/two_robots").getSystemState()
    print("ROBOTS " + json.dumps({"seen": seen, "pubs": dict(pubs), "subs": dict(subs)}), flush=True)
""")


@pytest.mark.ros
@pytest.mark.skipif(shutil.which("roscore") is None, reason="roscore is not installed (Debian's ros-core; CI installs it)")
def test_ros1_two_robots_on_one_bus(procs, router, roscore, ros_python):
    """bot0 and bot1 on one ROS master, bridged to robot0 and robot1: two nodes /bot0/rlnav_bridge and
    /bot1/rlnav_bridge (one name, two namespaces: neither shuts the other down), each robot's scans,
    odometry and plans on its own rlnav keys only, read in its own frames and moved with its own
    transforms from the shared /tf and /tf_static; each robot's cmd_vel, goal status and RViz local plan
    (in its own odom frame) from its own robot's keys; move_base's action in each namespace."""
    for bot in ROBOTS:
        procs.start("bridge", "ros1", "--connect", router, *bridge_args(bot), env=roscore.env)
    robots = start_py(procs, ros_python, ["-c", TWO_ROBOTS, json.dumps([ROBOTS, RETURN_M, PLAN_IN_MAP])], roscore.env)
    bus = Bus(connect=[router])
    try:
        outs = {bot: {k: payloads(bus, f"rlnav/{r['rlnav']}/{k}") for k in ("scan", "odom", "plan", "bridge/status")}
                for bot, r in ROBOTS.items()}
        assert wait_for(lambda: all(len(o["scan"]) > 3 and o["odom"] and o["plan"] and o["bridge/status"]
                                    for o in outs.values()), 90), robots.poll()
        for bot in ROBOTS:
            expect_robot_data(outs[bot], bot)
        speeds = {"bot0": 0.1, "bot1": 0.2}
        end = time.monotonic() + 60
        while robots.poll() is None and time.monotonic() < end:   # as two planners would, until both robots have it
            for bot, v in speeds.items():
                rlnav = ROBOTS[bot]["rlnav"]
                odom = msg.decode_odom(outs[bot]["odom"][-1])
                bus.put(f"rlnav/{rlnav}/cmd_vel", msg.encode_twist(msg.Twist(v, 0.0)))
                bus.put(f"rlnav/{rlnav}/planner/local", msg.pack({
                    "stamp": odom.stamp, "frame_id": odom.frame_id, "pose": [odom.x, odom.y, 0.0], "cmd": [v, 0.0],
                    "status": "following", "plan": [[odom.x, 0.0], [odom.x + 0.5, 0.0]], "obstacles": []}))
            time.sleep(0.1)
        text, _ = robots.communicate(timeout=30)
        line = [ln for ln in text.splitlines() if ln.startswith("ROBOTS ")]
        assert line, text[-3000:]
        got = json.loads(line[-1][7:])
        for bot, v in speeds.items():
            seen = got["seen"][bot]
            speeds_seen = {round(c, 6) for c in seen["cmds"]}
            assert v in speeds_seen and speeds_seen <= {v, 0.0}, seen               # never the other robot's
            assert set(seen["local_frames"]) == {f"{bot}/odom"} and seen["statuses"][:1] == ["active"], seen
            node = f"/{bot}/rlnav_bridge"
            assert node in got["subs"][f"/{bot}/scan"] and node in got["pubs"][f"/{bot}/cmd_vel"]
            assert node in got["subs"][f"/{bot}/move_base/goal"] and node in got["pubs"][f"/{bot}/rlnav/markers"]
            assert node in got["subs"]["/tf"] and node in got["subs"]["/tf_static"]     # ROS 1's one tf tree
            st = msg.unpack(outs[bot]["bridge/status"][-1])
            assert st["dropped"].get("odom", 0) >= 1 and st["dropped"].get("scan", 0) >= 1, st
        assert "/scan" not in got["subs"] and "/cmd_vel" not in got["pubs"]
    finally:
        bus.close()
