"""The running dashboard: database, live state, bus, jobs, and the actions it publishes.

Built by ``service.py`` (the process) and by the tests; the HTTP layer only reads it from
``app.state.ctx``. The emergency stop is held: while a robot is stopped from here, ``{"stop": true}``
is published again every second (Zenoh does not latch, so a planner that starts later still obeys).
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field

from rlnav import messages as msg
from rlnav.bus import Bus
from rlnav.protocol import RobotKeys
from services.dashboard import crud
from services.dashboard.config import Settings
from services.dashboard.db import Reader, Writer
from services.dashboard.jobs import JobManager
from services.dashboard.live import LiveHub

ESTOP_REPEAT_S = 1.0


@dataclass
class Context:
    settings: Settings
    reader: Reader
    writer: Writer
    live: LiveHub
    bus: Bus
    jobs: JobManager
    started: float = field(default_factory=time.time)
    _held: set = field(default_factory=set)
    _lock: threading.Lock = field(default_factory=threading.Lock)

    def known_robot(self, name: str) -> bool:
        if name in self.live.names():
            return True
        return crud.robot_known(self.reader, name)

    def send_goal(self, robot: str, x: float, y: float, yaw: float, frame_id: str) -> tuple[str, dict]:
        key = RobotKeys(robot).goal
        g = msg.Goal(stamp=time.time(), x=x, y=y, yaw=yaw, frame_id=frame_id)
        self.bus.put(key, msg.encode_goal(g), urgent=True)
        return key, {"x": x, "y": y, "yaw": yaw, "frame_id": frame_id, "stamp": g.stamp}

    def estop(self, robot: str, stop: bool) -> tuple[str, dict]:
        key = RobotKeys(robot).estop
        with self._lock:
            (self._held.add if stop else self._held.discard)(robot)
        self.bus.put(key, msg.pack({"stop": bool(stop)}), urgent=True)
        self.live.set_estop(robot, stop)
        return key, {"stop": bool(stop)}

    def repeat_estops(self, stop: threading.Event) -> None:
        """The holder thread: republish each held stop every second until released."""
        while not stop.wait(ESTOP_REPEAT_S):
            with self._lock:
                held = list(self._held)
            for robot in held:
                self.bus.put(RobotKeys(robot).estop, msg.pack({"stop": True}), urgent=True)
