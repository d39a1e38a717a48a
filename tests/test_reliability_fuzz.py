"""Fuzz every subscriber with thousands of malformed payloads over a real router (issue 7).

No service may die, each counts what it dropped, and the loop keeps its rate: the lockstep rate of a
scripted driver is measured before and during the fuzz in the same run.
"""

from __future__ import annotations

import collections
import json
import os
import subprocess
import sys
import time

import pytest

from conftest import REPO, free_port, wait_port
from rlnav import fuzz
from rlnav import messages as m
from rlnav.bus import Bus, RobotKeys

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


def start_fuzzer(procs, router: str, keys: list[str], count: int, seed: int = 1, rate: float | None = None):
    argv = [sys.executable, "-m", "rlnav.fuzz", "--connect", router, "--count", str(count), "--seed", str(seed)]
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
        assert self.scans.get(timeout=timeout) is not None, "the sim published no scan"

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
