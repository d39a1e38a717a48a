"""``rlnav bridge ros1|ros2``: a hardware bridge stands where the simulator stands (docs/bridges.md).

``ros1`` is a rospy node: it runs under a Python that has both Debian's rospy and zenoh, ``.venv-ros``
(made on demand, see ``rosenv.py``), into which this command re-executes itself. ``ros2`` speaks CDR
over Zenoh directly (rosbags), as ``zenoh-bridge-ros2dds`` or ``rmw_zenoh`` lay the keys out.
"""

from __future__ import annotations

import argparse
import sys

from rlnav.bus import add_bus_args
from rlnav.profile import add_profile_argument, profile_name
from services.bridges.core import CMD_TIMEOUT_S, GOAL_TIMEOUT_S, ROS2_LAYOUTS, check_name



def _common(p: argparse.ArgumentParser, plan_topic: str, goal_topic: str, tf_topics: tuple[str, str]) -> None:
    """The options of both bridges. Topic names are ROS names: relative ones (the defaults) go under
    ``--namespace``, an absolute one (``/map``) stays as given."""
    add_bus_args(p)
    p.add_argument("--namespace", default="",
                   help="ROS namespace of the robot's topics and actions (bot1: /bot1/scan, /bot1/cmd_vel ...)")
    p.add_argument("--tf-prefix", default="",
                   help="TF prefix of the robot's frames (bot1: bot1/odom, bot1/base_footprint ...; "
                        "the map frame stays as --map-frame says)")
    add_profile_argument(p, "turtlebot3_burger", "robot profile: commands are clamped into its velocity limits, "
                                                 "its laser offset applies where /tf_static has none")
    p.add_argument("--odom-frame", default="odom",
                   help="frame of odom (after --tf-prefix); what the planner is given everything in")
    p.add_argument("--map-frame", default="map",
                   help="a plan or goal in this frame is moved into odom's with map -> odom from /tf")
    p.add_argument("--scan-frame", action="append", default=[], metavar="FRAME",
                   help="accepted LaserScan frame, after --tf-prefix (repeatable; default: any)")
    p.add_argument("--max-nan-fraction", type=float, default=0.25,
                   help="drop a scan with more NaN beams than this fraction (a faulty sensor)")
    p.add_argument("--cmd-timeout", type=float, default=CMD_TIMEOUT_S,
                   help="seconds without cmd_vel from the planner after which the bridge sends zeros itself")
    p.add_argument("--scan-topic", default="scan")
    p.add_argument("--odom-topic", default="odom")
    p.add_argument("--plan-topic", default=plan_topic, help="global plan, nav_msgs/Path")
    p.add_argument("--goal-topic", default=goal_topic, help="goal, geometry_msgs/PoseStamped")
    p.add_argument("--cmd-topic", default="cmd_vel")
    p.add_argument("--tf-topic", default=tf_topics[0], help="where map -> odom is read when a plan comes in the map frame")
    p.add_argument("--tf-static-topic", default=tf_topics[1],
                   help="where base_footprint -> the scan's frame is read (else the profile's laser offset)")
    p.add_argument("--status-topic", default="rlnav/goal_status",
                   help="the planner's goal status (active, reached, failed) as std_msgs/String")
    p.add_argument("--goal-timeout", type=float, default=GOAL_TIMEOUT_S,
                   help="seconds after which a goal not reached has failed")
    p.add_argument("--node-name", default="rlnav_bridge")


def add_arguments(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="bridge", metavar="ros1|ros2")
    sub.required = True
    r1 = sub.add_parser("ros1", help="rospy node (ROS 1 master, e.g. TurtleBot3 on Noetic)")
    # ROS 1's tf is one tree for all robots (tf_prefix'ed frames): /tf stays outside the namespace.
    _common(r1, plan_topic="move_base/NavfnROS/plan", goal_topic="move_base_simple/goal", tf_topics=("/tf", "/tf_static"))
    r1.add_argument("--master-check", type=float, default=1.0,
                    help="seconds between checks that the ROS master is the one registered with")
    r1.add_argument("--move-base", action=argparse.BooleanOptionalAction, default=True,
                    help="serve move_base's action (move_base_msgs/MoveBaseAction); off where move_base runs")
    r1.add_argument("--action-name", default="move_base", help="the action's name")
    r1.add_argument("--map-topic", default="map",
                    help="nav_msgs/OccupancyGrid the action's goals are planned on (navfn); none: a straight line")
    r1.add_argument("--global-plan-topic", default="rlnav/global_plan",
                    help="the path the bridge planned for the action's goal, nav_msgs/Path (latched)")
    r1.add_argument("--local-plan-topic", default="rlnav/local_plan", help="the planner's local plan, nav_msgs/Path")
    r1.add_argument("--markers-topic", default="rlnav/markers",
                    help="visualization_msgs/MarkerArray: scan, the planner's obstacles, its command")
    r2 = sub.add_parser("ros2", help="CDR over Zenoh (zenoh-bridge-ros2dds or rmw_zenoh), e.g. Nav2 on Jazzy")
    # Nav2's multi-robot launch files remap /tf into each robot's namespace: tf is relative here.
    _common(r2, plan_topic="plan", goal_topic="goal_pose", tf_topics=("tf", "tf_static"))
    r2.add_argument("--layout", choices=ROS2_LAYOUTS, default=ROS2_LAYOUTS[0], help="how ROS 2 topics map to Zenoh keys")
    r2.add_argument("--domain", type=int, default=0, help="ROS_DOMAIN_ID (rmw_zenoh layout)")
    r2.add_argument("--distro", choices=("jazzy", "humble"), default="jazzy",
                    help="ROS 2 distribution whose message definitions (and RIHS01 hashes) to use")
    r2.add_argument("--twist-stamped", action="store_true",
                    help="send geometry_msgs/TwistStamped on cmd_vel (Nav2 on Jazzy can use it)")
    r2.add_argument("--follow-path-action", default="follow_path",
                    help="serve Nav2's FollowPath action here, as its controller server does ('': not served)")
    r2.add_argument("--navigate-action", default="navigate_to_pose",
                    help="serve Nav2's NavigateToPose action here ('': not served, e.g. where bt_navigator runs)")
    r2.add_argument("--map-topic", default="map",
                    help="nav_msgs/OccupancyGrid NavigateToPose goals are planned on (navfn); none: a straight line")
    r2.add_argument("--ros-connect", action="append", default=None, metavar="ENDPOINT",
                    help="a separate Zenoh endpoint for the ROS side (e.g. the robot's rmw_zenohd); "
                         "default: the same session as the rlnav keys")


def run(args) -> int:
    try:
        args.profile = profile_name(args)
        args.namespace = check_name("--namespace", args.namespace)
        args.tf_prefix = check_name("--tf-prefix", args.tf_prefix)
    except ValueError as e:
        print(f"rlnav bridge: {e}", file=sys.stderr)
        return 2
    if args.bridge == "ros1":
        from services.bridges.ros1 import launcher
        return launcher.run(args)
    from services.bridges.ros2 import node
    return node.run(args)
