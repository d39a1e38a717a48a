"""Fuzz every subscriber with thousands of malformed payloads over a real router.

No service may die, each counts what it dropped, and the loop keeps its rate: the lockstep rate of a
scripted driver is measured before and during the fuzz in the same run.
"""

from __future__ import annotations

import collections
import copy
import dataclasses
import json
import math
import os
import random
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from conftest import REPO, first_state, free_port, wait_for, wait_port
from rlnav import fuzz
from rlnav import messages as m
from rlnav.bus import Bus
from rlnav.protocol import RobotKeys

DECODERS = {"scan": m.decode_scan, "odom": m.decode_odom, "plan": m.decode_path, "goal": m.decode_goal,
            "cmd_vel": m.decode_twist, "episode": m.decode_episode}
ALWAYS_REFUSED = ("random_bytes", "truncated", "wrong_type")


@pytest.mark.parametrize("leaf", sorted(DECODERS))
def test_shared_decoders_refuse_with_decode_error_only(leaf):
    """In one process: every fuzz payload either decodes or raises DecodeError, nothing else."""
    fz = fuzz.Fuzzer(seed=11, template=fuzz.valid_templates()[leaf])
    seen, refused = collections.Counter(), collections.Counter()
    for _ in range(3000):
        kind, payload = fz.payload()
        seen[kind] += 1
        try:
            DECODERS[leaf](payload)
        except m.DecodeError:
            refused[kind] += 1
    assert set(seen) == set(fuzz.KINDS)
    for kind in ALWAYS_REFUSED + ("huge_array",):
        assert refused[kind] == seen[kind], (kind, seen[kind], refused[kind])
    assert DECODERS[leaf](fuzz.valid_templates()[leaf]) is not None


def test_a_subscriber_refuses_an_oversized_payload_unread_and_counts_it(router):
    """Above the decoders' limit a payload is refused in the Zenoh callback, before any copy or decode."""
    key = RobotKeys("big").cmd_vel
    with Bus(connect=[router]) as sub, Bus(connect=[router]) as pub:
        box = sub.inbox(key, maxsize=8, keep_latest=False)
        time.sleep(0.5)  # the subscription reaches the router
        pub.put(key, b"\x00" * (m.MAX_PAYLOAD_BYTES + 1), reliable=True)
        pub.put(key, m.encode_twist(m.Twist(0.1, 0.0)), reliable=True)
        got = None
        for _ in range(50):
            got = got or box.get(timeout=0.1)
            if got and sub.dropped[key]:
                break
        assert got is not None and m.decode_twist(got[1]).v == pytest.approx(0.1)
        assert box.oversized == 1 and sub.dropped[key] == 1 and box.q.qsize() == 0


def start_fuzzer(procs, router: str, keys: list[str], count: int, seed: int = 1, rate: float | None = None,
                 template: str | None = None):
    argv = [sys.executable, "-m", "rlnav.fuzz", "--connect", router, "--count", str(count), "--seed", str(seed)]
    if template:
        argv += ["--template-file", template]
    for k in keys:
        argv += ["--key", k]
    if rate:
        argv += ["--rate", str(rate)]
    p = subprocess.Popen(argv, cwd=REPO, env={**os.environ, "PYTHONUNBUFFERED": "1"}, start_new_session=True,
                         stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    procs.procs.append(p)
    return p


class LockstepDriver:
    """Answers each scan with one cmd_vel, as fast as the sim goes; a lost step is resent after 1 s."""

    def __init__(self, bus: Bus, robot: str = "robot0"):
        self.bus, self.keys = bus, RobotKeys(robot)
        self.scans = bus.inbox(self.keys.scan, maxsize=64, keep_latest=False)
        self.stalls = 0

    def wait_first(self, timeout=30.0):
        assert first_state(self.bus, self.scans, self.keys.scan, timeout) is not None, "the sim published no scan"

    def drive(self, seconds: float | None = None, until=None) -> int:
        """Steps done in ``seconds`` (or until ``until()`` is true)."""
        cmd = m.encode_twist(m.Twist(0.3, 0.2))
        self.bus.put(self.keys.cmd_vel, cmd)
        n, end = 0, time.monotonic() + (seconds or 1e9)
        while time.monotonic() < end and not (until and until()):
            if self.scans.get(timeout=1.0) is None:
                self.stalls += 1
            else:
                n += 1
            self.bus.put(self.keys.cmd_vel, cmd)
        return n


def latest(box, timeout=3.0):
    end = time.monotonic() + timeout
    got = None
    while time.monotonic() < end:
        for _, payload in box.drain():
            got = m.unpack(payload)
        if got is not None:
            return got
        time.sleep(0.1)
    return got


@pytest.mark.slow     # a fault test
def test_sim_survives_fuzz_of_its_subscribers_and_keeps_its_rate(router, procs):
    keys = RobotKeys("robot0")
    with Bus(connect=[router]) as bus:
        status = bus.inbox("rlnav/robot0/sim/status", maxsize=8)
        drv = LockstepDriver(bus)
        sim = procs.start("sim", "--scenario", "scn1b", "--lockstep", "--connect", router)
        drv.wait_first()
        drv.drive(1.0)  # warm up
        t0 = time.monotonic()
        before = drv.drive(4.0) / (time.monotonic() - t0)
        fz = start_fuzzer(procs, router, [keys.cmd_vel, keys.goal], count=3000)
        time.sleep(0.5)  # its session opens
        t0 = time.monotonic()
        n = drv.drive(until=lambda: fz.poll() is not None)
        during = n / (time.monotonic() - t0)
        out = fz.stdout.read()
        assert fz.returncode == 0, out
        report = json.loads(out.strip().splitlines()[-1])
        assert sim.poll() is None, "the sim died under fuzz"
        status.drain()  # statuses from before the fuzz ended
        after = drv.drive(2.0) / 2.0
        st = latest(status)
        dropped = st["dropped"]
        sent = report["sent"]
        refused = {k: sum(v for kind, v in sent[k].items() if kind in ALWAYS_REFUSED) for k in sent}
        print(f"\nFUZZ sim: {sum(map(sum, (c.values() for c in sent.values())))} payloads in {report['seconds']} s; "
              f"lockstep steps/s before {before:.0f}, during {during:.0f} (ratio {during / before:.2f}), "
              f"after {after:.0f}; stalls {drv.stalls}; dropped {dropped}; always-refused sent {refused}")
        # cmd_vel's queue keeps the backlog (1024): every payload that can never decode was counted;
        # goal's queue keeps only the latest 4, so a flood is partly discarded unread (not decoded at all)
        assert dropped.get(keys.cmd_vel, 0) >= refused[keys.cmd_vel]
        assert dropped.get(keys.goal, 0) >= 0.25 * refused[keys.goal]
        assert during >= 0.3 * before, (before, during)
        assert after >= 0.5 * before, (before, after)


DASHBOARD_KEYS = ["rlnav/trainer/episodes", "rlnav/trainer/status", "rlnav/eval/results", "rlnav/robot0/episode",
                  "rlnav/robot0/odom", "rlnav/robot0/scan", "rlnav/robot0/plan", "rlnav/robot0/goal",
                  "rlnav/robot0/truth", "rlnav/robot0/planner/state", "rlnav/robot0/sim/status"]


def start_dashboard(procs, router, tmp_path, port):
    p = procs.start("dashboard", "--port", str(port), "--data-dir", str(tmp_path), "--db",
                    str(tmp_path / "dash.sqlite"), "--connect", router, stdout=subprocess.DEVNULL)
    wait_port(port, timeout=30)
    return p


def health_rate(client, seconds: float) -> tuple[float, dict]:
    n, end, body = 0, time.monotonic() + seconds, {}
    while time.monotonic() < end:
        r = client.get("/api/health")
        assert r.status_code == 200
        body = r.json()
        n += 1
    return n / seconds, body


@pytest.mark.slow     # a fault test
def test_dashboard_survives_fuzz_of_every_key_it_ingests(router, procs, tmp_path):
    httpx = pytest.importorskip("httpx")
    port = free_port()
    dash = start_dashboard(procs, router, tmp_path, port)
    with httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=5.0) as client, Bus(connect=[router]) as bus:
        before, _ = health_rate(client, 2.0)
        fz = start_fuzzer(procs, router, DASHBOARD_KEYS, count=600, seed=3)
        n, t0 = 0, time.monotonic()
        while fz.poll() is None:
            assert client.get("/api/health").status_code == 200
            n += 1
        during = n / (time.monotonic() - t0)
        report = json.loads(fz.stdout.read().strip().splitlines()[-1])
        # a valid record still goes in after the flood
        bus.put("rlnav/trainer/episodes", fuzz.valid_templates()["episodes"])
        time.sleep(1.5)
        assert dash.poll() is None, "the dashboard died under fuzz"
        _, health = health_rate(client, 0.5)
        dropped = health["dropped"]
        total = sum(sum(c.values()) for c in report["sent"].values())
        print(f"\nFUZZ dashboard: {total} payloads on {len(DASHBOARD_KEYS)} keys in {report['seconds']} s; "
              f"/api/health req/s before {before:.0f}, during {during:.0f} (ratio {during / before:.2f}); "
              f"dropped {sum(dropped.values())} {dropped}; write_failures {health['write_failures']}")
        for key in ("rlnav/trainer/episodes", "rlnav/trainer/status", "rlnav/eval/results", "rlnav/robot0/episode"):
            assert dropped.get(key, 0) >= 100, (key, dropped)   # lossless queues: most of 600 refused
        assert sum(v for k, v in dropped.items() if k.startswith("rlnav/robot0/")) > 0
        assert health["write_failures"] == 0
        assert during >= 0.3 * before
        eps = client.get("/api/runs/run1/episodes")
        assert eps.status_code == 200, eps.text
        assert any(e["episode"] == 4 for e in eps.json()["items"])


def cmd_rate(box, seconds: float) -> float:
    box.drain()
    time.sleep(seconds)
    return len(box.drain()) / seconds


@pytest.mark.slow
def test_planner_survives_fuzz_of_its_subscribers_and_keeps_its_control_rate(router, procs, tmp_path):
    pytest.importorskip("services.planner.service")
    keys = RobotKeys("robot0")
    with Bus(connect=[router]) as bus:
        cmds = bus.inbox(keys.cmd_vel, maxsize=4096, keep_latest=False)
        state = bus.inbox(keys.planner_state, maxsize=8)
        procs.start("sim", "--scenario", "scn1b", "--connect", router, stdout=subprocess.DEVNULL)
        log = open(tmp_path / "planner.log", "w+")
        planner = procs.start("planner", "--planner", "dwa", "--connect", router, stdout=log)
        assert cmds.get(timeout=60) is not None, "the planner publishes no cmd_vel"
        time.sleep(2.0)
        before = cmd_rate(cmds, 4.0)
        # goal: see the test below
        targets = [keys.scan, keys.odom, keys.plan, keys.estop, keys.episode, "rlnav/trainer/weights"]
        fz = start_fuzzer(procs, router, targets, count=800, seed=5)
        cmds.drain()
        t0 = time.monotonic()
        fz.wait(timeout=240)
        during = len(cmds.drain()) / (time.monotonic() - t0)
        report = json.loads(fz.stdout.read().strip().splitlines()[-1])
        time.sleep(1.5)
        log.seek(0)
        assert planner.poll() is None, f"the planner died under fuzz:\n{log.read()[-4000:]}"
        state.drain()
        after = cmd_rate(cmds, 3.0)
        st = latest(state)
        dropped = st["dropped"]
        print(f"\nFUZZ planner: {800 * len(targets)} payloads on {len(targets)} keys in {report['seconds']} s; "
              f"cmd_vel/s before {before:.1f}, during {during:.1f} (ratio {during / before:.2f}), after {after:.1f}; "
              f"dropped {sum(dropped.values())} {dropped}; plugin errors {st.get('plugin_errors')}, "
              f"weights refused {st.get('weights_refused')}")
        assert all(dropped.get(k, 0) > 0 for k in targets), dropped
        assert during >= 0.5 * before and after >= 0.7 * before, (before, during, after)


def test_planner_survives_far_goals(router, procs):
    pytest.importorskip("services.planner.service")
    keys = RobotKeys("robot0")
    with Bus(connect=[router]) as bus:
        cmds = bus.inbox(keys.cmd_vel, maxsize=64)
        procs.start("sim", "--scenario", "scn1b", "--connect", router, stdout=subprocess.DEVNULL)
        planner = procs.start("planner", "--planner", "dwa", "--connect", router, stdout=subprocess.DEVNULL)
        assert cmds.get(timeout=60) is not None
        for x in (1e308, -1e9, 1e6):
            bus.put(keys.goal, m.encode_goal(m.Goal(time.time(), x, 0.0)))
            time.sleep(0.5)
        time.sleep(1.0)
        assert planner.poll() is None, "the planner died on a far goal"


@pytest.mark.slow
def test_trainer_survives_fuzz_of_its_transitions_and_keeps_learning(router, procs, tmp_path):
    wire = pytest.importorskip("services.trainer.wire")
    import numpy as np
    status_key = "rlnav/trainer/status"
    with Bus(connect=[router]) as bus:
        status = bus.inbox(status_key, maxsize=8)
        # learning held off: its back-pressure (updates owed per transition) would pause ingest in any window
        trainer = procs.start("trainer", "--agent", "dqn", "--run-dir", str(tmp_path / "run"), "--episodes", "100000",
                              "--threads", "1", "--set", "learning_starts=100000000", "--set", "eval_every=100000",
                              "--connect", router, stdout=subprocess.DEVNULL)
        worker = procs.start("worker", "--robot", "w1", "--connect", router, stdout=subprocess.DEVNULL)

        def transitions(timeout=5.0):
            s = latest(status, timeout)
            return (s or {}).get("transitions", 0), s

        end = time.monotonic() + 90
        while transitions(1.0)[0] < 100 and time.monotonic() < end:
            pass
        n0, _ = transitions()
        t0 = time.monotonic()
        time.sleep(5.0)
        status.drain()
        n1, _ = transitions()
        before = (n1 - n0) / (time.monotonic() - t0)
        obs = np.zeros((4, 14), np.float32)
        template = wire.encode_batch("w9", obs, np.zeros(4), np.zeros(4), obs, np.zeros(4), np.zeros(4), run_id=None,
                                     episode=0, seed=0, first_step=0, model_version=0)
        tfile = tmp_path / "transitions.bin"
        tfile.write_bytes(template)
        fz = start_fuzzer(procs, router, ["rlnav/trainer/transitions/w9", "rlnav/trainer/transitions/w1",
                                          "rlnav/trainer/heartbeat/w9", "rlnav/trainer/control"],
                          count=1500, seed=9, template=str(tfile))
        status.drain()
        n2, _ = transitions()
        t1 = time.monotonic()
        fz.wait(timeout=240)
        status.drain()
        n3, st = transitions()
        during = (n3 - n2) / (time.monotonic() - t1)
        assert trainer.poll() is None, "the trainer died under fuzz"
        assert worker.poll() is None, "the worker died"
        print(f"\nFUZZ trainer: 6000 payloads on transitions/heartbeat/control; transitions/s before {before:.0f}, "
              f"during {during:.0f} (ratio {during / max(before, 1e-9):.2f}); trainer dropped {st.get('dropped')}")
        assert st.get("dropped", 0) > 0
        assert during >= 0.3 * before


# ---------------------------------------------------------------- the ROS 2 bridge

ROS2_INPUTS = (("/scan", "scan"), ("/odom", "odom"), ("/plan", "plan"), ("/goal_pose", "goal"), ("/tf", "tf"),
               ("/tf_static", "tf_static"), ("/map", "map"))   # (ROS topic, its name in bridge/status)
RLNAV_OUT = {"scan": m.decode_scan, "odom": m.decode_odom, "plan": m.decode_path, "goal": m.decode_goal}
BAD_FLOATS = (math.nan, math.inf, -math.inf, 1e308, -1e308, 0.0, 1e-30, 1e30)


def ros2_valid(t: float) -> dict:
    """A valid message of each of the bridge's inputs (their type, their value), as a robot sends them."""
    from test_bridge_ros2 import T, header, odom_msg, path_msg, pose, scan_msg, tf_msg
    from services.bridges.ros2 import wire
    ranges = np.full(360, np.inf, np.float32)
    ranges[180] = 1.25
    return {"/scan": (wire.SCAN, scan_msg(t, ranges)), "/odom": (wire.ODOM, odom_msg(t, 1.0, 2.0, 0.3, 0.2, 0.1)),
            "/plan": (wire.PATH, path_msg(t, [(1.0, 2.0), (2.0, 2.0), (3.0, 2.0)], frame="odom")),
            "/goal_pose": (wire.POSE, T[wire.POSE](header=header(t, "odom"), pose=pose(3.0, 2.0))),
            "/tf": (wire.TF, tf_msg(t, 0.5, 0.0, 0.1)), "/tf_static": (wire.TF, tf_msg(t, 0.0, 0.0, 0.0)),
            "/map": (wire.MAP, T[wire.MAP](header=header(t, "odom"), info=T["nav_msgs/msg/MapMetaData"](
                map_load_time=header(t, "").stamp, resolution=0.25, width=40, height=40, origin=pose(-5.0, -5.0)),
                data=np.zeros(1600, np.int8)))}


def _ros_leaves(msg, out):
    """(object, field) of every field of a rosbags message, one element deep into sequences."""
    for f in dataclasses.fields(msg):
        v = getattr(msg, f.name)
        if dataclasses.is_dataclass(v):
            _ros_leaves(v, out)
        elif isinstance(v, list) and v and dataclasses.is_dataclass(v[0]):
            _ros_leaves(v[0], out)
        else:
            out.append((msg, f.name))
    return out


def once_fatal(valid: dict) -> list:
    """Absurd messages that each once stopped the bridge, last in the flood (their queues keep the latest):
    a scan of 1e-30 rad beams (an IndexError in the scan's transform ended the scan thread) and a map
    of 1e-30 m cells (its inflation ran forever, holding the lock that cmd_vel and the watchdog need)."""
    scan, grid = copy.deepcopy(valid["/scan"][1]), copy.deepcopy(valid["/map"][1])
    scan.angle_increment = 1e-30
    grid.info.resolution = 1e-30
    return [("/scan", scan), ("/map", grid)]


class CdrFuzzer:
    """Malformed CDR for one ROS 2 input (the fuzzer's msgpack kinds cannot build CDR): bytes that are not
    CDR, a valid message truncated or with bytes overwritten, or well-formed CDR with absurd contents
    (NaN, inf, 1e308, zero increments and quaternions, empty or oversized arrays, unknown frames)."""
    KINDS = ("random_bytes", "msgpack", "truncated", "header_junk", "flipped", "bad_values")

    def __init__(self, seed: int, typename: str, valid):
        from test_bridge_ros2 import CODEC
        self.rng, self.typename, self.valid, self.codec = random.Random(seed), typename, valid, CODEC
        self.data = CODEC.serialize(valid, typename)
        self.msgpack = fuzz.Fuzzer(seed)

    def payload(self) -> tuple[str, bytes]:
        kind, r, d = self.rng.choice(self.KINDS), self.rng, self.data
        if kind == "random_bytes":
            return kind, r.randbytes(r.choice((0, 3, 4, 64, 1000)))
        if kind == "msgpack":
            return kind, self.msgpack.payload()[1]
        if kind == "truncated":
            return kind, d[:r.randrange(len(d))]
        if kind == "header_junk":
            return kind, d[:4] + r.randbytes(r.choice((1, 16, 200)))
        if kind == "flipped":
            b = bytearray(d)
            for _ in range(r.randint(1, 4)):   # a sequence's length among them claims far more than is there
                b[r.randrange(4, len(b))] = r.randrange(256)
            return kind, bytes(b)
        msg = copy.deepcopy(self.valid)
        leaves = _ros_leaves(msg, [])
        numeric = [(o, f) for o, f in leaves if isinstance(getattr(o, f), float)]
        bad = r.choice(BAD_FLOATS)
        for o, f in (numeric if r.random() < 0.3 else [r.choice(leaves)]):
            v = getattr(o, f)
            if isinstance(v, float):
                setattr(o, f, bad)
            elif isinstance(v, str):
                setattr(o, f, r.choice(("", "nowhere", "/" * 300)))
            elif isinstance(v, np.ndarray):
                with np.errstate(all="ignore"):     # 1e308 as float32 is inf, NaN as int8 anything
                    setattr(o, f, r.choice((v[:0], np.full(v.size or 1, bad, v.dtype), np.zeros(9000, v.dtype))))
            elif isinstance(v, list):
                setattr(o, f, r.choice(([], v * 7000)))
        try:
            return kind, self.codec.serialize(msg, self.typename)
        except Exception:      # a value its CDR type cannot hold: send the valid one broken otherwise
            return "truncated", d[:-1]

    def refused(self, payload: bytes) -> bool:
        """True if the CDR codec itself refuses it (the bridge must then count it, read or unread)."""
        from services.bridges.ros2 import wire
        try:
            self.codec.deserialize(payload, self.typename)
        except wire.WireError:
            return True
        return False


@pytest.mark.slow
@pytest.mark.parametrize("layout_name", ["zenoh-bridge-ros2dds", "rmw_zenoh"])
def test_ros2_bridge_survives_fuzz_of_its_subscribers(procs, router, tmp_path, layout_name):
    """Both sides at once: malformed CDR on each of the robot's seven topics (from this process) and the
    fuzzer's payloads on the bridge's three rlnav keys (from its own), while the robot sends valid scans
    and odometry at 10 Hz. The bridge must not die, must count every payload its codec refuses (read
    and dropped, or discarded unread), and must map a valid message both ways after the flood. What it
    forwards of the absurd contents is printed (tests/test_codec_properties.py holds the mapping's rule).
    Default profile (turtlebot3_burger): the laser's offset moves every scan, so its transform is fuzzed."""
    from test_bridge_ros2 import CODEC, RosSide, collect
    from test_reliability_bridge import NEVER_DECODE, STATUS_TEMPLATE
    from services.bridges.ros2 import wire
    keys = RobotKeys("robot0")
    bridge = procs.start("bridge", "ros2", "--connect", router, "--layout", layout_name,
                         stdout=open(tmp_path / "bridge.log", "w"))
    template = tmp_path / "status.msgpack"
    template.write_bytes(STATUS_TEMPLATE)
    with Bus(connect=[router]) as bus:
        layout = wire.Layout(layout_name, CODEC, zid="ffff")
        robot, attacker = RosSide(bus, layout), RosSide(bus, wire.Layout(layout_name, CODEC, zid="eeee"))
        out = {leaf: collect(bus, f"rlnav/robot0/{leaf}") for leaf in RLNAV_OUT}
        scan_at = []      # arrival of each forwarded scan: (monotonic time, its stamp)
        bus.session.declare_subscriber(keys.scan, lambda smp: scan_at.append(
            (time.monotonic(), m.decode_scan(smp.payload.to_bytes()).stamp)))
        status = bus.inbox(keys.bridge_status, maxsize=8)
        cmds = collect(bus, layout.subscribe_key(layout.endpoint("/cmd_vel", wire.TWIST, "MS")))
        stop = threading.Event()

        def robot_sends():      # the valid stream, at a robot's rate
            while not stop.wait(0.1):
                for topic, (typename, msg_) in ros2_valid(time.time()).items():
                    if topic in ("/scan", "/odom") or int(time.time() * 10) % 10 == 0:
                        robot.put(topic, typename, msg_)
        sender = threading.Thread(target=robot_sends, daemon=True)
        sender.start()
        try:
            assert wait_for(lambda: len(out["scan"]) > 5 and out["goal"], 30), (bridge.poll(), len(out["scan"]))
            t0 = time.monotonic()
            time.sleep(3.0)
            t_fuzz = time.time()
            valid = ros2_valid(t_fuzz)     # the flood's template: what it makes of it keeps this stamp

            def robot_rate(t_from, t_to):  # the robot's own scans forwarded per s, not the flood's
                return sum(1 for at, st in scan_at if t_from <= at < t_to and abs(st - t_fuzz) > 1e-6) / (t_to - t_from)
            before = robot_rate(t0, time.monotonic())
            fz = start_fuzzer(procs, router, [keys.cmd_vel, keys.goal_status, keys.planner_state], count=500,
                              seed=7, template=str(template))
            fuzzers = {topic: CdrFuzzer(i, *valid[topic]) for i, (topic, _) in enumerate(ROS2_INPUTS)}
            flood = [(topic, *fuzzers[topic].payload()) for _ in range(300) for topic, _ in ROS2_INPUTS]
            flood += [(topic, "bad_values", CODEC.serialize(msg_, valid[topic][0])) for topic, msg_ in once_fatal(valid)]
            never = collections.Counter(topic for topic, _, p in flood if fuzzers[topic].refused(p))
            kinds = collections.Counter(kind for _, kind, _ in flood)
            t1 = time.monotonic()
            for i, (topic, _, payload) in enumerate(flood):
                attacker.put(topic, valid[topic][0], raw=payload)
                if i % 50 == 49:
                    time.sleep(0.02)    # about 2,000 a second: a flood, yet the valid stream still gets through
            fz.wait(timeout=120)
            during, flood_s = robot_rate(t1, time.monotonic()), time.monotonic() - t1
            report = json.loads(fz.stdout.read().strip().splitlines()[-1])
            time.sleep(1.5)
            assert bridge.poll() is None, "the bridge died under fuzz:\n" + (tmp_path / "bridge.log").read_text()[-3000:]
            t2, cmds0 = time.monotonic(), len(cmds)
            # a valid message both ways after the flood
            assert wait_for(lambda: bus.put(keys.cmd_vel, m.encode_twist(m.Twist(0.15, -0.3))) or len(cmds) > cmds0,
                            5), "no cmd_vel reached the robot in 5 s after the flood"
            time.sleep(2.0)
            after = robot_rate(t2, time.monotonic())
        finally:
            stop.set()
            sender.join(2)
        tws = [CODEC.deserialize(c[0], wire.TWIST) for c in cmds[cmds0:]]   # then the watchdog's zeros
        assert any((tw.linear.x, tw.angular.z) == pytest.approx((0.15, -0.3)) for tw in tws)
        s = m.decode_scan(out["scan"][-1][0])
        assert s.stamp > time.time() - 3, f"no scan forwarded for {time.time() - s.stamp:.1f} s after the flood"
        assert np.isfinite(s.ranges).sum() >= 1      # the robot's return at 1.25 m
        st = {}
        assert wait_for(lambda: [st.update(m.unpack(p)) for _, p in status.drain()] and st, 5)
        forwarded_bad = {leaf: sum(1 for p, *_ in got if not _decodes(RLNAV_OUT[leaf], p)) for leaf, got in out.items()}
        sent = report["sent"]
        never_bus = {k: sum(n for kind, n in sent[k].items() if kind in NEVER_DECODE) for k in sent}
        print(f"\nFUZZ bridge (ROS 2, {layout_name}): {len(flood)} CDR payloads on {len(ROS2_INPUTS)} topics "
              f"({dict(kinds)}, codec refuses {sum(never.values())}) and {sum(sum(c.values()) for c in sent.values())} "
              f"on 3 rlnav keys in {flood_s:.1f} s; scans forwarded per s before {before:.1f}, during {during:.1f}, "
              f"after {after:.1f}; dropped by topic {st['dropped']}; bus_dropped {st['bus_dropped']}; "
              f"discarded unread {st['bus_overflow']}; forwarded that a decoder refuses {forwarded_bad}")
        for topic, name in ROS2_INPUTS:
            key = st["inputs"][name]
            assert st["dropped"].get(name, 0) > 0, (name, st["dropped"])
            # refused by the codec: read, dropped and counted, or discarded unread (its queue keeps the latest
            # 2, tf's 16) and counted; the overflow also holds valid samples, so this is a lower bound
            assert st["dropped"].get(name, 0) + st["bus_overflow"].get(key, 0) >= never[topic], (key, st)
        for k in sent:
            assert st["bus_dropped"].get(k, 0) > 0, (k, st["bus_dropped"])
            assert st["bus_dropped"].get(k, 0) + st["bus_overflow"].get(k, 0) >= never_bus[k], (k, st)
        assert during >= 0.5 * before and after >= 0.8 * before, (before, during, after)


def _decodes(decode, payload: bytes) -> bool:
    try:
        decode(payload)
        return True
    except m.DecodeError:
        return False
