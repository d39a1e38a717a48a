import math

import msgpack
import numpy as np
import pytest

from rlnav import messages as m


def test_round_trips():
    s = m.Scan(stamp=12.5, angle_min=-math.pi, angle_increment=2 * math.pi / 360, range_min=0.12,
               range_max=3.5, ranges=np.linspace(0.2, 3.6, 360).astype(np.float32))
    s2 = m.decode_scan(m.encode_scan(s))
    assert s2.stamp == pytest.approx(12.5) and np.allclose(s2.ranges, s.ranges)
    o = m.Odom(stamp=1.25, x=1.0, y=-2.0, yaw=3.0, v=0.3, w=-0.5)
    o2 = m.decode_odom(m.encode_odom(o))
    assert (o2.x, o2.y, o2.v, o2.w) == (1.0, -2.0, 0.3, -0.5) and o2.yaw == pytest.approx(3.0)
    p = m.Path(stamp=0.0, points=np.array([[0.0, 0.0], [0.2, 0.1], [0.4, 0.2]]))
    assert np.allclose(m.decode_path(m.encode_path(p)).points, p.points)
    g = m.decode_goal(m.encode_goal(m.Goal(stamp=3.0, x=4.0, y=0.5, yaw=-1.0)))
    assert (g.x, g.y) == (4.0, 0.5) and g.yaw == pytest.approx(-1.0)
    t = m.decode_twist(m.encode_twist(m.Twist(0.3, -0.5)))
    assert (t.v, t.w) == (0.3, -0.5)
    e = m.decode_episode(m.encode_episode(m.Episode("outcome", "r", 2, 7, "scn1b", 1.0, "reached", 33.2,
                                                    {"record": {"x": 1}})))
    assert e.outcome == "reached" and e.extra["record"] == {"x": 1}


def test_stamps_carry_over_to_seconds():
    for t in (0.0, 0.9999999999, 1.0, 2.1, 123456.7):
        d = m.stamp_to_dict(t)
        assert 0 <= d["nanosec"] < 1e9 and d["sec"] + d["nanosec"] * 1e-9 == pytest.approx(t, abs=1e-9)


def test_ros_shape_and_array_forms():
    raw = msgpack.unpackb(m.encode_odom(m.Odom(0.0, 1, 2, 0.0)))
    assert set(raw) == {"header", "child_frame_id", "pose", "twist"}
    assert raw["header"]["stamp"] == {"sec": 0, "nanosec": 0}
    assert raw["pose"]["pose"]["orientation"]["w"] == 1.0
    # a third-party client may send ranges as a plain list with inf and NaN beams (REP-117)
    scan = {"header": {"stamp": {"sec": 1, "nanosec": 5}, "frame_id": "laser"}, "angle_min": 0.0,
            "angle_max": 6.0, "angle_increment": 0.5, "time_increment": 0.0, "scan_time": 0.1,
            "range_min": 0.1, "range_max": 3.5, "ranges": [1.0, float("inf"), float("nan"), 4.0],
            "intensities": []}
    s = m.decode_scan(msgpack.packb(scan))
    assert np.isinf(s.ranges[1]) and np.isinf(s.ranges[2])
    assert list(s.clean_ranges()) == [1.0, 3.5, 3.5, 3.5]


@pytest.mark.parametrize("payload", [
    b"", b"\xc1", b"not msgpack at all", msgpack.packb([1, 2, 3]), msgpack.packb({"linear": 1}),
    msgpack.packb({"linear": {"x": "fast"}, "angular": {"z": 0}}),
    msgpack.packb({"linear": {"x": True}, "angular": {"z": 0}}),
    msgpack.packb({"a": [[[[[[[[[[]]]]]]]]]]}),
])
def test_malformed_payloads_raise_decode_error(payload):
    for dec in (m.decode_twist, m.decode_scan, m.decode_odom, m.decode_path, m.decode_goal, m.decode_episode):
        with pytest.raises(m.DecodeError):
            dec(payload)


def test_huge_and_non_finite_are_refused():
    big = msgpack.packb({"header": {"stamp": {"sec": 0, "nanosec": 0}}, "poses": [0] * 1_000_000})
    with pytest.raises(m.DecodeError):
        m.decode_path(big)
    with pytest.raises(m.DecodeError):
        m.decode_scan(msgpack.packb({"ranges": b"\x00" * (4 * 1_000_000)}))
    with pytest.raises(m.DecodeError):
        m.decode_odom(m.encode_odom(m.Odom(0.0, float("inf"), 0, 0)))
    for far in (1e308, -2e7):   # finite, but no real pose: a grid index of it overflows
        for decode, msg in ((m.decode_odom, m.encode_odom(m.Odom(0.0, far, 0, 0))),
                            (m.decode_goal, m.encode_goal(m.Goal(0.0, 0.0, far))),
                            (m.decode_path, m.encode_path(m.Path(0.0, np.array([[0.0, 0.0], [far, 0.0]]))))):
            with pytest.raises(m.DecodeError, match="beyond"):
                decode(msg)
    t = m.decode_twist(m.encode_twist(m.Twist(float("nan"), 0.0)))  # the receiver stops on it
    assert math.isnan(t.v)
