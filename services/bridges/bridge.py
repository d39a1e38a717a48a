"""The base both bridge nodes build on (:class:`Bridge`), free of ROS and Zenoh specifics."""

from __future__ import annotations

import time
from typing import Callable

from rlnav import messages as msg
from rlnav.log import log


class Bridge:
    """What both bridges share. The ROS -> rlnav half maps ROS messages onto the robot's rlnav keys;
    the rlnav -> ROS half turns the planner's commands and state into ROS and runs the watchdog.
    A bridge provides ``bus``, ``keys``, ``core`` (a core.BridgeCore), ``goal_planner`` (a
    navigate.GoalPlanner), ``lock``, ``name``,
    ``send(v, w)`` (a velocity command to the robot), ``publish_status(change)`` (a goal-status change
    to ROS, None for none) and ``extra_status()``."""

    name = "?"

    def extra_status(self) -> dict:
        return {}

    def warn(self, text: str) -> None:
        log.info(f"bridge {self.name}: {text}")

    # ------------------------------------------------------------ ROS -> rlnav

    def guard(self, topic: str, fn: Callable) -> Callable:
        """``fn(message)`` under the lock, the message counted as forwarded on ``topic``, or dropped
        and counted when it cannot be mapped: a bad message never reaches the planner nor ends the bridge."""
        def handle(m) -> None:
            with self.lock:
                try:
                    fn(m)
                    self.core.count(topic)
                except Exception as e:  # not MappingError alone: an absurd scan's IndexError ended the thread
                    n = self.core.drop(topic)
                    if n & (n - 1) == 0:  # 1st, 2nd, 4th... so a flood cannot flood the log
                        self.warn(f"dropped {topic} message #{n}: {type(e).__name__}: {e}")
        return handle

    def on_scan(self, m) -> None:
        s, source = self.core.mapper.scan_in_base(self.core.mapper.scan(m))
        if source != getattr(self, "laser_source", None):   # said once, and again when /tf_static changes it
            self.laser_source = source
            log.info(f"bridge {self.name}: scan frame {m.header.frame_id!r} into the base's with {source}")
        self.core.scan = s
        self.bus.put(self.keys.scan, msg.encode_scan(s))
        self.publish_status(self.core.contact(s, time.monotonic()))

    def on_odom(self, m) -> None:
        o = self.core.odom = self.core.mapper.odom(m)
        self.bus.put(self.keys.odom, msg.encode_odom(o))

    def on_plan(self, m) -> None:
        self.publish_status(self.core.set_plan(m, time.monotonic()))
        self.publish_plan_goal()

    def on_goal(self, m) -> None:
        self.publish_status(self.core.set_goal(m, time.monotonic()))
        self.publish_plan_goal()

    def navigate(self, m, own_plan: bool) -> str | None:
        """An action's goal (geometry_msgs/PoseStamped ``m``), under the lock: with ``own_plan`` the
        bridge plans the path itself (services/bridges/navigate.py). MappingError (bad input: reject)
        or NoPathError (no path: abort) leave the goal followed as it was."""
        now = time.monotonic()
        frame, x, y, _, stamp = self.core.mapper.goal(m)
        plan = self.goal_planner.plan(frame, x, y) if own_plan else None
        change = self.core.set_goal(m, now)
        if plan is not None:
            self.core.set_own_plan(*plan, stamp)
        self.publish_plan_goal()
        return change

    def cancel_goal(self) -> str | None:
        """Under the lock: the goal dropped here and in the planner, which stops the robot."""
        self.core.clear_goal()
        self.bus.put(self.keys.cancel, msg.pack({"stamp": time.time()}), urgent=True)
        return self.core.tracker.cancel()

    def publish_plan_goal(self) -> None:
        path, goal = self.core.plan_goal_in_odom()
        self.core.last_plan_goal_pub = time.monotonic()
        if path is not None:
            self.bus.put(self.keys.plan, msg.encode_path(path))
        if goal is not None:
            self.bus.put(self.keys.goal, msg.encode_goal(goal))

    # ------------------------------------------------------------ rlnav -> ROS

    def on_cmd(self, key, t: msg.Twist) -> None:
        with self.lock:
            v, w = self.core.command(t, time.monotonic())
        self.send(v, w)

    def on_planner_status(self, key, status) -> None:
        """``status``: a word, or ``(status, reason)`` (core.decode_status_reason)."""
        status, reason = status if isinstance(status, tuple) else (status, None)
        with self.lock:
            change = self.core.tracker.planner(status, time.monotonic(), reason)
        self.publish_status(change)

    def tick(self) -> None:
        """Every period: plan and goal republished when due, the command watchdog, goal-status timeouts."""
        now = time.monotonic()
        with self.lock:
            due = self.core.republish_due(now)
            stop_robot = self.core.watchdog(now)
            change = self.core.tracker.tick(now)
            if due:
                self.publish_plan_goal()
        self.publish_status(change)
        if stop_robot:
            self.send(0.0, 0.0)

    def status(self) -> dict:
        with self.lock:
            return {"bridge": self.name, "goal_status": self.core.tracker.state, "dropped": dict(self.core.dropped),
                    "forwarded": dict(self.core.forwarded), "bus_dropped": dict(self.bus.dropped),
                    "bus_overflow": self.bus.overflowed(), **self.extra_status()}
