"""Nav2's ``FollowPath`` and ``NavigateToPose`` actions in the ROS 2 bridge, so bt_navigator can use
rlnav in place of its controller server and a robot without Nav2 can take a goal.

A ROS 2 action is three services and two topics under ``<name>/_action/`` (rosidl's design of
actions): ``send_goal``, ``cancel_goal`` and ``get_result`` are Zenoh queryables here, ``feedback``
and ``status`` are published. Keys and attachments are the layout's (wire.py): zenoh-bridge-ros2dds
routes a DDS client's request to ``<name>/_action/send_goal`` with the request id stripped and wants
one reply; rmw_zenoh's client queries ``<domain>/<name>/_action/send_goal/<type>/<hash>`` with the
33-byte attachment, which the reply echoes.

- **FollowPath** (what bt_navigator sends: a path, a controller id, a goal checker id): rlnav follows
  the path; its last pose is the goal. An empty path, a non-finite pose, or a frame with no
  transform into odom is rejected (the goal followed goes on). Feedback: distance along the path to
  its end and the speed.
- **NavigateToPose**: the bridge plans the path itself, as the ROS 1 move_base server does
  (``Bridge.navigate``, services/bridges/navigate.py: navfn on ``/map``, else the straight line). No
  path: accepted and ABORTED at once with the reason. Feedback: the pose, times, distance remaining.
- One goal is followed at a time. A new goal on either action (or on ``/goal_pose``) ends the one
  followed ABORTED, as Nav2's servers end a preempted goal; a cancel stops the robot: CANCELED.
  SUCCEEDED when the planner arrives; ABORTED with the reason in ``error_msg`` (Jazzy) when the goal
  fails (no plan, a collision, a plugin error, the goal timeout).

Locks: this server's, then the bridge's inside it, never the other way round.
"""

from __future__ import annotations

import collections
import math
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from rlnav.global_planner import NoPathError
from rlnav.log import log
from services.bridges.core import MappingError
from services.bridges.ros2 import wire
from services.bridges.ros2.nav2_types import CANCEL_GOAL, FOLLOW_PATH, NAVIGATE_TO_POSE

UNKNOWN, ACCEPTED, EXECUTING, CANCELING, SUCCEEDED, CANCELED, ABORTED = range(7)   # action_msgs/GoalStatus
TERMINAL = (SUCCEEDED, CANCELED, ABORTED)
ERROR_NONE, ERROR_REJECTED, ERROR_UNKNOWN_GOAL_ID, ERROR_GOAL_TERMINATED = range(4)   # CancelGoal
KEEP_ENDED = 16          # ended goals kept for a late get_result and in the status array
# error_code of an aborted goal (Jazzy), by the reason's first word; else UNKNOWN
FOLLOW_PATH_ERRORS = {"no_plan": 106, "no": 106, "timeout": 107}   # NO_VALID_CONTROL, CONTROLLER_TIMED_OUT
FOLLOW_PATH_UNKNOWN, NAVIGATE_UNKNOWN = 100, 9000


@dataclass
class Goal:
    action: "Action"
    uuid: bytes
    stamp: tuple[int, int]                  # when it was accepted (sec, nanosec)
    frame: str                              # the goal's frame, for the feedback
    points: np.ndarray                      # its path in that frame, for the distance left
    since: float = math.nan                 # the bridge's tracker's start: another start replaced it
    started: float = field(default_factory=time.monotonic)
    status: int = EXECUTING
    error: str = ""
    waiting: list = field(default_factory=list)   # get_result queries held until it ends


def path_left(points: np.ndarray, x: float, y: float) -> float:
    """From (x, y) to the end along the path: to its nearest vertex, then the path's rest."""
    d = np.hypot(points[:, 0] - x, points[:, 1] - y)
    i = int(np.argmin(d))
    return float(d[i] + np.hypot(*np.diff(points[i:], axis=0).T).sum())


class Action:
    """One action's queryables, publishers and (rmw_zenoh) liveliness tokens."""

    def __init__(self, server: "Nav2Actions", name: str, typename: str, start):
        self.server, self.typename, self.start = server, typename, start
        self.name = wire.full_name(server.bridge.args.namespace, name)     # for the log: endpoints add it
        b, layout = server.bridge, server.bridge.layout
        self.ended: collections.OrderedDict[bytes, Goal] = collections.OrderedDict()
        services = {"send_goal": (f"{typename}_SendGoal", self.on_send_goal),
                    "cancel_goal": (CANCEL_GOAL, self.on_cancel_goal),
                    "get_result": (f"{typename}_GetResult", self.on_get_result)}
        self.queryables, self.tokens = [], []
        for svc, (srv_type, handler) in services.items():
            ep = layout.endpoint(f"{name}/_action/{svc}", srv_type, "SS")
            self.queryables.append(b.ros.session.declare_queryable(
                layout.subscribe_key(ep), server.guarded(handler), complete=True))
            if layout.rmw:
                self.tokens.append(b.ros.session.liveliness().declare_token(layout.endpoint_token(ep)))
        self.feedback_ep = layout.endpoint(f"{name}/_action/feedback", f"{typename}_FeedbackMessage", "MP")
        self.status_ep = layout.endpoint(f"{name}/_action/status", wire.GOAL_STATUS_ARRAY, "MP")
        if layout.rmw:
            for ep in (self.feedback_ep, self.status_ep):
                self.tokens.append(b.ros.session.liveliness().declare_token(layout.endpoint_token(ep)))

    # ------------------------------------------------------------ messages

    def T(self, name: str):
        return self.server.codec.types[name]

    def uuid_msg(self, uuid: bytes):
        return self.T("unique_identifier_msgs/msg/UUID")(uuid=np.frombuffer(uuid, dtype=np.uint8).copy())

    def goal_info(self, g: Goal):
        return self.T("action_msgs/msg/GoalInfo")(goal_id=self.uuid_msg(g.uuid), stamp=self.server.time(*g.stamp))

    def result_msg(self, g: Goal | None):
        """The Result of ``g`` (None: unknown goal): Humble's holds nothing, Jazzy's an error code and message."""
        fields = {f for f, _ in self.server.codec.store.fielddefs[f"{self.typename}_Result"][1]}
        kw = {}
        if "result" in fields:
            kw["result"] = self.T("std_msgs/msg/Empty")(structure_needs_at_least_one_member=0)
        if "error_code" in fields:
            kw["error_code"], kw["error_msg"] = 0, ""
            if g is not None and g.status == ABORTED and g.error and not g.error.startswith("preempted"):
                codes, unknown = ((FOLLOW_PATH_ERRORS, FOLLOW_PATH_UNKNOWN) if self.typename == FOLLOW_PATH
                                  else ({}, NAVIGATE_UNKNOWN))
                kw["error_code"] = codes.get(g.error.split(":")[0].split(" ")[0], unknown)
            if g is not None:
                kw["error_msg"] = g.error
        return self.T(f"{self.typename}_Result")(**kw)

    def result_payload(self, g: Goal | None) -> bytes:
        resp = self.T(f"{self.typename}_GetResult_Response")(status=g.status if g else UNKNOWN,
                                                             result=self.result_msg(g))
        return self.server.codec.serialize(resp, f"{self.typename}_GetResult_Response")

    def publish_status(self) -> None:
        goals = list(self.ended.values())
        cur = self.server.current
        if cur is not None and cur.action is self:
            goals.append(cur)
        GS = self.T("action_msgs/msg/GoalStatus")
        self.server.bridge.put_ros(self.status_ep, self.T(wire.GOAL_STATUS_ARRAY)(
            status_list=[GS(goal_info=self.goal_info(g), status=g.status) for g in goals]))

    # ------------------------------------------------------------ the three services

    def on_send_goal(self, query, payload: bytes, att) -> None:
        s = self.server
        try:
            req = s.codec.deserialize(payload, f"{self.typename}_SendGoal_Request")
        except wire.WireError as e:
            s.reject(self, None, f"not a {self.typename} goal: {e}")
            s.reply(query, att, self.send_goal_response(False))
            return
        uuid = bytes(req.goal_id.uuid)
        with s.lock:
            b = s.bridge
            with b.lock:
                try:
                    change, frame, pts = self.start(req.goal)
                except MappingError as e:
                    s.reject(self, uuid, str(e))
                    s.reply(query, att, self.send_goal_response(False))
                    return
                except NoPathError as e:       # accepted, then aborted: the client reads why
                    s.end(s.current, ABORTED, "preempted by a new goal")
                    change = b.cancel_goal()
                    g = s.accept(self, uuid, frame="", points=np.zeros((1, 2)))
                    s.end(g, ABORTED, f"no plan: {e}")
                    b.warn(f"{self.name} goal aborted: no plan: {e}")
                else:
                    s.end(s.current, ABORTED, "preempted by a new goal")
                    g = s.accept(self, uuid, frame, pts)
                    g.since = b.core.tracker.since
            s.reply(query, att, self.send_goal_response(True, g.stamp))
            self.publish_status()
        b.publish_status(change)

    def send_goal_response(self, accepted: bool, stamp=(0, 0)) -> bytes:
        r = self.T(f"{self.typename}_SendGoal_Response")(accepted=accepted, stamp=self.server.time(*stamp))
        return self.server.codec.serialize(r, f"{self.typename}_SendGoal_Response")

    def on_get_result(self, query, payload: bytes, att) -> None:
        s = self.server
        uuid = bytes(s.codec.deserialize(payload, f"{self.typename}_GetResult_Request").goal_id.uuid)
        with s.lock:
            cur = s.current
            if cur is not None and cur.action is self and cur.uuid == uuid:
                cur.waiting.append((query, att))      # answered when it ends
                return
            g = self.ended.get(uuid)
        s.reply(query, att, self.result_payload(g))

    def on_cancel_goal(self, query, payload: bytes, att) -> None:
        s = self.server
        info = s.codec.deserialize(payload, CANCEL_GOAL + "_Request").goal_info
        uuid = bytes(info.goal_id.uuid)
        stamp = (int(info.stamp.sec), int(info.stamp.nanosec))
        change = None
        with s.lock:
            cur = s.current
            mine = cur is not None and cur.action is self
            everything = not any(uuid)          # zero id: all goals (accepted at or before the stamp, if one)
            if mine and (cur.uuid == uuid or (everything and (stamp == (0, 0) or cur.stamp <= stamp))):
                with s.bridge.lock:
                    change = s.bridge.cancel_goal()
                s.end(cur, CANCELED, "canceled: the robot stopped")
                code, canceling = ERROR_NONE, [self.goal_info(cur)]
            elif uuid in self.ended:
                code, canceling = ERROR_GOAL_TERMINATED, []
            else:
                code, canceling = (ERROR_REJECTED if everything else ERROR_UNKNOWN_GOAL_ID), []
            resp = self.T(CANCEL_GOAL + "_Response")(return_code=code, goals_canceling=canceling)
            s.reply(query, att, s.codec.serialize(resp, CANCEL_GOAL + "_Response"))
        if change is not None:
            s.bridge.send(0.0, 0.0)
        s.bridge.publish_status(change)

    # ------------------------------------------------------------ feedback

    def feedback(self, g: Goal, odom) -> None:
        b = self.server.bridge
        try:
            (x, y), = b.core.mapper.from_odom(g.frame, [[odom.x, odom.y]])
            yaw = b.core.mapper.yaw_from_odom(g.frame, odom.yaw)
        except MappingError:
            return
        left = path_left(g.points, x, y)
        if self.typename == FOLLOW_PATH:
            fb = self.T(f"{FOLLOW_PATH}_Feedback")(distance_to_goal=left, speed=abs(odom.v))
        else:
            T, D = self.T, self.T("builtin_interfaces/msg/Duration")
            P, Q = T("geometry_msgs/msg/Point"), T("geometry_msgs/msg/Quaternion")
            pose = T("geometry_msgs/msg/PoseStamped")(
                header=T("std_msgs/msg/Header")(stamp=self.server.time(*divmod(int(odom.stamp * 1e9), 10 ** 9)),
                                                frame_id=g.frame),
                pose=T("geometry_msgs/msg/Pose")(position=P(x=float(x), y=float(y), z=0.0),
                                                 orientation=Q(x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2))))
            elapsed = time.monotonic() - g.started
            eta = left / abs(odom.v) if abs(odom.v) > 0.05 else 0.0
            dur = lambda s: D(sec=int(s), nanosec=int((s % 1) * 1e9))     # noqa: E731
            fb = T(f"{NAVIGATE_TO_POSE}_Feedback")(current_pose=pose, navigation_time=dur(elapsed),
                                                    estimated_time_remaining=dur(min(eta, 2 ** 31 - 1)),
                                                    number_of_recoveries=0, distance_remaining=left)
        b.put_ros(self.feedback_ep, self.T(f"{self.typename}_FeedbackMessage")(goal_id=self.uuid_msg(g.uuid),
                                                                               feedback=fb))

    def close(self) -> None:
        for q in self.queryables:
            q.undeclare()
        for t in self.tokens:
            t.undeclare()


class Nav2Actions:
    """The bridge's actions: ``follow_path`` and ``navigate``, their names (empty: not served)."""

    def __init__(self, bridge, follow_path: str, navigate: str):
        self.bridge, self.codec = bridge, bridge.codec
        self.lock = threading.Lock()
        self.current: Goal | None = None
        self.rejections: collections.deque[str] = collections.deque(maxlen=8)   # the latest, for bridge/status
        self.next_status = 0.0
        self.actions = [Action(self, name, typename, start) for name, typename, start in
                        ((follow_path, FOLLOW_PATH, self.start_follow), (navigate, NAVIGATE_TO_POSE, self.start_navigate))
                        if name]

    @property
    def active(self) -> bool:
        return self.current is not None

    def time(self, sec: int, nanosec: int):
        return self.codec.types["builtin_interfaces/msg/Time"](sec=int(sec), nanosec=int(nanosec))

    def guarded(self, handler):
        """The queryable's callback: a request that does not decode is logged, never raised into Zenoh."""
        def on_query(query):
            payload = query.payload.to_bytes() if query.payload is not None else b""
            att = query.attachment.to_bytes() if query.attachment is not None else None
            try:
                if self.bridge.layout.rmw:
                    wire.parse_attachment(att)    # no reply can reach a client that sent none
                handler(query, payload, att)
            except (wire.WireError, MappingError, AttributeError, TypeError, ValueError) as e:
                n = self.bridge.core.drop(f"action:{query.key_expr}")
                if n & (n - 1) == 0:
                    self.bridge.warn(f"dropped request #{n} on {query.key_expr}: {e}")
        return on_query

    def reply(self, query, att, payload: bytes) -> None:
        """The one reply (zenoh-bridge-ros2dds drops any more), then the query's end."""
        try:
            query.reply(query.key_expr, payload, attachment=self.bridge.layout.reply_attachment(att, time.time_ns()))
        except Exception as e:    # the client has gone (timeout): nothing left to tell it
            log.info(f"bridge ros2: reply on {query.key_expr} failed: {e}")
        finally:
            query.drop()

    # ------------------------------------------------------------ goals (under both locks)

    def start_follow(self, goal):
        """FollowPath: the path as the plan, its last pose as the goal."""
        core, m = self.bridge.core, goal.path
        frame, pts, stamp = core.mapper.path(m)
        T = self.codec.types
        last = T[wire.POSE](header=T["std_msgs/msg/Header"](stamp=m.header.stamp, frame_id=frame),
                            pose=m.poses[-1].pose)
        change = core.set_goal(last, time.monotonic())     # refuses a NaN pose or a zero quaternion
        core.set_own_plan(frame, pts, stamp)
        self.bridge.publish_plan_goal()
        return change, frame, pts

    def start_navigate(self, goal):
        """NavigateToPose: the bridge plans the path (Bridge.navigate, as for move_base)."""
        change = self.bridge.navigate(goal.pose, own_plan=True)
        frame, pts, _ = self.bridge.core.plan
        return change, frame, pts

    def accept(self, action: Action, uuid: bytes, frame: str, points) -> Goal:
        now = time.time_ns()
        g = Goal(action, uuid, divmod(now, 10 ** 9), frame, np.asarray(points, dtype=float))
        self.current = g
        log.info(f"bridge ros2: {action.name} goal {uuid.hex()[:8]} accepted ({len(points)} poses in {frame or '-'})")
        return g

    def reject(self, action: Action, uuid: bytes | None, why: str) -> None:
        self.rejections.append(f"{action.name}: {why}")
        self.bridge.warn(f"{action.name} goal {uuid.hex()[:8] if uuid else '?'} rejected: {why}")

    def end(self, g: Goal | None, status: int, why: str) -> None:
        """Under this server's lock: ``g`` ends; its held get_result queries are answered."""
        if g is None or g.status in TERMINAL:
            return
        g.status, g.error = status, why
        if self.current is g:
            self.current = None
        a = g.action
        a.ended[g.uuid] = g
        while len(a.ended) > KEEP_ENDED:
            a.ended.popitem(last=False)
        payload = a.result_payload(g)
        for query, att in g.waiting:
            self.reply(query, att, payload)
        g.waiting.clear()
        a.publish_status()
        log.info(f"bridge ros2: {a.name} goal {g.uuid.hex()[:8]} {('succeeded', 'canceled', 'aborted')[status - 4]}: {why}")

    # ------------------------------------------------------------ every bridge period

    def update(self) -> None:
        """The goal's end once the bridge's tracker has one, else its feedback; the status at 1 Hz."""
        b = self.bridge
        with self.lock:
            g = self.current
            if g is not None:
                with b.lock:
                    t = b.core.tracker
                    state, reason, odom = t.state, t.reason, b.core.odom
                    if t.since != g.since:
                        state = "replaced"
                        b.core.plan = None      # the goal's path is not the new goal's (the planner plans)
                    elif state == "failed":
                        b.cancel_goal()        # the planner must not drive on for a goal that has ended
                if state == "replaced":
                    self.end(g, ABORTED, f"preempted by a goal on {wire.full_name(b.args.namespace, b.args.goal_topic)}")
                elif state == "reached":
                    self.end(g, SUCCEEDED, "goal reached")
                elif state == "failed":
                    self.end(g, ABORTED, reason or "failed")
                    b.send(0.0, 0.0)
                elif odom is not None:
                    g.action.feedback(g, odom)
            if time.monotonic() >= self.next_status:
                self.next_status = time.monotonic() + 1.0
                for a in self.actions:
                    a.publish_status()

    def status(self) -> dict:
        g = self.current
        return {"actions": [a.name for a in self.actions], "action_goal": g.action.name if g else None,
                "rejections": list(self.rejections)}

    def close(self) -> None:
        with self.lock:
            if self.current is not None:
                self.end(self.current, ABORTED, "the bridge stopped")
        for a in self.actions:
            a.close()
