"""schemathesis against the running dashboard's own /openapi.json: no request it makes gets a 5xx,
and every response matches its declared schema. With the token, so the changing routes' bodies are
fuzzed too (at most one job may run, so fuzzed training/evaluation requests cost one child process)."""

from __future__ import annotations

import shutil
import subprocess
import sys
import time
from pathlib import Path

import httpx

from dashboard_support import read_token, start_dashboard
from rlnav import messages as m
from rlnav.bus import Bus
from rlnav.protocol import RobotKeys, TrainerKeys

SCHEMATHESIS = Path(sys.executable).with_name("schemathesis")


def test_schemathesis_finds_no_server_error(router, procs, tmp_path):
    data = tmp_path / "dash"
    base, _, _ = start_dashboard(procs, router, data, env={"RLNAV_DASHBOARD_MAX_JOBS": "1"})
    with Bus(connect=[router]) as bus:  # some data, so the reads have something to page through
        time.sleep(0.5)
        for i in range(5):
            bus.put(TrainerKeys.episodes, m.pack({"run_id": "s-run", "episode": i, "scenario": "scn1b", "seed": i,
                                                  "reward": float(i), "length": 1, "outcome": "reached",
                                                  "time_s": 0.1, "stamp": 1.0, "trajectory": [[0, 0, 0, 0]],
                                                  "rewards": [1.0]}), reliable=True)
        bus.put(RobotKeys("robot0").odom, m.encode_odom(m.Odom(stamp=1.0, x=0.0, y=0.0, yaw=0.0)))
        time.sleep(1.0)
    assert httpx.get(f"{base}/api/runs/s-run/episodes").json()["total"] == 5
    exe = str(SCHEMATHESIS) if SCHEMATHESIS.exists() else shutil.which("schemathesis")
    cmd = [exe, "run", f"{base}/openapi.json", "--checks", "not_a_server_error,response_schema_conformance,"
           "status_code_conformance,content_type_conformance", "--max-examples", "15", "--seed", "1",
           "-H", f"Authorization: Bearer {read_token(data)}", "--request-timeout", "10",
           "--suppress-health-check", "all", "--phases", "examples,coverage,fuzzing",
           "--report-dir", str(tmp_path / "report"), "--generation-database", "none", "--no-color"]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    tail = (r.stdout + r.stderr)[-6000:]
    print(tail)
    assert r.returncode == 0, tail
