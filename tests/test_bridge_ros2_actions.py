"""Nav2's FollowPath and NavigateToPose actions of `rlnav bridge ros2`, on both key layouts.

The byte layouts and hashes are checked against what rmw_zenoh and zenoh-bridge-ros2dds publish
(rmw_zenoh's docs/design.md, zenoh-plugin-ros2dds' test of a ROS action client served from Zenoh)
and a few hashes others pinned from real ROS 2 Jazzy systems. Then a real bridge process behind a
real router is driven by a client written from nav2_msgs' definitions that sends what bt_navigator
sends (Nav2 is not installable here): rejections, feedback, status, preemption, cancel, an
unreachable goal; with `-m slow`, goals driven to their end by `rlnav planner` on a stand-in robot."""

from __future__ import annotations

import math
import struct
import subprocess
import sys
import textwrap
import threading
import time

import numpy as np
import pytest
import zenoh

from conftest import REPO, wait_for
from rlnav import messages as msg
from rlnav.bus import Bus
from services.bridges.ros2 import nav2_types, wire
from services.bridges.ros2.nav2_types import CANCEL_GOAL, FOLLOW_PATH, NAVIGATE_TO_POSE
from test_bridge_ros2 import CODEC, RosSide, T, collect, header, odom_msg, path_msg, pose

SUCCEEDED, CANCELED, ABORTED = 4, 5, 6
FIBONACCI = "example_interfaces/action/Fibonacci"


# ---------------------------------------------------------------- the formats, against published examples

def test_service_hashes_match_those_published():
    """rmw_zenoh keys a service by the RIHS01 hash of its type: our service descriptions give the
    published hashes (rmw_zenoh's design.md for AddTwoInts; ZettaScale's hiroz for CancelGoal;
    swift-ros2 for Fibonacci's SendGoal; an Odometry captured on a Jazzy TurtleBot3 with Nav2)."""
    c = wire.Codec("jazzy")
    c.store.register(nav2_types.service_types("example_interfaces/srv/AddTwoInts", "int64 a\nint64 b\n",
                                              "int64 sum\n", with_event=True))
    c.store.register(nav2_types.action_types(FIBONACCI, "int32 order\n---\nint32[] sequence\n---\nint32[] sequence\n",
                                             with_event=True))
    assert c.type_hash("example_interfaces/srv/AddTwoInts") == \
        "RIHS01_e118de6bf5eeb66a2491b5bda11202e7b68f198d6f67922cf30364858239c81a"
    assert c.type_hash(CANCEL_GOAL) == "RIHS01_573d8b0a534451d7bc2ac8c5ffde8ac14b8593b7001175d0cd6516dcbeb8689a"
    assert c.type_hash(f"{FIBONACCI}_SendGoal") == \
        "RIHS01_d1a57fb2a4afe8c21e34fb10db206f16ce6729b28531141472df92277c55b557"
    assert c.type_hash(wire.ODOM) == "RIHS01_3cc97dc7fb7502f8714462c526d369e35b603cfc34d946e3f2eda2766dfec6e0"
    # rmw_zenoh's design.md: add_two_ints with ROS_DOMAIN_ID=2, its key and its server's token
    layout = wire.Layout("rmw_zenoh", c, domain=2, node="add_two_ints_server", zid="f9980ee0495eaafb3e38f0d19e2eae12")
    ep = wire.Endpoint("/add_two_ints", "example_interfaces/srv/AddTwoInts", "SS", entity_id=10)
    h = "RIHS01_e118de6bf5eeb66a2491b5bda11202e7b68f198d6f67922cf30364858239c81a"
    assert layout.key(ep) == f"2/add_two_ints/example_interfaces::srv::dds_::AddTwoInts_/{h}"
    assert layout.endpoint_token(ep) == ("@ros2_lv/2/f9980ee0495eaafb3e38f0d19e2eae12/0/10/SS/%/%/add_two_ints_server/"
                                         f"%add_two_ints/example_interfaces::srv::dds_::AddTwoInts_/{h}/::,10:,:,:,,")
    # an action's services and topics: rmw_zenoh keys them as any service or topic
    ep = layout.endpoint("/follow_path/_action/send_goal", f"{FOLLOW_PATH}_SendGoal", "SS")
    assert layout.key(ep) == (f"2/follow_path/_action/send_goal/nav2_msgs::action::dds_::FollowPath_SendGoal_/"
                              f"{c.type_hash(FOLLOW_PATH + '_SendGoal')}")
    assert wire.Layout("zenoh-bridge-ros2dds", c, namespace="bot1").key(ep) == "follow_path/_action/send_goal"


def test_action_bytes_match_zenoh_bridge_ros2dds():
    """zenoh-plugin-ros2dds' test_ros_client_zenoh_action.rs serves a ROS Fibonacci client from Zenoh
    with these structs (serde CDR, little endian, with the 4-byte header): our codec reads and writes
    the same bytes for the send_goal request and reply and the get_result reply."""
    c = wire.Codec("jazzy")
    c.store.register(nav2_types.action_types(FIBONACCI, "int32 order\n---\nint32[] sequence\n---\nint32[] sequence\n",
                                             with_event=True))
    Ty = c.types
    head = wire.CDR_LE_HEADER
    goal_id = bytes(range(1, 17))
    request = head + goal_id + struct.pack("<i", 5)                     # FibonacciSendGoal {goal_id, goal: 5}
    r = c.deserialize(request, f"{FIBONACCI}_SendGoal_Request")
    assert bytes(r.goal_id.uuid) == goal_id and r.goal.order == 5
    uuid = Ty["unique_identifier_msgs/msg/UUID"](uuid=np.frombuffer(goal_id, dtype=np.uint8).copy())
    assert c.serialize(Ty[f"{FIBONACCI}_SendGoal_Request"](goal_id=uuid, goal=Ty[f"{FIBONACCI}_Goal"](order=5)),
                       f"{FIBONACCI}_SendGoal_Request") == request
    accepted = head + b"\x01\x00\x00\x00" + struct.pack("<iI", 0, 0)    # ActionSendGoalResponse {true, 0, 0}
    resp = Ty[f"{FIBONACCI}_SendGoal_Response"](accepted=True, stamp=Ty["builtin_interfaces/msg/Time"](sec=0, nanosec=0))
    assert c.serialize(resp, f"{FIBONACCI}_SendGoal_Response") == accepted
    result = head + struct.pack("<b3xI6i", 4, 6, 0, 1, 1, 2, 3, 5)       # FibonacciResult {status: 4, [0,1,1,2,3,5]}
    res = c.deserialize(result, f"{FIBONACCI}_GetResult_Response")
    assert res.status == SUCCEEDED and list(res.result.sequence) == [0, 1, 1, 2, 3, 5]
    assert c.serialize(res, f"{FIBONACCI}_GetResult_Response") == result


@pytest.mark.parametrize("distro", ["humble", "jazzy"])
def test_each_distros_action_types_round_trip(distro):
    """Humble's results hold nothing (std_msgs/Empty), Jazzy's an error code and message; both
    distros' goals, results and feedback go through their CDR and back."""
    c = wire.Codec(distro)
    Ty = c.types
    fields = [f for f, _ in c.store.fielddefs[f"{FOLLOW_PATH}_Result"][1]]
    assert fields == (["result"] if distro == "humble" else ["result", "error_code", "error_msg"])
    goal_fields = [f for f, _ in c.store.fielddefs[f"{FOLLOW_PATH}_Goal"][1]]
    assert goal_fields[:3] == ["path", "controller_id", "goal_checker_id"]
    assert ("progress_checker_id" in goal_fields) == (distro == "jazzy")
    for name in (FOLLOW_PATH, NAVIGATE_TO_POSE):
        for part in ("SendGoal_Request", "SendGoal_Response", "GetResult_Request", "GetResult_Response",
                     "FeedbackMessage"):
            t = f"{name}_{part}"
            blank = c.deserialize(c.serialize(_zero(c, t), t), t)
            assert c.serialize(blank, t) == c.serialize(_zero(c, t), t)
    assert (c.type_hash(f"{FOLLOW_PATH}_SendGoal") == "TypeHashNotSupported") == (distro == "humble")


def _zero(c: wire.Codec, typename: str):
    """A message of ``typename`` with every field at its zero."""
    kw = {}
    for f, (kind, rest) in c.store.fielddefs[typename][1]:
        if kind == 2:                                   # a nested message
            kw[f] = _zero(c, rest)
        elif kind == 1:
            kw[f] = "" if rest[0] == "string" else (False if rest[0] == "bool" else 0)
        elif kind == 3:                                 # an array: UUID's uint8[16]
            kw[f] = np.zeros(rest[1], dtype=np.uint8)
        else:                                           # a sequence
            kw[f] = [] if rest[0][0] == 2 else np.zeros(0, dtype=np.float32 if "float" in rest[0][1][0] else np.int32)
    return c.types[typename](**kw)


def test_reply_attachment_echoes_the_request():
    """rmw_zenoh's reply: the request's sequence number and client GID, the reply's own timestamp."""
    layout = wire.Layout("rmw_zenoh", CODEC)
    request = wire.ATTACHMENT.pack(41, 1_000, 16, bytes(range(16)))
    assert wire.parse_attachment(layout.reply_attachment(request, 2_000)) == (41, 2_000, bytes(range(16)))
    assert wire.Layout("zenoh-bridge-ros2dds", CODEC).reply_attachment(None, 0) is None
    with pytest.raises(wire.WireError):
        layout.reply_attachment(b"short", 0)


# ---------------------------------------------------------------- bt_navigator's side of the actions

def uuid_of(n: int):
    return T["unique_identifier_msgs/msg/UUID"](uuid=np.full(16, n, dtype=np.uint8))


class Nav2Client:
    """An action client as rclcpp_action's, for the layout's keys: send_goal, then get_result held
    open until the goal ends; feedback and status read; cancel_goal. Goals as bt_navigator sends them."""

    def __init__(self, session: zenoh.Session, layout: wire.Layout, name: str, typename: str):
        self.session, self.layout, self.typename = session, layout, typename
        self.eps = {svc: layout.endpoint(f"{name}/_action/{svc}", t, "SC") for svc, t in
                    (("send_goal", f"{typename}_SendGoal"), ("get_result", f"{typename}_GetResult"),
                     ("cancel_goal", CANCEL_GOAL))}
        self.results: dict[int, object] = {}
        self.feedback: list = []
        self.status: list = []
        fb = layout.endpoint(f"{name}/_action/feedback", f"{typename}_FeedbackMessage", "MS")
        st = layout.endpoint(f"{name}/_action/status", wire.GOAL_STATUS_ARRAY, "MS")
        self.subs = [session.declare_subscriber(layout.key(fb), lambda s: self.feedback.append(
                         CODEC.deserialize(s.payload.to_bytes(), fb.typename))),
                     session.declare_subscriber(layout.key(st), lambda s: self.status.append(
                         CODEC.deserialize(s.payload.to_bytes(), st.typename)))]

    def call(self, svc: str, request, timeout: float = 5.0):
        """One service call: the response, or None without one (as a client times out)."""
        ep = self.eps[svc]
        att = self.layout.attachment(ep, time.time_ns()) if self.layout.rmw else bytes(16)  # ros2dds: the request id
        replies = self.session.get(self.layout.key(ep), payload=CODEC.serialize(request, ep.typename + "_Request"),
                                   attachment=att, target=zenoh.QueryTarget.ALL_COMPLETE, timeout=timeout)
        for reply in replies:
            if reply.ok is None:
                continue
            if self.layout.rmw:    # the reply is matched to its request by sequence number and GID
                seq, _, gid = wire.parse_attachment(reply.ok.attachment.to_bytes())
                assert (seq, gid) == wire.parse_attachment(att)[::2]
            return CODEC.deserialize(reply.ok.payload.to_bytes(), ep.typename + "_Response")
        return None

    def send(self, n: int, goal) -> bool:
        """send_goal for goal id ``n``; when accepted, get_result waits in a thread of its own."""
        r = self.call("send_goal", T[f"{self.typename}_SendGoal_Request"](goal_id=uuid_of(n), goal=goal))
        assert r is not None, "no reply to send_goal"
        if r.accepted:
            threading.Thread(target=self._result, args=(n,), daemon=True).start()
        return r.accepted

    def _result(self, n: int) -> None:
        r = self.call("get_result", T[f"{self.typename}_GetResult_Request"](goal_id=uuid_of(n)), timeout=120)
        self.results[n] = r

    def cancel(self, n: int):
        info = T["action_msgs/msg/GoalInfo"](goal_id=uuid_of(n), stamp=T["builtin_interfaces/msg/Time"](sec=0, nanosec=0))
        return self.call("cancel_goal", T[CANCEL_GOAL + "_Request"](goal_info=info))

    def ready(self) -> bool:
        """As wait_for_action_server: a cancel of no goal answered."""
        return self.call("cancel_goal", T[CANCEL_GOAL + "_Request"](goal_info=T["action_msgs/msg/GoalInfo"](
            goal_id=uuid_of(0), stamp=T["builtin_interfaces/msg/Time"](sec=0, nanosec=0))), timeout=1.0) is not None


def follow_path_goal(pts, frame="odom"):
    """What bt_navigator's FollowPath node sends (Jazzy's default tree's ids)."""
    return T[f"{FOLLOW_PATH}_Goal"](path=path_msg(time.time(), pts, frame), controller_id="FollowPath",
                                    goal_checker_id="general_goal_checker", progress_checker_id="progress_checker")


def navigate_goal(x, y, frame="odom"):
    return T[f"{NAVIGATE_TO_POSE}_Goal"](pose=T[wire.POSE](header=header(time.time(), frame), pose=pose(x, y)),
                                         behavior_tree="")


def map_msg(bounds, walls, res=0.05, frame="odom"):
    """A nav_msgs/OccupancyGrid as map_server publishes it (walls 100, free 0)."""
    (x0, y0), (x1, y1) = bounds
    w, h = round((x1 - x0) / res), round((y1 - y0) / res)
    cx, cy = np.meshgrid(x0 + (np.arange(w) + 0.5) * res, y0 + (np.arange(h) + 0.5) * res)
    data = np.zeros((h, w), dtype=np.int8)
    for (wx0, wy0), (wx1, wy1) in walls:
        data[(cx >= wx0) & (cx <= wx1) & (cy >= wy0) & (cy <= wy1)] = 100
    info = T["nav_msgs/msg/MapMetaData"](map_load_time=T["builtin_interfaces/msg/Time"](sec=0, nanosec=0),
                                         resolution=res, width=w, height=h, origin=pose(x0, y0))
    return T[wire.MAP](header=header(time.time(), frame), info=info, data=data.ravel())


def status_of(client: Nav2Client, n: int):
    for arr in reversed(client.status):
        for s in arr.status_list:
            if bytes(s.goal_info.goal_id.uuid) == bytes([n] * 16):
                return s.status
    return None


@pytest.mark.parametrize("layout_name", wire.LAYOUTS)
def test_nav2_actions_goals_rejections_preemption_cancel(procs, router, layout_name):
    """Bad goals rejected with the reason, the goal followed untouched; a FollowPath goal becomes the
    plan and goal on the bus with feedback and status; a new goal aborts it (as Nav2's servers end a
    preempted goal); a cancel stops the robot (CANCELED); a NavigateToPose goal behind a wall of /map
    is accepted and ABORTED with the reason. No planner: the bridge alone answers all of it."""
    bridge = procs.start("bridge", "ros2", "--connect", router, "--layout", layout_name, "--profile", "burger_sim")
    bus = Bus(connect=[router])
    try:
        layout = wire.Layout(layout_name, CODEC, zid="eeee", node="bt_navigator")
        ros = RosSide(bus, layout)
        out = {k: collect(bus, f"rlnav/robot0/{k}") for k in ("plan", "goal", "goal/cancel", "bridge/status")}
        follow = Nav2Client(bus.session, layout, "/follow_path", FOLLOW_PATH)
        nav = Nav2Client(bus.session, layout, "/navigate_to_pose", NAVIGATE_TO_POSE)
        cmds = collect(bus, layout.subscribe_key(layout.endpoint("/cmd_vel", wire.TWIST, "MS")))
        assert wait_for(follow.ready, 20, step=0.2) and nav.ready()
        if layout_name == "rmw_zenoh":   # as a Jazzy bt_navigator's (captured by others): SS, mangled name
            tokens = [str(r.ok.key_expr) for r in bus.session.liveliness().get("@ros2_lv/0/**", timeout=3)]
            for svc, typ in (("send_goal", "nav2_msgs::action::dds_::NavigateToPose_SendGoal_"),
                             ("get_result", "nav2_msgs::action::dds_::NavigateToPose_GetResult_"),
                             ("cancel_goal", "action_msgs::srv::dds_::CancelGoal_")):
                assert any(f"/SS/%/%/rlnav_bridge/%navigate_to_pose%_action%{svc}/{typ}/RIHS01_" in t
                           for t in tokens), tokens
            assert any("/MP/%/%/rlnav_bridge/%follow_path%_action%feedback/nav2_msgs::action::dds_::"
                       "FollowPath_FeedbackMessage_/" in t for t in tokens)
        stop = threading.Event()

        def robot():        # at rest at the origin, as a robot's odometry says at 20 Hz
            while not stop.is_set():
                ros.put("/odom", wire.ODOM, odom_msg(time.time(), 0.0, 0.0, 0.0, 0.0, 0.0))
                time.sleep(0.05)
        threading.Thread(target=robot, daemon=True).start()
        assert wait_for(lambda: out["bridge/status"] and msg.unpack(out["bridge/status"][-1][0])["forwarded"].get("odom"))

        def rejections():
            return " | ".join(msg.unpack(out["bridge/status"][-1][0]).get("rejections", []))
        bad = [(follow, follow_path_goal([]), "path is empty"),
               (follow, follow_path_goal([(0.5, 0.0), (float("nan"), 1.0)]), "non-finite"),
               (follow, follow_path_goal([(0.5, 0.0)], frame="camera"), "'camera' is neither"),
               (follow, follow_path_goal([(0.5, 0.0)], frame="map"), "map -> odom"),
               (nav, navigate_goal(float("nan"), 0.0), "non-finite")]
        for n, (client, goal, why) in enumerate(bad, start=1):
            assert client.send(n, goal) is False
        assert wait_for(lambda: all(why in rejections() for _, _, why in bad), 5), rejections()

        # FollowPath as bt_navigator sends it: the path is the plan, its end the goal
        path = [(0.0, 0.0), (1.0, 0.0), (2.0, 0.0)]
        assert follow.send(10, follow_path_goal(path))
        assert wait_for(lambda: out["plan"] and len(msg.decode_path(out["plan"][-1][0]).points) == 3)
        np.testing.assert_allclose(msg.decode_path(out["plan"][-1][0]).points, path)
        assert wait_for(lambda: out["goal"])                   # its own sample, which may come second
        assert msg.decode_goal(out["goal"][-1][0]).x == pytest.approx(2.0)
        assert wait_for(lambda: follow.feedback and status_of(follow, 10) == 2)      # EXECUTING
        fb = follow.feedback[-1]
        assert bytes(fb.goal_id.uuid) == bytes([10] * 16) and fb.feedback.distance_to_goal == pytest.approx(2.0)
        assert follow.send(11, follow_path_goal([(0.0, 0.0)], frame="camera")) is False   # bad: 10 goes on
        assert 10 not in follow.results

        # a new goal (bt_navigator's replanning sends one each second) ends the one followed
        assert follow.send(12, follow_path_goal([(0.0, 0.0), (0.0, 1.5)]))
        assert wait_for(lambda: 10 in follow.results, 5)
        r = follow.results[10]
        assert r.status == ABORTED and r.result.error_code == 0 and "preempted" in r.result.error_msg, r
        # cancel: the robot is stopped, the planner told to drop its goal
        n_cancel = len(out["goal/cancel"])
        c = follow.cancel(12)
        assert c.return_code == 0 and [bytes(g.goal_id.uuid) for g in c.goals_canceling] == [bytes([12] * 16)]
        assert wait_for(lambda: 12 in follow.results, 5) and follow.results[12].status == CANCELED
        assert wait_for(lambda: len(out["goal/cancel"]) > n_cancel)
        assert wait_for(lambda: cmds and CODEC.deserialize(cmds[-1][0], wire.TWIST).linear.x == 0.0)
        assert follow.cancel(12).return_code == 3                 # ERROR_GOAL_TERMINATED
        assert follow.cancel(99).return_code == 2                 # ERROR_UNKNOWN_GOAL_ID
        assert wait_for(lambda: status_of(follow, 12) == CANCELED and status_of(follow, 10) == ABORTED)

        # NavigateToPose behind a wall of the map: no path, ABORTED with the reason
        m = map_msg([[-1.0, -1.5], [3.0, 1.5]], [[[1.5, -1.5], [1.7, 1.5]]])
        assert wait_for(lambda: ros.put("/map", wire.MAP, m) or
                        msg.unpack(out["bridge/status"][-1][0])["forwarded"].get("map"), 10, step=0.3)
        assert nav.send(20, navigate_goal(2.5, 0.0))
        assert wait_for(lambda: 20 in nav.results, 5)
        r = nav.results[20]
        assert r.status == ABORTED and r.result.error_msg.startswith("no plan: no path"), r
        assert r.result.error_code == 9000
        # beside the wall: a path round it, planned by the bridge (the same navfn as move_base's)
        assert nav.send(21, navigate_goal(0.8, 1.0))
        assert wait_for(lambda: nav.feedback and bytes(nav.feedback[-1].goal_id.uuid) == bytes([21] * 16))
        f = nav.feedback[-1].feedback
        assert f.current_pose.header.frame_id == "odom" and f.distance_remaining >= math.hypot(0.8, 1.0) - 1e-6
        assert all(x < 1.5 - 0.105 for x, _ in msg.decode_path(out["plan"][-1][0]).points)
        # a goal from RViz on /goal_pose (what bt_navigator also takes) preempts it
        ros.put("/goal_pose", wire.POSE, T[wire.POSE](header=header(time.time(), "odom"), pose=pose(0.5, 0.5)))
        assert wait_for(lambda: 21 in nav.results, 5) and "/goal_pose" in nav.results[21].result.error_msg
        # junk on each service (not CDR, or no attachment where rmw_zenoh needs one): refused, no crash
        for ep in follow.eps.values():
            for payload in (b"\x00\x01\x00\x00\xff", b"junk"):
                list(bus.session.get(layout.key(ep), payload=payload, timeout=1.0))
        r = follow.call("send_goal", T[f"{FOLLOW_PATH}_SendGoal_Request"](goal_id=uuid_of(30), goal=follow_path_goal(
            [(0.0, 0.5)])))
        assert r.accepted and bridge.poll() is None
        stop.set()
    finally:
        bus.close()


# ---------------------------------------------------------------- to the end, on a stand-in robot

# A ROS 2 robot on the layout's keys: /odom and /scan at 20 Hz from /cmd_vel integrated (stopping
# when commands stop for 0.5 s), an empty world.
ROBOT = textwrap.dedent("""
    import math, sys, time, numpy as np
    from rlnav.bus import Bus
    from services.bridges.ros2 import wire
    sys.path.insert(0, "tests")
    from test_bridge_ros2 import CODEC, RosSide, odom_msg, scan_msg
    bus = Bus(connect=[sys.argv[1]])
    layout = wire.Layout(sys.argv[2], CODEC, zid="dddd", node="robot")
    ros = RosSide(bus, layout)
    cmd = {"v": 0.0, "w": 0.0, "at": -1e9}
    def on_cmd(s):
        t = CODEC.deserialize(s.payload.to_bytes(), wire.TWIST)
        cmd.update(v=t.linear.x, w=t.angular.z, at=time.monotonic())
    bus.session.declare_subscriber(layout.subscribe_key(layout.endpoint("/cmd_vel", wire.TWIST, "MS")), on_cmd)
    x = y = yaw = 0.0
    dt = 0.05
    t_next = time.monotonic()
    while True:
        t_next += dt
        time.sleep(max(0.0, t_next - time.monotonic()))
        v, w = (cmd["v"], cmd["w"]) if time.monotonic() - cmd["at"] < 0.5 else (0.0, 0.0)
        x += v * math.cos(yaw) * dt
        y += v * math.sin(yaw) * dt
        yaw = math.atan2(math.sin(yaw + w * dt), math.cos(yaw + w * dt))
        now = time.time()
        ros.put("/odom", wire.ODOM, odom_msg(now, x, y, yaw, v, w))
        ros.put("/scan", wire.SCAN, scan_msg(now, np.full(360, np.inf, dtype=np.float32)))
""")


@pytest.mark.slow
@pytest.mark.parametrize("layout_name", wire.LAYOUTS)
def test_nav2_actions_drive_a_robot_to_the_end(procs, router, layout_name):
    """FollowPath as bt_navigator sends it ends SUCCEEDED where its path ends, then a NavigateToPose
    goal (the bridge's own path) SUCCEEDED: the robot, the bridge and `rlnav planner --planner dwa`
    as separate processes on one router."""
    robot = subprocess.Popen([sys.executable, "-c", ROBOT, router, layout_name], cwd=REPO, start_new_session=True)
    procs.procs.append(robot)
    procs.start("bridge", "ros2", "--connect", router, "--layout", layout_name, "--profile", "burger_sim")
    procs.start("planner", "--planner", "dwa", "--profile", "burger_sim", "--connect", router)
    bus = Bus(connect=[router])
    try:
        layout = wire.Layout(layout_name, CODEC, zid="eeee", node="bt_navigator")
        odom = collect(bus, "rlnav/robot0/odom")
        local = collect(bus, "rlnav/robot0/planner/local")
        follow = Nav2Client(bus.session, layout, "/follow_path", FOLLOW_PATH)
        nav = Nav2Client(bus.session, layout, "/navigate_to_pose", NAVIGATE_TO_POSE)
        assert wait_for(follow.ready, 30, step=0.2) and wait_for(lambda: odom and local, 60)
        t0 = time.monotonic()
        assert follow.send(1, follow_path_goal([(0.0, 0.0), (0.5, 0.25), (1.0, 0.5)]))
        assert wait_for(lambda: 1 in follow.results, 60), follow.feedback[-1:]
        r = follow.results[1]
        o = msg.decode_odom(odom[-1][0])
        assert r.status == SUCCEEDED and r.result.error_code == 0, r
        assert math.hypot(o.x - 1.0, o.y - 0.5) <= 0.25, o
        assert max(f.feedback.speed for f in follow.feedback) > 0.1
        assert follow.feedback[-1].feedback.distance_to_goal < follow.feedback[0].feedback.distance_to_goal
        print(f"{layout_name}: FollowPath SUCCEEDED in {time.monotonic() - t0:.1f} s at ({o.x:.2f}, {o.y:.2f})")
        t0 = time.monotonic()
        assert nav.send(2, navigate_goal(0.0, -0.5))
        assert wait_for(lambda: 2 in nav.results, 60), nav.feedback[-1:]
        o = msg.decode_odom(odom[-1][0])
        assert nav.results[2].status == SUCCEEDED and math.hypot(o.x, o.y + 0.5) <= 0.25, (nav.results[2], o)
        print(f"{layout_name}: NavigateToPose SUCCEEDED in {time.monotonic() - t0:.1f} s at ({o.x:.2f}, {o.y:.2f})")
    finally:
        bus.close()
