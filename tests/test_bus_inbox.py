"""An inbox in one process, fed as Zenoh's callback feeds it: decoding on the consumer's side, malformed
samples counted and skipped, and the newest sample per key for state topics."""

from __future__ import annotations

from rlnav import messages as m
from rlnav.bus import Inbox
from rlnav.protocol import ANY_ROBOT, RobotKeys


class Payload(bytes):
    def to_bytes(self) -> bytes:
        return bytes(self)


class Sample:
    def __init__(self, key: str, payload: bytes):
        self.key_expr, self.payload = key, Payload(payload)


def twist(v: float) -> bytes:
    return m.encode_twist(m.Twist(v, 0.0))


def test_a_decoding_inbox_skips_and_reports_what_does_not_decode():
    dropped = []
    box = Inbox(8, keep_latest=False, max_bytes=1000, on_drop=lambda k, e: dropped.append((k, type(e))),
                decode=m.decode_twist)
    key = RobotKeys("r").cmd_vel
    for payload in (twist(0.1), b"\xc1", twist(0.2), b"\x00" * 1001, twist(0.3)):
        box._put(Sample(key, payload))
    assert [(k, t.v) for k, t in (box.get(timeout=0), box.get(timeout=0))] == [(key, 0.1), (key, 0.2)]
    assert [t.v for _, t in box.drain()] == [0.3] and box.get(timeout=0) is None
    assert dropped == [(key, ValueError), (key, m.DecodeError)] and box.oversized == 1


def test_latest_decodes_only_the_newest_sample_of_each_key():
    decoded = []

    def decode(payload: bytes) -> m.Twist:
        decoded.append(payload)
        return m.decode_twist(payload)

    dropped = []
    box = Inbox(16, on_drop=lambda k, e: dropped.append(k), stamped=True, decode=decode)
    a, b = RobotKeys("a").cmd_vel, RobotKeys("b").cmd_vel
    for key, payload in ((a, twist(0.1)), (b, twist(1.0)), (a, twist(0.2)), (b, twist(2.0)), (b, b"broken")):
        box._put(Sample(key, payload))
    got = box.latest()
    assert [(k, t.v) for k, t, _ in got] == [(a, 0.2), (b, 2.0)]
    assert all(isinstance(stamp, float) for _, _, stamp in got)
    assert decoded == [twist(0.2), b"broken", twist(2.0)] and dropped == [b]   # the superseded: never decoded
    assert box.latest() == []


def test_every_robots_keys_match_one_robots():
    assert ANY_ROBOT.planner_state == "rlnav/*/planner/state" and RobotKeys("r1").sim_status == "rlnav/r1/sim/status"
