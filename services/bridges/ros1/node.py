"""The ROS 1 bridge node (rospy): robot topics <-> ``rlnav/<robot>/...`` keys (docs/bridges.md).

ROS -> rlnav: ``/scan`` (sensor_msgs/LaserScan), ``/odom`` (nav_msgs/Odometry), the global plan
(nav_msgs/Path) and ``/move_base_simple/goal`` (geometry_msgs/PoseStamped); ``/tf`` for ``map -> odom``,
``/tf_static`` for where the laser sits on the base. Every name is resolved in ``--namespace``
(:func:`resolve_names`); the node itself is in it, so one bridge per robot runs on one master.
rlnav -> ROS: ``cmd_vel`` (geometry_msgs/Twist) and the planner's goal status (std_msgs/String);
for RViz, the planner's local plan (nav_msgs/Path) and what it sees and chose
(visualization_msgs/MarkerArray). ``move_base``'s action: services/bridges/ros1/move_base.py.

Faults: an unmappable message is dropped and counted (``rlnav/<robot>/bridge/status``); a Zenoh router
that is not there yet or restarts is waited for (client mode reconnects by itself); a ROS master that
restarts has forgotten this node, so the node re-executes itself to register anew with the new one.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import threading
import time

import rosgraph
import rospy
from geometry_msgs.msg import Point, PoseStamped, Twist as RosTwist, Vector3
from nav_msgs.msg import OccupancyGrid, Odometry, Path as RosPath
from sensor_msgs.msg import LaserScan
from std_msgs.msg import ColorRGBA, Header, String
from tf2_msgs.msg import TFMessage
from visualization_msgs.msg import Marker, MarkerArray

from rlnav import messages as msg
from rlnav.bus import Bus
from rlnav.protocol import RobotKeys
from rlnav.runtime import stop_on_signals
from services.bridges import core
from rlnav.control.plugin import scan_points_world
from services.bridges.bridge import Bridge
from services.bridges.navigate import GoalPlanner
from services.bridges.ros1.move_base import MoveBaseServer, pose_msg
from services.bridges.rosenv import ARGS_ENV
from rlnav.log import log

MARKER_LIFETIME_S = 1.0   # markers vanish when the planner stops sending what it sees
PERIOD_S = 0.1            # the bridge's own loop: republishing, watchdog (the control period)
RESTART_EXIT = 75         # never returned: the node re-executes itself instead


def resolve_names(args) -> argparse.Namespace:
    """``args`` with every topic and the action's name fully qualified in ``args.namespace``, as ROS
    resolves a node's names (core.ros_name). Without a namespace the action's name is left to rospy,
    as it always was (a ROS_NAMESPACE in the environment moves it, and only it)."""
    names = {k: core.ros_name(args.namespace, v) for k, v in vars(args).items()
             if k.endswith("_topic") or (k == "action_name" and args.namespace)}
    return argparse.Namespace(**{**vars(args), **names})


class MasterWatch:
    """Notices a restarted ROS master: its pid or ``/run_id`` differs from the one we registered with."""

    def __init__(self, caller_id: str):
        self.master = rosgraph.Master(caller_id)
        self.identity = self.read()
        self.lost = self.identity is None

    def read(self):
        try:
            return self.master.getPid(), self.master.getParam("/run_id")
        except Exception:
            return None

    def restarted(self) -> bool:
        now = self.read()
        if now is None:
            if not self.lost:
                rospy.logwarn("rlnav bridge: ROS master lost; waiting for it")
            self.lost = True
            return False
        if self.identity is None:
            self.identity = now
        return now != self.identity


class Ros1Bridge(Bridge):
    name = "ros1"

    def __init__(self, args, bus: Bus):
        self.args, self.bus, self.keys = args, bus, RobotKeys(args.robot)
        self.core = core.BridgeCore(core.config_from_args(args))
        self.goal_planner = GoalPlanner(self.core)
        self.lock = threading.Lock()          # rospy runs each subscription on its own thread
        self.cmd_pub = rospy.Publisher(args.cmd_topic, RosTwist, queue_size=1)
        self.status_pub = rospy.Publisher(args.status_topic, String, queue_size=4, latch=True)
        self.local_pub = rospy.Publisher(args.local_plan_topic, RosPath, queue_size=1)
        self.markers_pub = rospy.Publisher(args.markers_topic, MarkerArray, queue_size=1)
        plan_sub = rospy.Subscriber(args.plan_topic, RosPath, self.guard("plan", self.on_plan), queue_size=1)
        self.move_base = None
        if args.move_base:
            self.move_base = MoveBaseServer(self, args.action_name, plan_sub, args.global_plan_topic)
            on_goal = self.move_base.on_topic_goal
        else:
            on_goal = self.guard("goal", self.on_goal)
        self.subs = [
            rospy.Subscriber(args.scan_topic, LaserScan, self.guard("scan", self.on_scan), queue_size=1),
            rospy.Subscriber(args.odom_topic, Odometry, self.guard("odom", self.on_odom), queue_size=1),
            plan_sub,
            rospy.Subscriber(args.goal_topic, PoseStamped, on_goal, queue_size=1),
            rospy.Subscriber(args.tf_topic, TFMessage, self.guard("tf", self.core.mapper.tf), queue_size=16),
            rospy.Subscriber(args.tf_static_topic, TFMessage, self.guard("tf_static", self.core.mapper.tf_static),
                             queue_size=16),
            rospy.Subscriber(args.map_topic, OccupancyGrid, self.guard("map", self.goal_planner.set_map), queue_size=1),
        ]
        bus.on(self.keys.cmd_vel, msg.decode_twist, self.on_cmd, maxsize=4)
        # The goal's status from the planner: its own goal_status if it sends one, else its state.
        bus.on(self.keys.goal_status, core.decode_status_reason, self.on_planner_status, maxsize=8)
        bus.on(self.keys.planner_state, core.decode_status_reason, self.on_planner_status, maxsize=8)
        bus.on(self.keys.planner_local, core.decode_local, self.on_local, maxsize=2)

    def warn(self, text: str) -> None:
        rospy.logwarn(f"rlnav bridge {self.name}: {text}")

    # guard, ROS -> rlnav, on_cmd, on_planner_status, tick and status: bridge.Bridge

    # ------------------------------------------------------------ rlnav -> ROS

    def send(self, v: float, w: float) -> None:
        self.cmd_pub.publish(RosTwist(linear=Vector3(v, 0.0, 0.0), angular=Vector3(0.0, 0.0, w)))

    def publish_status(self, change: str | None) -> None:
        if change is not None:
            self.status_pub.publish(String(data=change))

    def extra_status(self) -> dict:
        return {"master": rosgraph.get_master_uri()}

    def tick(self) -> None:
        super().tick()
        if self.move_base is not None:
            self.move_base.update()

    def on_local(self, key, d: dict) -> None:
        """planner/local as RViz draws it: the local plan, and markers of the scan's returns, the
        obstacles the planner sees (its costmap's marks) and the command it chose."""
        with self.lock:
            scan, odom = self.core.scan, self.core.odom
        # the planner's frame is the odometry's, which this bridge named (with its TF prefix)
        h = Header(stamp=rospy.Time.from_sec(d["stamp"]), frame_id=d["frame_id"])
        plan = d["plan"]
        yaws = [math.atan2(*(b - a)[::-1]) for a, b in zip(plan[:-1], plan[1:])] + [d["pose"][2]]
        self.local_pub.publish(RosPath(header=h, poses=[PoseStamped(header=h, pose=pose_msg(x, y, yaw))
                                                        for (x, y), yaw in zip(plan, yaws)]))
        x, y, yaw = d["pose"]
        v, w = d["cmd"]
        life = rospy.Duration(MARKER_LIFETIME_S)

        def marker(ns, kind, rgba, scale, **kw) -> Marker:
            return Marker(header=h, ns=ns, id=0, type=kind, action=Marker.ADD, scale=Vector3(*scale),
                          color=ColorRGBA(*rgba), lifetime=life, pose=kw.pop("pose", pose_msg(0.0, 0.0, 0.0)), **kw)

        pts = lambda a: [Point(float(px), float(py), 0.05) for px, py in a]
        scan_pts = scan_points_world(scan, (odom.x, odom.y, odom.yaw)) if scan is not None and odom is not None else []
        heading = yaw if v >= 0 else yaw + math.pi
        above = pose_msg(x, y, 0.0)
        above.position.z = 0.4
        self.markers_pub.publish(MarkerArray(markers=[
            marker("scan", Marker.POINTS, (1.0, 0.1, 0.1, 1.0), (0.04, 0.04, 0.0), points=pts(scan_pts)),
            marker("obstacles", Marker.CUBE_LIST, (1.0, 0.6, 0.0, 0.5), (0.05, 0.05, 0.05), points=pts(d["obstacles"])),
            marker("action", Marker.ARROW, (0.1, 0.9, 0.2, 1.0), (max(abs(v), 0.05), 0.03, 0.03),
                   pose=pose_msg(x, y, heading)),
            marker("action_text", Marker.TEXT_VIEW_FACING, (1.0, 1.0, 1.0, 1.0), (0.0, 0.0, 0.15),
                   pose=above, text=f"{d['status']} v={v:.2f} m/s w={w:.2f} rad/s"),
        ]))


def run(args) -> int:
    args = resolve_names(args)
    stop = stop_on_signals()
    # Our own signal handlers: rospy's would end the process without a last zero command.
    rospy.init_node(args.node_name, anonymous=False, disable_signals=True)
    bus = Bus.from_args(args)      # waits for a router that is not up yet
    bridge = Ros1Bridge(args, bus)
    watch = MasterWatch(rospy.get_name())
    rospy.loginfo(f"rlnav bridge ros1: robot={args.robot} node={rospy.get_name()} tf_prefix={args.tf_prefix or '-'} "
                  f"master={rosgraph.get_master_uri()} "
                  f"scan={args.scan_topic} odom={args.odom_topic} plan={args.plan_topic} goal={args.goal_topic} "
                  f"cmd={args.cmd_topic} profile={args.profile}")
    log.info(f"bridge ros1 up: robot={args.robot} node={rospy.get_name()} tf_prefix={args.tf_prefix or '-'}")
    next_check = next_status = time.monotonic()
    restart = False
    try:
        while not stop.is_set():
            stop.wait(PERIOD_S)
            bridge.tick()
            now = time.monotonic()
            if now >= next_status:
                bus.put(bridge.keys.bridge_status, msg.pack(bridge.status()))
                next_status = now + 1.0
            if now >= next_check:
                next_check = now + args.master_check
                if watch.restarted():
                    restart = True
                    break
    finally:
        bridge.send(0.0, 0.0)       # existing ROS connections outlive the master: stop the robot
        bus.close()
    if restart:
        log.warning("bridge ros1: ROS master restarted; registering anew")
        rospy.signal_shutdown("master restarted")
        os.execv(sys.executable, [sys.executable, "-m", "services.bridges.ros1.node"])
    rospy.signal_shutdown("stopped")
    return 0


def main() -> int:
    raw = os.environ.get(ARGS_ENV)
    if raw is None:
        print(f"run this node as `rlnav bridge ros1 ...` (it passes the options in ${ARGS_ENV})", file=sys.stderr)
        return 2
    return run(argparse.Namespace(**json.loads(raw)))


if __name__ == "__main__":
    sys.exit(main())
