"""Property tests (Hypothesis) of every wire codec: the msgpack codecs of rlnav/messages.py, the ROS 2
bridge's CDR codec (services/bridges/ros2/wire.py) and the bridges' status decoders.

For each: a generated valid value survives encode -> decode; and whatever arrives (arbitrary bytes,
arbitrary msgpack objects, valid messages with fields broken, deleted, truncated or flipped) either
decodes to a well-formed value or raises the codec's refusal (DecodeError, WireError, MappingError),
never TypeError, KeyError, OverflowError...: the bus counts a ValueError as a drop, anything else
would end the subscriber's thread. Derandomized, so CI draws the same examples every run.
"""

from __future__ import annotations

import dataclasses
import math

import msgpack
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from rlnav import fuzz
from rlnav import messages as m
from rlnav.protocol import OUTCOMES
from services.bridges import core
from services.bridges.ros2 import wire

# Fixed examples (derandomize) and no deadline: a loaded 2-core CI runner must not turn slowness into failures.
FAST = settings(max_examples=25, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
FUZZ = settings(FAST, max_examples=50)

# ---------------------------------------------------------------- generated values

finite = st.floats(allow_nan=False, allow_infinity=False)
coord = st.floats(-m.MAX_COORD, m.MAX_COORD)
angle = st.floats(-math.pi, math.pi)
stamp = st.floats(0.0, 4e9)                     # Unix time, or the sim's clock in lockstep
frame = st.text(max_size=30)
msgpack_int = st.integers(-2 ** 63, 2 ** 64 - 1)  # what msgpack can carry
leaf = st.none() | st.booleans() | msgpack_int | st.floats() | st.text(max_size=20) | st.binary(max_size=64)
# arbitrary msgpack-shaped objects (lists and string-keyed maps of the leaves)
objects = st.recursive(leaf, lambda c: st.lists(c, max_size=5) | st.dictionaries(st.text(max_size=10), c, max_size=5),
                       max_leaves=25)


@st.composite
def scans(draw):
    n = draw(st.integers(1, 400))
    rmin = draw(st.floats(0.0, 100.0))
    return m.Scan(stamp=draw(stamp), angle_min=draw(finite), angle_increment=draw(finite.filter(bool)),
                  range_min=rmin, range_max=rmin + draw(st.floats(1e-3, 100.0)),
                  ranges=draw(hnp.arrays(np.float32, n, elements=st.floats(width=32))), frame_id=draw(frame))


odoms = st.builds(m.Odom, stamp=stamp, x=coord, y=coord, yaw=angle, v=finite, w=finite, frame_id=frame,
                  child_frame_id=frame, run=st.none() | msgpack_int)
paths = st.builds(m.Path, stamp=stamp, frame_id=frame,
                  points=st.lists(st.tuples(coord, coord), min_size=1, max_size=40).map(np.array))
goals = st.builds(m.Goal, stamp=stamp, x=coord, y=coord, yaw=angle, frame_id=frame)
# a cmd_vel's non-finite values are the receiver's to stop on, so the codec carries them
twists = st.builds(m.Twist, v=st.floats(), w=st.floats(), stamp=st.none() | stamp)


@st.composite
def episodes(draw):
    event = draw(st.sampled_from(("start", "outcome")))
    extra_keys = st.text(max_size=10).filter(lambda k: k not in m._EPISODE_KEYS)
    return m.Episode(event=event, robot=draw(frame), run=draw(msgpack_int), seed=draw(msgpack_int),
                     scenario=draw(frame), stamp=draw(stamp),
                     outcome=draw(st.sampled_from(OUTCOMES)) if event == "outcome" else None,
                     time_s=draw(st.none() | finite), extra=draw(st.dictionaries(extra_keys, objects, max_size=4)))


# ---------------------------------------------------------------- what a decoded value must be


def same_float(a, b) -> bool:
    return a == b or (math.isnan(a) and math.isnan(b))


def same_angle(a, b) -> bool:
    return abs(math.remainder(a - b, 2 * math.pi)) < 1e-9


def same_stamp(a, b) -> bool:
    return abs(a - b) <= 1e-6      # sec + nanosec: nanosecond rounding of a float near 4e9 s


def in_bounds(*xs) -> bool:
    return all(math.isfinite(x) and abs(x) <= m.MAX_COORD for x in xs)


def well_formed_scan(s: m.Scan) -> None:
    r = s.ranges
    assert r.dtype == np.float32 and r.ndim == 1 and 1 <= len(r) <= m.MAX_BEAMS and not np.isnan(r).any()
    assert all(math.isfinite(v) for v in (s.stamp, s.angle_min, s.angle_increment, s.range_min, s.range_max))
    assert s.angle_increment != 0 and 0 <= s.range_min < s.range_max and isinstance(s.frame_id, str)


def well_formed_odom(o: m.Odom) -> None:
    assert in_bounds(o.x, o.y) and all(math.isfinite(v) for v in (o.stamp, o.yaw, o.v, o.w))
    assert isinstance(o.frame_id, str) and isinstance(o.child_frame_id, str)
    assert o.run is None or (type(o.run) is int)


def well_formed_path(p: m.Path) -> None:
    assert p.points.ndim == 2 and p.points.shape[1] == 2 and 1 <= len(p.points) <= m.MAX_PATH_POSES
    assert in_bounds(*p.points.ravel()) and math.isfinite(p.stamp) and isinstance(p.frame_id, str)


def well_formed_goal(g: m.Goal) -> None:
    assert in_bounds(g.x, g.y) and math.isfinite(g.stamp) and math.isfinite(g.yaw) and isinstance(g.frame_id, str)


def well_formed_twist(t: m.Twist) -> None:
    assert isinstance(t.v, float) and isinstance(t.w, float)
    assert t.stamp is None or math.isfinite(t.stamp)


def well_formed_episode(e: m.Episode) -> None:
    assert e.event in ("start", "outcome") and isinstance(e.robot, str) and isinstance(e.scenario, str)
    assert type(e.run) is int and type(e.seed) is int and math.isfinite(e.stamp)
    assert e.outcome in OUTCOMES if e.event == "outcome" else e.outcome is None or e.outcome in OUTCOMES
    assert e.time_s is None or math.isfinite(e.time_s)
    assert isinstance(e.extra, dict) and not set(e.extra) & m._EPISODE_KEYS


# leaf: (valid values, encode, decode, the checks of a decoded value)
CODECS = {
    "scan": (scans(), m.encode_scan, m.decode_scan, well_formed_scan),
    "odom": (odoms, m.encode_odom, m.decode_odom, well_formed_odom),
    "plan": (paths, m.encode_path, m.decode_path, well_formed_path),
    "goal": (goals, m.encode_goal, m.decode_goal, well_formed_goal),
    "cmd_vel": (twists, m.encode_twist, m.decode_twist, well_formed_twist),
    "episode": (episodes(), m.encode_episode, m.decode_episode, well_formed_episode),
}


def decodes_or_refuses(leaf: str, payload: bytes) -> None:
    _, _, decode, check = CODECS[leaf]
    try:
        value = decode(payload)
    except m.DecodeError:
        return
    check(value)


# ---------------------------------------------------------------- round trips


@FAST
@given(scans())
def test_scan_round_trip(s):
    d = m.decode_scan(m.encode_scan(s))
    well_formed_scan(d)
    assert np.array_equal(d.ranges, np.where(np.isnan(s.ranges), np.inf, s.ranges))   # NaN: no return
    assert (d.angle_min, d.angle_increment, d.range_min, d.range_max, d.frame_id) == \
        (s.angle_min, s.angle_increment, s.range_min, s.range_max, s.frame_id)
    assert same_stamp(d.stamp, s.stamp)


@FAST
@given(odoms)
def test_odom_round_trip(o):
    d = m.decode_odom(m.encode_odom(o))
    well_formed_odom(d)
    assert (d.x, d.y, d.v, d.w, d.frame_id, d.child_frame_id, d.run) == (o.x, o.y, o.v, o.w, o.frame_id,
                                                                          o.child_frame_id, o.run)
    assert same_angle(d.yaw, o.yaw) and same_stamp(d.stamp, o.stamp)


@FAST
@given(paths)
def test_path_round_trip(p):
    d = m.decode_path(m.encode_path(p))
    well_formed_path(d)
    assert np.array_equal(d.points, p.points) and d.frame_id == p.frame_id and same_stamp(d.stamp, p.stamp)


@FAST
@given(goals)
def test_goal_round_trip(g):
    d = m.decode_goal(m.encode_goal(g))
    well_formed_goal(d)
    assert (d.x, d.y, d.frame_id) == (g.x, g.y, g.frame_id) and same_angle(d.yaw, g.yaw)
    assert same_stamp(d.stamp, g.stamp)


@FAST
@given(twists)
def test_twist_round_trip(t):
    d = m.decode_twist(m.encode_twist(t))
    well_formed_twist(d)
    assert same_float(d.v, t.v) and same_float(d.w, t.w)
    assert (d.stamp is None) == (t.stamp is None) and (t.stamp is None or same_stamp(d.stamp, t.stamp))


@FAST
@given(episodes())
def test_episode_round_trip(e):
    d = m.decode_episode(m.encode_episode(e))
    well_formed_episode(d)
    assert (d.event, d.robot, d.run, d.seed, d.scenario, d.outcome, d.time_s) == \
        (e.event, e.robot, e.run, e.seed, e.scenario, e.outcome, e.time_s)
    assert same_stamp(d.stamp, e.stamp) and m.pack(d.extra) == m.pack(e.extra)   # bytes: NaN equals itself


@FAST
@given(st.sampled_from(("odom", "goal")), st.floats(m.MAX_COORD, exclude_min=True, allow_infinity=False),
       st.sampled_from((1.0, -1.0)))
def test_a_position_beyond_max_coord_is_refused(leaf, far, sign):
    value = m.Odom(1.0, sign * far, 0.0, 0.0) if leaf == "odom" else m.Goal(1.0, 0.0, sign * far)
    with pytest.raises(m.DecodeError, match="beyond"):
        CODECS[leaf][2](CODECS[leaf][1](value))


@settings(FAST, max_examples=100)
@given(st.sampled_from(("odom", "goal")), st.tuples(*[finite | st.sampled_from((1e200, -1e200, 1e308, -1e308))] * 4))
def test_any_finite_orientation_gives_a_finite_yaw_or_is_refused(leaf, q):
    """Huge components overflow the yaw's products (inf - inf is NaN): no NaN yaw may reach a planner."""
    tree = fuzz.msgpack_tree(CODECS[leaf][1](m.Odom(1.0, 0.0, 0.0, 0.0) if leaf == "odom" else m.Goal(1.0, 0.0, 0.0)))
    pose = tree["pose"]["pose"] if leaf == "odom" else tree["pose"]
    pose["orientation"] = dict(zip("xyzw", q))
    decodes_or_refuses(leaf, m.pack(tree))


# ---------------------------------------------------------------- only DecodeError escapes


@st.composite
def broken(draw, leaf: str):
    """A valid message of ``leaf`` with one to three of its fields (at any depth) replaced by an
    arbitrary object or deleted, so the decoders' field checks are reached past the outer map; or any
    of its numbers replaced by another (extremes together: a quaternion of four huge components)."""
    tree = fuzz.msgpack_tree(CODECS[leaf][1](draw(CODECS[leaf][0])))
    if draw(st.booleans()):
        for where in list(fuzz._paths(tree)):
            v = fuzz._get(tree, where)
            if isinstance(v, (int, float)) and not isinstance(v, bool) and draw(st.booleans()):
                tree = fuzz._set(tree, where, draw(st.floats() | msgpack_int))
        return msgpack.packb(tree, use_bin_type=True)
    for _ in range(draw(st.integers(1, 3))):
        where = draw(st.sampled_from(list(fuzz._paths(tree))))
        if where and draw(st.booleans()):
            fuzz._delete(tree, where)
        else:
            tree = fuzz._set(tree, where, draw(objects))
    return msgpack.packb(tree, use_bin_type=True)


@st.composite
def damaged(draw, leaf: str):
    """A valid message's bytes truncated, or with a few bytes overwritten."""
    data = bytearray(CODECS[leaf][1](draw(CODECS[leaf][0])))
    if draw(st.booleans()):
        return bytes(data[:draw(st.integers(0, len(data) - 1))])
    for _ in range(draw(st.integers(1, 4))):
        data[draw(st.integers(0, len(data) - 1))] = draw(st.integers(0, 255))
    return bytes(data)


@pytest.mark.parametrize("leaf", sorted(CODECS))
def test_only_decode_error_escapes(leaf):
    @FUZZ
    @given(st.binary(max_size=256) | objects.map(lambda o: msgpack.packb(o, use_bin_type=True))
           | broken(leaf) | damaged(leaf))
    def prop(payload):
        decodes_or_refuses(leaf, payload)
    prop()


def test_unpack_refuses_what_is_not_bytes_or_a_map():
    @FUZZ
    @given(objects | st.binary(max_size=64) | msgpack_int)
    def prop(obj):
        payload = obj if isinstance(obj, bytes) else msgpack.packb(obj, use_bin_type=True)
        for data in (payload, obj):
            try:
                assert isinstance(m.unpack(data), dict)
            except m.DecodeError:
                pass
    prop()


# ---------------------------------------------------------------- the bridges' status decoders


def test_bridge_status_decoders_refuse_with_mapping_or_decode_error_only():
    status = msgpack.packb({"status": "driving", "reason": "x", "pose": [0.0, 1.0, 0.5], "cmd": [0.1, 0.0],
                            "stamp": 1.0, "plan": [[0.0, 0.0], [1.0, 0.0]], "obstacles": []})
    @st.composite
    def broken_status(draw):
        t = fuzz.msgpack_tree(status)
        where = draw(st.sampled_from(list(fuzz._paths(t))))
        return msgpack.packb(fuzz._set(t, where, draw(objects)), use_bin_type=True)

    @FUZZ
    @given(st.binary(max_size=128) | objects.map(lambda o: msgpack.packb(o, use_bin_type=True)) | broken_status())
    def prop(payload):
        for decode in (core.decode_status, core.decode_status_reason, core.decode_local):
            try:
                decode(payload)
            except (core.MappingError, m.DecodeError):
                pass
    prop()
    assert core.decode_status(status) == "driving" and core.decode_status_reason(status) == ("driving", "x")
    assert core.decode_local(status)["plan"].shape == (2, 2)


# ---------------------------------------------------------------- the ROS 2 bridge's CDR codec

CODEC = wire.Codec("jazzy")
T = CODEC.types
f32 = st.floats(width=32, allow_nan=False)          # a float32 field holds only float32 values
f64 = st.floats(allow_nan=False)
# CDR strings end at their NUL
cdr_text = st.text(st.characters(blacklist_characters="\x00", blacklist_categories=("Cs",)), max_size=20)
stamps = st.builds(T["builtin_interfaces/msg/Time"], sec=st.integers(-2 ** 31, 2 ** 31 - 1),
                   nanosec=st.integers(0, 2 ** 32 - 1))
headers = st.builds(T["std_msgs/msg/Header"], stamp=stamps, frame_id=cdr_text)
vec3 = st.builds(T["geometry_msgs/msg/Vector3"], x=f64, y=f64, z=f64)
quats = st.builds(T["geometry_msgs/msg/Quaternion"], x=f64, y=f64, z=f64, w=f64)
poses = st.builds(T["geometry_msgs/msg/Pose"], position=st.builds(T["geometry_msgs/msg/Point"], x=f64, y=f64, z=f64),
                  orientation=quats)
cov = hnp.arrays(np.float64, 36, elements=f64)
twist_msgs = st.builds(T[wire.TWIST], linear=vec3, angular=vec3)
pose_stamped = st.builds(T[wire.POSE], header=headers, pose=poses)
ROS_MESSAGES = {
    wire.SCAN: st.builds(T[wire.SCAN], header=headers, angle_min=f32, angle_max=f32, angle_increment=f32,
                         time_increment=f32, scan_time=f32, range_min=f32, range_max=f32,
                         ranges=hnp.arrays(np.float32, st.integers(0, 400), elements=st.floats(width=32)),
                         intensities=hnp.arrays(np.float32, st.integers(0, 10), elements=st.floats(width=32))),
    wire.ODOM: st.builds(T[wire.ODOM], header=headers, child_frame_id=cdr_text,
                         pose=st.builds(T["geometry_msgs/msg/PoseWithCovariance"], pose=poses, covariance=cov),
                         twist=st.builds(T["geometry_msgs/msg/TwistWithCovariance"], twist=twist_msgs, covariance=cov)),
    wire.PATH: st.builds(T[wire.PATH], header=headers, poses=st.lists(pose_stamped, max_size=10)),
    wire.POSE: pose_stamped,
    wire.TF: st.builds(T[wire.TF], transforms=st.lists(st.builds(
        T["geometry_msgs/msg/TransformStamped"], header=headers, child_frame_id=cdr_text,
        transform=st.builds(T["geometry_msgs/msg/Transform"], translation=vec3, rotation=quats)), max_size=4)),
    wire.TWIST: twist_msgs,
    wire.TWIST_STAMPED: st.builds(T[wire.TWIST_STAMPED], header=headers, twist=twist_msgs),
    wire.STRING: st.builds(T[wire.STRING], data=cdr_text),
}


def same_ros(a, b) -> bool:
    if dataclasses.is_dataclass(a):
        return type(a) is type(b) and all(same_ros(getattr(a, f.name), getattr(b, f.name))
                                          for f in dataclasses.fields(a))
    if isinstance(a, np.ndarray):
        return np.array_equal(a, b, equal_nan=True)
    if isinstance(a, list):
        return len(a) == len(b) and all(map(same_ros, a, b))
    return a == b


@pytest.mark.parametrize("typename", sorted(ROS_MESSAGES))
def test_cdr_round_trip(typename):
    @FAST
    @given(ROS_MESSAGES[typename])
    def prop(msg):
        data = CODEC.serialize(msg, typename)
        assert data[:4] == wire.CDR_LE_HEADER and same_ros(CODEC.deserialize(data, typename), msg)
    prop()


@st.composite
def damaged_cdr(draw, typename: str):
    data = bytearray(CODEC.serialize(draw(ROS_MESSAGES[typename]), typename))
    if draw(st.booleans()):
        return bytes(data[:draw(st.integers(0, len(data) - 1))])
    for _ in range(draw(st.integers(1, 4))):   # a length field among them claims far more than is there
        data[draw(st.integers(0, len(data) - 1))] = draw(st.integers(0, 255))
    return bytes(data)


@pytest.mark.parametrize("typename", sorted(ROS_MESSAGES))
def test_cdr_only_wire_error_escapes(typename):
    @FUZZ
    @given(st.binary(max_size=256) | st.binary(max_size=256).map(lambda b: wire.CDR_LE_HEADER + b)
           | damaged_cdr(typename))
    def prop(payload):
        try:
            CODEC.deserialize(payload, typename)
        except wire.WireError:
            pass
    prop()


@FAST
@given(st.binary(max_size=64) | st.none())
def test_rmw_zenoh_attachment_only_wire_error_escapes(data):
    try:
        seq, ts, gid = wire.parse_attachment(data)
    except wire.WireError:
        return
    assert len(data) == wire.ATTACHMENT.size and len(gid) == 16


# ---------------------------------------------------------------- the bridges' mapping of ROS messages

odom_header = st.builds(T["std_msgs/msg/Header"], stamp=stamps, frame_id=st.just("odom"))
MAPPED = {   # what the bridge maps from each, and the shared codec its rlnav message goes out with
    "odom": (st.builds(T[wire.ODOM], header=odom_header, child_frame_id=cdr_text,
                       pose=st.builds(T["geometry_msgs/msg/PoseWithCovariance"], pose=poses, covariance=cov),
                       twist=st.builds(T["geometry_msgs/msg/TwistWithCovariance"], twist=twist_msgs, covariance=cov)),
             lambda mp, msg: m.decode_odom(m.encode_odom(mp.odom(msg)))),
    "goal": (st.builds(T[wire.POSE], header=odom_header, pose=poses),
             lambda mp, msg: (lambda f, x, y, yaw, t: m.decode_goal(m.encode_goal(m.Goal(t, x, y, yaw))))(*mp.goal(msg))),
    "plan": (st.builds(T[wire.PATH], header=odom_header, poses=st.lists(st.builds(T[wire.POSE], header=odom_header,
                                                                                   pose=poses), max_size=5)),
             lambda mp, msg: (lambda f, pts, t: m.decode_path(m.encode_path(m.Path(t, pts))))(*mp.path(msg))),
}


@pytest.mark.parametrize("leaf", sorted(MAPPED))
def test_the_bridge_forwards_only_what_the_decoders_accept(leaf):
    """Whatever the bridges' Mapper accepts, the rlnav message it becomes decodes (else it should refuse it)."""
    strategy, forward = MAPPED[leaf]

    @settings(FAST)
    @given(strategy)
    def prop(msg):
        mapper = core.Mapper(core.BridgeConfig())
        try:
            forward(mapper, msg)
        except core.MappingError:
            pass        # refused by the bridge: dropped and counted there
    prop()
