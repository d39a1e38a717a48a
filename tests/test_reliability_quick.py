"""The reliability bounds without root or ROS, in seconds: the trainer's episode log on a file that cannot
grow (default suite), and the planner's stale stop on a real planner process fed over a real router,
ten times over (``slow``, like the fault tests: on a loaded shared machine a thread is now and then
late by tens of milliseconds, which this measures). The process-level faults behind them are in
test_reliability_faults.py and test_reliability_bridge.py."""

from __future__ import annotations

import json
import math
import subprocess
import sys
import textwrap
import threading
import time

import numpy as np
import pytest

from rlnav import messages as m
from rlnav.bus import Bus
from rlnav.protocol import RobotKeys


def _scan(stamp: float) -> bytes:
    r = np.full(360, 3.0, dtype=np.float32)
    return m.encode_scan(m.Scan(stamp=stamp, angle_min=-math.pi, angle_increment=2 * math.pi / 360,
                                range_min=0.12, range_max=3.5, ranges=r))


N_STOPS = 10


@pytest.mark.slow
def test_planner_zero_comes_within_half_a_second_of_the_last_datum(router, procs):
    """A real-time planner fed scan and odom at 10 Hz, then nothing: its first zero cmd_vel comes at
    most 0.5 s after the last datum was put (the watchdog, not the next tick), unsmoothed (0, 0), and
    nothing moving after it; fed again, it drives again."""
    keys = RobotKeys("quick0")
    plan = m.encode_path(m.Path(stamp=0.0, points=np.column_stack([np.linspace(0, 5, 26), np.zeros(26)])))
    cmds: list[tuple[float, float, float]] = []
    lock = threading.Lock()

    def on_cmd(sample):
        t = time.monotonic()
        c = m.decode_twist(sample.payload.to_bytes())
        with lock:
            cmds.append((t, c.v, c.w))

    with Bus(connect=[router]) as bus:
        bus.session.declare_subscriber(keys.cmd_vel, on_cmd)
        states = bus.inbox(keys.planner_state, maxsize=64)
        procs.start("planner", "--planner", "dwa", "--robot", keys.robot, "--connect", router)

        def feed(seconds: float) -> float:
            end, last = time.monotonic() + seconds, 0.0
            while time.monotonic() < end:
                bus.put(keys.plan, plan)
                bus.put(keys.odom, m.encode_odom(m.Odom(stamp=time.time(), x=0.0, y=0.0, yaw=0.0)))
                bus.put(keys.scan, _scan(time.time()))
                last = time.monotonic()
                time.sleep(0.1)
            return last

        def moving_since(t0):
            with lock:
                return [c for c in cmds if c[0] > t0 and (abs(c[1]) > 1e-3 or abs(c[2]) > 1e-3)]

        t_start = time.monotonic()
        end = t_start + 30
        while time.monotonic() < end and not moving_since(t_start):
            feed(0.5)
        assert moving_since(t_start), "the planner never drove"
        figures, late = [], []
        for _ in range(N_STOPS):
            last = feed(1.0)
            time.sleep(1.0)
            with lock:
                after = [c for c in cmds if c[0] > last]
            first_zero = next((c for c in after if c[1] == 0.0 and c[2] == 0.0), None)
            assert first_zero is not None, "no zero after the data stopped"
            gap = first_zero[0] - last
            figures.append(round(gap, 3))
            st = [m.unpack(p) for _, p in states.drain()]      # the last one came after the stop
            late.append(st[-1].get("stale_stop_late_s") if st else None)
            assert not [c for c in after if c[0] > first_zero[0] and (c[1] or c[2])], "moved again without data"
        late_ones = [g for g in figures if g > 0.5]
        print(f"\nplanner stale stop, fed then silent ({N_STOPS} times): first zero {figures} s after the last datum put; "
              f"the watchdog's lateness, by the planner's clock: {late} s")
        assert not late_ones, f"first zero later than 0.5 s after the last datum: {late_ones} of {figures}"


LINE_LOG_CHILD = textwrap.dedent("""
    import json, os, resource, signal, sys
    from rlnav.runtime import LineLog
    path, limit = sys.argv[1], int(sys.argv[2])
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)      # over the limit a write fails with EFBIG instead
    resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
    log, errors = LineLog(path), []
    for i in range(200):
        try:
            log.append(json.dumps({"episode": i, "pad": "x" * (i % 37)}))
        except OSError as e:
            errors.append(e.strerror)
    print(json.dumps({"errors": len(errors), "first": errors[:1], "pending": len(log.pending)}))
""")


def test_line_log_writes_whole_lines_or_none_and_keeps_the_rest(tmp_path):
    """A file that cannot grow past 3000 bytes (RLIMIT_FSIZE, as a full disk would stop it): every line
    in it is whole, the ones that did not fit are held back, none is lost or doubled."""
    path = tmp_path / "episodes.jsonl"
    out = subprocess.run([sys.executable, "-c", LINE_LOG_CHILD, str(path), "3000"], capture_output=True,
                         text=True, timeout=60, check=True).stdout
    rep = json.loads(out.strip().splitlines()[-1])
    data = path.read_bytes()
    assert len(data) <= 3000 and data.endswith(b"\n")
    eps = [json.loads(ln)["episode"] for ln in data.decode().splitlines()]
    assert eps == list(range(len(eps)))                 # whole lines, in order, none doubled
    assert rep["errors"] > 0 and rep["first"] == ["File too large"]
    assert len(eps) + rep["pending"] == 200             # the rest is held back, not lost
