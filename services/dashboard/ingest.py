"""The dashboard's subscriptions: what comes over the bus goes to SQLite (one writer) or the live state.

Records (trainer episodes and status, evaluation results, the sim's episode events) are queued
without loss up to a bound and handed to the writer; the writer's own queue refuses rather than
blocks, so no Zenoh or bus thread ever waits on the disk. Live state topics are coalesced: one thread
drains them every 20 ms and decodes only the latest sample per key, so a flood of lockstep scans
costs one decode per key per tick. Malformed messages are dropped and counted in ``bus.dropped``.
"""

from __future__ import annotations

import threading
import time

from rlnav import messages as msg
from rlnav.bus import EVAL_RESULTS, PREFIX, Bus, TrainerKeys, robot_of
from services.dashboard import records
from services.dashboard.db import Writer
from services.dashboard.live import LiveHub, scalar_fields, validate_truth

TICK_S = 0.02
ROBOT_TOUCH_S = 2.0

# leaf of rlnav/<robot>/<leaf> -> (decode, LiveHub method)
LIVE_TOPICS = {
    "odom": (msg.decode_odom, LiveHub.on_odom),
    "scan": (msg.decode_scan, LiveHub.on_scan),
    "plan": (msg.decode_path, LiveHub.on_plan),
    "goal": (msg.decode_goal, LiveHub.on_goal),
    "truth": (lambda b: validate_truth(msg.unpack(b)), LiveHub.on_truth),
    "planner/state": (lambda b: scalar_fields(msg.unpack(b)), LiveHub.on_planner),
    "sim/status": (lambda b: scalar_fields(msg.unpack(b)), None),
}


class Ingest:
    def __init__(self, bus: Bus, writer: Writer, live: LiveHub):
        self.bus, self.writer, self.live = bus, writer, live
        self.lockstep: dict[str, bool] = {}
        self._touched: dict[str, tuple] = {}
        self._stop = threading.Event()
        self._boxes = {leaf: bus.inbox(f"{PREFIX}/*/{leaf}", maxsize=256) for leaf in LIVE_TOPICS}
        bus.on(TrainerKeys.episodes, records.decode_episode_record, self._episode_record, maxsize=4096,
               keep_latest=False)
        bus.on(TrainerKeys.status, records.decode_status, self._status, maxsize=256, keep_latest=False)
        bus.on(EVAL_RESULTS, records.decode_eval, self._eval, maxsize=64, keep_latest=False)
        bus.on(f"{PREFIX}/*/episode", msg.decode_episode, self._sim_episode, maxsize=256, keep_latest=False)
        self._thread = threading.Thread(target=self._live_loop, name="dashboard-live", daemon=True)
        self._thread.start()

    # ------------------------------------------------------------ records -> writer

    def _episode_record(self, key, rec: records.EpisodeRecord) -> None:
        self.writer.submit(lambda c: records.store_episode(c, rec))

    def _status(self, key, st: records.RunStatus) -> None:
        self.writer.submit(lambda c: records.store_status(c, st))

    def _eval(self, key, ev: records.EvalResult) -> None:
        self.writer.submit(lambda c: records.store_eval(c, ev))

    def _sim_episode(self, key, e: msg.Episode) -> None:
        robot = robot_of(key)
        if robot is None or robot == "trainer":
            return
        self.live.on_episode(robot, e)
        self._touch(robot)
        if self.lockstep.get(robot):
            return  # training workers: the trainer reports their episodes itself
        try:
            row = records.sim_outcome_episode(robot, e)
        except ValueError as err:
            self.bus.count_drop(key, err)
            return
        if row is not None:
            self.writer.submit(lambda c: records.store_sim_episode(c, robot, row))

    # ------------------------------------------------------------ live state, coalesced

    def _live_loop(self) -> None:
        while not self._stop.wait(TICK_S):
            for leaf, box in self._boxes.items():
                by_key: dict[str, list[bytes]] = {}
                for key, payload in box.drain():
                    by_key.setdefault(key, []).append(payload)
                for key, payloads in by_key.items():
                    robot = robot_of(key)
                    if robot is None or robot in ("trainer", "eval"):
                        continue
                    self._apply_latest(leaf, robot, key, payloads)

    def _apply_latest(self, leaf: str, robot: str, key: str, payloads: list[bytes]) -> None:
        """Apply the newest sample that decodes; the malformed newer ones are counted, older ones superseded."""
        decode, update = LIVE_TOPICS[leaf]
        for payload in reversed(payloads):
            try:
                m = decode(payload)
            except ValueError as err:
                self.bus.count_drop(key, err)
                continue
            if update is not None:
                update(self.live, robot, m)
            else:
                self.lockstep[robot] = bool(m.get("lockstep"))
                self.live.on_sim_status(robot, m)
            self._touch(robot)
            return

    def _touch(self, robot: str, force: bool = False) -> None:
        """Keep the robot's row (last seen, scenario, pose) current: every 2 s, and at once on a new scenario."""
        now = time.time()
        s = self.live.summary(robot) or {}
        scenario, pose = s.get("scenario"), s.get("pose")
        last_t, last_sc = self._touched.get(robot, (0.0, None))
        if not force and now - last_t < ROBOT_TOUCH_S and scenario == last_sc:
            return
        self._touched[robot] = (now, scenario)
        self.writer.submit(lambda c: records.touch_robot(c, robot, now, scenario, pose))

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        for robot in self.live.names():   # the last state of each robot, for the next start
            self._touch(robot, force=True)
