"""A payload fuzzer for rlnav's subscribers: malformed messages of every kind, sent over a real bus.

Each payload is one of the kinds below; most start from a valid message of the key's type (the
shared codecs in :mod:`rlnav.messages` build it) and break one part of it, so the fuzz reaches the
decoders' field checks and not only the msgpack parser. A subscriber must drop and count every one
of them (``bus.dropped``) and go on at its rate: a malformed message is dropped and counted, never a
crash.

Use it from tests (:class:`Fuzzer`, :func:`send`) or as a process of its own::

    python -m rlnav.fuzz --connect tcp/127.0.0.1:7447 --key rlnav/robot0/cmd_vel --count 5000
"""

from __future__ import annotations

import argparse
import collections
import json
import math
import random
import sys
import time

import msgpack
import numpy as np

from rlnav import messages as msg
from rlnav.bus import Bus, add_bus_args, connect_endpoints
from rlnav.protocol import EpisodeRecord, EvalResult, RunStatus

KINDS = ("random_bytes", "truncated", "wrong_type", "missing_field", "wrong_field_type", "non_finite",
         "huge_array", "deep_nesting", "extreme_value")
MILLION = 1_000_000
DEEP = 100_000      # nesting levels: far past msgpack's own stack limit (1024)


def valid_templates() -> dict[str, bytes]:
    """A valid payload per message leaf (``rlnav/<robot>/<leaf>``), built by the shared codecs and records."""
    ranges = np.full(360, 3.5, dtype=np.float32)
    pts = np.column_stack([np.linspace(0, 5, 20), np.zeros(20)])
    return {
        "scan": msg.encode_scan(msg.Scan(1.0, -math.pi, 2 * math.pi / 360, 0.12, 3.5, ranges)),
        "odom": msg.encode_odom(msg.Odom(1.0, 0.5, -0.5, 0.3, 0.2, 0.1)),
        "plan": msg.encode_path(msg.Path(1.0, pts)),
        "goal": msg.encode_goal(msg.Goal(1.0, 4.0, 1.0)),
        "cmd_vel": msg.encode_twist(msg.Twist(0.2, 0.1)),
        "episode": msg.encode_episode(msg.Episode("outcome", "robot0", 3, 7, "scn1b", 1.0, "reached", 12.5)),
        "estop": msg.pack({"stop": True}),
        # the trainer's and the evaluator's records, as the dashboard stores them
        "episodes": msg.pack(EpisodeRecord(
            run_id="run1", episode=4, robot="worker0", scenario="scn1b", seed=9, reward=1.5, length=120,
            outcome="reached", epsilon=0.3, loss=0.02, time_s=12.0, stamp=1.0, trajectory=[[0.0, 0.0, 0.0, 0.0]],
            rewards=[0.1]).model_dump()),
        "status": msg.pack(RunStatus(run_id="run1", agent="dqn", state="running", episodes=4, updates=100,
                                     transitions=480, dropped=0, stamp=1.0).model_dump()),
        "results": msg.pack(EvalResult(eval_id="e1", scenario="scn1b", planner="dwa", runs=[
            {"seed": 0, "outcome": "reached", "time_s": 12.0, "trajectory": [[0.0, 0.0, 0.0, 0.0]],
             "planned_path": [[0.0, 0.0]], "goals": [[1.0, 0.0]]}]).model_dump()),
    }


def template_for(key: str) -> bytes | None:
    """The valid payload of ``key``'s message type when rlnav has a codec for it, else None."""
    leaf = key.rsplit("/", 1)[-1]
    return valid_templates().get(leaf)


# ---------------------------------------------------------------- tree mutations


def _paths(obj, prefix=()):
    """Every path (tuple of keys / indices) into a decoded msgpack tree, containers included."""
    yield prefix
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield from _paths(v, prefix + (k,))
    elif isinstance(obj, list):
        for i, v in enumerate(obj[:8]):      # a few elements of long arrays are enough
            yield from _paths(v, prefix + (i,))


def _set(obj, path, value):
    if not path:
        return value
    parent = obj
    for k in path[:-1]:
        parent = parent[k]
    parent[path[-1]] = value
    return obj


def _delete(obj, path):
    parent = obj
    for k in path[:-1]:
        parent = parent[k]
    del parent[path[-1]]
    return obj


def _get(obj, path):
    for k in path:
        obj = obj[k]
    return obj


class Fuzzer:
    """Malformed payloads from one seed; ``template`` is a valid payload of the target's type."""

    def __init__(self, seed: int = 0, template: bytes | None = None):
        self.rng = random.Random(seed)
        self.template = template if template is not None else msg.pack({"data": [1.0, 2.0], "name": "x"})
        self._tree = msgpack_tree(self.template)
        # big payloads are built once: making a million-element array per message would be the bottleneck
        self._huge = [
            b"\xdd" + MILLION.to_bytes(4, "big") + b"\x00" * MILLION,                   # array32 of 1e6 zeros
            b"\xdd" + MILLION.to_bytes(4, "big") + (b"\xcb" + b"\x7f\xf8" + b"\x00" * 6) * MILLION,  # 1e6 NaN
            b"\xc6" + (4 * MILLION).to_bytes(4, "big") + b"\x00" * (4 * MILLION),      # bin32 of 1e6 float32
            b"\xdf" + MILLION.to_bytes(4, "big"),                                        # map32 claiming 1e6, empty
        ]
        self._deep = [b"\x91" * DEEP + b"\xc0", b"\x81\xa1a" * DEEP + b"\xc0",
                      b"\x91" * 2000 + b"\xc0"]  # just past msgpack's limit
        self._huge_fields: list[bytes] = []

    def payload(self) -> tuple[str, bytes]:
        kind = self.rng.choice(KINDS)
        return kind, getattr(self, "_" + kind)()

    # -------------------------------------------------- the kinds

    def _random_bytes(self) -> bytes:
        return self.rng.randbytes(self.rng.choice((0, 1, 2, 7, 64, 1000, 4096)))

    def _truncated(self) -> bytes:
        return self.template[: self.rng.randrange(max(1, len(self.template) - 1))]

    def _wrong_type(self) -> bytes:
        return msg.pack(self.rng.choice([None, 0, -1, 1.5, "cmd", [1, 2, 3], b"\x00\x01", True, [], {}]))

    def _tree_copy(self):
        return msgpack_tree(self.template)

    def _pick(self, tree, want=lambda v: True):
        paths = [p for p in _paths(tree) if p and want(_get(tree, p))]
        return self.rng.choice(paths) if paths else None

    def _missing_field(self) -> bytes:
        tree = self._tree_copy()
        p = self._pick(tree)
        if p is None or not isinstance(tree, dict):
            return msg.pack({})
        return msg.pack(_delete(tree, p))

    def _wrong_field_type(self) -> bytes:
        tree = self._tree_copy()
        p = self._pick(tree)
        bad = self.rng.choice(["x" * 10, None, [], {}, True, b"\xff\xfe\xfd", -2 ** 63, 2 ** 64 - 1, [[["a"]]]])
        return msg.pack(_set(tree, p, bad) if p else bad)

    def _non_finite(self) -> bytes:
        tree = self._tree_copy()
        p = self._pick(tree, lambda v: isinstance(v, (int, float)) and not isinstance(v, bool))
        bad = self.rng.choice([math.nan, math.inf, -math.inf])
        if p is None:
            return msg.pack({"x": bad})
        # every numeric leaf non-finite half of the time, one leaf otherwise
        if self.rng.random() < 0.5:
            for q in list(_paths(tree)):
                v = _get(tree, q) if q else None
                if q and isinstance(v, (int, float)) and not isinstance(v, bool):
                    _set(tree, q, bad)
            return msg.pack(tree)
        return msg.pack(_set(tree, p, bad))

    def _huge_array(self) -> bytes:
        if self.rng.random() < 0.5:
            return self.rng.choice(self._huge)
        if not self._huge_fields:  # a million-element array in place of one field of a valid message
            for big in (b"\x00" * (4 * MILLION), [0] * MILLION, [0.5] * MILLION):
                tree = self._tree_copy()
                p = self._pick(tree)
                self._huge_fields.append(msg.pack(_set(tree, p, big) if p else big))
        return self.rng.choice(self._huge_fields)

    def _deep_nesting(self) -> bytes:
        if self.rng.random() < 0.5:
            return self.rng.choice(self._deep)
        tree = self._tree_copy()
        p = self._pick(tree)
        nest = v = []
        for _ in range(500):   # msgpack.packb itself refuses deeper trees
            v.append([])
            v = v[0]
        return msg.pack(_set(tree, p, nest) if p else nest)

    def _extreme_value(self) -> bytes:
        """Well-formed but absurd: negative sizes, 1e308, zero increments, a stamp's nanosec of 2e9."""
        tree = self._tree_copy()
        p = self._pick(tree, lambda v: isinstance(v, (int, float)) and not isinstance(v, bool))
        bad = self.rng.choice([1e308, -1e308, 0.0, -1.0, 2e9, -2 ** 63, 2 ** 64 - 1, 5e-324])
        return msg.pack(_set(tree, p, bad) if p else {"x": bad})


def msgpack_tree(data: bytes):
    return msgpack.unpackb(data, raw=False)


# ---------------------------------------------------------------- sending


def send(bus: Bus, keys: list[str], count: int, seed: int = 0, rate: float | None = None,
         template: bytes | None = None) -> dict:
    """Put ``count`` malformed payloads on each of ``keys`` (interleaved); ``rate`` caps messages/s.
    ``template`` (a valid payload) is for keys whose type rlnav.messages does not know.

    Returns the kinds sent per key and the time it took."""
    fuzzers = {k: Fuzzer(seed + i, template_for(k) or template) for i, k in enumerate(keys)}
    sent = {k: collections.Counter() for k in keys}
    t0 = time.monotonic()
    n = 0
    for _ in range(count):
        for k, fz in fuzzers.items():
            kind, payload = fz.payload()
            bus.put(k, payload, reliable=True)   # every payload reaches the subscriber: counts can be checked
            sent[k][kind] += 1
            n += 1
            if rate:
                ahead = n / rate - (time.monotonic() - t0)
                if ahead > 0:
                    time.sleep(ahead)
    return {"sent": {k: dict(c) for k, c in sent.items()}, "seconds": round(time.monotonic() - t0, 3)}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m rlnav.fuzz", description=__doc__.split("\n\n")[0])
    add_bus_args(p, robot=False)
    p.add_argument("--key", action="append", required=True, help="key expression to fuzz (repeatable)")
    p.add_argument("--count", type=int, default=1000, help="payloads per key")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--rate", type=float, default=None, help="messages per second in all (default: as fast as it can)")
    p.add_argument("--template-file", default=None,
                   help="a valid payload to break, for keys whose message type rlnav.messages does not know")
    args = p.parse_args(argv)
    template = open(args.template_file, "rb").read() if args.template_file else None
    with Bus(connect=connect_endpoints(args.connect), listen=args.listen, mode=args.mode) as bus:
        time.sleep(0.5)  # let the router learn our publishers' interest before the first put
        report = send(bus, args.key, args.count, args.seed, args.rate, template)
        time.sleep(0.5)
    print(json.dumps(report), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
