"""ROS 2 bridge: a real `rlnav bridge ros2` process between a router and a ROS 2 robot played by this
test with rosbags (CDR) on Zenoh, on both key layouts."""

from __future__ import annotations

import math
import struct
import time

import numpy as np
import pytest

from conftest import wait_for
from rlnav import messages as msg
from rlnav.bus import Bus
from services.bridges.ros2 import wire

CODEC = wire.Codec("jazzy")
T = CODEC.types


def stamp(t: float):
    return T["builtin_interfaces/msg/Time"](sec=int(t), nanosec=int((t % 1) * 1e9))


def header(t: float, frame: str):
    return T["std_msgs/msg/Header"](stamp=stamp(t), frame_id=frame)


def pose(x, y, yaw=0.0):
    P, Q = T["geometry_msgs/msg/Point"], T["geometry_msgs/msg/Quaternion"]
    return T["geometry_msgs/msg/Pose"](position=P(x=x, y=y, z=0.0),
                                       orientation=Q(x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2)))


def scan_msg(t, ranges, frame="base_scan"):
    r = np.asarray(ranges, dtype=np.float32)
    return T[wire.SCAN](header=header(t, frame), angle_min=-math.pi, angle_max=math.pi - 2 * math.pi / len(r),
                        angle_increment=2 * math.pi / len(r), time_increment=0.0, scan_time=0.1,
                        range_min=0.12, range_max=3.5, ranges=r, intensities=np.zeros(0, dtype=np.float32))


def odom_msg(t, x, y, yaw, v, w, frame="odom"):
    V3 = T["geometry_msgs/msg/Vector3"]
    return T[wire.ODOM](
        header=header(t, frame), child_frame_id="base_footprint",
        pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=pose(x, y, yaw), covariance=np.zeros(36)),
        twist=T["geometry_msgs/msg/TwistWithCovariance"](
            twist=T[wire.TWIST](linear=V3(x=v, y=0.0, z=0.0), angular=V3(x=0.0, y=0.0, z=w)),
            covariance=np.zeros(36)))


def path_msg(t, pts, frame="map"):
    return T[wire.PATH](header=header(t, frame),
                        poses=[T[wire.POSE](header=header(t, frame), pose=pose(x, y)) for x, y in pts])


def tf_msg(t, x, y, yaw):
    V3, Q = T["geometry_msgs/msg/Vector3"], T["geometry_msgs/msg/Quaternion"]
    tr = T["geometry_msgs/msg/Transform"](translation=V3(x=x, y=y, z=0.0),
                                          rotation=Q(x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2)))
    return T[wire.TF](transforms=[T["geometry_msgs/msg/TransformStamped"](
        header=header(t, "map"), child_frame_id="odom", transform=tr)])


class RosSide:
    """This test as the ROS 2 robot: puts CDR on the layout's keys, with rmw_zenoh's attachment."""

    def __init__(self, bus: Bus, layout: wire.Layout):
        self.bus, self.layout = bus, layout
        self.eps = {}

    def put(self, topic: str, typename: str, m=None, raw: bytes | None = None):
        ep = self.eps.setdefault(topic, self.layout.endpoint(topic, typename, "MP"))
        payload = raw if raw is not None else CODEC.serialize(m, typename)
        self.bus.session.put(self.layout.key(ep), payload, attachment=self.layout.attachment(ep, time.time_ns()))


def collect(bus: Bus, key: str) -> list:
    got = []
    bus.session.declare_subscriber(key, lambda s: got.append(
        (s.payload.to_bytes(), s.attachment.to_bytes() if s.attachment is not None else None, str(s.key_expr))))
    return got


@pytest.mark.parametrize("layout_name,namespace", [("zenoh-bridge-ros2dds", ""), ("rmw_zenoh", ""),
                                                   ("zenoh-bridge-ros2dds", "bot1")])
def test_ros2_bridge_maps_both_ways(procs, router, layout_name, namespace):
    extra = ["--namespace", namespace] if namespace else []
    bridge = procs.start("bridge", "ros2", "--connect", router, "--layout", layout_name, "--profile", "burger_sim",
                         *extra)
    bus = Bus(connect=[router])
    try:
        layout = wire.Layout(layout_name, CODEC, namespace=namespace, zid="ffff")
        ros = RosSide(bus, layout)
        out = {k: collect(bus, f"rlnav/robot0/{k}") for k in ("scan", "odom", "plan", "goal", "bridge/status")}
        cmd_ep = layout.endpoint("cmd_vel", wire.TWIST, "MS")   # relative: under the namespace
        cmd_key = layout.subscribe_key(cmd_ep)
        expected = {"zenoh-bridge-ros2dds": f"{namespace}/cmd_vel" if namespace else "cmd_vel",
                    "rmw_zenoh": "0/cmd_vel/geometry_msgs::msg::dds_::Twist_/*"}[layout_name]
        assert cmd_key == expected
        cmds = collect(bus, cmd_key)
        status_ep = layout.endpoint("rlnav/goal_status", wire.STRING, "MS")
        statuses = collect(bus, layout.subscribe_key(status_ep))
        assert wait_for(lambda: out["bridge/status"], 15), bridge.stdout.read() if bridge.poll() is not None else ""

        # ROS -> rlnav: what rosbags serialises, the bridge maps to the rlnav messages.
        now = time.time()
        ranges = np.full(360, np.inf, dtype=np.float32)
        ranges[180] = 1.25
        ranges[10] = 0.0            # LDS-01's "no return"

        def robot_publishes():   # as a robot does, at its rate, until the bridge has passed it on
            ros.put("tf", wire.TF, tf_msg(now, 1.0, 2.0, math.pi / 2))
            ros.put("scan", wire.SCAN, scan_msg(now, ranges))
            ros.put("odom", wire.ODOM, odom_msg(now, 1.5, -0.5, 0.3, 0.2, -0.1))
            ros.put("plan", wire.PATH, path_msg(now, [(1.0, 2.0), (1.0, 3.0), (0.0, 3.0)]))   # in map
            return out["scan"] and out["odom"] and out["plan"] and out["goal"]
        assert wait_for(robot_publishes, 10, step=0.1)
        s = msg.decode_scan(out["scan"][-1][0])
        assert len(s.ranges) == 360 and s.ranges[180] == pytest.approx(1.25) and math.isinf(s.ranges[10])
        assert s.angle_min == pytest.approx(-math.pi) and s.stamp == pytest.approx(now, abs=1e-6)
        o = msg.decode_odom(out["odom"][-1][0])
        assert (o.x, o.y, o.yaw, o.v, o.w) == pytest.approx((1.5, -0.5, 0.3, 0.2, -0.1), abs=1e-9)
        p = msg.decode_path(out["plan"][-1][0])
        # map -> odom is (1, 2, +90 deg): map (1, 2) is odom's origin, map (1, 3) is odom (1, 0) ...
        assert p.frame_id == "odom"
        np.testing.assert_allclose(p.points, [[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]], atol=1e-9)
        g = msg.decode_goal(out["goal"][-1][0])     # no goal topic yet: the plan's end
        assert (g.x, g.y) == pytest.approx((1.0, 1.0), abs=1e-9)
        assert wait_for(lambda: ros.put("goal_pose", wire.POSE, T[wire.POSE](
            header=header(now, "odom"), pose=pose(4.0, -1.0, 1.0))) or
            msg.decode_goal(out["goal"][-1][0]).x == pytest.approx(4.0), 10, step=0.1)
        assert msg.decode_goal(out["goal"][-1][0]).yaw == pytest.approx(1.0)
        assert wait_for(lambda: statuses), "no goal status on the ROS side"
        assert CODEC.deserialize(statuses[-1][0], wire.STRING).data == "active"

        # rlnav -> ROS: the planner's cmd_vel deserialises with rosbags to the same velocities.
        assert wait_for(lambda: bus.put("rlnav/robot0/cmd_vel", msg.encode_twist(msg.Twist(0.4, -0.7))) or cmds,
                        step=0.1)
        data, att, key = cmds[-1]
        assert data[:4] == wire.CDR_LE_HEADER
        tw = CODEC.deserialize(data, wire.TWIST)
        assert (tw.linear.x, tw.angular.z) == pytest.approx((0.4, -0.7))
        if layout_name == "rmw_zenoh":
            assert key == f"0/cmd_vel/geometry_msgs::msg::dds_::Twist_/{CODEC.type_hash(wire.TWIST)}"
            seq, ts, gid = wire.parse_attachment(att)
            assert len(att) == 33 and seq >= 1 and abs(ts - time.time_ns()) < 5e9 and len(gid) == 16
        else:
            assert att is None and key == (f"{namespace}/cmd_vel" if namespace else "cmd_vel")
        # Beyond the profile's limits: clamped (burger_sim: 1.0 m/s); non-finite: zero.
        assert wait_for(lambda: bus.put("rlnav/robot0/cmd_vel", msg.encode_twist(msg.Twist(5.0, 0.0))) or
                        CODEC.deserialize(cmds[-1][0], wire.TWIST).linear.x == pytest.approx(1.0), step=0.1)
        assert wait_for(lambda: bus.put("rlnav/robot0/cmd_vel", msg.encode_twist(msg.Twist(float("nan"), 0.0))) or
                        CODEC.deserialize(cmds[-1][0], wire.TWIST).linear.x == 0.0, step=0.1)
        # The planner says it arrived: the goal's status turns to reached.
        assert wait_for(lambda: bus.put("rlnav/robot0/planner/state", msg.pack({"status": "arrived"})) or
                        CODEC.deserialize(statuses[-1][0], wire.STRING).data == "reached", step=0.1)

        # Bad input: each dropped and counted, none forwarded, the bridge still up.
        n_scan, n_odom = len(out["scan"]), len(out["odom"])
        def robot_misbehaves():
            ros.put("scan", wire.SCAN, scan_msg(now, np.full(360, np.nan)))          # NaN ranges
            ros.put("odom", wire.ODOM, odom_msg(now, 0, 0, 0, 0, 0, frame="base_link"))  # wrong frame
            ros.put("plan", wire.PATH, path_msg(now, []))                             # empty path
            ros.put("scan", wire.SCAN, raw=b"\x00\x01\x00\x00\xff\xff")               # truncated CDR
            ros.put("odom", wire.ODOM, raw=b"not cdr at all")
            st = msg.unpack(out["bridge/status"][-1][0])["dropped"]
            return st.get("scan", 0) >= 2 and st.get("odom", 0) >= 2 and st.get("plan", 0) >= 1
        assert wait_for(robot_misbehaves, 10, step=0.3), msg.unpack(out["bridge/status"][-1][0])
        assert len(out["scan"]) == n_scan and len(out["odom"]) == n_odom
        assert bridge.poll() is None
        if layout_name == "rmw_zenoh":
            tokens = [str(r.ok.key_expr) for r in bus.session.liveliness().get("@ros2_lv/0/**", timeout=3)]
            assert any(t.endswith("/NN/%/%/rlnav_bridge") for t in tokens), tokens
            assert any("/MP/%/%/rlnav_bridge/%cmd_vel/geometry_msgs::msg::dds_::Twist_/RIHS01_" in t for t in tokens)
            assert any("/MS/%/%/rlnav_bridge/%scan/sensor_msgs::msg::dds_::LaserScan_/RIHS01_" in t for t in tokens)
    finally:
        bus.close()


def test_ros2_bridge_twist_stamped_and_watchdog(procs, router):
    """TwistStamped by option; when the planner falls silent the bridge itself sends zeros."""
    procs.start("bridge", "ros2", "--connect", router, "--twist-stamped", "--profile", "burger_sim")
    bus = Bus(connect=[router])
    try:
        cmds = collect(bus, "cmd_vel")
        status = collect(bus, "rlnav/robot0/bridge/status")
        assert wait_for(lambda: status, 15)
        t0 = time.time()
        for _ in range(3):
            bus.put("rlnav/robot0/cmd_vel", msg.encode_twist(msg.Twist(0.3, 0.2)))
            time.sleep(0.1)
        assert wait_for(lambda: cmds)
        ts = CODEC.deserialize(cmds[0][0], wire.TWIST_STAMPED)
        assert (ts.twist.linear.x, ts.twist.angular.z) == pytest.approx((0.3, 0.2))
        assert ts.header.stamp.sec + ts.header.stamp.nanosec * 1e-9 == pytest.approx(t0, abs=5.0)
        # silence: zeros arrive within the watchdog's 0.5 s (plus a loop period), then stop coming
        assert wait_for(lambda: CODEC.deserialize(cmds[-1][0], wire.TWIST_STAMPED).twist.linear.x == 0.0, 2.0)
        time.sleep(1.6)
        n = len(cmds)
        time.sleep(0.5)
        assert len(cmds) == n, "the bridge keeps sending zeros forever (would fight a teleop)"
    finally:
        bus.close()


def test_wire_formats_match_rmw_zenoh_design():
    """Key, token and attachment shapes of ros2/rmw_zenoh docs/design.md (its chatter example)."""
    layout = wire.Layout("rmw_zenoh", CODEC, domain=2, node="talker", zid="8b20917502ee955ac4476e0266340d5c")
    ep = layout.endpoint("/chatter", wire.STRING, "MP")
    h = "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18"
    assert CODEC.type_hash(wire.STRING) == h
    assert layout.key(ep) == f"2/chatter/std_msgs::msg::dds_::String_/{h}"
    assert layout.endpoint_token(ep) == (f"@ros2_lv/2/8b20917502ee955ac4476e0266340d5c/0/{ep.entity_id}/MP/%/%/talker/"
                                         f"%chatter/std_msgs::msg::dds_::String_/{h}/::,10:,:,:,,")
    att = layout.attachment(ep, 123456789)
    assert len(att) == 33 and struct.unpack("<qqB", att[:17]) == (1, 123456789, 16)
    assert wire.Layout("rmw_zenoh", CODEC, namespace="bot1", node="n").node_token().endswith("/NN/%/%bot1/n")
    # names resolve as ROS resolves them: a relative one under the namespace, an absolute one as it is
    ns_layout = wire.Layout("zenoh-bridge-ros2dds", CODEC, namespace="bot1")
    assert wire.Layout("zenoh-bridge-ros2dds", CODEC, namespace="/bot1/").key(
        ns_layout.endpoint("scan", wire.SCAN, "MS")) == "bot1/scan"
    assert ns_layout.key(ns_layout.endpoint("/map", wire.MAP, "MS")) == "map"
    rmw_ns = wire.Layout("rmw_zenoh", CODEC, namespace="bot1", node="n")
    assert rmw_ns.key(rmw_ns.endpoint("scan", wire.SCAN, "MS")).startswith("0/bot1/scan/sensor_msgs::msg::dds_::LaserScan_/")
    assert "/MS/%/%bot1/n/%bot1%scan/" in rmw_ns.endpoint_token(rmw_ns.endpoint("scan", wire.SCAN, "MS"))
    with pytest.raises(ValueError):
        wire.Layout("dds", CODEC)
    with pytest.raises(wire.WireError):
        CODEC.deserialize(b"\x07\x07", wire.TWIST)


def test_ros2_bridge_on_a_separate_ros_router(procs, router):
    """--ros-connect: the ROS 2 side on its own router (the robot's rmw_zenohd), rlnav keys on ours."""
    from conftest import free_port, wait_port
    port = free_port()
    ros_ep = f"tcp/127.0.0.1:{port}"
    procs.start("router", "--listen", ros_ep)
    wait_port(port)
    procs.start("bridge", "ros2", "--connect", router, "--ros-connect", ros_ep, "--layout", "rmw_zenoh",
                "--profile", "burger_sim")
    bus, ros_bus = Bus(connect=[router]), Bus(connect=[ros_ep])
    try:
        layout = wire.Layout("rmw_zenoh", CODEC, zid="ffff")
        ros = RosSide(ros_bus, layout)
        scans, status = collect(bus, "rlnav/robot0/scan"), collect(bus, "rlnav/robot0/bridge/status")
        cmds = collect(ros_bus, layout.subscribe_key(layout.endpoint("/cmd_vel", wire.TWIST, "MS")))
        leaked = collect(bus, "0/**")
        assert wait_for(lambda: status, 15)
        ranges = np.full(360, 2.0, dtype=np.float32)
        assert wait_for(lambda: (ros.put("scan", wire.SCAN, scan_msg(time.time(), ranges)) or scans), 5)
        assert msg.decode_scan(scans[-1][0]).ranges[0] == pytest.approx(2.0)
        bus.put("rlnav/robot0/cmd_vel", msg.encode_twist(msg.Twist(0.1, 0.2)))
        assert wait_for(lambda: cmds)
        assert CODEC.deserialize(cmds[-1][0], wire.TWIST).angular.z == pytest.approx(0.2)
        assert not leaked, "ROS 2 keys must stay on the ROS side's router"
    finally:
        bus.close()
        ros_bus.close()
