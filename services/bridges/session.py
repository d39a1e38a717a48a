"""The bridges' Zenoh session: opened from explicit endpoints, waiting for a router that is not up yet."""

from __future__ import annotations

import threading
import time
from typing import Callable

from rlnav import messages as msg
from rlnav.bus import Bus


def open_bus(make: Callable[[], Bus], stop: threading.Event, what: str, log=print) -> Bus | None:
    """``make()`` (a :class:`rlnav.bus.Bus`), retried with backoff until it opens or ``stop`` is set
    (then None). Once open, a client session reconnects by itself when its router restarts."""
    delay = 0.5
    while not stop.is_set():
        try:
            return make()
        except Exception as e:  # zenoh.ZError: nothing to connect to yet
            log(f"[rlnav] {what}: Zenoh not reachable ({e}); retrying in {delay:.1f}s")
            stop.wait(delay)
            delay = min(delay * 2, 5.0)
    return None


class ToRlnav:
    """The ROS -> rlnav half both bridges share: mapped messages onto the robot's rlnav keys.
    The bridge provides ``bus``, ``keys``, ``core`` (a core.BridgeCore) and ``publish_status``."""

    def on_scan(self, m) -> None:
        self.bus.put(self.keys.scan, msg.encode_scan(self.core.mapper.scan(m)))

    def on_odom(self, m) -> None:
        self.bus.put(self.keys.odom, msg.encode_odom(self.core.mapper.odom(m)))

    def on_plan(self, m) -> None:
        self.publish_status(self.core.set_plan(m, time.monotonic()))
        self.publish_plan_goal()

    def on_goal(self, m) -> None:
        self.publish_status(self.core.set_goal(m, time.monotonic()))
        self.publish_plan_goal()

    def publish_plan_goal(self) -> None:
        path, goal = self.core.plan_goal_in_odom()
        self.core.last_plan_goal_pub = time.monotonic()
        if path is not None:
            self.bus.put(self.keys.plan, msg.encode_path(path))
        if goal is not None:
            self.bus.put(self.keys.goal, msg.encode_goal(goal))
