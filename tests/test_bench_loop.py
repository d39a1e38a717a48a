"""``rlnav bench loop`` measures the lockstep loop against its floor in the same run: every figure is
printed, beside its target, from real processes on a real router (no timing is asserted here: the
machines are shared)."""

import re
import subprocess

from tests.conftest import REPO, RLNAV


def figure(pattern: str, text: str) -> float:
    m = re.search(pattern, text)
    assert m, f"no line matches {pattern!r} in:\n{text}"
    return float(m.group(1).replace(",", ""))


def test_bench_loop_prints_the_lockstep_its_floor_and_the_ratios():
    p = subprocess.run([*RLNAV, "bench", "loop", "--steps", "200", "--scans", "40",
                        "--rate", "200"], cwd=REPO, capture_output=True, text=True, timeout=240)
    assert p.returncode == 0, p.stdout + p.stderr
    out = p.stdout
    via = figure(r"lockstep via router +([\d,]+) steps/s", out)
    floor = figure(r"floor via router +([\d,]+) steps/s", out)
    step = figure(r"the sim's step ([\d.]+) ms", out)
    rtt = figure(r"a bare round trip ([\d.]+) ms", out)
    assert abs(1e3 / (step + rtt) - floor) <= 0.005 * floor      # the printed figures are rounded
    assert abs(figure(r"lockstep takes ([\d.]+)x the floor's time", out) - floor / via) <= 0.01
    bare = figure(r"bare ping-pong via router at 200 Hz \(reply from the callback\): p50 [\d.]+ ms, p99 ([\d.]+) ms", out)
    ours = figure(r"latency over \d+ scans at 200 Hz, via router: p50 [\d.]+ ms, p99 ([\d.]+) ms", out)
    assert abs(figure(r"rlnav's p99 is ([\d.]+)x it", out) - ours / bare) <= 0.01
    assert "target <= 1.15" in out and "peer to peer" in out
    work = figure(r"the sim's own work per step in the lockstep via router \(its status\): p50 ([\d.]+) ms", out)
    assert work > 0 and f"against {step:.3f} ms for the step alone" in out
    bare_lockstep = figure(r"bare lockstep via router +([\d,]+) steps/s", out)
    assert abs(figure(r"lockstep takes ([\d.]+)x its time per step", out) - bare_lockstep / via) <= 0.01
