"""``rlnav bench planner``: each plugin's decision time on the states of a real drive, and the latency
between processes; ``--model`` times the dqn plugin with another model."""

from __future__ import annotations

import re
import subprocess
import sys

import pytest

from tests.conftest import REPO


@pytest.mark.slow     # a TEB drive through scn1b first, then a planner process over a router
def test_bench_planner_times_the_given_model_and_the_latency():
    p = subprocess.run([sys.executable, "-m", "rlnav.cli", "bench", "planner", "--plugins", "dqn,dwa", "-n", "50",
                        "--model", "models/dqn_walls.rlnav", "--rates", "10", "--seconds", "1"],
                       cwd=REPO, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stdout + p.stderr
    rows = {}
    for line in p.stdout.splitlines():
        parts = line.split(None, 7)     # plugin, p50, p99, cpu p50, cpu p99, core p50, core p99, note
        if len(parts) >= 7 and parts[0] in ("dqn", "dwa"):
            rows[parts[0]] = [float(v) for v in parts[1:7]] + [parts[7] if len(parts) > 7 else ""]
    assert set(rows) == {"dqn", "dwa"}, p.stdout
    assert rows["dqn"][-1] == "trained (dqn_walls.rlnav)"
    assert all(0 < v for v in rows["dqn"][:6]) and rows["dqn"][0] <= rows["dqn"][1]     # p50 <= p99
    assert re.search(r"10 Hz: p50 \d+ us, p99 \d+ us \(\d+ answered, 0 lost\)", p.stdout), p.stdout
