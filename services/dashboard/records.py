"""What arrives over the bus for the database, validated, and how each is written (one transaction each).

Payloads are untrusted: ``decode_*`` unpack them within the bus's size limits (``rlnav.messages.unpack``)
and validate them with pydantic; a ``ValueError`` (pydantic's ``ValidationError`` is one) makes
``Bus.on`` drop and count the message. ``store_*`` take the writer's connection inside its transaction.
"""

from __future__ import annotations

import math
import sqlite3
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator

from rlnav.messages import OUTCOMES, Episode, unpack
from services.dashboard.db import dumps, now

Outcome = Literal["reached", "collision", "out_of_bounds", "timeout"]
Name = Annotated[str, Field(min_length=1, max_length=200)]
Finite = Annotated[float, Field(allow_inf_nan=False)]
Int64 = Annotated[int, Field(ge=-2 ** 63, le=2 ** 63 - 1)]   # SQLite's INTEGER: larger ints failed the write
Count = Annotated[int, Field(ge=0, le=2 ** 63 - 1)]


class _Strict(BaseModel):
    model_config = ConfigDict(allow_inf_nan=False, extra="ignore")


def _nan_to_none(v):
    return None if isinstance(v, float) and not math.isfinite(v) else v


class EpisodeRecord(_Strict):
    """One training episode from ``rlnav/trainer/episodes`` (issue 5)."""
    run_id: Name
    episode: Count
    robot: Name = "robot0"
    scenario: Name
    seed: Int64
    reward: Finite | None               # the trainer sends null for a non-finite reward
    length: Count
    outcome: Outcome
    epsilon: Finite | None = None
    loss: float | None = None             # NaN early in training is stored as null, not refused
    time_s: Finite = Field(ge=0.0)
    stamp: Finite
    greedy: bool = False
    trajectory: list[tuple[Finite, Finite, Finite, Finite]] = Field(default_factory=list)
    rewards: list[Finite] = Field(default_factory=list)

    _loss = field_validator("loss", mode="before")(_nan_to_none)


class RunStatus(_Strict):
    """A training run's progress from ``rlnav/trainer/status``."""
    run_id: Name
    agent: Name | None = None
    config: dict = Field(default_factory=dict)
    state: Literal["running", "finished", "stopped"] = "running"
    episodes: Count = 0
    updates: Count = 0
    transitions: Count = 0
    dropped: Count = 0
    stamp: Finite


class EvalRun(_Strict):
    """One run of the evaluation JSON (DESIGN.md); the whole record is kept as sent."""
    model_config = ConfigDict(allow_inf_nan=False, extra="allow")
    seed: Int64
    outcome: Outcome
    time_s: Finite | None = None
    path_area_m2: Finite | None = None
    path_length_m: Finite | None = None
    min_clearance_m: Finite | None = None
    max_lateral_error_m: Finite | None = None
    trajectory: list[tuple[Finite, Finite, Finite, Finite]] = Field(default_factory=list)
    planned_path: list[tuple[Finite, Finite]] = Field(default_factory=list)
    goals: list[tuple[Finite, Finite]] = Field(default_factory=list)
    obstacles: list[dict] = Field(default_factory=list)


class EvalResult(_Strict):
    """The evaluation JSON of DESIGN.md plus ``eval_id``, from ``rlnav/eval/results``."""
    eval_id: Name
    scenario: Name
    planner: Name
    model: str | None = None
    runs: list[EvalRun] = Field(min_length=1)
    summary: dict = Field(default_factory=dict)
    stamp: Finite | None = None


def decode_episode_record(data: bytes) -> EpisodeRecord:
    return EpisodeRecord.model_validate(unpack(data))


def decode_status(data: bytes) -> RunStatus:
    return RunStatus.model_validate(unpack(data))


def decode_eval(data: bytes) -> EvalResult:
    return EvalResult.model_validate(unpack(data))


# ---------------------------------------------------------------- writes (inside the writer's transaction)


def _ensure_run(conn: sqlite3.Connection, run_id: str, source: str, stamp: float, agent=None) -> None:
    conn.execute("INSERT OR IGNORE INTO runs (run_id, source, agent, created, stamp) VALUES (?,?,?,?,?)",
                 (run_id, source, agent, stamp, stamp))


def _insert_episode(conn, run_id, ep: dict) -> None:
    conn.execute(
        """INSERT INTO episodes (run_id, episode, robot, scenario, seed, reward, length, outcome, epsilon,
               loss, time_s, stamp, greedy, trajectory, rewards, extra)
           VALUES (?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?)
           ON CONFLICT (run_id, episode) DO UPDATE SET
               robot=excluded.robot, scenario=excluded.scenario, seed=excluded.seed, reward=excluded.reward,
               length=excluded.length, outcome=excluded.outcome, epsilon=excluded.epsilon,
               loss=excluded.loss, time_s=excluded.time_s, stamp=excluded.stamp, greedy=excluded.greedy,
               trajectory=excluded.trajectory, rewards=excluded.rewards, extra=excluded.extra""",
        (run_id, ep["episode"], ep["robot"], ep["scenario"], ep["seed"], ep.get("reward"), ep["length"],
         ep["outcome"], ep.get("epsilon"), ep.get("loss"), ep["time_s"], ep["stamp"], int(ep.get("greedy", False)),
         dumps(ep.get("trajectory", [])), dumps(ep.get("rewards", [])), dumps(ep.get("extra", {}))))


def store_episode(conn: sqlite3.Connection, rec: EpisodeRecord) -> None:
    """A trainer episode; a run not announced yet is created as running (status may come later)."""
    _ensure_run(conn, rec.run_id, "trainer", rec.stamp)
    _insert_episode(conn, rec.run_id, rec.model_dump())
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
    reached = sum(r.outcome == "reached" for r in ev.runs)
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


def sim_outcome_episode(robot: str, e: Episode) -> dict | None:
    """The sim's outcome event (its ``record``: the evaluation JSON's per-run fields) as an episode row,
    or None when it carries no usable record. Raises ValueError on a malformed record."""
    rec = e.extra.get("record")
    if e.event != "outcome" or not isinstance(rec, dict):
        return None
    run = EvalRun.model_validate(rec)
    if run.outcome not in OUTCOMES:
        raise ValueError(f"unknown outcome {run.outcome!r}")
    extra = {k: v for k, v in run.model_dump().items() if k not in ("trajectory", "seed", "outcome")}
    return {"episode": max(e.run, 0), "robot": robot, "scenario": e.scenario, "seed": e.seed, "reward": None,
            "length": len(run.trajectory), "outcome": run.outcome, "time_s": e.time_s or 0.0, "stamp": e.stamp,
            "trajectory": [list(p) for p in run.trajectory], "rewards": [], "extra": extra}


def store_sim_episode(conn: sqlite3.Connection, robot: str, ep: dict) -> None:
    run_id = live_run_id(robot)
    _ensure_run(conn, run_id, "sim", ep["stamp"], "sim")
    # the sim restarts its run counter at 0 with each process: keep earlier runs, number on
    last = conn.execute("SELECT MAX(episode) FROM episodes WHERE run_id=?", (run_id,)).fetchone()[0]
    ep = {**ep, "episode": 0 if last is None else last + 1}
    dumps(ep["extra"])  # refuse non-JSON extras before anything is written
    _insert_episode(conn, run_id, ep)
    conn.execute("UPDATE runs SET stamp=MAX(stamp, ?), episodes=episodes + 1, state='running' WHERE run_id=?",
                 (ep["stamp"], run_id))


def touch_robot(conn: sqlite3.Connection, name: str, seen: float, scenario: str | None, pose) -> None:
    conn.execute("""INSERT INTO robots (name, first_seen, last_seen, scenario, pose) VALUES (?,?,?,?,?)
                    ON CONFLICT (name) DO UPDATE SET last_seen=excluded.last_seen,
                    scenario=COALESCE(excluded.scenario, scenario), pose=COALESCE(excluded.pose, pose)""",
                 (name, seen, seen, scenario, dumps(pose) if pose is not None else None))
