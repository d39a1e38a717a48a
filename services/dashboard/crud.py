"""Every SQL statement of the dashboard, as typed functions: the writes of what comes over the bus and of
the jobs (on the writer's connection, inside its transaction), and the reads behind the API.

Statements are constants and every value is a parameter; an optional filter is a parameter that may
be null. The episode columns are those of :class:`rlnav.protocol.EpisodeRecord`.
"""

from __future__ import annotations

import json
import sqlite3
from collections import deque

from rlnav.metrics import mean_std
from rlnav.protocol import EPISODE_FIELDS, EPISODE_SUMMARY_FIELDS, EvalResult, EpisodeRecord, Outcome, RunStatus
from services.dashboard.analysis import moving_average_np
from services.dashboard.api.schemas import (Curve, EpisodeDetail, EpisodePage, EpisodeSummary, EvalRunOut,
                                            EvaluationDetail, EvaluationOut, JobOut, RobotDetail, RunOut)
from services.dashboard.db import Reader, dumps, now
from services.dashboard.world_view import episode_world, scenario_info

SUMMARY_COLUMNS = ", ".join(("id", *EPISODE_SUMMARY_FIELDS))
EPISODE_COLUMNS = (*EPISODE_FIELDS, "extra")
JSON_COLUMNS = ("trajectory", "rewards", "extra")
WORLD_KEYS = ("planned_path", "goals", "obstacles")          # what a run's record carries of its world
EVAL_RUN_ARRAYS = ("trajectory", *WORLD_KEYS)                 # kept in the run's record only
MAX_EXPORT = 100_000
LOG_TAIL_LINES = 20


# ---------------------------------------------------------------- writes


def _ensure_run(conn: sqlite3.Connection, run_id: str, source: str, stamp: float, agent=None) -> None:
    conn.execute("INSERT OR IGNORE INTO runs (run_id, source, agent, created, stamp) VALUES (?,?,?,?,?)",
                 (run_id, source, agent, stamp, stamp))


_UPSERT_EPISODE = (
    f"INSERT INTO episodes ({', '.join(EPISODE_COLUMNS)}) VALUES ({', '.join(':' + c for c in EPISODE_COLUMNS)}) "
    f"ON CONFLICT (run_id, episode) DO UPDATE SET "
    + ", ".join(f"{c}=excluded.{c}" for c in EPISODE_COLUMNS if c not in ("run_id", "episode")))


def _upsert_episode(conn: sqlite3.Connection, run_id: str, ep: dict) -> None:
    """An episode row; the same (run, episode) again replaces it. Fields the row lacks are null."""
    row = {c: ep.get(c) for c in EPISODE_COLUMNS}
    row.update(run_id=run_id, greedy=int(ep.get("greedy", False)),
               **{c: dumps(ep.get(c, {} if c == "extra" else [])) for c in JSON_COLUMNS})
    conn.execute(_UPSERT_EPISODE, row)


def store_episode(conn: sqlite3.Connection, rec: EpisodeRecord) -> None:
    """A trainer episode; a run not announced yet is created as running (status may come later)."""
    _ensure_run(conn, rec.run_id, "trainer", rec.stamp)
    _upsert_episode(conn, rec.run_id, rec.model_dump())
    # `episodes` stays the trainer's own count (its status); the stored ones are counted on reading
    conn.execute("UPDATE runs SET stamp=MAX(stamp, ?) WHERE run_id=?", (rec.stamp, rec.run_id))


def store_status(conn: sqlite3.Connection, st: RunStatus) -> None:
    _ensure_run(conn, st.run_id, "trainer", st.stamp, st.agent)
    conn.execute("""UPDATE runs SET agent=COALESCE(?, agent), config=?, state=?, episodes=MAX(episodes, ?),
                    updates=?, transitions=?, dropped=?, stamp=MAX(stamp, ?) WHERE run_id=?""",
                 (st.agent, dumps(st.config), st.state, st.episodes, st.updates, st.transitions, st.dropped,
                  st.stamp, st.run_id))


def store_eval(conn: sqlite3.Connection, ev: EvalResult) -> None:
    """An evaluation replaces any earlier one with the same id, whole."""
    conn.execute("DELETE FROM eval_runs WHERE eval_id=?", (ev.eval_id,))
    conn.execute("DELETE FROM evaluations WHERE eval_id=?", (ev.eval_id,))
    reached = sum(r.outcome == Outcome.REACHED for r in ev.runs)
    conn.execute("INSERT INTO evaluations VALUES (?,?,?,?,?,?,?,?)",
                 (ev.eval_id, ev.scenario, ev.planner, ev.model, dumps(ev.summary), len(ev.runs), reached,
                  ev.stamp if ev.stamp is not None else now()))
    for i, r in enumerate(ev.runs):
        conn.execute("INSERT INTO eval_runs VALUES (?,?,?,?,?,?,?,?,?,?)",
                     (ev.eval_id, i, r.seed, r.outcome, r.time_s, r.path_area_m2, r.path_length_m,
                      r.min_clearance_m, r.max_lateral_error_m, dumps(r.model_dump())))


def live_run_id(robot: str) -> str:
    """The runs a live (real-time) robot drives are kept as one run per robot: ``live-<robot>``."""
    return f"live-{robot}"


def store_sim_episode(conn: sqlite3.Connection, robot: str, ep: dict) -> None:
    """A live robot's run (:func:`services.dashboard.ingest.sim_episode`) as the next episode of its run."""
    run_id = live_run_id(robot)
    _ensure_run(conn, run_id, "sim", ep["stamp"], "sim")
    # the sim restarts its run counter at 0 with each process: keep earlier runs, number on
    last = conn.execute("SELECT MAX(episode) FROM episodes WHERE run_id=?", (run_id,)).fetchone()[0]
    _upsert_episode(conn, run_id, {**ep, "episode": 0 if last is None else last + 1})
    conn.execute("UPDATE runs SET stamp=MAX(stamp, ?), episodes=episodes + 1, state='running' WHERE run_id=?",
                 (ep["stamp"], run_id))


def touch_robot(conn: sqlite3.Connection, name: str, seen: float, scenario: str | None, pose) -> None:
    conn.execute("""INSERT INTO robots (name, first_seen, last_seen, scenario, pose) VALUES (?,?,?,?,?)
                    ON CONFLICT (name) DO UPDATE SET last_seen=excluded.last_seen,
                    scenario=COALESCE(excluded.scenario, scenario), pose=COALESCE(excluded.pose, pose)""",
                 (name, seen, seen, scenario, dumps(pose) if pose is not None else None))


def add_job(conn: sqlite3.Connection, job_id: str, kind: str, argv: list[str], params: dict, pid: int,
            log_path: str, out_path: str) -> None:
    conn.execute("INSERT INTO jobs VALUES (?,?,?,?,?,?,?,?,?,?,?)",
                 (job_id, kind, dumps(argv), dumps(params), pid, "running", None, now(), None, log_path, out_path))


def set_job_state(conn: sqlite3.Connection, job_id: str, state: str) -> None:
    conn.execute("UPDATE jobs SET state=? WHERE job_id=?", (state, job_id))


def end_job(conn: sqlite3.Connection, job_id: str, state: str, returncode: int | None) -> None:
    conn.execute("UPDATE jobs SET state=?, returncode=?, ended=? WHERE job_id=?", (state, returncode, now(), job_id))


def lose_running_jobs(conn: sqlite3.Connection) -> None:
    """Jobs a previous dashboard left running: no one watches them any more."""
    conn.execute("UPDATE jobs SET state='lost', ended=? WHERE state='running'", (now(),))


# ---------------------------------------------------------------- runs and episodes


def _run_out(db: Reader, row: sqlite3.Row) -> RunOut:
    stats = db.one("SELECT COUNT(*) AS n, SUM(outcome=?) AS reached FROM episodes WHERE run_id=?",
                   (Outcome.REACHED, row["run_id"]))
    last = db.all("SELECT reward, outcome FROM episodes WHERE run_id=? ORDER BY episode DESC LIMIT 100",
                  (row["run_id"],))
    rewards = [r["reward"] for r in last if r["reward"] is not None]
    return RunOut(**{**dict(row), "config": json.loads(row["config"])}, stored_episodes=stats["n"],
                  reached=stats["reached"] or 0, last_reward=last[0]["reward"] if last else None,
                  mean_reward_100=sum(rewards) / len(rewards) if rewards else None,
                  success_rate_100=sum(r["outcome"] == Outcome.REACHED for r in last) / len(last) if last else None)


def runs(db: Reader) -> list[RunOut]:
    """Training runs, newest first."""
    return [_run_out(db, r) for r in db.all("SELECT * FROM runs ORDER BY stamp DESC")]


def run(db: Reader, run_id: str) -> RunOut | None:
    row = db.one("SELECT * FROM runs WHERE run_id=?", (run_id,))
    return None if row is None else _run_out(db, row)


def run_exists(db: Reader, run_id: str) -> bool:
    return db.one("SELECT 1 FROM runs WHERE run_id=?", (run_id,)) is not None


_EPISODE_FILTER = """run_id = :run_id
    AND (:outcomes IS NULL OR outcome IN (SELECT value FROM json_each(:outcomes)))
    AND (:episode_min IS NULL OR episode >= :episode_min)
    AND (:episode_max IS NULL OR episode <= :episode_max)
    AND (:greedy IS NULL OR greedy = :greedy)"""
_COUNT_EPISODES = f"SELECT COUNT(*) FROM episodes WHERE {_EPISODE_FILTER}"
_EPISODE_PAGE = {order: f"SELECT {SUMMARY_COLUMNS} FROM episodes WHERE {_EPISODE_FILTER} "
                        f"ORDER BY episode {order.upper()} LIMIT :limit OFFSET :offset" for order in ("asc", "desc")}
_CURVE = f"SELECT episode, reward, outcome, greedy FROM episodes WHERE {_EPISODE_FILTER} ORDER BY episode"
_EXPORT = {full: f"SELECT {SUMMARY_COLUMNS}{', trajectory, rewards' if full else ''} FROM episodes "
                 f"WHERE {_EPISODE_FILTER} ORDER BY episode LIMIT :limit" for full in (False, True)}


def _filter(run_id: str, outcome: list[str] | None = None, episode_min: int | None = None,
            episode_max: int | None = None, greedy: bool | None = None) -> dict:
    """The parameters of the episode filter: a run's episodes, narrowed by what is given."""
    return {"run_id": run_id, "outcomes": json.dumps(list(outcome)) if outcome else None,
            "episode_min": episode_min, "episode_max": episode_max, "greedy": greedy}


def _summary(row: sqlite3.Row) -> dict:
    return {**dict(row), "greedy": bool(row["greedy"])}


def episode_page(db: Reader, run_id: str, offset: int, limit: int, order: str, outcome: list[str] | None,
                 episode_min: int | None, episode_max: int | None, greedy: bool | None) -> EpisodePage:
    f = _filter(run_id, outcome, episode_min, episode_max, greedy)
    rows = db.all(_EPISODE_PAGE[order], {**f, "limit": limit, "offset": offset})
    return EpisodePage(total=db.one(_COUNT_EPISODES, f)[0], offset=offset, limit=limit,
                       items=[EpisodeSummary(**_summary(r)) for r in rows])


def curve(db: Reader, run_id: str, window: int, greedy: bool | None) -> Curve:
    """The reward per episode with its trailing moving average over ``window`` episodes."""
    rows = db.all(_CURVE, _filter(run_id, greedy=greedy))
    rewards = [r["reward"] for r in rows]
    return Curve(run_id=run_id, window=window, episode=[r["episode"] for r in rows], reward=rewards,
                 moving_average=moving_average_np(rewards, window), outcome=[r["outcome"] for r in rows],
                 greedy=[bool(r["greedy"]) for r in rows])


def export(db: Reader, run_id: str, outcome: list[str] | None, episode_min: int | None, episode_max: int | None,
           full: bool) -> list[dict]:
    """A run's episodes in order (at most :data:`MAX_EXPORT`); ``full`` adds trajectories and rewards."""
    out = []
    for r in db.all(_EXPORT[full], {**_filter(run_id, outcome, episode_min, episode_max), "limit": MAX_EXPORT}):
        d = _summary(r)
        if full:
            d["trajectory"], d["rewards"] = json.loads(d["trajectory"]), json.loads(d["rewards"])
        out.append(d)
    return out


def episode(db: Reader, episode_id: int) -> EpisodeDetail | None:
    """One episode with its metrics (what its record carries beside its world) and its world."""
    row = db.one("SELECT * FROM episodes WHERE id=?", (episode_id,))
    if row is None:
        return None
    d = {**_summary(row), **{c: json.loads(row[c]) for c in JSON_COLUMNS}}
    extra = d.pop("extra")
    return EpisodeDetail(**d, metrics={k: v for k, v in extra.items() if k not in WORLD_KEYS},
                         world=episode_world(d["scenario"], d["seed"], d["trajectory"], extra))


# ---------------------------------------------------------------- evaluations


def _evaluation(db: Reader, row: sqlite3.Row) -> dict:
    runs = db.all("SELECT outcome, time_s, path_area_m2 FROM eval_runs WHERE eval_id=?", (row["eval_id"],))
    reached = [r for r in runs if r["outcome"] == Outcome.REACHED]
    return {**dict(row), "summary": json.loads(row["summary"]), "time_s": mean_std(r["time_s"] for r in reached),
            "path_area_m2": mean_std(r["path_area_m2"] for r in reached)}


def evaluations(db: Reader, scenario: str | None, planner: str | None) -> list[EvaluationOut]:
    """Evaluations newest first, of one scenario and one planner where given."""
    rows = db.all("""SELECT * FROM evaluations WHERE (:scenario IS NULL OR scenario = :scenario)
                     AND (:planner IS NULL OR planner = :planner) ORDER BY stamp DESC""",
                  {"scenario": scenario or None, "planner": planner or None})
    return [EvaluationOut(**_evaluation(db, r)) for r in rows]


def evaluation(db: Reader, eval_id: str) -> EvaluationDetail | None:
    """One evaluation with every run, and its scenario's map."""
    row = db.one("SELECT * FROM evaluations WHERE eval_id=?", (eval_id,))
    if row is None:
        return None
    runs = []
    for r in db.all("SELECT * FROM eval_runs WHERE eval_id=? ORDER BY idx", (eval_id,)):
        rec = json.loads(r["record"])
        runs.append(EvalRunOut(**{k: r[k] for k in r.keys() if k != "record"},
                               **{k: rec.get(k, []) for k in EVAL_RUN_ARRAYS}))
    return EvaluationDetail(**_evaluation(db, row), runs=runs, world=scenario_info(row["scenario"]))


def evaluation_exists(db: Reader, eval_id: str) -> bool:
    return db.one("SELECT 1 FROM evaluations WHERE eval_id=?", (eval_id,)) is not None


# ---------------------------------------------------------------- jobs


def _tail(path: str) -> str:
    try:
        with open(path, "rb") as f:
            f.seek(0, 2)
            f.seek(max(0, f.tell() - 8192))
            lines = deque(f.read().decode("utf-8", "replace").splitlines(), maxlen=LOG_TAIL_LINES)
        return "\n".join(lines)
    except OSError:
        return ""


def job_row(db: Reader, job_id: str) -> sqlite3.Row | None:
    return db.one("SELECT * FROM jobs WHERE job_id=?", (job_id,))


def job(db: Reader, job_id: str) -> JobOut | None:
    """A job as the API shows it: the last lines of its log in place of the log's path."""
    row = job_row(db, job_id)
    if row is None:
        return None
    return JobOut(**{**dict(row), "argv": json.loads(row["argv"]), "params": json.loads(row["params"])},
                  log_tail=_tail(row["log_path"]))


def jobs(db: Reader) -> list[JobOut]:
    """Jobs newest first."""
    return [job(db, r["job_id"]) for r in db.all("SELECT job_id FROM jobs ORDER BY started DESC")]


# ---------------------------------------------------------------- robots


def robot_names(db: Reader) -> list[str]:
    return [r["name"] for r in db.all("SELECT name FROM robots")]


def robot_known(db: Reader, name: str) -> bool:
    return db.one("SELECT 1 FROM robots WHERE name=?", (name,)) is not None


def stored_robot(db: Reader, name: str) -> RobotDetail | None:
    """A robot seen before this process started: known, offline, at its last pose."""
    row = db.one("SELECT * FROM robots WHERE name=?", (name,))
    if row is None:
        return None
    return RobotDetail(name=name, online=False, last_seen=row["last_seen"],
                       pose=json.loads(row["pose"]) if row["pose"] else None, odom=None, goal=None, estop=False,
                       scenario=row["scenario"], run=None, seed=None, clearance=None, sim_time=None,
                       last_outcome=None, planner=None, counts={}, scan=None, plan=None, trail=[], obstacles=[])
