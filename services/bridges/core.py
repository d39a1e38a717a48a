"""What both hardware bridges share: ROS messages in, rlnav messages out, and back (no I/O here).

A bridge stands where the simulator stands: it publishes ``rlnav/<robot>/{scan,odom,plan,goal}``
from the robot's ROS topics and sends ``rlnav/<robot>/cmd_vel`` to the robot. The ROS messages come as
attribute objects whose fields are the ROS ones: genpy classes from rospy (ROS 1) or rosbags
dataclasses (ROS 2); the only difference that matters here is the stamp (``secs/nsecs`` against
``sec/nanosec``). A message that cannot be mapped raises :class:`MappingError`; the bridge drops it
and counts it, never passing a wrong-frame pose or a broken scan to the planner.

Frames: everything is taken in odom's frame by default, no TF needed. A plan or goal in the map frame
(amcl, Nav2) is moved into odom's frame with the latest ``map -> odom`` transform seen on ``/tf``. The
scan is moved into the base's frame (:func:`scan_in_base`) with ``base_footprint -> <scan frame>`` from
``/tf_static``, or the profile's laser offset where ``/tf_static`` has none.

Many robots: a namespace puts the robot's topics under it (:func:`ros_name`, as ROS resolves a node's
names) and a TF prefix names its frames (``bot1/odom``, ``bot1/base_footprint``: :func:`prefixed`);
the map frame stays shared unless given.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field

import numpy as np

from rlnav.control.plugin import scan_points_robot
from rlnav.geometry import wrap_angle
from rlnav.messages import MAX_BEAMS, MAX_COORD, MAX_PATH_POSES, Goal, Odom, Path, Scan, Twist, unpack
from rlnav.profile import RobotProfile, get_profile

REPUBLISH_S = 1.0          # plan and goal: 1 Hz and on change (Zenoh does not latch), as the sim does
CMD_TIMEOUT_S = 0.5        # no cmd_vel from the planner for this long: the bridge stops the robot itself
# ROS 2 key layouts (services/bridges/ros2/wire.py), the first the default
ROS2_LAYOUTS = ("zenoh-bridge-ros2dds", "rmw_zenoh")
GOAL_TIMEOUT_S = 300.0     # a goal not reached in this long has failed (timeout)
# The planner's robot frame. On a TurtleBot3 base_link sits 1 cm straight above base_footprint, so a
# /tf_static chain from the laser up to either gives the laser in the plane of the base.
BASE_FRAMES = ("base_footprint", "base_link")
STOP_REPEAT_S = 1.0        # ... and keeps sending zeros this long, then leaves /cmd_vel to others (teleop)


# A ROS name's token (rcl's and rosgraph's rules, the stricter of the two): letters, digits and '_',
# not starting with a digit.
NAME_TOKEN = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")


def check_name(what: str, name: str) -> str:
    """``name`` (a namespace or a TF prefix, leading and trailing '/' allowed) without its slashes;
    ValueError with the reason when it is not a valid ROS name. '' (or '/', the root) is none."""
    inner = name.strip("/")
    if not inner or all(NAME_TOKEN.fullmatch(t) for t in inner.split("/")):
        return inner
    raise ValueError(f"{what} {name!r} is not a valid ROS name (tokens of letters, digits and '_', "
                     "not starting with a digit, separated by single '/')")


def ros_name(namespace: str, name: str) -> str:
    """The fully qualified name of topic ``name`` for a node in ``namespace``, as ROS resolves it: a
    relative name (``scan``, the bridges' defaults) goes under the namespace (``/bot1/scan``), an
    absolute one (``/map``) stays as it is."""
    if name.startswith("/"):
        return "/" + name.strip("/")
    ns = namespace.strip("/")
    return f"/{ns}/{name.strip('/')}" if ns else "/" + name.strip("/")


def prefixed(tf_prefix: str, frame: str) -> str:
    """``frame`` of the robot with TF prefix ``tf_prefix``: ``odom`` -> ``bot1/odom`` (none: unchanged)."""
    p = tf_prefix.strip("/")
    return f"{p}/{norm_frame(frame)}" if p else frame


class MappingError(ValueError):
    """A ROS message that cannot be mapped (wrong frame, NaN ranges, empty path, malformed)."""


@dataclass
class BridgeConfig:
    """Frames and checks; each is a command-line option of ``rlnav bridge``."""
    odom_frame: str = "odom"
    map_frame: str = "map"
    scan_frames: tuple[str, ...] = ()        # accepted LaserScan frames; empty: any (the scan is the robot's)
    max_nan_fraction: float = 0.25           # a scan with more NaN beams than this is a faulty sensor: dropped
    cmd_timeout: float = CMD_TIMEOUT_S       # planner silent this long: the bridge sends zeros itself
    goal_timeout: float = GOAL_TIMEOUT_S     # a goal active this long has failed
    profile: RobotProfile = field(default_factory=lambda: get_profile("turtlebot3_burger"))
    base_frames: tuple[str, ...] = BASE_FRAMES   # the robot's base, with its TF prefix


def config_from_args(args) -> BridgeConfig:
    """The options of ``rlnav bridge ros1|ros2`` (services/bridges/cli.py) as a config: the robot's
    frames (odom, the scan's, the base's) carry ``--tf-prefix``, the map frame does not."""
    tf_prefix = getattr(args, "tf_prefix", "")
    return BridgeConfig(odom_frame=prefixed(tf_prefix, args.odom_frame), map_frame=args.map_frame,
                        scan_frames=tuple(prefixed(tf_prefix, f) for f in args.scan_frame),
                        max_nan_fraction=args.max_nan_fraction, cmd_timeout=args.cmd_timeout,
                        goal_timeout=getattr(args, "goal_timeout", GOAL_TIMEOUT_S), profile=get_profile(args.profile),
                        base_frames=tuple(prefixed(tf_prefix, f) for f in BASE_FRAMES))


def norm_frame(f: str) -> str:
    """tf1 wrote frames as ``/odom``; tf2 as ``odom``: compare them without the leading slash."""
    return str(f).lstrip("/")


def stamp_of(header) -> float:
    """Seconds from a ROS 1 (``secs``/``nsecs``) or ROS 2 (``sec``/``nanosec``) header stamp."""
    st = header.stamp
    if hasattr(st, "nanosec"):
        sec, nsec = st.sec, st.nanosec
    else:
        sec, nsec = st.secs, st.nsecs
    t = float(sec) + float(nsec) * 1e-9
    if not math.isfinite(t):
        raise MappingError("header stamp is not finite")
    return t


def _finite(*vals) -> None:
    if not all(math.isfinite(float(v)) for v in vals):
        raise MappingError("non-finite pose or velocity")


def _position(*vals) -> None:
    """Finite and no farther than the decoders take (``MAX_COORD``): what they would refuse is refused here."""
    _finite(*vals)
    if any(abs(float(v)) > MAX_COORD for v in vals):
        raise MappingError(f"position beyond {MAX_COORD:g} m")


def quat_yaw(q) -> float:
    _finite(q.x, q.y, q.z, q.w)
    big = max(abs(q.x), abs(q.y), abs(q.z), abs(q.w))
    if big < 1e-6:
        raise MappingError("zero quaternion")
    x, y, z, w = q.x / big, q.y / big, q.z / big, q.w / big   # scaled first: huge components overflow
    return math.atan2(2.0 * (w * z + x * y), (w * w + x * x) - (y * y + z * z))


@dataclass
class Transform2D:
    """``parent -> child`` in the plane: a point p in child's frame is R(yaw) p + (x, y) in parent's."""
    x: float = 0.0
    y: float = 0.0
    yaw: float = 0.0

    def inverse(self) -> "Transform2D":
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return Transform2D(-(c * self.x + s * self.y), s * self.x - c * self.y, -self.yaw)

    def apply(self, pts: np.ndarray) -> np.ndarray:
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        p = np.asarray(pts, dtype=float).reshape(-1, 2)
        return np.column_stack([c * p[:, 0] - s * p[:, 1] + self.x, s * p[:, 0] + c * p[:, 1] + self.y])

    def then(self, child: "Transform2D") -> "Transform2D":
        """``parent -> grandchild`` from this ``parent -> child`` and ``child -> grandchild``."""
        (x, y), = self.apply([[child.x, child.y]])
        return Transform2D(float(x), float(y), wrap_angle(self.yaw + child.yaw))

    def is_identity(self) -> bool:
        return self.x == 0.0 and self.y == 0.0 and self.yaw == 0.0


def transform_of(t) -> Transform2D:
    """A geometry_msgs/TransformStamped's transform in the plane (its z, roll and pitch dropped)."""
    tr = t.transform
    _finite(tr.translation.x, tr.translation.y)
    return Transform2D(float(tr.translation.x), float(tr.translation.y), quat_yaw(tr.rotation))


def scan_in_base(scan: Scan, laser: Transform2D, base_frame: str = BASE_FRAMES[0]) -> Scan:
    """The scan as a laser at the base's centre would see it, ``laser`` being base -> laser.

    Done here, once, in the bridge, because every consumer of a scan (the encoder's sectors, the safety
    layer, DWA, TEB, the costmap, the contact check) reads its ranges as measured from the base's
    centre, as the sim's are; the wire format stays a LaserScan. Each return is moved into the base's
    frame and binned again on the scan's own beams, the nearest per beam; a beam that no return lands
    on reads no return, unless both its neighbours have one (returns spread apart close ahead of a
    laser mounted behind the centre): then it takes the farther of the two. range_min and range_max
    widen by the offset, so no return is lost to them. The identity gives the scan itself, bit for bit."""
    if laser.is_identity():
        return scan
    r = np.asarray(scan.ranges, dtype=np.float64)
    hit = np.isfinite(r) & (r < scan.range_max)
    a = scan.angles()[hit]
    p = laser.apply(np.column_stack([r[hit] * np.cos(a), r[hit] * np.sin(a)]))
    n, inc = len(r), scan.angle_increment
    rel = (np.arctan2(p[:, 1], p[:, 0]) - scan.angle_min) * math.copysign(1.0, inc) % (2 * math.pi)
    k = np.rint(rel / abs(inc)).astype(np.int64)
    full = n * abs(inc) >= 2 * math.pi - abs(inc) / 2      # a 360-degree scan: its last beam neighbours its first
    if full:
        k %= n
    keep = k < n
    out = np.full(n, np.inf)
    np.minimum.at(out, k[keep], np.hypot(p[keep, 0], p[keep, 1]))
    left, right = (np.roll(out, 1), np.roll(out, -1)) if full else (np.r_[np.inf, out[:-1]], np.r_[out[1:], np.inf])
    gap = np.isinf(out) & np.isfinite(left) & np.isfinite(right)
    out[gap] = np.maximum(left, right)[gap]
    d = math.hypot(laser.x, laser.y)
    return Scan(stamp=scan.stamp, angle_min=scan.angle_min, angle_increment=inc,
                range_min=max(0.0, scan.range_min - d), range_max=scan.range_max + d,
                ranges=out.astype(np.float32), frame_id=norm_frame(base_frame))


class Mapper:
    """ROS messages -> rlnav dataclasses, each refused (MappingError) when it is bad input."""

    def __init__(self, cfg: BridgeConfig):
        self.cfg = cfg
        self.map_to_odom: Transform2D | None = None   # latest map -> odom from /tf
        self.map_to_odom_stamp = -math.inf
        self.static: dict[str, tuple[str, Transform2D]] = {}   # child -> (parent, parent -> child), /tf_static

    # ------------------------------------------------------------ frames

    def to_odom(self, frame: str, pts: np.ndarray) -> np.ndarray:
        f = norm_frame(frame)
        if f == norm_frame(self.cfg.odom_frame):
            return np.asarray(pts, dtype=float).reshape(-1, 2)
        if f == norm_frame(self.cfg.map_frame):
            if self.map_to_odom is None:
                raise MappingError(f"frame {frame!r} needs {self.cfg.map_frame} -> {self.cfg.odom_frame} "
                                   "on /tf, none seen yet")
            return self.map_to_odom.inverse().apply(pts)
        raise MappingError(f"frame {frame!r} is neither {self.cfg.odom_frame!r} nor {self.cfg.map_frame!r}")

    def from_odom(self, frame: str, pts: np.ndarray) -> np.ndarray:
        """Points in odom's frame moved into ``frame`` (odom's or the map's), the inverse of to_odom."""
        f = norm_frame(frame)
        if f == norm_frame(self.cfg.odom_frame):
            return np.asarray(pts, dtype=float).reshape(-1, 2)
        self.to_odom(frame, np.zeros((1, 2)))      # the same refusal for a frame we cannot map
        return self.map_to_odom.apply(pts)

    def yaw_from_odom(self, frame: str, yaw: float) -> float:
        if norm_frame(frame) == norm_frame(self.cfg.map_frame) and self.map_to_odom is not None:
            return wrap_angle(yaw + self.map_to_odom.yaw)
        return yaw

    def yaw_to_odom(self, frame: str, yaw: float) -> float:
        if norm_frame(frame) == norm_frame(self.cfg.map_frame) and self.map_to_odom is not None:
            return wrap_angle(yaw - self.map_to_odom.yaw)
        return yaw

    def tf(self, msg) -> bool:
        """Take ``map -> odom`` from a tf2_msgs/TFMessage; True when it held one."""
        found = False
        for t in msg.transforms:
            if (norm_frame(t.header.frame_id) == norm_frame(self.cfg.map_frame)
                    and norm_frame(t.child_frame_id) == norm_frame(self.cfg.odom_frame)):
                self.map_to_odom = transform_of(t)
                self.map_to_odom_stamp = stamp_of(t.header)
                found = True
        return found

    def tf_static(self, msg) -> None:
        """Keep every transform of a /tf_static message (each publisher latches its own message)."""
        links = {norm_frame(t.child_frame_id): (norm_frame(t.header.frame_id), transform_of(t)) for t in msg.transforms}
        self.static.update(links)

    def laser(self, frame: str) -> tuple[Transform2D, str]:
        """base -> the scan's ``frame`` and where it comes from: /tf_static's chain from the frame up to
        the highest of the base's frames on it, else the profile's laser offset."""
        f, t, found = norm_frame(frame), Transform2D(), None
        bases = {norm_frame(b) for b in self.cfg.base_frames}
        for _ in range(32):                  # a loop in a bad /tf_static cannot hang the bridge
            if f in bases:
                found = (t, f)
            if f not in self.static:
                break
            f, link = self.static[f]
            t = link.then(t)
        if found is not None:
            return found[0], f"/tf_static {found[1]} -> {norm_frame(frame)}"
        return Transform2D(*self.cfg.profile.laser_offset), f"profile {self.cfg.profile.name}"

    def scan_in_base(self, scan: Scan) -> tuple[Scan, str]:
        """The scan in the base's frame (scan_in_base) and the source of the laser's transform."""
        laser, source = self.laser(scan.frame_id)
        return scan_in_base(scan, laser, self.cfg.base_frames[0]), source

    # ------------------------------------------------------------ messages

    def scan(self, msg) -> Scan:
        """sensor_msgs/LaserScan. REP-117: +inf no return, -inf too close, NaN an erroneous reading.

        Readings under range_min are what many drivers (the Burger's LDS-01 among them) send for no
        return: they become +inf, as costmaps treat them. NaN beams become +inf too while they are few;
        a scan with more than ``max_nan_fraction`` of them is dropped (a faulty sensor must not look
        like free space)."""
        frames = self.cfg.scan_frames
        if frames and norm_frame(msg.header.frame_id) not in {norm_frame(f) for f in frames}:
            raise MappingError(f"scan frame {msg.header.frame_id!r} is not one of {list(frames)}")
        r = np.asarray(msg.ranges, dtype=np.float32)
        if r.size == 0:
            raise MappingError("scan has no ranges")
        if r.size > MAX_BEAMS:
            raise MappingError(f"scan of {r.size} beams exceeds {MAX_BEAMS}")
        inc, rmin, rmax = float(msg.angle_increment), float(msg.range_min), float(msg.range_max)
        _finite(msg.angle_min, inc, rmin, rmax)
        if inc == 0.0 or not (0.0 <= rmin < rmax):
            raise MappingError("scan geometry is invalid (angle_increment 0 or range_min >= range_max)")
        nan = np.isnan(r)
        if nan.mean() > self.cfg.max_nan_fraction:
            raise MappingError(f"scan has {int(nan.sum())} NaN ranges of {r.size}")
        r = np.where(np.isneginf(r), rmin, r)
        r = np.where(nan | (r < rmin), np.inf, r).astype(np.float32)
        return Scan(stamp=stamp_of(msg.header), angle_min=float(msg.angle_min), angle_increment=inc,
                    range_min=rmin, range_max=rmax, ranges=r, frame_id=norm_frame(msg.header.frame_id))

    def odom(self, msg) -> Odom:
        """nav_msgs/Odometry in the odom frame (its twist is in the child frame: v forward, w yaw rate)."""
        if norm_frame(msg.header.frame_id) != norm_frame(self.cfg.odom_frame):
            raise MappingError(f"odometry frame {msg.header.frame_id!r} is not {self.cfg.odom_frame!r}")
        p = msg.pose.pose.position
        tw = msg.twist.twist
        _position(p.x, p.y)
        _finite(tw.linear.x, tw.angular.z)
        return Odom(stamp=stamp_of(msg.header), x=float(p.x), y=float(p.y), yaw=quat_yaw(msg.pose.pose.orientation),
                    v=float(tw.linear.x), w=float(tw.angular.z), frame_id=norm_frame(self.cfg.odom_frame),
                    child_frame_id=norm_frame(msg.child_frame_id) or norm_frame(self.cfg.base_frames[0]))

    def path(self, msg) -> tuple[str, np.ndarray, float]:
        """nav_msgs/Path -> (frame, points in that frame, stamp); moved to odom at each publication."""
        if len(msg.poses) == 0:
            raise MappingError("path is empty")
        if len(msg.poses) > MAX_PATH_POSES:
            raise MappingError(f"path of {len(msg.poses)} poses exceeds {MAX_PATH_POSES}")
        pts = np.array([(ps.pose.position.x, ps.pose.position.y) for ps in msg.poses], dtype=float)
        if not np.isfinite(pts).all():
            raise MappingError("path has non-finite points")
        if (np.abs(pts) > MAX_COORD).any():
            raise MappingError(f"path has points beyond {MAX_COORD:g} m")
        frame = msg.header.frame_id or msg.poses[0].header.frame_id   # some planners fill only the poses
        self.to_odom(frame, pts[:1])          # refuse now a frame we can never map
        return frame, pts, stamp_of(msg.header)

    def goal(self, msg) -> tuple[str, float, float, float, float]:
        """geometry_msgs/PoseStamped -> (frame, x, y, yaw, stamp) in its own frame."""
        p = msg.pose.position
        _position(p.x, p.y)
        yaw = quat_yaw(msg.pose.orientation)
        self.to_odom(msg.header.frame_id, np.array([[p.x, p.y]]))
        return msg.header.frame_id, float(p.x), float(p.y), yaw, stamp_of(msg.header)


class BridgeCore:
    """The bridge's state between the two sides: latest plan and goal (republished at 1 Hz, moved into
    odom's frame each time so a new ``map -> odom`` applies), the planner's commands with a watchdog,
    the goal's status, and the counters of dropped messages by topic."""

    def __init__(self, cfg: BridgeConfig):
        self.cfg = cfg
        self.mapper = Mapper(cfg)
        self.plan: tuple[str, np.ndarray, float] | None = None
        self.goal: tuple[str, float, float, float, float] | None = None
        self.last_plan_goal_pub = -math.inf
        self.last_cmd_at = -math.inf
        self.dropped: dict[str, int] = {}
        self.forwarded: dict[str, int] = {}
        self.tracker = GoalTracker(cfg.goal_timeout)
        self.odom: Odom | None = None           # the latest odometry, for feedback
        self.scan: Scan | None = None           # the latest scan, for RViz
        self._plan_end: np.ndarray | None = None

    def drop(self, topic: str) -> int:
        self.dropped[topic] = self.dropped.get(topic, 0) + 1
        return self.dropped[topic]

    def count(self, topic: str) -> None:
        self.forwarded[topic] = self.forwarded.get(topic, 0) + 1

    # ------------------------------------------------------------ robot -> planner

    def plan_goal_in_odom(self) -> tuple[Path | None, Goal | None]:
        """The latest plan and goal in odom's frame, or None where there is none (or no transform)."""
        path = goal = None
        if self.plan is not None:
            frame, pts, st = self.plan
            try:
                path = Path(stamp=st, points=self.mapper.to_odom(frame, pts), frame_id=norm_frame(self.cfg.odom_frame))
            except MappingError:
                path = None
        if self.goal is not None:
            frame, x, y, yaw, st = self.goal
            try:
                (gx, gy), = self.mapper.to_odom(frame, np.array([[x, y]]))
                goal = Goal(stamp=st, x=float(gx), y=float(gy), yaw=self.mapper.yaw_to_odom(frame, yaw),
                            frame_id=norm_frame(self.cfg.odom_frame))
            except MappingError:
                goal = None
        elif path is not None:  # move_base publishes a plan; its last pose is where it goes
            gx, gy = path.points[-1]
            goal = Goal(stamp=path.stamp, x=float(gx), y=float(gy), frame_id=path.frame_id)
        return path, goal

    def set_plan(self, msg, now: float) -> str | None:
        """A new plan (move_base republishes it as it replans). Without a goal topic its last pose is
        the goal, and a last pose that moved makes a new goal. Returns a goal-status change."""
        self.plan = self.mapper.path(msg)
        self.last_plan_goal_pub = -math.inf
        end = self.plan[1][-1]
        if self.goal is None and (self._plan_end is None or np.hypot(*(end - self._plan_end)) > 0.2):
            self._plan_end = end
            return self.tracker.new_goal(now)
        return None

    def set_goal(self, msg, now: float) -> str | None:
        self.goal = self.mapper.goal(msg)
        self.last_plan_goal_pub = -math.inf
        return self.tracker.new_goal(now)

    def set_own_plan(self, frame: str, pts: np.ndarray, stamp: float) -> None:
        """A plan the bridge made itself (an action's goal with no global planner on the robot)."""
        self.plan = (frame, np.asarray(pts, dtype=float), stamp)
        self._plan_end = self.plan[1][-1]
        self.last_plan_goal_pub = -math.inf

    def clear_goal(self) -> None:
        """No plan, no goal: nothing is republished (a cancelled goal)."""
        self.plan = self.goal = self._plan_end = None

    def contact(self, scan: Scan, now: float) -> str | None:
        """A return inside the robot's footprint (the scan is in the base's frame) while a goal is
        active: a collision, the goal failed."""
        r = scan.ranges[np.isfinite(scan.ranges)]
        prof = self.cfg.profile
        if self.tracker.state != "active" or not r.size or r.min() >= prof.radius:
            return None
        if not prof.footprint:
            return self.tracker.fail(f"collision: an obstacle {r.min():.3f} m from the scan's centre, inside "
                                     f"the robot's {prof.radius:g} m radius", now)
        pts = scan_points_robot(scan)
        if not prof.inside(pts).any():
            return None
        return self.tracker.fail(f"collision: an obstacle inside the {prof.name} footprint", now)

    def republish_due(self, now: float) -> bool:
        if now - self.last_plan_goal_pub >= REPUBLISH_S and (self.plan is not None or self.goal is not None):
            self.last_plan_goal_pub = now
            return True
        return False

    # ------------------------------------------------------------ planner -> robot

    def command(self, t: Twist, now: float) -> tuple[float, float]:
        """The velocity to send to the robot: finite, within the robot profile's box."""
        self.last_cmd_at = now
        if not (math.isfinite(t.v) and math.isfinite(t.w)):
            return 0.0, 0.0
        return self.cfg.profile.clamp(t.v, t.w)

    def watchdog(self, now: float) -> bool:
        """True when the bridge must send a zero command: the planner went silent (died, lost link)."""
        silent = now - self.last_cmd_at
        t = self.cfg.cmd_timeout
        return t <= silent <= t + STOP_REPEAT_S and self.last_cmd_at > -math.inf


def decode_status_reason(payload: bytes) -> tuple[str, str | None]:
    """``(status, reason)`` of ``goal_status`` (its ``reason``) or ``planner/state`` (its ``last_error``)."""
    m = unpack(payload)
    reason = m.get("reason") or m.get("last_error") or None
    return decode_status(payload), reason if isinstance(reason, str) else None


MAX_LOCAL_POINTS = 5000


def decode_local(payload: bytes) -> dict:
    """``rlnav/<robot>/planner/local``, checked: pose [x, y, yaw], cmd [v, w], status, frame_id, stamp,
    and the (N, 2) arrays plan and obstacles (finite, at most MAX_LOCAL_POINTS each)."""
    m = unpack(payload)
    try:
        out = {"pose": np.asarray(m["pose"], dtype=float).reshape(3), "cmd": np.asarray(m["cmd"], dtype=float).reshape(2),
               "status": str(m.get("status", "")), "frame_id": str(m.get("frame_id") or "odom"),
               "stamp": float(m["stamp"])}
        for k in ("plan", "obstacles"):
            a = np.asarray(m.get(k) or np.zeros((0, 2)), dtype=float)
            if a.ndim != 2 or a.shape[1] != 2 or len(a) > MAX_LOCAL_POINTS:
                raise MappingError(f"planner/local: {k} is not a list of at most {MAX_LOCAL_POINTS} [x, y]")
            out[k] = a
    except (KeyError, TypeError, ValueError) as e:
        raise MappingError(f"planner/local: {e}") from None
    if not all(np.isfinite(v).all() for v in (out["pose"], out["cmd"], out["plan"], out["obstacles"], out["stamp"])):
        raise MappingError("planner/local: non-finite values")
    return out


def decode_status(payload: bytes) -> str:
    """The ``status`` word of ``rlnav/<robot>/goal_status`` or ``rlnav/<robot>/planner/state`` (msgpack maps)."""
    status = unpack(payload).get("status")
    if not isinstance(status, str) or not status:
        raise MappingError("no 'status' string")
    return status


class GoalTracker:
    """The goal's status for the robot's side: ``active`` from a new goal until the planner says it has
    arrived (``reached``), gives up (``failed``: a plugin error, or a ``failed`` on goal_status), or the
    goal has been active longer than ``timeout_s`` (``failed``). Returns each change once."""

    FAILED = ("failed", "plugin_error", "aborted", "no_plan")

    def __init__(self, timeout_s: float = GOAL_TIMEOUT_S, grace_s: float = 1.0):
        self.timeout_s = timeout_s
        # The planner's state comes at 2 Hz: one sent before it had the new goal must not end it.
        self.grace_s = grace_s
        self.state: str | None = None
        self.reason: str | None = None    # why it failed, for the action's status text
        self.since = -math.inf
        self._said: str | None = None     # the planner's last reason, which may come before its status

    def _set(self, state: str, reason: str | None = None) -> str | None:
        if state == self.state:
            return None
        self.state, self.reason = state, reason
        return state

    def new_goal(self, now: float) -> str | None:
        self.since = now
        self.state = self._said = None
        return self._set("active")

    def fail(self, reason: str, now: float) -> str | None:
        return self._set("failed", reason) if self.state == "active" else None

    def cancel(self) -> str | None:
        return self._set("canceled") if self.state == "active" else None

    def planner(self, status: str, now: float, reason: str | None = None) -> str | None:
        if self.state != "active" or now - self.since < self.grace_s:
            return None
        if reason and status in self.FAILED:
            self._said = reason
        if status in ("arrived", "reached"):
            return self._set("reached")
        if status in self.FAILED:
            return self._set("failed", f"{status}: {self._said or reason or 'the planner gave up'}")
        return None

    def tick(self, now: float) -> str | None:
        if self.state == "active" and now - self.since > self.timeout_s:
            return self._set("failed", f"timeout: the goal was not reached in {self.timeout_s:g} s")
        return None
