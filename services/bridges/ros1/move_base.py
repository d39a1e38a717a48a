"""``move_base``'s action in the ROS 1 bridge (actionlib, move_base_msgs/MoveBaseAction), so that
SMACH, scripts and every actionlib client can send rlnav goals and read their results.

- A goal is checked as a topic goal is (services/bridges/core.py): one in a frame with no transform, or
  with a non-finite pose, is REJECTED with the reason and the goal followed goes on.
- The global path: the robot's own when a node publishes ``--plan-topic``, else the bridge's
  (services/bridges/navigate.py: navfn on ``/map``, or the straight line). No path: ABORTED.
- A new goal (on the action, or on ``/move_base_simple/goal``) PREEMPTS the one followed; a cancel
  stops the robot (the planner drops its goals) and ends the goal PREEMPTED.
- SUCCEEDED when the planner arrives; ABORTED, with the reason in the status text, when it cannot
  plan, on a plugin error, on a collision (a return inside the robot's radius) or after ``--goal-timeout``.
- Feedback: the robot's pose, in the goal's frame, every bridge period; ``<name>/status`` is actionlib's.

Locks: actionlib calls us holding its server's lock, so this class always takes that one first and the
bridge's inside it, never the other way round.
"""

from __future__ import annotations

import math
import time

import actionlib
import rospy
from actionlib_msgs.msg import GoalStatus
from geometry_msgs.msg import Point, Pose, PoseStamped, Quaternion
from move_base_msgs.msg import MoveBaseAction, MoveBaseFeedback, MoveBaseResult
from nav_msgs.msg import Path as RosPath
from std_msgs.msg import Header

from rlnav.global_planner import NoPathError
from services.bridges.core import MappingError

LIVE = (GoalStatus.PENDING, GoalStatus.ACTIVE, GoalStatus.RECALLING, GoalStatus.PREEMPTING)


def pose_msg(x: float, y: float, yaw: float) -> Pose:
    return Pose(Point(x, y, 0.0), Quaternion(0.0, 0.0, math.sin(yaw / 2.0), math.cos(yaw / 2.0)))


class MoveBaseServer:
    def __init__(self, bridge, name: str, plan_sub: rospy.Subscriber, global_plan_topic: str):
        self.bridge, self.plan_sub = bridge, plan_sub
        self.current = None          # the goal handle followed
        self.since = None            # its goal's start on the bridge's clock: another start replaced it
        self.frame = bridge.core.cfg.odom_frame   # its goal's frame, for the feedback
        self.plan_pub = rospy.Publisher(global_plan_topic, RosPath, queue_size=1, latch=True)
        self.server = actionlib.ActionServer(name, MoveBaseAction, self.on_goal, self.on_cancel, auto_start=False)
        self.lock = self.server.lock
        self.topic_goal = bridge.guard("goal", self._topic_goal)
        self.server.start()

    def own_plan(self) -> bool:
        """No node publishes the global plan: the bridge makes it."""
        return self.plan_sub.get_num_connections() == 0

    # ------------------------------------------------------------ goals in

    def _start(self, m, why: str) -> str | None:
        """Under both locks: follow goal ``m``; the goal handle followed is preempted. MappingError
        (bad input) leaves it as it was; NoPathError is raised after it has been preempted."""
        b = self.bridge
        own = self.own_plan()
        try:
            change = b.navigate(m, own)
        except NoPathError:
            self._end_current("set_canceled", f"preempted by {why}")
            b.cancel_goal()
            raise
        self._end_current("set_canceled", f"preempted by {why}")
        self.since, self.frame = b.core.tracker.since, m.header.frame_id or b.core.cfg.odom_frame
        if own and b.core.plan is not None:
            frame, pts, _ = b.core.plan
            h = Header(stamp=rospy.Time.now(), frame_id=frame)
            self.plan_pub.publish(RosPath(header=h, poses=[PoseStamped(header=h, pose=pose_msg(x, y, 0.0))
                                                           for x, y in pts]))
        return change

    def on_goal(self, gh) -> None:
        target = gh.get_goal().target_pose
        with self.lock, self.bridge.lock:
            try:
                change = self._start(target, "a new goal")
            except MappingError as e:
                gh.set_rejected(MoveBaseResult(), f"goal rejected: {e}")
                self.bridge.warn(f"move_base goal rejected: {e}")
                return
            except NoPathError as e:
                gh.set_accepted()
                gh.set_aborted(MoveBaseResult(), f"no plan: {e}")
                self.bridge.warn(f"move_base goal aborted: no plan: {e}")
                return
            gh.set_accepted("following the plan")
            self.current = gh
        self.bridge.publish_status(change)

    def _topic_goal(self, m) -> None:
        # under the bridge's lock (guard), itself under the server's (on_topic_goal)
        try:
            change = self._start(m, f"a goal on {self.bridge.args.goal_topic}")
        except NoPathError as e:
            self.bridge.publish_status(self.bridge.core.set_goal(m, time.monotonic()))
            change = self.bridge.core.tracker.fail(f"no plan: {e}", time.monotonic())
            self.bridge.warn(f"goal on {self.bridge.args.goal_topic}: no plan: {e}")
            self.bridge.core.clear_goal()
        self.since = self.bridge.core.tracker.since
        self.bridge.publish_status(change)

    def on_topic_goal(self, m) -> None:
        """``/move_base_simple/goal``, as move_base takes it: a goal that preempts the action's."""
        with self.lock:
            self.topic_goal(m)

    def on_cancel(self, gh) -> None:
        with self.lock:
            if gh == self.current:
                with self.bridge.lock:
                    change = self.bridge.cancel_goal()
                self.current = None
                self.bridge.send(0.0, 0.0)
                gh.set_canceled(MoveBaseResult(), "canceled: the robot stopped")
                self.bridge.publish_status(change)
            elif gh.get_goal_status().status in LIVE:
                gh.set_canceled(MoveBaseResult(), "canceled")

    def _end_current(self, how: str, text: str) -> None:
        gh, self.current = self.current, None
        if gh is not None and gh.get_goal_status().status in LIVE:
            getattr(gh, how)(MoveBaseResult(), text)

    # ------------------------------------------------------------ the goal's end, feedback

    def update(self) -> None:
        """Every bridge period: the goal's end once the tracker has one, else the robot's pose."""
        with self.lock:
            if self.current is None:
                return
            b = self.bridge
            with b.lock:
                t = b.core.tracker
                state, reason, since, odom = t.state, t.reason, t.since, b.core.odom
                pose = None
                if odom is not None:
                    try:
                        (x, y), = b.core.mapper.from_odom(self.frame, [[odom.x, odom.y]])
                        pose = (self.frame, x, y, b.core.mapper.yaw_from_odom(self.frame, odom.yaw), odom.stamp)
                    except MappingError:
                        pose = (odom.frame_id, odom.x, odom.y, odom.yaw, odom.stamp)
                if since != self.since:
                    state = "replaced"
                elif state == "failed":
                    b.cancel_goal()      # the planner must not drive on for a goal that has ended
            if state == "replaced":
                self._end_current("set_canceled", "preempted by another goal")
            elif state == "reached":
                self._end_current("set_succeeded", "goal reached")
            elif state == "failed":
                self._end_current("set_aborted", reason or "failed")
                b.send(0.0, 0.0)
                b.warn(f"move_base goal aborted: {reason}")
            elif pose is not None:
                frame, x, y, yaw, stamp = pose
                fb = MoveBaseFeedback(base_position=PoseStamped(
                    header=Header(stamp=rospy.Time.from_sec(stamp), frame_id=frame), pose=pose_msg(x, y, yaw)))
                self.current.publish_feedback(fb)
