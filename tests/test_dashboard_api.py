"""The REST API against a real `rlnav dashboard` process (uvicorn, a real SQLite file), fed over real Zenoh
through a real router; restarted on the same file, the data is still there."""

from __future__ import annotations

import csv
import io
import math
import os
import signal
import stat
import time

import httpx
import msgpack
import pytest

from dashboard_support import read_token, start_dashboard
from rlnav import messages as m
from rlnav.bus import Bus
from rlnav.protocol import EVAL_RESULTS, RobotKeys, TrainerKeys

RUN = "api-run"


def episode(i: int, outcome: str = "reached", **kw) -> dict:
    traj = [[0.1 * k, -3.9 + 0.1 * k, 0.01 * i, 0.0] for k in range(20)]
    return {"run_id": RUN, "episode": i, "robot": "worker0", "scenario": "scn1b", "seed": 100 + i,
            "reward": float(i), "length": 19, "outcome": outcome, "epsilon": 1.0 - i / 20, "loss": float("nan"),
            "time_s": 1.9, "stamp": 1_700_000_000.0 + i, "greedy": i % 5 == 4, "trajectory": traj,
            "rewards": [0.5] * 19, **kw}


def eval_result() -> dict:
    runs = []
    for k, (outcome, t, area) in enumerate([("reached", 30.0, 10.0), ("reached", 34.0, 14.0), ("collision", None, 3.0)]):
        runs.append({"seed": k, "outcome": outcome, "time_s": t, "path_area_m2": area, "path_length_m": 8.0,
                     "min_clearance_m": 0.3, "max_lateral_error_m": 1.2,
                     "trajectory": [[0.0, -3.9, 0.0, 0.0], [0.1, -3.8, 0.0, 0.0]],
                     "planned_path": [[-3.9, 0.0], [4.0, 0.0]], "goals": [[4.0, 0.0]],
                     "obstacles": [{"size": [1.0, 3.0, 1.0], "track": [[0.0, 0.0, 0.0]]}]})
    return {"eval_id": "ev-1", "scenario": "scn1b", "planner": "dqn", "model": "models/dqn.pt", "runs": runs,
            "summary": {"reached": 2}}


def wait_for(fn, timeout=15.0, what="condition"):
    end = time.time() + timeout
    while time.time() < end:
        v = fn()
        if v:
            return v
        time.sleep(0.1)
    raise AssertionError(f"timed out waiting for {what}")


def publish_all(router):
    """Records, live state and garbage over real Zenoh, every sample sent reliably: the stream keys'
    DROP policy may shed a sample on a loaded machine, and this test counts what the dashboard gets."""
    keys = RobotKeys("r1")
    with Bus(connect=[router]) as bus:
        time.sleep(0.5)  # let the subscription reach the router
        bus.put(TrainerKeys.status, m.pack({"run_id": RUN, "agent": "dqn", "config": {"lr": 0.001}, "state": "running",
                                            "episodes": 0, "updates": 0, "transitions": 0, "dropped": 0,
                                            "stamp": 1_700_000_000.0}), reliable=True)
        for i in range(12):
            bus.put(TrainerKeys.episodes, m.pack(episode(i, "collision" if i % 3 == 0 else "reached")), reliable=True)
        bus.put(TrainerKeys.episodes, b"\xc1 not msgpack", reliable=True)
        bus.put(TrainerKeys.episodes, m.pack({**episode(99), "reward": float("inf")}), reliable=True)   # refused whole
        bus.put(TrainerKeys.episodes, m.pack({**episode(98), "outcome": "exploded"}), reliable=True)
        bus.put(TrainerKeys.status, m.pack({"run_id": RUN, "agent": "dqn", "config": {"lr": 0.001}, "state": "finished",
                                            "episodes": 12, "updates": 340, "transitions": 5000, "dropped": 1,
                                            "stamp": 1_700_000_100.0}), reliable=True)
        bus.put(EVAL_RESULTS, m.pack(eval_result()), reliable=True)
        bus.put(EVAL_RESULTS, m.pack({"eval_id": "bad", "runs": []}), reliable=True)
        # a live robot: odom, scan, plan, goal, ground truth, and an outcome event with its record
        for k in range(5):
            bus.put(keys.odom, m.encode_odom(m.Odom(stamp=time.time(), x=1.0 + k * 0.1, y=2.0, yaw=0.5)), reliable=True)
            time.sleep(0.05)
        import numpy as np
        bus.put(keys.scan, m.encode_scan(m.Scan(stamp=time.time(), angle_min=-math.pi, angle_increment=2 * math.pi / 8,
                                                range_min=0.12, range_max=3.5,
                                                ranges=np.array([1.0, np.inf, 2.0, 3.5, 1.0, 1.0, 1.0, 1.0], np.float32))), reliable=True)
        bus.put(keys.plan, m.encode_path(m.Path(stamp=time.time(), points=np.array([[1.0, 2.0], [5.0, 2.0]]))), reliable=True)
        bus.put(keys.goal, m.encode_goal(m.Goal(stamp=time.time(), x=5.0, y=2.0)), reliable=True)
        bus.put(keys.truth, m.pack({"t": 3.0, "pose": [1.4, 2.0, 0.5], "seed": 7, "goal_index": 0, "clearance": 0.8,
                                    "obstacles": [{"size": [1.0, 3.0, 1.0], "position": [3.0, 2.0]}], "stamp": 1.0}), reliable=True)
        bus.put(keys.truth, m.pack({"pose": [1.0, "x", 0.0]}), reliable=True)   # malformed: dropped and counted
        bus.put(keys.odom, b"garbage", reliable=True)
        bus.put(keys.episode, m.encode_episode(m.Episode(event="start", robot="r1", run=0, seed=7, scenario="scn1b",
                                                         stamp=time.time())), reliable=True)
        rec = {"seed": 7, "outcome": "reached", "trajectory": [[0.0, -3.9, 0.0, 0.0], [10.0, 4.0, 0.0, 0.0]],
               "planned_path": [[-3.9, 0.0], [4.0, 0.0]], "goals": [[4.0, 0.0]], "obstacles": [],
               "min_clearance_m": 0.4, "time_s": 10.0, "path_area_m2": 1.5, "path_length_m": 7.9,
               "max_lateral_error_m": 0.2}
        bus.put(keys.episode, m.encode_episode(m.Episode(event="outcome", robot="r1", run=0, seed=7, scenario="scn1b",
                                                         stamp=time.time(), outcome="reached", time_s=10.0,
                                                         extra={"record": rec})), reliable=True)
        time.sleep(0.5)


@pytest.fixture
def dash(router, procs, tmp_path):
    data = tmp_path / "dash"
    base, proc, port = start_dashboard(procs, router, data)
    return {"base": base, "proc": proc, "port": port, "data": data, "router": router, "procs": procs}


def test_token_file_is_private_and_printed_once(dash):
    tok_file = dash["data"] / "dashboard.token"
    assert stat.S_IMODE(tok_file.stat().st_mode) == 0o600
    token = read_token(dash["data"])
    assert len(token) >= 32
    os.killpg(dash["proc"].pid, signal.SIGTERM)
    out = dash["proc"].communicate(timeout=20)[0]
    assert token in out and dash["proc"].returncode == 0, out
    base, p2, _ = start_dashboard(dash["procs"], dash["router"], dash["data"])
    os.killpg(p2.pid, signal.SIGTERM)
    out2 = p2.communicate(timeout=20)[0]
    assert token not in out2 and "dashboard token: in" in out2


def test_records_over_zenoh_land_in_sqlite_and_survive_a_restart(dash):
    base = dash["base"]
    publish_all(dash["router"])
    c = httpx.Client(base_url=base, timeout=10)
    page = wait_for(lambda: (p := c.get(f"/api/runs/{RUN}/episodes", params={"limit": 5}).json()).get("total") == 12 and p,
                    what="12 episodes")
    assert [e["episode"] for e in page["items"]] == [0, 1, 2, 3, 4] and page["limit"] == 5
    run = c.get(f"/api/runs/{RUN}").json()
    assert run["state"] == "finished" and run["updates"] == 340 and run["config"] == {"lr": 0.001}
    assert run["stored_episodes"] == 12 and run["reached"] == 8
    # filters: outcome (repeatable), episode range, greedy; paging with offset
    p = c.get(f"/api/runs/{RUN}/episodes", params={"outcome": "collision"}).json()
    assert p["total"] == 4 and {e["outcome"] for e in p["items"]} == {"collision"}
    p = c.get(f"/api/runs/{RUN}/episodes", params={"episode_min": 3, "episode_max": 6}).json()
    assert [e["episode"] for e in p["items"]] == [3, 4, 5, 6]
    p = c.get(f"/api/runs/{RUN}/episodes", params={"offset": 10, "limit": 5}).json()
    assert [e["episode"] for e in p["items"]] == [10, 11]
    assert c.get(f"/api/runs/{RUN}/episodes", params={"greedy": True}).json()["total"] == 2
    # one episode: trajectory and rewards as sent, NaN loss stored as null, the world redrawn from scn1b
    eid = page["items"][2]["id"]
    e = c.get(f"/api/episodes/{eid}").json()
    assert e["trajectory"] == episode(2)["trajectory"] and e["rewards"] == [0.5] * 19 and e["loss"] is None
    assert e["world"]["bounds"] == [[-6.0, -6.0], [14.0, 6.0]] and e["world"]["goals"] == [[4.0, 0.0]]
    assert e["world"]["obstacles"][0]["size"] == [1.0, 3.0, 1.0] and len(e["world"]["planned_path"]) > 30
    # curve: the trailing moving average
    cu = c.get(f"/api/runs/{RUN}/curve", params={"window": 4}).json()
    assert cu["reward"] == [float(i) for i in range(12)]
    assert cu["moving_average"][:5] == [0.0, 0.5, 1.0, 1.5, 2.5]
    # exports
    rows = list(csv.DictReader(io.StringIO(c.get(f"/api/runs/{RUN}/export.csv").text)))
    assert len(rows) == 12 and rows[3]["outcome"] == "collision" and rows[3]["reward"] == "3.0"
    js = c.get(f"/api/runs/{RUN}/export.json", params={"outcome": "reached"}).json()
    assert len(js) == 8 and js[0]["trajectory"] == episode(js[0]["episode"])["trajectory"]
    # evaluations, with Table-3 statistics over the reached runs
    ev = wait_for(lambda: c.get("/api/evaluations").json(), what="evaluation")
    assert len(ev) == 1 and ev[0]["reached"] == 2 and ev[0]["n_runs"] == 3
    assert ev[0]["time_s"]["mean"] == 32.0 and abs(ev[0]["time_s"]["std"] - math.sqrt(8.0)) < 1e-9
    d = c.get("/api/evaluations/ev-1").json()
    assert [r["outcome"] for r in d["runs"]] == ["reached", "reached", "collision"] and d["world"]["name"] == "scn1b"
    paper = c.get("/api/evaluations/paper").json()["rows"]
    assert [r["reached"] for r in paper] == [0, 4, 5, 4, 5, 5] and paper[1]["time_s"]["mean"] == 33.59
    # live robot: pose from ground truth, scan hits in the world frame, the sim run kept as a live episode
    r1 = wait_for(lambda: next((r for r in c.get("/api/robots").json() if r["name"] == "r1"), None), what="robot r1")
    assert r1["online"] and r1["pose"] == [1.4, 2.0, 0.5] and r1["goal"][:2] == [5.0, 2.0] and r1["clearance"] == 0.8
    det = c.get("/api/robots/r1").json()
    assert len(det["scan"]) == 6 and det["plan"] == [[1.0, 2.0], [5.0, 2.0]] and det["obstacles"][0]["position"] == [3.0, 2.0]
    live = wait_for(lambda: c.get("/api/runs/live-r1/episodes").json().get("total") == 1 and
                    c.get("/api/runs/live-r1/episodes").json(), what="live run")
    le = c.get(f"/api/episodes/{live['items'][0]['id']}").json()
    assert le["outcome"] == "reached" and le["metrics"]["path_area_m2"] == 1.5 and le["reward"] is None
    # malformed messages were dropped and counted, nothing crashed
    dropped = c.get("/api/health").json()["dropped"]
    assert dropped.get(TrainerKeys.episodes, 0) == 3 and dropped.get(EVAL_RESULTS, 0) == 1
    assert dropped.get("rlnav/r1/truth", 0) == 1 and dropped.get("rlnav/r1/odom", 0) == 1
    # restart on the same database file: everything is still there
    os.killpg(dash["proc"].pid, signal.SIGTERM)
    dash["proc"].wait(timeout=20)
    base2, _, _ = start_dashboard(dash["procs"], dash["router"], dash["data"])
    c2 = httpx.Client(base_url=base2, timeout=10)
    assert c2.get(f"/api/runs/{RUN}/episodes").json()["total"] == 12
    assert c2.get(f"/api/episodes/{eid}").json()["trajectory"] == episode(2)["trajectory"]
    assert c2.get("/api/evaluations/ev-1").json()["n_runs"] == 3
    r1 = next(r for r in c2.get("/api/robots").json() if r["name"] == "r1")
    assert r1["online"] is False and r1["scenario"] == "scn1b"


def test_actions_need_the_token_first_then_a_valid_body(dash):
    c = httpx.Client(base_url=dash["base"], timeout=10)
    token = read_token(dash["data"])
    auth = {"authorization": f"Bearer {token}"}
    keys = RobotKeys("r2")
    with Bus(connect=[dash["router"]]) as bus:
        goals = bus.inbox(keys.goal, maxsize=16, keep_latest=False)
        estops = bus.inbox(keys.estop, maxsize=64, keep_latest=False)
        time.sleep(0.5)
        bus.put(keys.odom, m.encode_odom(m.Odom(stamp=time.time(), x=0.0, y=0.0, yaw=0.0)))
        wait_for(lambda: c.get("/api/robots/r2").status_code == 200, what="robot r2")
        # 401 before the body is looked at: no token, a wrong one, even with a broken body
        for headers in ({}, {"authorization": "Bearer wrong"}, {"authorization": token}):
            r = c.post("/api/robots/r2/goal", content=b"{not json", headers={**headers, "content-type": "application/json"})
            assert r.status_code == 401 and r.headers["www-authenticate"] == "Bearer"
        assert c.post("/api/training", json={"agent": "dqn"}).status_code == 401
        # 422 naming the field
        r = c.post("/api/robots/r2/goal", json={"x": "far", "y": 1.0}, headers=auth)
        assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "x"]
        r = c.post("/api/robots/r2/goal", json={"x": 1.0}, headers=auth)
        assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "y"]
        r = c.post("/api/robots/r2/goal", json={"x": 1.0, "y": 2.0, "speed": 3}, headers=auth)
        assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "speed"]
        r = c.post("/api/robots/r*/goal", json={"x": 1.0, "y": 2.0}, headers=auth)   # no wildcard reaches the bus
        assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["path", "name"]
        r = c.post("/api/evaluations", json={"scenario": "../../etc/passwd", "planner": "dqn"}, headers=auth)
        assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "scenario"]
        r = c.post("/api/evaluations", json={"scenario": "scn1b", "planner": "dqn", "model": "/etc/passwd"}, headers=auth)
        assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "model"]
        # 404 for unknown ids
        assert c.post("/api/robots/ghost/goal", json={"x": 1.0, "y": 2.0}, headers=auth).status_code == 404
        assert c.get("/api/runs/nope").status_code == 404 and c.get("/api/runs/nope/episodes").status_code == 404
        assert c.get("/api/episodes/123456").status_code == 404 and c.get("/api/evaluations/nope").status_code == 404
        assert c.post("/api/jobs/nope/stop", headers=auth).status_code == 404
        # a goal reaches the robot as a geometry_msgs/PoseStamped
        r = c.post("/api/robots/r2/goal", json={"x": 3.5, "y": -1.25, "yaw": 0.5}, headers=auth)
        assert r.status_code == 200 and r.json()["key"] == "rlnav/r2/goal"
        g = m.decode_goal(wait_for(lambda: goals.get(timeout=0.5), what="goal on the bus")[1])
        assert (g.x, g.y, round(g.yaw, 6)) == (3.5, -1.25, 0.5)
        # emergency stop: at once, and held (repeated each second) until released
        assert c.post("/api/robots/r2/estop", json={"stop": True}, headers=auth).status_code == 200
        t0 = time.time()
        first = wait_for(lambda: estops.get(timeout=0.5), what="estop")
        assert msgpack.unpackb(first[1]) == {"stop": True} and time.time() - t0 < 1.0
        time.sleep(2.3)
        held = [msgpack.unpackb(p) for _, p in estops.drain()]
        assert len(held) >= 2 and all(h == {"stop": True} for h in held)
        assert c.get("/api/robots/r2").json()["estop"] is True
        assert c.post("/api/robots/r2/estop", json={"stop": False}, headers=auth).status_code == 200
        # a repeat may have left just before the release; after the release, nothing more
        wait_for(lambda: any(msgpack.unpackb(p) == {"stop": False} for _, p in estops.drain()), what="release")
        time.sleep(1.5)
        assert [msgpack.unpackb(p) for _, p in estops.drain()] == []


def test_training_job_is_spawned_connected_and_stopped(dash):
    c = httpx.Client(base_url=dash["base"], timeout=10)
    auth = {"authorization": f"Bearer {read_token(dash['data'])}"}
    r = c.post("/api/training", json={"agent": "dqn", "episodes": 2, "seed": 3}, headers=auth)
    assert r.status_code == 202, r.text
    job = r.json()
    assert job["argv"][:2] == ["rlnav", "train"] and "--connect" in job["argv"]
    assert job["argv"][job["argv"].index("--connect") + 1] == dash["router"]
    pid = job["pid"]
    stop = c.post(f"/api/training/{job['job_id']}/stop", headers=auth)
    # stopped while running, or already over (a trainer not installed yet fails at once)
    assert stop.status_code in (200, 409)
    done = wait_for(lambda: (j := c.get(f"/api/jobs/{job['job_id']}").json())["state"] not in ("running", "stopping") and j,
                    timeout=30, what="job end")
    assert done["state"] in ("stopped", "finished", "failed") and done["ended"] is not None
    with pytest.raises(ProcessLookupError):
        os.kill(pid, 0)
    assert c.post(f"/api/training/{job['job_id']}/stop", headers=auth).status_code == 409


def _stop(proc) -> str:
    os.killpg(proc.pid, signal.SIGTERM)
    return proc.communicate(timeout=20)[0]


def test_token_given_in_the_environment_or_a_secret_file(router, procs, tmp_path):
    """As Compose gives it: $RLNAV_DASHBOARD_TOKEN, or $RLNAV_DASHBOARD_TOKEN_FILE naming a read-only secret
    made beforehand. Either one is the token; no token file is made, nothing prints the token."""
    secret = tmp_path / "secrets" / "dashboard_token"
    secret.parent.mkdir()
    secret.write_text("file-token-0123456789abcdef\n")
    secret.chmod(0o400)
    for n, (token, env) in enumerate([("env-token-0123456789abcdef", {"RLNAV_DASHBOARD_TOKEN": "env-token-0123456789abcdef"}),
                                      ("file-token-0123456789abcdef", {"RLNAV_DASHBOARD_TOKEN_FILE": str(secret),
                                                                       "RLNAV_DASHBOARD_TOKEN": ""})]):
        data = tmp_path / f"dash{n}"
        base, proc, _ = start_dashboard(procs, router, data, env=env)
        with httpx.Client(base_url=base, timeout=10) as c:
            for headers, status in (({}, 401), ({"authorization": "Bearer wrong-0123456789abcdef"}, 401),
                                    ({"authorization": f"Bearer {token}"}, 422)):
                r = c.post("/api/robots/r1/goal", json={"x": "far"}, headers=headers)
                assert r.status_code == status, (env, headers, r.text)
        out = _stop(proc)
        assert token not in out and "dashboard token: in" in out, out
        assert not (data / "dashboard.token").exists()
    assert secret.read_text() == "file-token-0123456789abcdef\n"


@pytest.mark.parametrize("token, path_given, error", [
    ("short", False, "at least 16 characters"),
    ("env-token-0123456789abcdef", True, "give one"),
])
def test_a_given_token_that_cannot_be_used_is_refused(tmp_path, token, path_given, error):
    from services.dashboard.auth import load_token
    with pytest.raises(ValueError, match=error):
        load_token(token, tmp_path / "dashboard.token", path_given)
    assert not (tmp_path / "dashboard.token").exists()
