"""The ROS 2 bridge (``rlnav bridge ros2``): a ROS 2 robot's topics, CDR over Zenoh, <-> rlnav keys.

The robot reaches the Zenoh network through ``zenoh-bridge-ros2dds`` (DDS robots) or runs ``rmw_zenoh``
itself; this process needs no ROS 2 installation. ROS -> rlnav: ``/scan``, ``/odom``, ``/plan``,
``/goal_pose`` (Nav2's names; under ``--namespace``, ``/bot1/scan`` ...), ``/tf`` for ``map -> odom``
and ``/tf_static`` for the laser's place on the base (live samples only: a bridge started after the
robot's static broadcaster uses the profile's laser offset until it is published again), ``/map`` for
the goals it plans; rlnav -> ROS: ``/cmd_vel`` (Twist, or TwistStamped) and the goal's status on
``/rlnav/goal_status`` (std_msgs/String). Nav2's ``FollowPath`` and ``NavigateToPose`` actions: actions.py. Unmappable samples are dropped and counted
(``rlnav/<robot>/bridge/status``); Zenoh client sessions reconnect by themselves.
"""

from __future__ import annotations

import sys
import threading
import time

import zenoh

from rlnav import messages as msg
from rlnav.bus import Bus
from rlnav.protocol import RobotKeys
from rlnav.runtime import stop_on_signals
from services.bridges import core
from services.bridges.bridge import Bridge
from services.bridges.navigate import GoalPlanner
from services.bridges.ros2 import wire
from services.bridges.ros2.actions import Nav2Actions
from rlnav.log import log

PERIOD_S = 0.1


class Ros2Bridge(Bridge):
    """Both sides on Zenoh: ``bus`` carries the rlnav keys, ``ros`` the ROS 2 ones (often the same)."""
    name = "ros2"

    def __init__(self, args, bus: Bus, ros: Bus):
        self.args, self.bus, self.ros, self.keys = args, bus, ros, RobotKeys(args.robot)
        self.actions: Nav2Actions | None = None
        self.core = core.BridgeCore(core.config_from_args(args))
        self.goal_planner = GoalPlanner(self.core)
        self.lock = threading.Lock()
        self.codec = wire.Codec(args.distro)
        self.layout = wire.Layout(args.layout, self.codec, args.domain, args.namespace, args.node_name,
                                  zid=str(ros.session.info.zid()))
        self.cmd_type = wire.TWIST_STAMPED if args.twist_stamped else wire.TWIST
        self.cmd_ep = self.layout.endpoint(args.cmd_topic, self.cmd_type, "MP")
        self.status_ep = self.layout.endpoint(args.status_topic, wire.STRING, "MP")
        inputs = [(args.scan_topic, wire.SCAN, "scan", self.on_scan),
                  (args.odom_topic, wire.ODOM, "odom", self.on_odom),
                  (args.plan_topic, wire.PATH, "plan", self.on_plan),
                  (args.goal_topic, wire.POSE, "goal", self.on_goal),
                  (args.tf_topic, wire.TF, "tf", self.core.mapper.tf),
                  (args.tf_static_topic, wire.TF, "tf_static", self.core.mapper.tf_static),
                  (args.map_topic, wire.MAP, "map", self.goal_planner.set_map)]
        self.tokens = []
        self.pubs: dict[str, zenoh.Publisher] = {}
        if self.layout.rmw:
            self.tokens.append(ros.session.liveliness().declare_token(self.layout.node_token()))
            for ep in (self.cmd_ep, self.status_ep):
                self.tokens.append(ros.session.liveliness().declare_token(self.layout.endpoint_token(ep)))
        self.input_keys = {}
        for topic, typename, name, fn in inputs:
            ep = self.layout.endpoint(topic, typename, "MS")
            if self.layout.rmw:
                self.tokens.append(ros.session.liveliness().declare_token(self.layout.endpoint_token(ep)))
            key = self.layout.subscribe_key(ep)
            self.input_keys[name] = key
            handle = self.guard(name, fn)
            ros.on(key, self._decoder(typename, name), lambda _key, m, handle=handle: handle(m),
                   maxsize=16 if name.startswith("tf") else 2)
        self.actions = (Nav2Actions(self, args.follow_path_action, args.navigate_action)
                        if args.follow_path_action or args.navigate_action else None)
        bus.on(self.keys.cmd_vel, msg.decode_twist, self.on_cmd, maxsize=4)
        # the planner's reason travels with its status: an action's goal ends with it
        bus.on(self.keys.goal_status, core.decode_status_reason, self.on_planner_status, maxsize=8)
        bus.on(self.keys.planner_state, core.decode_status_reason, self.on_planner_status, maxsize=8)

    def _decoder(self, typename: str, topic: str):
        def decode(data: bytes):
            try:
                return self.codec.deserialize(data, typename)
            except wire.WireError:
                with self.lock:
                    self.core.drop(topic)
                raise  # the bus logs and counts it by key too
        return decode

    # guard, ROS -> rlnav, on_cmd, on_planner_status, tick and status: bridge.Bridge

    def on_plan(self, m) -> None:
        if self.actions is not None and self.actions.active:
            return          # a FollowPath or NavigateToPose goal's path wins over /plan (Nav2's planner's)
        super().on_plan(m)

    def tick(self) -> None:
        super().tick()
        if self.actions is not None:
            self.actions.update()

    # ------------------------------------------------------------ rlnav -> ROS

    def put_ros(self, ep: wire.Endpoint, ros_msg) -> None:
        now_ns = time.time_ns()
        payload = self.codec.serialize(ros_msg, ep.typename)
        att = self.layout.attachment(ep, now_ns)
        key = self.layout.key(ep)
        pub = self.pubs.get(key)
        if pub is None:  # our own publishers: the shared Bus.put has no attachment
            pub = self.pubs[key] = self.ros.session.declare_publisher(
                key, express=True, congestion_control=zenoh.CongestionControl.DROP)
        pub.put(payload, attachment=att)

    def twist_msg(self, v: float, w: float):
        T = self.codec.types
        V3 = T["geometry_msgs/msg/Vector3"]
        twist = T[wire.TWIST](linear=V3(x=float(v), y=0.0, z=0.0), angular=V3(x=0.0, y=0.0, z=float(w)))
        if self.cmd_type == wire.TWIST:
            return twist
        now = time.time_ns()
        stamp = T["builtin_interfaces/msg/Time"](sec=now // 1_000_000_000, nanosec=now % 1_000_000_000)
        header = T["std_msgs/msg/Header"](stamp=stamp, frame_id=core.prefixed(self.args.tf_prefix, "base_link"))
        return T[wire.TWIST_STAMPED](header=header, twist=twist)

    def send(self, v: float, w: float) -> None:
        self.put_ros(self.cmd_ep, self.twist_msg(v, w))

    def publish_status(self, change: str | None) -> None:
        if change is not None:
            self.put_ros(self.status_ep, self.codec.types[wire.STRING](data=change))

    def extra_status(self) -> dict:
        return {"layout": self.layout.name, "inputs": self.input_keys, "cmd_key": self.layout.key(self.cmd_ep),
                **(self.actions.status() if self.actions is not None else {})}

    def close(self) -> None:
        if self.actions is not None:
            self.actions.close()
        for t in self.tokens:
            try:
                t.undeclare()
            except Exception:
                pass


def run(args) -> int:
    try:
        wire.Layout(args.layout, wire.Codec(args.distro))
    except (ValueError, KeyError) as e:
        print(f"rlnav bridge ros2: {e}", file=sys.stderr)
        return 2
    stop = stop_on_signals()
    bus = Bus.from_args(args)      # waits for a router that is not up yet
    ros = Bus(connect=args.ros_connect) if args.ros_connect else bus
    bridge = Ros2Bridge(args, bus, ros)
    log.info(f"bridge ros2 up: robot={args.robot} layout={args.layout} namespace={args.namespace or '-'} "
             f"tf_prefix={args.tf_prefix or '-'} cmd={bridge.layout.key(bridge.cmd_ep)} ({bridge.cmd_type})")
    next_status = time.monotonic()
    try:
        while not stop.is_set():
            stop.wait(PERIOD_S)
            bridge.tick()
            if time.monotonic() >= next_status:
                bus.put(bridge.keys.bridge_status, msg.pack(bridge.status()))
                next_status = time.monotonic() + 1.0
    finally:
        bridge.send(0.0, 0.0)
        bridge.close()
        if ros is not bus:
            ros.close()
        bus.close()
    return 0
