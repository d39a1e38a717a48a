"""A stand-in ROS 1 robot: the project's PyBullet world behind rospy topics, for tests and demos.

It does what a TurtleBot3 with its navigation stack does on the ROS side: publishes ``/scan``
(sensor_msgs/LaserScan) and ``/odom`` (nav_msgs/Odometry) every control period, ``/tf_static``
(``base_footprint -> base_scan``: the world's laser is at the body's centre) once, latched, obeys ``/cmd_vel``
(geometry_msgs/Twist; stops when commands stop for 0.5 s, like a motor watchdog), and, acting as
move_base's global planner and its user, publishes the run's global plan (nav_msgs/Path) and goal
(geometry_msgs/PoseStamped). With ``--map-offset X Y YAW`` the world is the ``map`` frame and odom is
offset from it: plan and goal go out in ``map`` and ``map -> odom`` on ``/tf``, as amcl would have it.

Run under a Python with rospy and pybullet (``.venv-ros``)::

    .venv-ros/bin/python -m services.bridges.ros1.standin --scenario scn1b --outcome-file out.json

The world's clock starts at the first command (with ``--lockstep`` it advances one period per command), and the outcome (reached, collision, out_of_bounds,
timeout) with the run's metrics is written to ``--outcome-file`` (atomically) and printed.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import threading
import time

import rospy
from geometry_msgs.msg import (Point, Pose, PoseStamped, Quaternion, Transform, TransformStamped, Twist,
                               Vector3)
from nav_msgs.msg import Odometry, Path
from sensor_msgs.msg import LaserScan
from std_msgs.msg import Header
from tf2_msgs.msg import TFMessage

from rlnav.profile import PROFILES, get_profile
from rlnav.runtime import atomic_write, stop_on_signals
from rlnav.scenario import load_scenario
from services.bridges.core import Transform2D
from rlnav.sim.run import CMD_TIMEOUT_S, RunRecorder
from rlnav.sim.world import LidarConfig, World

# ROS topics cannot be queried: a planner that joins late gets odom and scan sent again, same stamp
IDLE_REPEAT_S = 0.5


def quat(yaw: float) -> Quaternion:
    return Quaternion(0.0, 0.0, math.sin(yaw / 2.0), math.cos(yaw / 2.0))


def header(stamp, frame: str) -> Header:
    return Header(stamp=stamp, frame_id=frame)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenario", default="scn1b")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--profile", default="burger_sim", choices=sorted(PROFILES))
    p.add_argument("--period", type=float, default=0.1, help="control period (simulated seconds)")
    p.add_argument("--plan-topic", default="/move_base/NavfnROS/plan")
    p.add_argument("--goal-topic", default="/move_base_simple/goal")
    p.add_argument("--map-offset", type=float, nargs=3, default=None, metavar=("X", "Y", "YAW"),
                   help="map -> odom transform; plan and goal are then published in map")
    p.add_argument("--lockstep", action="store_true",
                   help="step the world once per /cmd_vel, answering with odom and scan stamped on the "
                        "simulated clock (as `rlnav sim --lockstep`), so a slow machine cannot change the run")
    p.add_argument("--idle-repeat", type=float, default=IDLE_REPEAT_S,
                   help="lockstep: seconds without a command before odom and scan are sent again")
    p.add_argument("--no-plan", action="store_true", help="publish only the goal (no global plan)")
    p.add_argument("--no-goal", action="store_true",
                   help="publish neither plan nor goal: they come through the move_base action")
    p.add_argument("--outcome-file", default=None)
    args = p.parse_args(argv)

    stop = stop_on_signals()
    rospy.init_node("standin_robot", disable_signals=True)
    world = World(load_scenario(args.scenario), get_profile(args.profile), LidarConfig(), dt=args.period)
    world.reset(args.seed)
    rec = RunRecorder(world)
    map_to_odom = Transform2D(*args.map_offset) if args.map_offset else Transform2D()
    odom_from_map = map_to_odom.inverse()
    plan_frame = "map" if args.map_offset else "odom"

    pub_scan = rospy.Publisher("/scan", LaserScan, queue_size=1)
    pub_odom = rospy.Publisher("/odom", Odometry, queue_size=1)
    if not args.no_goal:   # a plan publisher tells the bridge's action that the robot plans itself
        pub_plan = rospy.Publisher(args.plan_topic, Path, queue_size=1, latch=True)
        pub_goal = rospy.Publisher(args.goal_topic, PoseStamped, queue_size=1, latch=True)
    pub_tf = rospy.Publisher("/tf", TFMessage, queue_size=4)
    # Where its laser is, as robot_state_publisher says it: the world casts the scan from the body's
    # centre, whatever the profile's real robot does, so the bridge must not apply the profile's offset.
    pub_tf_static = rospy.Publisher("/tf_static", TFMessage, queue_size=1, latch=True)
    pub_tf_static.publish(TFMessage([TransformStamped(
        header=header(rospy.Time.now(), "base_footprint"), child_frame_id="base_scan",
        transform=Transform(Vector3(0.0, 0.0, world.profile.lidar_height), quat(0.0)))]))
    cmd = {"v": 0.0, "w": 0.0, "at": -math.inf, "n": 0}
    new_cmd = threading.Event()

    def on_cmd(m: Twist):
        cmd.update(v=m.linear.x, w=m.angular.z, at=time.monotonic(), n=cmd["n"] + 1)
        new_cmd.set()

    rospy.Subscriber("/cmd_vel", Twist, on_cmd, queue_size=1)

    def publish_plan_goal(now):
        # The world's frame is map; with no offset map and odom coincide and we say odom.
        if args.no_goal:
            return
        gx, gy = world.goal
        if not args.no_plan:
            poses = [PoseStamped(header=header(now, plan_frame), pose=Pose(Point(x, y, 0.0), quat(0.0)))
                     for x, y in world.plan]
            pub_plan.publish(Path(header=header(now, plan_frame), poses=poses))
        pub_goal.publish(PoseStamped(header=header(now, plan_frame), pose=Pose(Point(gx, gy, 0.0), quat(0.0))))

    def publish_state(now):
        (ox, oy), = odom_from_map.apply([[world.x, world.y]])
        oyaw = world.yaw - map_to_odom.yaw
        odom = Odometry(header=header(now, "odom"), child_frame_id="base_footprint")
        odom.pose.pose = Pose(Point(ox, oy, 0.0), quat(oyaw))
        odom.twist.twist = Twist(Vector3(world.v, 0.0, 0.0), Vector3(0.0, 0.0, world.w))
        pub_odom.publish(odom)
        if args.lockstep:
            # odom, then scan (the protocol's order): the bridge forwards them on two rospy threads,
            # so give odom's a head start; a lockstep planner pairs each scan with its odom.
            time.sleep(0.02)
        L = world.lidar
        pub_scan.publish(LaserScan(header=header(now, "base_scan"), angle_min=float(world.beam_angles[0]),
                                   angle_max=float(world.beam_angles[-1]), angle_increment=world.angle_increment,
                                   time_increment=0.0, scan_time=args.period, range_min=L.range_min,
                                   range_max=L.range_max, ranges=world.ranges().tolist(), intensities=[]))
        if args.map_offset:
            t = TransformStamped(header=header(now, "map"), child_frame_id="odom",
                                 transform=Transform(Vector3(map_to_odom.x, map_to_odom.y, 0.0),
                                                     quat(map_to_odom.yaw)))
            pub_tf.publish(TFMessage([t]))

    print(f"[standin] {world.scenario.name} seed={args.seed} start={world.setup.start} goal={world.goal} "
          f"plan in {plan_frame}", flush=True)
    next_tick = time.monotonic()
    last_plan = -math.inf
    started = False
    t0 = rospy.Time.now().to_sec()
    while not stop.is_set() and not rospy.is_shutdown():
        if args.lockstep:
            stepping = new_cmd.wait(args.idle_repeat)   # else: repeat odom and scan, same stamp
            new_cmd.clear()
            # One formula for the stamp, so that a repeat carries exactly the same one.
            now = rospy.Time.from_sec(t0 + round(world.t + (args.period if stepping else 0.0), 6))
            fresh = True
        else:
            next_tick += args.period
            stop.wait(max(0.0, next_tick - time.monotonic()))
            now = rospy.Time.now()
            fresh = time.monotonic() - cmd["at"] <= CMD_TIMEOUT_S
            stepping = cmd["n"] > 0   # the run's clock starts with the first command
        if time.monotonic() - last_plan >= 1.0:
            publish_plan_goal(now)
            last_plan = time.monotonic()
        started = started or stepping
        if stepping or (started and not args.lockstep):
            info = world.step(cmd["v"] if fresh else 0.0, cmd["w"] if fresh else 0.0)
            rec.sample()
            if info.goal_reached and world.outcome is None:
                publish_plan_goal(now)
        publish_state(now)
        if world.outcome is not None:
            break
    result = rec.record() if world.outcome is not None else {"outcome": None}
    summary = {k: result.get(k) for k in ("outcome", "time_s", "path_length_m", "min_clearance_m")}
    summary["commands"] = cmd["n"]
    print("[standin] OUTCOME " + json.dumps(summary), flush=True)
    if args.outcome_file:
        atomic_write(args.outcome_file, json.dumps({**summary, "record": result}))
    rospy.signal_shutdown("done")
    world.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
