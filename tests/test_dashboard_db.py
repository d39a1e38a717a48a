"""The dashboard's pieces in one process: SQLite migrations and the writer, record validation, the token
file, the live state, the moving average and the redrawn world of an episode."""

from __future__ import annotations

import math
import os
import sqlite3
import stat

import numpy as np
import pytest
from pydantic import ValidationError

from rlnav import messages as m
from rlnav.protocol import EpisodeRecord, EvalResult, RunStatus
from rlnav.scenario import load_scenario
from services.dashboard import crud, db
from services.dashboard.analysis import episodes_csv, moving_average, moving_average_np, paper_table
from services.dashboard.auth import load_or_create_token, token_ok
from services.dashboard.ingest import decoder
from services.dashboard.live import LiveHub, validate_truth
from services.dashboard.world_view import episode_world


def rec(i=0, **kw) -> EpisodeRecord:
    d = {"run_id": "r", "episode": i, "scenario": "scn1b", "seed": i, "reward": 1.5 * i, "length": 3,
         "outcome": "reached", "time_s": 0.3, "stamp": 100.0 + i, "trajectory": [[0, 0, 0, 0], [0.1, 0.1, 0, 0]],
         "rewards": [0.5, 0.5, 0.5], **kw}
    return EpisodeRecord.model_validate(d)


def test_migrations_bring_a_new_file_to_the_schema_once(tmp_path):
    path = tmp_path / "d.sqlite"
    conn = db.connect(path)
    assert db.migrate(conn) == db.SCHEMA_VERSION == 1
    assert conn.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    tables = {r[0] for r in conn.execute("SELECT name FROM sqlite_master WHERE type='table'")}
    assert {"runs", "episodes", "evaluations", "eval_runs", "robots", "jobs"} <= tables
    assert db.migrate(conn) == 1          # again: nothing to do, nothing broken
    conn.execute("PRAGMA user_version=99")
    with pytest.raises(RuntimeError, match="newer"):
        db.migrate(conn)


def test_writer_commits_each_record_whole_or_not_at_all(tmp_path):
    w = db.Writer(tmp_path / "d.sqlite")
    r = db.Reader(tmp_path / "d.sqlite")
    try:
        w.call(lambda c: crud.store_episode(c, rec(0)))
        w.call(lambda c: crud.store_episode(c, rec(1)))

        def half(c):
            crud.store_episode(c, rec(2))
            raise sqlite3.IntegrityError("fails after the first insert")
        with pytest.raises(sqlite3.IntegrityError):
            w.call(half)
        assert [x["episode"] for x in r.all("SELECT episode FROM episodes ORDER BY episode")] == [0, 1]
        assert w.failed == 1 and w.written == 2
        # the same episode again replaces it (a trainer that republishes), the run is kept up to date
        w.call(lambda c: crud.store_episode(c, rec(1, outcome="collision")))
        assert r.one("SELECT outcome FROM episodes WHERE episode=1")[0] == "collision"
        run = r.one("SELECT * FROM runs WHERE run_id='r'")
        assert run["episodes"] == 0 and run["state"] == "running" and run["source"] == "trainer"
        st = RunStatus.model_validate({"run_id": "r", "agent": "dqn", "state": "finished", "episodes": 2,
                                               "updates": 7, "stamp": 200.0})
        w.call(lambda c: crud.store_status(c, st))
        run = r.one("SELECT * FROM runs WHERE run_id='r'")
        assert (run["state"], run["updates"], run["agent"], run["stamp"]) == ("finished", 7, "dqn", 200.0)
        # readers never write
        with pytest.raises(sqlite3.OperationalError):
            r.conn.execute("DELETE FROM episodes")
    finally:
        w.close()


def test_an_evaluation_is_replaced_whole(tmp_path):
    w = db.Writer(tmp_path / "d.sqlite")
    r = db.Reader(tmp_path / "d.sqlite")
    try:
        def ev(n):
            return EvalResult.model_validate({"eval_id": "e", "scenario": "scn1b", "planner": "dqn",
                                                      "runs": [{"seed": k, "outcome": "reached", "time_s": 30.0}
                                                               for k in range(n)]})
        w.call(lambda c: crud.store_eval(c, ev(5)))
        w.call(lambda c: crud.store_eval(c, ev(2)))
        assert r.one("SELECT n_runs FROM evaluations")[0] == 2
        assert r.one("SELECT COUNT(*) FROM eval_runs")[0] == 2
    finally:
        w.close()


def test_bus_records_are_validated_and_refused_with_the_field_named():
    decode_episode, decode_eval = decoder(EpisodeRecord), decoder(EvalResult)
    good = m.pack(rec(3).model_dump())
    assert decode_episode(good).episode == 3
    for bad, field in (({"reward": float("nan")}, "reward"), ({"outcome": "exploded"}, "outcome"),
                       ({"episode": -1}, "episode"), ({"trajectory": [[0, 1]]}, "trajectory")):
        with pytest.raises(ValidationError, match=field):
            decode_episode(m.pack({**rec(3).model_dump(), **bad}))
    d = rec(3).model_dump()
    del d["scenario"]
    with pytest.raises(ValueError, match="scenario"):
        decode_episode(m.pack(d))
    with pytest.raises(m.DecodeError):
        decode_episode(b"\x93\x01\x02")      # an array, not a map
    assert decode_episode(m.pack({**rec(3).model_dump(), "loss": float("nan")})).loss is None
    with pytest.raises(ValidationError, match="runs"):
        decode_eval(m.pack({"eval_id": "e", "scenario": "s", "planner": "p", "runs": []}))


def test_token_is_made_once_private_and_checked(tmp_path):
    p = tmp_path / "t" / "token"
    tok, created = load_or_create_token(p)
    assert created and stat.S_IMODE(p.stat().st_mode) == 0o600 and len(tok) >= 32
    assert load_or_create_token(p) == (tok, False)
    assert token_ok(f"Bearer {tok}", tok) and token_ok(f"bearer {tok}", tok)
    assert not token_ok(tok, tok) and not token_ok("Bearer x", tok) and not token_ok(None, tok)
    os.chmod(p, 0o644)
    with pytest.raises(PermissionError, match="600"):
        load_or_create_token(p)


def test_live_state_puts_the_scan_in_the_world_frame_and_keeps_the_trail():
    hub = LiveHub(trail_points=100)
    hub.on_truth("r", validate_truth({"t": 1.0, "pose": [1.0, 2.0, math.pi / 2], "clearance": 0.5,
                                      "obstacles": [{"size": [1, 1, 1], "position": [3, 3]}]}))
    ranges = np.array([1.0, np.inf, 3.5, 2.0], np.float32)  # beams at 0, pi/2, pi, 3pi/2 (robot frame)
    hub.on_scan("r", m.Scan(stamp=0.0, angle_min=0.0, angle_increment=math.pi / 2, range_min=0.1, range_max=3.5,
                            ranges=ranges))
    d = hub.detail("r")
    assert np.allclose(d["scan"], [[1.0, 3.0], [3.0, 2.0]], atol=1e-3)     # inf and range_max are no returns
    for k in range(10):
        hub.on_truth("r", validate_truth({"pose": [1.0 + 0.1 * k, 2.0, 0.0]}))
    assert len(hub.detail("r")["trail"]) == 10
    hub.on_episode("r", m.Episode(event="start", robot="r", run=1, seed=2, scenario="scn1b", stamp=0.0))
    assert hub.detail("r")["trail"] == [] and hub.summary("r")["run"] == 1
    with pytest.raises(m.DecodeError, match="pose"):
        validate_truth({"pose": [1.0, float("nan"), 0.0]})
    with pytest.raises(m.DecodeError, match="obstacles"):
        validate_truth({"pose": [0, 0, 0], "obstacles": [{"size": [1, 1], "position": [0, 0]}]})


def test_moving_average_and_csv():
    rng = np.random.default_rng(1)
    vals = [None if rng.random() < 0.1 else float(x) for x in rng.normal(size=500)]
    a, b = moving_average(vals, 37), moving_average_np(vals, 37)
    assert all((x is None and y is None) or abs(x - y) < 1e-9 for x, y in zip(a, b))
    assert moving_average([1.0, 2.0, 3.0, 4.0], 2) == [1.0, 1.5, 2.5, 3.5]
    text = episodes_csv([{"id": 1, "run_id": "r", "episode": 0, "reward": None, "outcome": "reached"}])
    assert text.splitlines()[1].startswith("1,r,0,") and ",,reached," in text
    rows = paper_table()
    assert [r["scenario"] for r in rows] == ["scn1a", "scn1b", "scn1c", "scn2", "scn3", "scn4"]
    assert rows[3]["path_area_m2"] == {"mean": 13.07, "std": 16.86, "n": 4} and rows[0]["time_s"] is None


def test_episode_world_is_the_run_drawn_again_from_its_seed():
    traj = [[0.0, -3.9, 0.0, 0.0], [20.0, 0.0, 0.0, 0.0]]
    w = episode_world("scn3", 4, traj, {})
    box = load_scenario("scn3").draw(4).obstacles[0]
    track = w["obstacles"][0]["track"]
    assert track[0][0] == 0.0 and track[-1][0] >= 20.0
    for t, x, y in track[::7]:
        assert (x, y) == pytest.approx(box.position(t))
    assert w["goals"] == [[10.0, 0.0]] and w["planned_path"][-1] == [10.0, 0.0]
    # what the record carries wins; an unknown scenario still gives a drawable world
    assert episode_world("scn3", 4, traj, {"goals": [[1.0, 1.0]]})["goals"] == [[1.0, 1.0]]
    assert episode_world("my-own", 1, traj, {})["bounds"] is None
