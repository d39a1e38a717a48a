"""``rlnav planner``: the local planner server on the bus (Nav2's controller server, over Zenoh).

Subscribes to ``scan``, ``odom``, ``plan``, ``goal``, ``episode`` and ``estop`` of ``rlnav/<robot>/``
and to the trainer's weights; publishes ``cmd_vel`` and ``planner/state``. It does not know whether a
simulator or a hardware bridge is on the other side. The logic is :class:`PlannerCore` and, for plans
and goals, :class:`GoalHandler`; this file only moves messages.

- Real time: a command at the control rate, always (zeros with nothing to do, stale data, arrived).
  The age of scan and odom is measured on this machine's clock from their arrival. A watchdog thread
  sends the zero the moment the data goes stale, whatever the control loop is doing (a plugin may think
  for tens of milliseconds): ``--stop-lead`` (50 ms) before the older of scan and odom turns 0.5 s old,
  so that the stop is on the bus by then (a busy machine delays a thread by up to tens of
  milliseconds now and then). It is not smoothed (an emergency stop, as the e-stop's), and
  a moving command computed from data that went stale meanwhile is sent as a zero.
- ``--lockstep``: each new state, an odom and a scan of the same stamp, is answered exactly once, by a
  command that carries that stamp, once the plan of the state's run is known; ages are on the sim's
  clock (the stamps). No timer decides an answer: what the sim has not received yet it gets again only
  as the same command, when a ``get`` finds the sim still at the state answered.
- Plans and goals: see :mod:`rlnav.control.goals` (a bare goal is planned for straight; one more
  than 1 km away is dropped and counted).
- Replanning (on; ``--no-replan`` turns it off, as the paper's scenario files do): the global path
  is planned again on a rolling costmap of the scan when it runs into what the scan sees, at most every
  ``--replan-period`` seconds of the clock the states are on. Goals that cannot be reached stop the
  robot with the status ``no_plan``, said once on ``goal_status`` and in one line on stdout.
- ``rlnav/<robot>/estop``: msgpack ``{"stop": bool}``.
- ``rlnav/<robot>/goal/cancel`` (a bridge's action cancel): the plan and goals are dropped and the
  robot stops (``idle``) until the next plan or goal.
- ``rlnav/<robot>/planner/local`` (5 Hz): what it sees and chose, for RViz through the bridges: the
  pose, the command, the local plan (:meth:`PlannerCore.local_plan`) and the obstacles (the costmap's
  marks when replanning, else the scan's returns).
"""

from __future__ import annotations

import argparse
import math
import sys
import threading
import time

import numpy as np

from rlnav import messages as msg
from rlnav.bus import Bus, add_bus_args
from rlnav.profile import add_profile_argument, get_profile, profile_name
from rlnav.protocol import RobotKeys, TrainerKeys
from rlnav.runtime import stop_on_signals
from rlnav.control.core import PlannerCore
from rlnav.control.plugin import PLUGINS, scan_points_world
from rlnav.control.goals import GoalHandler, RunStart
from rlnav import global_planner
from rlnav.log import log

STATE_PERIOD_S = 0.5          # planner/state at 2 Hz
LOCKSTEP_ASK_S = 0.5          # lockstep: with nothing to answer this long, ask the sim for its latest state
LOCAL_PERIOD_S = 0.2          # planner/local at 5 Hz
MAX_LOCAL_OBSTACLES = 2000    # points of planner/local's obstacles, at most
STOP_LEAD_S = 0.05            # real time: the stale stop is sent this long before the data turns stale_after old


class PlannerNode:
    def __init__(self, bus: Bus, core: PlannerCore, robot: str, lockstep: bool, rate: float,
                 replan: bool = False, replan_period: float = 1.0, stop_lead: float = STOP_LEAD_S):
        self.bus, self.core, self.keys = bus, core, RobotKeys(robot)
        self.goals = GoalHandler(core, replan, replan_period, background=not lockstep)
        self.lockstep, self.period = lockstep, 1.0 / rate
        # real time: the stale watchdog's state, shared with its thread under ``cv``
        self.stop_lead = stop_lead
        self.cv = threading.Condition()
        self.stale_at = -math.inf        # monotonic time at which the scan or odom we hold goes stale
        self.moving = False              # the last command sent was not a zero
        self.halted = False              # the watchdog sent a stop the core has not seen yet
        self.stale_stops = 0             # stops sent by the watchdog
        self.stale_stop_late = 0.0       # how late the last one went out (s after its deadline)
        self.scan = self.odom = None
        self.scan_rx = self.odom_rx = -math.inf      # monotonic arrival times
        self.answered: tuple[float, bytes] | None = None   # lockstep: (state stamp, the command sent)
        self.weights_loaded = self.weights_refused = 0
        self.last_state = self.last_local = -math.inf
        self.cmds = 0
        k = self.keys
        # scan and odom carry their arrival times: their age counts from there, not from when we poll
        self.boxes = {name: bus.inbox(key, maxsize=n, stamped=name in ("scan", "odom")) for name, key, n in (
            ("plan", k.plan, 4), ("goal", k.goal, 4), ("odom", k.odom, 8), ("scan", k.scan, 8),
            ("episode", k.episode, 16), ("estop", k.estop, 8), ("cancel", k.cancel, 4),
            ("weights", TrainerKeys.weights, 2))}

    # ------------------------------------------------------------ inputs

    def _decode(self, key, payload, fn):
        try:
            return fn(payload)
        except ValueError as e:
            self.bus.count_drop(key, e)
            return None

    def poll(self, odom=None, scan=None) -> None:
        """Take in everything queued (``odom``, ``scan``: an item already taken from their inbox): runs,
        then plans, goals, odom and scans."""
        b = self.boxes
        for key, payload in b["estop"].drain():
            m = self._decode(key, payload, msg.unpack)
            if m is not None:
                if not isinstance(m.get("stop"), bool):
                    self.bus.count_drop(key, ValueError("estop needs a boolean 'stop'"))
                else:
                    self.core.set_estop(m["stop"])
        for key, payload in b["weights"].drain():
            try:
                self.core.load_model(payload)
                self.weights_loaded += 1
                log.info(f"planner: new weights loaded ({len(payload)} bytes)")
            except ValueError as e:
                self.weights_refused += 1
                self.bus.count_drop(key, e)
        for key, payload in b["episode"].drain():
            self.take_episode(key, payload)
        if b["cancel"].drain():
            self.cancel()
        for key, payload in b["plan"].drain():
            p = self._decode(key, payload, msg.decode_path)
            if p is not None:
                self._guarded(key, lambda: self.goals.take_plan(p.points, p.stamp))
        for key, payload in b["goal"].drain():
            g = self._decode(key, payload, msg.decode_goal)
            if g is not None:
                position = None if self.odom is None else (self.odom.x, self.odom.y)
                self._guarded(key, lambda: self.goals.take_goal((g.x, g.y), g.stamp, position))
        for item in ([odom] if odom else []) + b["odom"].drain():
            self.take_odom(*item)
        for item in ([scan] if scan else []) + b["scan"].drain():
            self.take_scan(*item)
        if not self.lockstep:
            with self.cv:
                self.stale_at = min(self.scan_rx, self.odom_rx) + self.core.p.stale_after - self.stop_lead
                self.cv.notify()

    def cancel(self) -> None:
        """Drop the plan and goals; the same plan or goal sent again is then taken afresh."""
        g = self.goals
        self.core.clear_plan()
        g.followed = g.goal = None
        g.replanner.reset()
        log.info("planner: goal cancelled")

    def take_episode(self, key, payload) -> None:
        e = self._decode(key, payload, msg.decode_episode)
        if e is not None and e.event == "start":
            self._guarded(key, lambda: self.goals.start_run(RunStart.of(e), self.lockstep))

    def take_odom(self, key, payload, rx) -> None:
        o = self._decode(key, payload, msg.decode_odom)
        if o is not None:
            self.odom, self.odom_rx = o, rx

    def take_scan(self, key, payload, rx) -> None:
        s = self._decode(key, payload, msg.decode_scan)
        if s is not None:
            self.scan, self.scan_rx = s, rx

    def _guarded(self, key, fn) -> None:
        """A run, plan or goal that cannot be used is dropped and counted; it never stops the server."""
        try:
            fn()
        except (ValueError, ArithmeticError, MemoryError, global_planner.NoPathError) as e:
            self.bus.count_drop(key, e)

    # ------------------------------------------------------------ output

    def decide(self) -> tuple[float, float, str]:
        o, s = self.odom, self.scan
        if o is None or s is None:
            return self.core.compute(0.0, None, (0.0, 0.0), None)
        pose, vel = (o.x, o.y, o.yaw), (o.v, o.w)
        if self.lockstep:
            now = max(o.stamp, s.stamp)
            if self.replan_or_stop(now, pose, s):
                return self.core.halt("no_plan")
            return self.core.compute(now, pose, vel, s, scan_stamp=s.stamp, odom_stamp=o.stamp)
        if self.halted:                  # the watchdog stopped the robot: start again from rest
            with self.cv:
                self.halted = False
            self.core.halt("stale")
        now = time.monotonic()
        if self.replan_or_stop(now, pose, s):
            return self.core.halt("no_plan")
        # aged by stop_lead, so the core's stale rule agrees with the watchdog's
        return self.core.compute(now, pose, vel, s, scan_stamp=self.scan_rx - self.stop_lead,
                                 odom_stamp=self.odom_rx - self.stop_lead)

    def replan_or_stop(self, now: float, pose, scan) -> bool:
        """Replan if it is time; True while the goals cannot be reached (said once, when found)."""
        g = self.goals
        known = g.no_plan
        g.maybe_replan(now, pose, scan)
        if g.no_plan is not None and known is None:
            log.warning(f"planner: no_plan: {g.no_plan}")
            self.bus.put(self.keys.goal_status, msg.pack({"status": "no_plan", "reason": g.no_plan}), reliable=True)
        return g.no_plan is not None

    def awaited(self) -> str:
        """Lockstep: the inbox to wait on: odom while the scan held lacks its odom (the two may arrive
        in either order), else scan."""
        o, s = self.odom, self.scan
        held = s is not None and (self.answered is None or self.answered[0] != s.stamp)
        return "odom" if held and (o is None or o.stamp != s.stamp) else "scan"

    def answer(self) -> bool:
        """Lockstep: answer the state held if it is new and whole, and its run's plan is known."""
        o, s = self.odom, self.scan
        if o is None or s is None or o.stamp != s.stamp:
            return False                                     # its odom or its scan is on the way
        if self.answered is not None and self.answered[0] == s.stamp:
            return False
        if o.run is not None:
            if not self.goals.enter_run(o.run):
                return False                                 # its run's start is on the way
        elif self.core.plan is None:
            return False        # a robot that does not say its run: answered once a plan is in
        v, w, _ = self.decide()
        payload = msg.encode_twist(msg.Twist(v, w, stamp=s.stamp))
        self.bus.put(self.keys.cmd_vel, payload)
        self.cmds += 1
        self.answered = (s.stamp, payload)
        return True

    def ask_latest(self) -> None:
        """Lockstep: ``get`` the sim's run, odom and scan (a late join, or a lost sample). If the sim is
        still at the state answered, our command was lost: the same one goes again (a sim takes a
        command only for its latest state, so a second copy changes nothing)."""
        k = self.keys
        for key, payload in self.bus.get_latest(k.episode):
            self.take_episode(key, payload)
        for key, payload in self.bus.get_latest(k.odom):
            self.take_odom(key, payload, time.monotonic())
        scans = self.bus.get_latest(k.scan)
        for key, payload in scans:
            self.take_scan(key, payload, time.monotonic())
        if scans and self.answered is not None and self.scan.stamp == self.answered[0]:
            self.bus.put(k.cmd_vel, self.answered[1])

    def publish(self, v: float, w: float) -> None:
        """Real time: a command now (a zero when the data went stale while the plugin thought)."""
        with self.cv:
            if (v or w) and time.monotonic() >= self.stale_at:
                v, w, _ = self.core.halt("stale")
            self.bus.put(self.keys.cmd_vel, msg.encode_twist(msg.Twist(v, w)))
            self.cmds += 1
            self.moving = bool(v or w)
            self.cv.notify()

    def stale_watchdog(self, stop) -> None:
        """Real time: a zero on cmd_vel at the moment the data goes stale, if the robot was moving."""
        zero = msg.encode_twist(msg.Twist(0.0, 0.0))
        with self.cv:
            while not stop.is_set():
                delay = self.stale_at - time.monotonic()
                if not self.moving or delay > 0:
                    self.cv.wait(min(delay, 0.5) if self.moving else 0.5)
                    continue
                self.bus.put(self.keys.cmd_vel, zero)
                self.stale_stop_late = time.monotonic() - self.stale_at
                self.cmds += 1
                self.stale_stops += 1
                self.moving, self.halted = False, True

    def publish_state(self, force: bool = False) -> None:
        now = time.monotonic()
        if not force and now - self.last_state < STATE_PERIOD_S:
            return
        self.last_state = now
        c = self.core
        self.bus.put(self.keys.planner_state, msg.pack({
            "plugin": c.plugin_name, "status": c.status, "cmd": list(c.last_cmd), "estop": c.estop,
            "dropped": dict(self.bus.dropped), "plugin_errors": c.plugin_errors, "last_error": c.last_error,
            "recoveries": c.recovery.count, "weights_loaded": self.weights_loaded,
            "weights_refused": self.weights_refused, "commands": self.cmds, "stale_stops": self.stale_stops,
            "stale_stop_late_s": round(self.stale_stop_late, 4),
            "lockstep": self.lockstep, "replan": self.goals.replan, "stamp": time.time()}))

    def publish_local(self) -> None:
        """planner/local, at most every LOCAL_PERIOD_S: nothing before odom and scan are in."""
        now = time.monotonic()
        o, s = self.odom, self.scan
        if now - self.last_local < LOCAL_PERIOD_S or o is None or s is None:
            return
        self.last_local = now
        pose = (o.x, o.y, o.yaw)
        cm = self.goals.costmap
        if self.goals.replan and cm.corner is not None:
            obst = (np.argwhere(cm.marks) + 0.5) * cm.res + cm.origin
        else:
            obst = scan_points_world(s, pose)
        if len(obst) > MAX_LOCAL_OBSTACLES:
            obst = obst[np.linspace(0, len(obst) - 1, MAX_LOCAL_OBSTACLES).astype(int)]
        c = self.core
        self.bus.put(self.keys.planner_local, msg.pack({
            "stamp": o.stamp, "frame_id": o.frame_id, "pose": list(pose), "cmd": list(c.last_cmd),
            "status": c.status, "plan": np.round(c.local_plan(pose), 4).tolist(),
            "obstacles": np.round(obst, 3).tolist()}))

    # ------------------------------------------------------------ loops

    def run(self, stop) -> None:
        if self.lockstep:
            self.run_lockstep(stop)
        else:
            self.run_realtime(stop)

    def run_lockstep(self, stop) -> None:
        self.ask_latest()                                    # we may be the one joining late
        waited_from = time.monotonic()
        while not stop.is_set():
            kind = self.awaited()
            self.poll(**{kind: self.boxes[kind].get(timeout=0.02)})
            if self.answer():
                waited_from = time.monotonic()
                self.publish_local()
            elif time.monotonic() - waited_from >= LOCKSTEP_ASK_S:
                self.ask_latest()
                waited_from = time.monotonic()
            self.publish_state()

    def run_realtime(self, stop) -> None:
        watchdog = threading.Thread(target=self.stale_watchdog, args=(stop,), name="stale-watchdog", daemon=True)
        watchdog.start()
        next_tick = time.monotonic()
        try:
            while not stop.is_set():
                self.poll()
                v, w, _ = self.decide()
                self.publish(v, w)
                self.publish_state()
                self.publish_local()
                next_tick += self.period
                delay = next_tick - time.monotonic()
                if delay > 0:
                    stop.wait(delay)
                else:
                    next_tick = time.monotonic()
        finally:
            with self.cv:
                self.cv.notify()
            watchdog.join(timeout=1.0)


# ---------------------------------------------------------------- CLI


def add_arguments(p) -> None:
    add_bus_args(p)
    p.add_argument("--planner", required=True, help=f"local planner plugin: {', '.join(PLUGINS)}")
    p.add_argument("--model", default=None, help="model file for dqn/qlearning (default models/<agent>_default.rlnav)")
    add_profile_argument(p, "burger_sim", "robot profile")
    p.add_argument("--lockstep", action="store_true", help="answer each new scan once (sim's clock)")
    p.add_argument("--rate", type=float, default=10.0, help="control rate in Hz (real time)")
    p.add_argument("--replan", action=argparse.BooleanOptionalAction, default=True,
                   help="replan the global path on a rolling costmap of the scan when it is blocked (on by default)")
    p.add_argument("--replan-period", type=float, default=1.0, help="seconds at least between replans")
    p.add_argument("--no-smoother", action="store_true", help="turn the velocity smoother off")
    p.add_argument("--stop-lead", type=float, default=STOP_LEAD_S,
                   help="real time: seconds before scan or odom turn 0.5 s old at which the stop is sent "
                        "(its own wake-up and delivery), so the zero is on the bus by then")


def run(args) -> int:
    if args.rate <= 0 or not math.isfinite(args.rate):
        print("rlnav planner: --rate must be positive", file=sys.stderr)
        return 2
    if not (args.replan_period > 0 and math.isfinite(args.replan_period)):
        print("rlnav planner: --replan-period must be positive", file=sys.stderr)
        return 2
    if not (0.0 <= args.stop_lead < 0.5):
        print("rlnav planner: --stop-lead must be in [0, 0.5) seconds", file=sys.stderr)
        return 2
    try:
        core = PlannerCore(args.planner, get_profile(profile_name(args)), model=args.model,
                           core_params={"control_period": 1.0 / args.rate, "smoother": not args.no_smoother})
    except (ValueError, OSError) as e:
        print(f"rlnav planner: {e}", file=sys.stderr)
        return 2
    stop = stop_on_signals()
    with Bus.from_args(args) as bus:
        node = PlannerNode(bus, core, args.robot, args.lockstep, args.rate, args.replan, args.replan_period,
                           args.stop_lead)
        log.info(f"planner {args.planner} robot={args.robot} profile={core.profile.name} "
                 f"{'lockstep' if args.lockstep else f'{args.rate:g} Hz'} replan={'on' if args.replan else 'off'}")
        node.run(stop)
        if not args.lockstep:
            node.publish(0.0, 0.0)    # leave the robot stopped (in lockstep it moves only when answered)
    return 0
