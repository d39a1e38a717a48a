"""msgpack codecs for the ROS-mirrored messages on the wire (see docs/protocol.md).

Each message is a msgpack map whose field names and nesting are those of the ROS message
(``sensor_msgs/LaserScan``, ``nav_msgs/Odometry``, ``nav_msgs/Path``, ``geometry_msgs/PoseStamped``,
``geometry_msgs/Twist``). Inside the services we use the small flat dataclasses below; ``encode_*``
builds the ROS-shaped map, ``decode_*`` validates one and raises :class:`DecodeError` on anything
malformed, so a subscriber can drop and count it instead of crashing.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import msgpack
import numpy as np

from rlnav.protocol import OUTCOMES

# Bounds for untrusted payloads: msgpack refuses larger containers before allocating them.
MAX_PAYLOAD_BYTES = 4 * 1024 * 1024
MAX_MODEL_BYTES = 64 * 1024 * 1024      # a model file (rlnav/trainer/weights), the one bigger payload
MAX_BEAMS = 8192
MAX_PATH_POSES = 20000
MAX_COORD = 1e7     # metres: past any UTM northing; a bigger position is corrupt, and overflows a grid index
_UNPACK_LIMITS = dict(max_array_len=MAX_PATH_POSES * 2, max_map_len=256, max_str_len=4096,
                      max_bin_len=MAX_BEAMS * 4 * 2, max_ext_len=0)


class DecodeError(ValueError):
    """A payload that cannot be mapped to the expected message."""


# ---------------------------------------------------------------- internal message types


@dataclass
class Scan:
    stamp: float                  # s (sim clock in lockstep, wall clock otherwise)
    angle_min: float
    angle_increment: float
    range_min: float
    range_max: float
    ranges: np.ndarray            # float32; no return = inf or >= range_max (REP-117)
    frame_id: str = "base_scan"

    def clean_ranges(self) -> np.ndarray:
        """Ranges with every no-return (inf, NaN, >= range_max) replaced by range_max."""
        r = np.asarray(self.ranges, dtype=np.float32)
        return np.where(np.isfinite(r) & (r < self.range_max), np.maximum(r, 0.0), self.range_max)

    def angles(self) -> np.ndarray:
        return self.angle_min + self.angle_increment * np.arange(len(self.ranges), dtype=np.float64)


@dataclass
class Odom:
    stamp: float
    x: float
    y: float
    yaw: float
    v: float = 0.0                # body-frame forward velocity
    w: float = 0.0                # yaw rate
    frame_id: str = "odom"
    child_frame_id: str = "base_footprint"
    run: int | None = None        # lockstep: the run (of the episode events) this state belongs to


@dataclass
class Path:
    stamp: float
    points: np.ndarray            # (N, 2) float64 x, y
    frame_id: str = "odom"


@dataclass
class Goal:
    stamp: float
    x: float
    y: float
    yaw: float = 0.0
    frame_id: str = "odom"


@dataclass
class Twist:
    v: float = 0.0                # linear.x
    w: float = 0.0                # angular.z
    stamp: float | None = None    # lockstep: the stamp of the state (odom and scan) it answers


@dataclass
class Episode:
    """An episode event: ``start`` of a run or its ``outcome`` (see docs/protocol.md)."""
    event: str                    # "start" | "outcome"
    robot: str
    run: int
    seed: int
    scenario: str
    stamp: float
    outcome: str | None = None    # one of rlnav.protocol.Outcome
    time_s: float | None = None
    extra: dict = field(default_factory=dict)


# ---------------------------------------------------------------- helpers


def stamp_to_dict(t: float) -> dict:
    ns = int(round(t * 1e9))
    return {"sec": ns // 1_000_000_000, "nanosec": ns % 1_000_000_000}


def header(t: float, frame_id: str) -> dict:
    return {"stamp": stamp_to_dict(t), "frame_id": frame_id}


def yaw_to_quat(yaw: float) -> dict:
    return {"x": 0.0, "y": 0.0, "z": math.sin(yaw / 2.0), "w": math.cos(yaw / 2.0)}


def quat_to_yaw(q: dict) -> float:
    x, y, z, w = (_num(q, k) for k in ("x", "y", "z", "w"))
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    if math.isnan(yaw):   # finite but huge components: their products overflow, and inf - inf is NaN
        raise DecodeError("orientation is not a usable quaternion")
    return yaw


def pack(obj) -> bytes:
    return msgpack.packb(obj, use_bin_type=True)


def unpack(data: bytes) -> dict:
    """Unpack an untrusted payload into a map, within the size limits, or raise DecodeError."""
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise DecodeError("payload is not bytes")
    if len(data) > MAX_PAYLOAD_BYTES:
        raise DecodeError(f"payload of {len(data)} bytes exceeds {MAX_PAYLOAD_BYTES}")
    try:
        obj = msgpack.unpackb(bytes(data), raw=False, strict_map_key=True, **_UNPACK_LIMITS)
    except Exception as e:  # msgpack raises several types (ExtraData, ValueError, StackError...)
        raise DecodeError(f"not msgpack: {type(e).__name__}: {e}") from None
    if not isinstance(obj, dict):
        raise DecodeError(f"expected a map, got {type(obj).__name__}")
    return obj


def _get(d, key, typ=dict):
    if not isinstance(d, dict):
        raise DecodeError(f"expected a map around {key!r}")
    if key not in d:
        raise DecodeError(f"missing field {key!r}")
    v = d[key]
    if typ is not None and not isinstance(v, typ):
        raise DecodeError(f"field {key!r} has type {type(v).__name__}")
    return v


def _num(d, key, finite=True, default=None) -> float:
    if default is not None and isinstance(d, dict) and key not in d:
        return default
    v = _get(d, key, None)
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise DecodeError(f"field {key!r} is not a number")
    v = float(v)
    if finite and not math.isfinite(v):
        raise DecodeError(f"field {key!r} is not finite")
    return v


def _int(d, key) -> int:
    v = _get(d, key, None)
    if isinstance(v, bool) or not isinstance(v, int):   # not through float: a seed past 2**53 would change
        raise DecodeError(f"field {key!r} is not an integer")
    return v


def _coord(pos, key) -> float:
    v = _num(pos, key)
    if abs(v) > MAX_COORD:
        raise DecodeError(f"position {key}={v:g} is beyond {MAX_COORD:g} m")
    return v


def _stamp(msg: dict) -> float:
    st = _get(_get(msg, "header"), "stamp")
    sec, nsec = _num(st, "sec"), _num(st, "nanosec")
    if nsec < 0 or nsec >= 1e9:
        raise DecodeError("header.stamp.nanosec out of range")
    return sec + nsec * 1e-9


def _frame(msg: dict, default: str) -> str:
    h = _get(msg, "header")
    f = h.get("frame_id", default)
    if not isinstance(f, str):
        raise DecodeError("header.frame_id is not a string")
    return f


def encode_array(a: np.ndarray) -> bytes:
    """Numeric arrays travel as float32 little-endian bytes (compact; the contract allows both)."""
    return np.ascontiguousarray(a, dtype="<f4").tobytes()


def decode_array(v, key: str, max_len: int) -> np.ndarray:
    if isinstance(v, (bytes, bytearray)):
        if len(v) % 4:
            raise DecodeError(f"field {key!r}: byte length {len(v)} is not a multiple of 4")
        a = np.frombuffer(v, dtype="<f4").astype(np.float32)
    elif isinstance(v, list):
        if not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v):
            raise DecodeError(f"field {key!r}: not an array of numbers")
        a = np.asarray(v, dtype=np.float32)
    else:
        raise DecodeError(f"field {key!r}: expected an array or float32 bytes")
    if len(a) > max_len:
        raise DecodeError(f"field {key!r}: {len(a)} elements exceeds {max_len}")
    return a


# ---------------------------------------------------------------- LaserScan


def encode_scan(s: Scan) -> bytes:
    n = len(s.ranges)
    return pack({
        "header": header(s.stamp, s.frame_id),
        "angle_min": float(s.angle_min),
        "angle_max": float(s.angle_min + s.angle_increment * max(n - 1, 0)),
        "angle_increment": float(s.angle_increment),
        "time_increment": 0.0,
        "scan_time": 0.1,
        "range_min": float(s.range_min),
        "range_max": float(s.range_max),
        "ranges": encode_array(s.ranges),
        "intensities": b"",
    })


def decode_scan(data: bytes) -> Scan:
    m = unpack(data)
    ranges = decode_array(_get(m, "ranges", None), "ranges", MAX_BEAMS)
    if len(ranges) == 0:
        raise DecodeError("field 'ranges' is empty")
    inc = _num(m, "angle_increment")
    if inc == 0.0:
        raise DecodeError("field 'angle_increment' is zero")
    rmin, rmax = _num(m, "range_min"), _num(m, "range_max")
    if not (0.0 <= rmin < rmax):
        raise DecodeError("range_min/range_max are not 0 <= min < max")
    # NaN beams are invalid readings: treat as no return rather than refusing the whole scan.
    ranges[np.isnan(ranges)] = np.inf                 # decode_array's copy is ours to change
    return Scan(stamp=_stamp(m), angle_min=_num(m, "angle_min"), angle_increment=inc,
                range_min=rmin, range_max=rmax, ranges=ranges, frame_id=_frame(m, "base_scan"))


# ---------------------------------------------------------------- Odometry


def _vec3(x=0.0, y=0.0, z=0.0) -> dict:
    return {"x": float(x), "y": float(y), "z": float(z)}


def encode_odom(o: Odom) -> bytes:
    return pack({
        "header": header(o.stamp, o.frame_id),
        "child_frame_id": o.child_frame_id,
        "pose": {"pose": {"position": _vec3(o.x, o.y), "orientation": yaw_to_quat(o.yaw)},
                 "covariance": [0.0] * 36},
        "twist": {"twist": {"linear": _vec3(o.v), "angular": _vec3(0.0, 0.0, o.w)},
                  "covariance": [0.0] * 36},
        **({} if o.run is None else {"run": int(o.run)}),
    })


def decode_odom(data: bytes) -> Odom:
    m = unpack(data)
    pose = _get(_get(m, "pose"), "pose")
    pos = _get(pose, "position")
    twist = _get(_get(m, "twist"), "twist")
    child = m.get("child_frame_id", "base_footprint")
    if not isinstance(child, str):
        raise DecodeError("child_frame_id is not a string")
    run = m.get("run")
    if run is not None and (isinstance(run, bool) or not isinstance(run, int)):
        raise DecodeError("field 'run' is not an integer")
    return Odom(stamp=_stamp(m), x=_coord(pos, "x"), y=_coord(pos, "y"),
                yaw=quat_to_yaw(_get(pose, "orientation")),
                v=_num(_get(twist, "linear"), "x"), w=_num(_get(twist, "angular"), "z"),
                frame_id=_frame(m, "odom"), child_frame_id=child, run=run)


# ---------------------------------------------------------------- PoseStamped / Path


def _pose_stamped(t: float, frame: str, x: float, y: float, yaw: float = 0.0) -> dict:
    return {"header": header(t, frame),
            "pose": {"position": _vec3(x, y), "orientation": yaw_to_quat(yaw)}}


def encode_goal(g: Goal) -> bytes:
    return pack(_pose_stamped(g.stamp, g.frame_id, g.x, g.y, g.yaw))


def decode_goal(data: bytes) -> Goal:
    m = unpack(data)
    pose = _get(m, "pose")
    pos = _get(pose, "position")
    return Goal(stamp=_stamp(m), x=_coord(pos, "x"), y=_coord(pos, "y"),
                yaw=quat_to_yaw(_get(pose, "orientation")), frame_id=_frame(m, "odom"))


def encode_path(p: Path) -> bytes:
    pts = np.asarray(p.points, dtype=float).reshape(-1, 2)
    return pack({"header": header(p.stamp, p.frame_id),
                 "poses": [_pose_stamped(p.stamp, p.frame_id, x, y) for x, y in pts]})


def decode_path(data: bytes) -> Path:
    m = unpack(data)
    poses = _get(m, "poses", list)
    if not poses:
        raise DecodeError("field 'poses' is empty")
    if len(poses) > MAX_PATH_POSES:
        raise DecodeError(f"path of {len(poses)} poses exceeds {MAX_PATH_POSES}")
    pts = np.empty((len(poses), 2))
    for i, ps in enumerate(poses):
        pos = _get(_get(ps, "pose"), "position")
        pts[i] = _coord(pos, "x"), _coord(pos, "y")
    return Path(stamp=_stamp(m), points=pts, frame_id=_frame(m, "odom"))


# ---------------------------------------------------------------- Twist


def encode_twist(t: Twist) -> bytes:
    m = {"linear": _vec3(t.v), "angular": _vec3(0.0, 0.0, t.w)}
    if t.stamp is not None:
        m["header"] = header(t.stamp, "base_footprint")
    return pack(m)


def decode_twist(data: bytes) -> Twist:
    """Decode a cmd_vel. Non-finite values are *not* refused here: the receiver must stop on them."""
    m = unpack(data)
    return Twist(v=_num(_get(m, "linear"), "x", finite=False),
                 w=_num(_get(m, "angular"), "z", finite=False),
                 stamp=_stamp(m) if "header" in m else None)


# ---------------------------------------------------------------- Episode events


def encode_episode(e: Episode) -> bytes:
    d = {"event": e.event, "robot": e.robot, "run": e.run, "seed": e.seed, "scenario": e.scenario,
         "stamp": stamp_to_dict(e.stamp)}
    if e.outcome is not None:
        d["outcome"] = e.outcome
    if e.time_s is not None:
        d["time_s"] = e.time_s
    d.update(e.extra)
    return pack(d)


_EPISODE_KEYS = {"event", "robot", "run", "seed", "scenario", "stamp", "outcome", "time_s"}


def decode_episode(data: bytes) -> Episode:
    m = unpack(data)
    event = _get(m, "event", str)
    if event not in ("start", "outcome"):
        raise DecodeError(f"unknown episode event {event!r}")
    outcome = m.get("outcome")
    if event == "outcome" and outcome not in OUTCOMES:
        raise DecodeError(f"unknown outcome {outcome!r}")
    st = _get(m, "stamp")
    time_s = m.get("time_s")
    if time_s is not None:
        time_s = _num(m, "time_s")
    return Episode(event=event, robot=_get(m, "robot", str), run=_int(m, "run"),
                   seed=_int(m, "seed"), scenario=_get(m, "scenario", str),
                   stamp=_num(st, "sec") + _num(st, "nanosec") * 1e-9, outcome=outcome, time_s=time_s,
                   extra={k: v for k, v in m.items() if k not in _EPISODE_KEYS})
