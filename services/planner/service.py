"""``rlnav planner``: the local planner server on the bus (Nav2's controller server, over Zenoh).

Subscribes to ``scan``, ``odom``, ``plan``, ``goal``, ``episode`` and ``estop`` of ``rlnav/<robot>/``
and to the trainer's weights; publishes ``cmd_vel`` and ``planner/state``. It does not know whether a
simulator or a hardware bridge is on the other side. The logic is :class:`PlannerCore`; this file
only moves messages.

- Real time: a command at the control rate, always (zeros with nothing to do, stale data, arrived).
  The age of scan and odom is measured on this machine's clock from their arrival. A watchdog thread
  sends the zero the moment the data goes stale, whatever the control loop is doing (a plugin may think
  for tens of milliseconds): ``--stop-lead`` (50 ms) before the older of scan and odom turns 0.5 s old,
  so that the stop is on the bus by then (this shared 2-core machine delays a thread by up to tens of
  milliseconds now and then). It is not smoothed (an emergency stop, as the e-stop's), and
  a moving command computed from data that went stale meanwhile is sent as a zero.
- ``--lockstep``: one command per new scan once a plan is known (a repeated scan, which the sim sends
  while it waits for a command, is answered again), ages on the sim's clock (the stamps).
- A goal that lies on the current plan just says where the plan's next goal is; any other goal is a
  bare goal, planned for from the robot's pose by ``rlnav.global_planner`` (straight: the
  planner holds no map); one more than 1 km away is dropped and counted.
- ``--replan``: global replanning around what the scan sees, every ``--replan-period`` seconds (off
  by default, as in the paper: the box is not in the map).
- ``rlnav/<robot>/estop``: msgpack ``{"stop": bool}``.
"""

from __future__ import annotations

import math
import sys
import threading
import time

import numpy as np

from rlnav import messages as msg
from rlnav.bus import Bus, add_bus_args
from rlnav.geometry import closest_point_on_path
from rlnav.profile import PROFILES, get_profile
from rlnav.protocol import RobotKeys, TrainerKeys
from rlnav.runtime import stop_on_signals
from rlnav.control.core import PLUGINS, PlannerCore, scan_points_world
from rlnav import global_planner

STATE_PERIOD_S = 0.5          # planner/state at 2 Hz
LOCKSTEP_REPEAT_S = 0.4       # answer a repeated scan (same stamp) after this much wall time
MAX_GOAL_DISTANCE_M = 1000.0  # a bare goal farther than this is refused (a local planner's plan, not a road trip)
STOP_LEAD_S = 0.05            # real time: the stale stop is sent this long before the data turns stale_after old


def replan_around(plan_kind: str, pose, goal, points: np.ndarray, radius: float, margin: float = 0.15):
    """A global plan from ``pose`` to ``goal`` on a grid where the scanned points are obstacles."""
    lo = np.minimum(pose[:2], goal) - 4.0
    hi = np.maximum(pose[:2], goal) + 4.0
    grid = global_planner.GridMap(((lo[0], lo[1]), (hi[0], hi[1])), [], radius, resolution=0.1)
    if len(points):
        X, Y = np.meshgrid(lo[0] + (np.arange(grid.nx) + 0.5) * grid.res,
                           lo[1] + (np.arange(grid.ny) + 0.5) * grid.res, indexing="ij")
        for px, py in points[:: max(1, len(points) // 200)]:
            grid.occ |= (X - px) ** 2 + (Y - py) ** 2 <= (radius + margin) ** 2
    pts = global_planner.astar(grid, pose[:2], goal)
    from rlnav.geometry import resample_polyline
    return resample_polyline(pts, global_planner.SPACING)


def _goals_of(v) -> list | None:
    """The goals of an episode start event, if well formed."""
    if not isinstance(v, list) or not v or len(v) > 1000:
        return None
    out = []
    for g in v:
        if not (isinstance(g, list) and len(g) == 2 and all(isinstance(c, (int, float)) and not isinstance(c, bool)
                                                          and math.isfinite(c) for c in g)):
            return None
        out.append((float(g[0]), float(g[1])))
    return out


class PlannerNode:
    def __init__(self, bus: Bus, core: PlannerCore, robot: str, lockstep: bool, rate: float,
                 replan: bool = False, replan_period: float = 1.0, stop_lead: float = STOP_LEAD_S):
        self.bus, self.core, self.keys = bus, core, RobotKeys(robot)
        self.lockstep, self.period = lockstep, 1.0 / rate
        # real time: the stale watchdog's state, shared with its thread under ``cv``
        self.stop_lead = stop_lead
        self.cv = threading.Condition()
        self.stale_at = -math.inf        # monotonic time at which the scan or odom we hold goes stale
        self.moving = False              # the last command sent was not a zero
        self.halted = False              # the watchdog sent a stop the core has not seen yet
        self.stale_stops = 0             # stops sent by the watchdog
        self.stale_stop_late = 0.0       # how late the last one went out (s after its deadline)
        self.replan, self.replan_period = replan, replan_period
        self.scan = self.odom = None
        self.scan_rx = self.odom_rx = -math.inf      # monotonic arrival times
        self.answered: tuple[float, float] | None = None   # (scan stamp, wall time answered)
        self.goal = None
        self.sim_plan = None
        self.last_replan = -math.inf
        self.weights_loaded = self.weights_refused = 0
        self.last_state = -math.inf
        self.cmds = 0
        k = self.keys
        # scan and odom carry their arrival times: their age counts from there, not from when we poll
        self.boxes = {name: bus.inbox(key, maxsize=n, stamped=name in ("scan", "odom")) for name, key, n in (
            ("plan", k.plan, 4), ("goal", k.goal, 4), ("odom", k.odom, 8), ("scan", k.scan, 8),
            ("episode", k.episode, 16), ("estop", k.estop, 8), ("weights", TrainerKeys.weights, 2))}

    # ------------------------------------------------------------ inputs

    def _decode(self, name, key, payload, fn):
        try:
            return fn(payload)
        except ValueError as e:
            self.bus.count_drop(key, e)
            return None

    def poll(self, first_scan=None) -> bool:
        """Take in everything queued (plans before goals before odom before scans); True on a new scan."""
        b = self.boxes
        for key, payload in b["estop"].drain():
            m = self._decode("estop", key, payload, msg.unpack)
            if m is not None:
                if not isinstance(m.get("stop"), bool):
                    self.bus.count_drop(key, ValueError("estop needs a boolean 'stop'"))
                else:
                    self.core.set_estop(m["stop"])
        for key, payload in b["weights"].drain():
            try:
                self.core.load_model(payload)
                self.weights_loaded += 1
                print(f"[rlnav] planner: new weights loaded ({len(payload)} bytes)", flush=True)
            except ValueError as e:
                self.weights_refused += 1
                self.bus.count_drop(key, e)
        for key, payload in b["episode"].drain():
            e = self._decode("episode", key, payload, msg.decode_episode)
            if e is not None and e.event == "start":
                # A new run: its goals restart the goal checker at once (the new run's plan may have
                # come in before this event and been taken for the old one's republication), and the
                # next plan is the new run's even if it is the same as the last.
                goals = _goals_of(e.extra.get("goals"))
                if self.sim_plan is not None:
                    self._guarded(key, lambda g: self.core.set_plan(self.sim_plan, g), goals)
                self.sim_plan, self.goal = None, None
        for key, payload in b["plan"].drain():
            p = self._decode("plan", key, payload, msg.decode_path)
            if p is not None:
                self._guarded(key, self._take_plan, p.points)
        for key, payload in b["goal"].drain():
            g = self._decode("goal", key, payload, msg.decode_goal)
            if g is not None:
                self._guarded(key, self._take_goal, (g.x, g.y))
        for key, payload, rx in b["odom"].drain():
            o = self._decode("odom", key, payload, msg.decode_odom)
            if o is not None:
                self.odom, self.odom_rx = o, rx
        new_scan = False
        for key, payload, rx in ([first_scan] if first_scan else []) + b["scan"].drain():
            s = self._decode("scan", key, payload, msg.decode_scan)
            if s is not None:
                self.scan, self.scan_rx, new_scan = s, rx, True
        if not self.lockstep:
            with self.cv:
                self.stale_at = min(self.scan_rx, self.odom_rx) + self.core.p.stale_after - self.stop_lead
                self.cv.notify()
        return new_scan

    def _guarded(self, key, fn, arg) -> None:
        """A plan or goal that cannot be used is dropped and counted; it never stops the server."""
        try:
            fn(arg)
        except (ValueError, ArithmeticError, MemoryError, global_planner.NoPathError) as e:
            self.goal = None
            self.bus.count_drop(key, e)

    def _take_plan(self, points) -> None:
        if self.sim_plan is not None and len(points) == len(self.sim_plan) and np.allclose(points, self.sim_plan):
            return                              # the 1 Hz republication of the same plan
        self.sim_plan = np.asarray(points, dtype=float)
        self.goal = None
        self.core.set_plan(self.sim_plan, [tuple(self.sim_plan[-1])])

    def _take_goal(self, goal) -> None:
        if self.goal is not None and np.allclose(goal, self.goal):
            return
        self.goal = tuple(goal)
        plan = self.sim_plan
        if plan is not None and closest_point_on_path(plan, goal)[0] <= self.core.p.goal_tolerance:
            goals = [self.goal] + ([tuple(plan[-1])] if np.hypot(*(plan[-1] - goal)) > 1e-6 else [])
            self.core.set_plan(plan, goals)      # the sim's next goal along its plan
            return
        if self.odom is None:
            self.goal = None                     # plan once we know where we are
            return
        start = (self.odom.x, self.odom.y)
        if math.hypot(goal[0] - start[0], goal[1] - start[1]) > MAX_GOAL_DISTANCE_M:
            self.bus.count_drop(self.keys.goal, ValueError(
                f"goal ({goal[0]:.3g}, {goal[1]:.3g}) is more than {MAX_GOAL_DISTANCE_M:g} m away; ignored"))
            self.goal = None
            return
        # The planner holds no map (walls are the sim's): on free space navfn's path is the straight one.
        plan = global_planner.plan("straight", None, [], [start, goal], inflation=self.core.profile.radius)
        self.sim_plan = plan
        self.core.set_plan(plan, [self.goal])

    # ------------------------------------------------------------ output

    def decide(self) -> tuple[float, float, str]:
        o, s = self.odom, self.scan
        if o is None or s is None:
            return self.core.compute(0.0, None, (0.0, 0.0), None)
        pose, vel = (o.x, o.y, o.yaw), (o.v, o.w)
        if self.lockstep:
            now = max(o.stamp, s.stamp)
            self._maybe_replan(now, pose)
            return self.core.compute(now, pose, vel, s, scan_stamp=s.stamp, odom_stamp=o.stamp)
        if self.halted:                  # the watchdog stopped the robot: start again from rest
            with self.cv:
                self.halted = False
            self.core.smoother.last = (0.0, 0.0)
        now = time.monotonic()
        self._maybe_replan(now, pose)
        # aged by stop_lead, so the core's stale rule agrees with the watchdog's
        return self.core.compute(now, pose, vel, s, scan_stamp=self.scan_rx - self.stop_lead,
                                 odom_stamp=self.odom_rx - self.stop_lead)

    def _maybe_replan(self, now, pose) -> None:
        if not self.replan or self.core.plan is None or now - self.last_replan < self.replan_period:
            return
        self.last_replan = now
        goal = np.asarray(self.core.goals[-1])
        try:
            plan = replan_around("navfn", pose, goal, scan_points_world(self.scan, pose), self.core.profile.radius)
        except global_planner.NoPathError:
            return
        goals = self.core.goals[self.core.goal_checker.index:]
        self.core.plan = plan
        self.core.plugin.set_plan(plan, goals)

    def publish(self, v: float, w: float) -> None:
        if self.lockstep:
            self.bus.put(self.keys.cmd_vel, msg.encode_twist(msg.Twist(v, w)))
            self.cmds += 1
            return
        with self.cv:
            if (v or w) and time.monotonic() >= self.stale_at:
                v, w, _ = self.core._stop("stale")   # the data went stale while the plugin thought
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
            "lockstep": self.lockstep, "replan": self.replan, "stamp": time.time()}))

    # ------------------------------------------------------------ loops

    def run(self, stop) -> None:
        if self.lockstep:
            self.run_lockstep(stop)
        else:
            self.run_realtime(stop)

    def run_lockstep(self, stop) -> None:
        while not stop.is_set():
            item = self.boxes["scan"].get(timeout=0.02)
            # without a plan there is nothing to answer: zeros would only spend the run's simulated
            # time while the plan is on its way (the sim repeats its scan until we answer)
            if self.poll(item) and self.scan is not None and self.odom is not None and self.core.plan is not None:
                st = self.scan.stamp
                end = time.monotonic() + 0.5
                while self.odom.stamp < st and time.monotonic() < end:   # its odom is on the way
                    item = self.boxes["odom"].get(timeout=0.005)
                    if item is not None:
                        o = self._decode("odom", item[0], item[1], msg.decode_odom)
                        if o is not None:
                            self.odom, self.odom_rx = o, item[2]
                if self.answered is None or st != self.answered[0] or \
                        time.monotonic() - self.answered[1] >= LOCKSTEP_REPEAT_S:
                    v, w, _ = self.decide()
                    self.publish(v, w)
                    self.answered = (st, time.monotonic())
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
    p.add_argument("--profile", default="burger_sim", choices=sorted(PROFILES), help="robot profile")
    p.add_argument("--lockstep", action="store_true", help="answer each new scan once (sim's clock)")
    p.add_argument("--rate", type=float, default=10.0, help="control rate in Hz (real time)")
    p.add_argument("--replan", action="store_true", help="global replanning around scanned obstacles (off by default)")
    p.add_argument("--replan-period", type=float, default=1.0, help="seconds between replans with --replan")
    p.add_argument("--no-smoother", action="store_true", help="turn the velocity smoother off")
    p.add_argument("--stop-lead", type=float, default=STOP_LEAD_S,
                   help="real time: seconds before scan or odom turn 0.5 s old at which the stop is sent "
                        "(its own wake-up and delivery), so the zero is on the bus by then")


def run(args) -> int:
    if args.rate <= 0 or not math.isfinite(args.rate):
        print("rlnav planner: --rate must be positive", file=sys.stderr)
        return 2
    if not (0.0 <= args.stop_lead < 0.5):
        print("rlnav planner: --stop-lead must be in [0, 0.5) seconds", file=sys.stderr)
        return 2
    try:
        core = PlannerCore(args.planner, get_profile(args.profile), model=args.model,
                           core_params={"control_period": 1.0 / args.rate, "smoother": not args.no_smoother})
    except (ValueError, OSError) as e:
        print(f"rlnav planner: {e}", file=sys.stderr)
        return 2
    stop = stop_on_signals()
    with Bus.from_args(args) as bus:
        node = PlannerNode(bus, core, args.robot, args.lockstep, args.rate, args.replan, args.replan_period,
                           args.stop_lead)
        print(f"[rlnav] planner {args.planner} robot={args.robot} "
              f"{'lockstep' if args.lockstep else f'{args.rate:g} Hz'} replan={'on' if args.replan else 'off'}",
              flush=True)
        node.run(stop)
        node.publish(0.0, 0.0)        # leave the robot stopped
    return 0
