"""The dashboard's subscriptions: what comes over the bus goes to SQLite (one writer) or the live state.

Records (trainer episodes and status, evaluation results, the sim's episode events) are queued
without loss up to a bound, validated (the records of :mod:`rlnav.protocol`) and handed to the
writer; the writer's own queue refuses rather than blocks, so no Zenoh or bus thread ever waits on the
disk. Live state topics are coalesced: one thread takes them every 20 ms and decodes only the newest
sample per key, so a flood of lockstep scans costs one decode per key per tick. Malformed messages
are dropped and counted in ``bus.dropped``.
"""

from __future__ import annotations

import threading
import time

from rlnav import messages as msg
from rlnav.bus import Bus
from rlnav.protocol import ANY_ROBOT, EVAL_RESULTS, EpisodeRecord, EvalResult, EvalRun, RunStatus, TrainerKeys, robot_of
from services.dashboard import crud
from services.dashboard.db import Writer
from services.dashboard.live import LiveHub, scalar_fields, validate_truth

TICK_S = 0.02
ROBOT_TOUCH_S = 2.0
NOT_ROBOTS = ("trainer", "eval")     # rlnav/<name>/... keys that are no robot's


def _state(data: bytes) -> dict:
    return scalar_fields(msg.unpack(data))


# every robot's live topics: key -> (decode, LiveHub method)
LIVE_TOPICS = {
    ANY_ROBOT.odom: (msg.decode_odom, LiveHub.on_odom),
    ANY_ROBOT.scan: (msg.decode_scan, LiveHub.on_scan),
    ANY_ROBOT.plan: (msg.decode_path, LiveHub.on_plan),
    ANY_ROBOT.goal: (msg.decode_goal, LiveHub.on_goal),
    ANY_ROBOT.truth: (lambda b: validate_truth(msg.unpack(b)), LiveHub.on_truth),
    ANY_ROBOT.planner_state: (_state, LiveHub.on_planner),
    ANY_ROBOT.sim_status: (_state, LiveHub.on_sim_status),
}


def decoder(record):
    """The decoder of a :mod:`rlnav.protocol` record: bounded msgpack, then the record's checks."""
    return lambda data: record.model_validate(msg.unpack(data))


def sim_episode(robot: str, e: msg.Episode) -> dict | None:
    """The sim's outcome event (its ``record``: the evaluation JSON's per-run fields) as an episode row,
    or None when it carries no usable record. Raises ValueError on a malformed record."""
    rec = e.extra.get("record")
    if e.event != "outcome" or not isinstance(rec, dict):
        return None
    run = EvalRun.model_validate(rec)
    extra = {k: v for k, v in run.model_dump().items() if k not in ("trajectory", "seed", "outcome")}
    return {"episode": max(e.run, 0), "robot": robot, "scenario": e.scenario, "seed": e.seed, "reward": None,
            "length": len(run.trajectory), "outcome": run.outcome, "time_s": e.time_s or 0.0, "stamp": e.stamp,
            "trajectory": [list(p) for p in run.trajectory], "rewards": [], "extra": extra}


class Ingest:
    def __init__(self, bus: Bus, writer: Writer, live: LiveHub):
        self.bus, self.writer, self.live = bus, writer, live
        self._touched: dict[str, tuple] = {}
        self._stop = threading.Event()
        self._boxes = {key: bus.inbox(key, maxsize=256, decode=decode) for key, (decode, _) in LIVE_TOPICS.items()}
        bus.on(TrainerKeys.episodes, decoder(EpisodeRecord), self._store(crud.store_episode), maxsize=4096,
               keep_latest=False)
        bus.on(TrainerKeys.status, decoder(RunStatus), self._store(crud.store_status), maxsize=256,
               keep_latest=False)
        bus.on(EVAL_RESULTS, decoder(EvalResult), self._store(crud.store_eval), maxsize=64, keep_latest=False)
        bus.on(ANY_ROBOT.episode, msg.decode_episode, self._sim_episode, maxsize=256, keep_latest=False)
        self._thread = threading.Thread(target=self._live_loop, name="dashboard-live", daemon=True)
        self._thread.start()

    # ------------------------------------------------------------ records -> writer

    def _store(self, store):
        """A handler that hands each record to the writer as ``store(conn, record)``."""
        return lambda key, rec: self.writer.submit(lambda c: store(c, rec))

    def _sim_episode(self, key, e: msg.Episode) -> None:
        robot = robot_of(key)
        if robot is None or robot in NOT_ROBOTS:
            return
        self.live.on_episode(robot, e)
        self._touch(robot)
        if self.live.summary(robot)["lockstep"]:
            return  # training workers: the trainer reports their episodes itself
        try:
            row = sim_episode(robot, e)
        except ValueError as err:
            self.bus.count_drop(key, err)
            return
        if row is not None:
            self.writer.submit(lambda c: crud.store_sim_episode(c, robot, row))

    # ------------------------------------------------------------ live state, coalesced

    def _live_loop(self) -> None:
        while not self._stop.wait(TICK_S):
            for topic, box in self._boxes.items():
                update = LIVE_TOPICS[topic][1]
                for key, m in box.latest():
                    robot = robot_of(key)
                    if robot is not None and robot not in NOT_ROBOTS:
                        update(self.live, robot, m)
                        self._touch(robot)

    def _touch(self, robot: str, force: bool = False) -> None:
        """Keep the robot's row (last seen, scenario, pose) current: every 2 s, and at once on a new scenario."""
        now = time.time()
        s = self.live.summary(robot) or {}
        scenario, pose = s.get("scenario"), s.get("pose")
        last_t, last_sc = self._touched.get(robot, (0.0, None))
        if not force and now - last_t < ROBOT_TOUCH_S and scenario == last_sc:
            return
        self._touched[robot] = (now, scenario)
        self.writer.submit(lambda c: crud.touch_robot(c, robot, now, scenario, pose))

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        for robot in self.live.names():   # the last state of each robot, for the next start
            self._touch(robot, force=True)
