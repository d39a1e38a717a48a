"""A short soak of the default ``rlnav up`` (trainer, workers, robot0's sim and planner): every process
alive and restarted never, nothing dropped, and no process but the trainer growing by more than 10 MiB
once its first two minutes are over (the 30-minute figures: docs/reliability.md)."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from tests.conftest import REPO


@pytest.mark.slow
def test_four_minute_soak_keeps_every_process_but_the_trainer_flat_after_two_minutes(tmp_path):
    out = tmp_path / "soak.json"
    p = subprocess.run([sys.executable, "-m", "rlnav.cli", "bench", "soak", "--minutes", "4", "--warmup", "20",
                        "--sample", "20", "--workers", "2", "--json", str(out)],
                       cwd=REPO, capture_output=True, text=True, timeout=900)
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    r = json.loads(out.read_text())
    assert r["up_alive"] and not r["restarts"], r
    assert r["trainer_episodes"] > 0 and r["robot_outcomes"] >= 0
    assert not any(r["dropped"].values()), r["dropped"]
    late = {n: g for n, g in r["growth_after_2min_mib"].items() if g is not None}
    assert {"trainer", "planner", "sim", "router", "dashboard"} <= set(late), late
    # the trainer's RSS steps up once or twice outside Python's allocator (25 and 35 MiB in the 30-minute
    # soak, docs/reliability.md), at a minute that moves with the load: bounded, not flat
    assert all(g <= 10.0 for n, g in late.items() if n != "trainer"), late
    assert late["trainer"] <= 48.0, late
