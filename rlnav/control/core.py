"""The planner core, shaped like Nav2's controller server, free of I/O.

One :class:`PlannerCore` owns what every local planner shares, once: the goal checker (0.2 m, paper
Sect. 4), a progress checker with a recovery behaviour (back up, then rotate, like Nav2's behaviours),
a way given to what moves toward the robot, a velocity smoother (the robot profile's acceleration
limits), the emergency stop, and a safety layer
applied last to every plugin's output, like Nav2's collision monitor: zero velocity when the scan or
odometry is older than 0.5 s, and a stop / slow-down zone from the raw scan ahead of (or behind) the
robot that still allows turning in place.

Use it in process (the trainer's greedy evaluation does)::

    from rlnav.control.core import PlannerCore
    core = PlannerCore("dqn", profile, model="models/dqn_default.rlnav")   # or "dwa", "teb", "qlearning"
    core.set_plan(world.plan, world.goals)             # (N, 2) points, [(x, y), ...] goals in order
    v, w, status = core.compute(now, (x, y, yaw), (v, w), scan)   # scan: rlnav.messages.Scan
    # ``now`` is on the clock of ``scan.stamp`` (the sim's clock in lockstep); pass ``odom_stamp`` and
    # ``scan_stamp`` when the data's age is measured on another clock (the service uses receive times).

``status`` is one of ``idle`` (no plan), ``no_data``, ``stale``, ``estop``, ``arrived``, ``driving``,
``slowdown``, ``safety_stop``, ``recovery``, ``give_way``, ``plugin_error``. Plugins implement
:class:`rlnav.control.plugin.LocalPlanner` and are chosen by name (``PLUGINS`` there); an unknown name
lists the known ones.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rlnav.control.plugin import make_plugin, robot_to_world, scan_points_robot, typed_params
from rlnav.geometry import wrap_angle
from rlnav.messages import Scan
from rlnav.profile import RobotProfile

# ---------------------------------------------------------------- shared parts


@dataclass
class CoreParams:
    """Parameters of the shared parts; Nav2 defaults where Nav2 has one."""
    control_period: float = 0.1        # s, 10 Hz
    goal_tolerance: float = 0.2        # m (paper Sect. 4: a 0.2 m circle around the goal)
    stale_after: float = 0.5           # s, scan/odom older than this stop the robot
    progress_radius: float = 0.5       # m, Nav2 SimpleProgressChecker.required_movement_radius
    progress_time: float = 10.0        # s, Nav2 SimpleProgressChecker.movement_time_allowance
    recovery_backup: float = 0.15      # m backed up first (Nav2 BackUp behaviour, shortened)
    recovery_backup_speed: float = 0.1 # m/s
    recovery_spin: float = math.pi / 2 # rad turned next (Nav2 Spin behaviour default 1.57)
    recovery_spin_speed: float = 1.0   # rad/s
    recovery_timeout: float = 6.0      # s, give up a recovery that does not complete
    stop_distance: float = 0.05        # m ahead of the body: stop zone (inside the agents' clearance)
    zone_margin: float = 0.03          # m added each side of the body to the stop / slow-down corridor
    zone_length: float = 1.5           # m ahead considered by the slow-down zone
    smoother: bool = True              # velocity smoother on
    give_way_distance: float = 0.5     # m from the body: something closing in nearer is given way to (0: off)
    give_way_speed: float = 0.25       # m/s: what closes in faster than this moves (a person walks 0.5-1.5)


class GoalChecker:
    """Nav2 SimpleGoalChecker without the heading (the paper ignores the final heading)."""

    def __init__(self, tolerance: float):
        self.tol = tolerance
        self.goals: list[tuple[float, float]] = []
        self.index = 0

    def set_goals(self, goals) -> None:
        self.goals, self.index = [tuple(g) for g in goals], 0

    def update(self, x: float, y: float) -> bool:
        """Advance past reached goals; True while the last one is reached and the robot is still there
        (a robot moved away from it, e.g. reset for a new run, is heading for it again)."""
        while self.index < len(self.goals) and math.hypot(x - self.goals[self.index][0],
                                                          y - self.goals[self.index][1]) <= self.tol:
            self.index += 1
        if self.goals and self.index >= len(self.goals):
            gx, gy = self.goals[-1]
            if math.hypot(x - gx, y - gy) <= self.tol:
                return True
            self.index = len(self.goals) - 1
        return False


class ProgressChecker:
    """Nav2 SimpleProgressChecker: the robot must move ``radius`` within ``allowance`` seconds."""

    def __init__(self, radius: float, allowance: float):
        self.radius, self.allowance = radius, allowance
        self.reset()

    def reset(self) -> None:
        self.base = None

    def check(self, now: float, x: float, y: float) -> bool:
        """False when progress has stalled."""
        if self.base is None or math.hypot(x - self.base[1], y - self.base[2]) > self.radius:
            self.base = (now, x, y)
            return True
        return now - self.base[0] <= self.allowance


class Recovery:
    """Back up a little (if the rear is free), then turn in place towards the freer side."""

    def __init__(self, p: CoreParams):
        self.p = p
        self.active = False
        self.count = 0

    def start(self, now: float, pose, scan: Scan | None) -> None:
        self.active, self.phase, self.t0 = True, "backup", now
        self.start_pose = tuple(pose)
        self.count += 1
        side = 1.0
        if scan is not None:
            r, a = scan.clean_ranges(), scan.angles()
            left, right = r[(a > 0.2) & (a < 2.0)], r[(a < -0.2) & (a > -2.0)]
            side = 1.0 if (left.mean() if len(left) else 0) >= (right.mean() if len(right) else 0) else -1.0
        self.side = side

    def command(self, now: float, pose) -> tuple[float, float]:
        x0, y0, yaw0 = self.start_pose
        if now - self.t0 > self.p.recovery_timeout:
            self.active = False
            return 0.0, 0.0
        if self.phase == "backup":
            if math.hypot(pose[0] - x0, pose[1] - y0) < self.p.recovery_backup:
                return -self.p.recovery_backup_speed, 0.0
            self.phase, self.yaw_start = "spin", pose[2]
        if abs(wrap_angle(pose[2] - self.yaw_start)) < self.p.recovery_spin:
            return 0.0, self.side * self.p.recovery_spin_speed
        self.active = False
        return 0.0, 0.0


class GiveWay:
    """Gives way to what moves toward the robot, as a person steps back from someone walking at them.
    The scans of the last ``WINDOW_S`` seconds, put in the world by their poses, are measured from the
    robot's pose now, so what stands still is as near in each and the robot's own motion cancels out;
    a return within ``give_way_distance`` of the body that is nearer now than anything was in the
    oldest of them, by more than ``give_way_speed`` would close in that time, is something moving at
    the robot. It backs away, straight ahead or back, whichever keeps it farther from it over the next
    second, for as long as that lasts. The plugins see one scan and no motion, and the stop
    zone alone would hold a robot still where a walker's path crosses it. Over a window, not one
    period, so that a real lidar's centimetre of noise is not taken for motion."""

    WINDOW_S = 0.2

    def __init__(self, profile: RobotProfile, p: CoreParams):
        self.profile, self.p = profile, p
        self.history: list[tuple[float, np.ndarray]] = []     # (stamp, world points), oldest first

    def reset(self) -> None:
        self.history = []

    def command(self, pose, vel, scan: Scan, bounds=None) -> tuple[float, float] | None:
        """(v, w) away from what closes in, or None when nothing does."""
        if self.p.give_way_distance <= 0.0:
            return None
        r, stamp = self.profile.radius, float(scan.stamp)
        pts = scan_points_robot(scan, max_range=r + self.p.give_way_distance + 1.0)
        x, y, yaw = map(float, pose)
        if self.history and stamp < self.history[-1][0]:            # a clock set back: start afresh
            self.history = []
        if not self.history or stamp > self.history[-1][0]:         # the same scan again adds nothing
            self.history.append((stamp, robot_to_world(pts, (x, y, yaw))))
        while stamp - self.history[0][0] > self.WINDOW_S + 1e-6:
            self.history.pop(0)
        t0, before = self.history[0]
        if stamp <= t0 or not len(pts) or not len(before):
            return None
        dist = np.hypot(pts[:, 0], pts[:, 1])
        i = int(dist.argmin())
        if dist[i] - r >= self.p.give_way_distance:
            return None
        nearest_before = float(np.hypot(before[:, 0] - x, before[:, 1] - y).min())
        closing = (nearest_before - dist[i]) / (stamp - t0)
        if closing <= self.p.give_way_speed:
            return None
        return self._away(pts[i], closing, float(vel[0]), scan, pose, bounds), 0.0

    def _away(self, point, closing: float, v0: float, scan: Scan, pose, bounds) -> float:
        """The speed straight ahead or back (full reverse, stop, full ahead) that keeps ``point`` (robot
        frame) off the body longest over the next second, then farthest from it, were it to keep closing
        in along the line of sight at ``closing`` m/s: each speed as the safety layer leaves it, reached
        at the profile's acceleration."""
        prof, dt = self.profile, self.p.control_period
        los = point / max(float(np.hypot(*point)), 1e-9)
        steps = np.arange(1, int(round(1.0 / dt)) + 1) * dt
        best, best_score = 0.0, None
        for v in sorted({prof.min_v, 0.0, prof.max_v}):
            v = safety_limit(v, scan, prof, self.p, pose, bounds)[0]
            speed, s, gap, contact = v0, 0.0, math.inf, math.inf
            for t in steps:
                speed = min(max(v, speed - prof.max_acc_v * dt), speed + prof.max_acc_v * dt)
                s += speed * dt
                q = point - closing * t * los
                gap = min(gap, float(np.hypot(q[0] - s, q[1])))
                if gap < prof.radius:
                    contact = t
                    break
            score = (contact, gap)
            if best_score is None or score > best_score:
                best, best_score = v, score
        return best


class VelocitySmoother:
    """Nav2 velocity_smoother in open loop: steps between commands bounded by the profile's accelerations."""

    def __init__(self, profile: RobotProfile, dt: float):
        self.profile, self.dt = profile, dt
        self.last = (0.0, 0.0)

    def __call__(self, v: float, w: float) -> tuple[float, float]:
        lv, lw = self.last
        dv, dw = self.profile.max_acc_v * self.dt, self.profile.max_acc_w * self.dt
        return min(max(v, lv - dv), lv + dv), min(max(w, lw - dw), lw + dw)


def safety_limit(v: float, scan: Scan, profile: RobotProfile, p: CoreParams, pose=None,
                 bounds=None) -> tuple[float, str]:
    """Collision-monitor zones on the raw scan: the corridor the body sweeps straight ahead (behind
    when reversing). A return within ``stop_distance`` of the body stops the robot; farther, the speed
    is capped to what can still stop before the stop zone at the profile's deceleration, one control
    period of latency included. Turning in place is never limited (for a circle it sweeps nothing new;
    a polygon footprint's corners sweep its circumscribed circle, which the plugins keep clear).
    With the map's ``bounds`` and the robot's ``pose``, the map's edge is a zone too (as a costmap's
    outside is lethal): the base's centre is kept from crossing it, the way it would go straight on."""
    if v == 0.0:
        return 0.0, "ok"
    gap = _edge_gap(pose, bounds, v > 0) if bounds is not None and pose is not None else math.inf
    pts = scan_points_robot(scan, max_range=p.zone_length + profile.radius)
    if len(pts) and profile.footprint:
        body = _polygon_gap(pts, np.asarray(profile.footprint, dtype=float), v > 0, p.zone_margin)
        if body is not None:
            gap = min(gap, float(body.min()))
    elif len(pts):
        fwd = pts[:, 0] if v > 0 else -pts[:, 0]
        half = profile.radius + p.zone_margin
        inside = (fwd > 0) & (np.abs(pts[:, 1]) < half)
        if inside.any():
            r2 = profile.radius ** 2
            gap = min(gap, float((fwd[inside] - np.sqrt(np.maximum(r2 - pts[inside, 1] ** 2, 0.0))).min()))
    if gap == math.inf:
        return v, "ok"
    d = gap - p.stop_distance
    if d <= 0.0:
        return 0.0, "safety_stop"
    a, dt = profile.max_acc_v, p.control_period
    vmax = -a * dt + math.sqrt((a * dt) ** 2 + 2.0 * a * d)   # v*dt + v^2/(2a) = d
    if abs(v) > vmax:
        return math.copysign(vmax, v), "slowdown"
    return v, "ok"


def _edge_gap(pose, bounds, forward: bool) -> float:
    """How far the base's centre can go straight ahead (behind) before it leaves ``bounds``, the
    map's ((x0, y0), (x1, y1)); 0 once outside."""
    x, y, yaw = map(float, pose)
    (x0, y0), (x1, y1) = bounds
    if not (x0 <= x <= x1 and y0 <= y <= y1):
        return 0.0
    dx, dy = (math.cos(yaw), math.sin(yaw)) if forward else (-math.cos(yaw), -math.sin(yaw))
    t = math.inf
    if dx > 1e-12:
        t = (x1 - x) / dx
    elif dx < -1e-12:
        t = (x0 - x) / dx
    if dy > 1e-12:
        t = min(t, (y1 - y) / dy)
    elif dy < -1e-12:
        t = min(t, (y0 - y) / dy)
    return t


def _polygon_gap(pts: np.ndarray, poly: np.ndarray, forward: bool, margin: float) -> np.ndarray | None:
    """How far each return in the corridor a polygon body sweeps straight ahead (behind) is from the
    body's front (back) edge, or None when none is in it. As for the circle, the corridor starts at the
    base's centre and spans the body's width and ``margin`` each side; the edge is taken at its
    farthest across it (a rectangle's front; the conservative reading of any other shape)."""
    if not forward:                               # reversing: the same question of the mirrored body
        pts, poly = pts * [-1.0, 1.0], poly * [-1.0, 1.0]
    edge = poly[:, 0].max()
    lo, hi = poly[:, 1].min() - margin, poly[:, 1].max() + margin
    inside = (pts[:, 0] > 0) & (pts[:, 1] > lo) & (pts[:, 1] < hi)
    return pts[inside, 0] - edge if inside.any() else None


# ---------------------------------------------------------------- the core


class PlannerCore:
    """The controller server's logic for one robot (see the module docstring)."""

    def __init__(self, plugin_name: str, profile: RobotProfile, model=None, params=None, core_params=None):
        """``model``: a learned plugin's model (a path, the file's bytes, or a loaded model file);
        ``params``: the plugin's parameters, ``core_params`` :class:`CoreParams` (each a mapping of
        names to values, or the dataclass itself)."""
        self.p = typed_params(CoreParams, core_params, "core")
        self.profile = profile
        self.plugin_name = plugin_name
        self.plugin = make_plugin(plugin_name, profile, params, model)
        self.goal_checker = GoalChecker(self.p.goal_tolerance)
        self.progress = ProgressChecker(self.p.progress_radius, self.p.progress_time)
        self.recovery = Recovery(self.p)
        self.give_way = GiveWay(profile, self.p)
        self.smoother = VelocitySmoother(profile, self.p.control_period)
        self.estop = False
        self.plan: np.ndarray | None = None
        self.goals: list = []
        self.bounds = None                  # the map's extent ((x0, y0), (x1, y1)), where one is known
        self.plugin_errors = 0
        self.last_error = ""
        self.status = "idle"
        self.last_cmd = (0.0, 0.0)

    # ------------------------------------------------------------ inputs

    def set_plan(self, points, goals=None) -> None:
        """A new global plan (and the goals it passes through, in order; default its last point)."""
        pts = np.asarray(points, dtype=float).reshape(-1, 2)
        if len(pts) == 0:
            raise ValueError("empty plan")
        goals = [tuple(pts[-1])] if not goals else [tuple(map(float, g)) for g in goals]
        self.plan, self.goals = pts, goals
        self.goal_checker.set_goals(goals)
        self.plugin.set_plan(pts, goals)
        self.reset()

    def replace_plan(self, points) -> None:
        """Another path to the same goals (a replan): the goals reached stay reached, and the robot
        drives on from its current velocity."""
        pts = np.asarray(points, dtype=float).reshape(-1, 2)
        if len(pts) == 0:
            raise ValueError("empty plan")
        self.plan = pts
        self.plugin.set_plan(pts, self.goals[self.goal_checker.index:])

    def set_bounds(self, bounds) -> None:
        """The map's extent ((x0, y0), (x1, y1)), which the safety layer keeps the robot inside; None:
        no map, no edge."""
        self.bounds = None if bounds is None else tuple(tuple(map(float, b)) for b in bounds)

    def clear_plan(self) -> None:
        """No plan and no goals (a cancelled goal): the robot stops and waits, ``idle``."""
        self.plan, self.goals = None, []
        self.goal_checker.set_goals([])
        self.reset()

    def local_plan(self, pose, horizon: float = 1.5, dt: float = 0.1) -> np.ndarray:
        """Where the robot is headed, as (N, 2) points: the plugin's own local plan where it keeps one
        (TEB's band), else the arc the last command drives over ``horizon`` seconds."""
        band = self.plugin.local_plan()
        if band is not None and len(band):
            return np.asarray(band, dtype=float)[:, :2]
        x, y, yaw = map(float, pose)
        v, w = self.last_cmd
        t = np.arange(0.0, horizon + 1e-9, dt)
        th = yaw + w * t
        if abs(w) < 1e-6:
            xs, ys = x + v * t * math.cos(yaw), y + v * t * math.sin(yaw)
        else:
            xs, ys = x + v / w * (np.sin(th) - math.sin(yaw)), y - v / w * (np.cos(th) - math.cos(yaw))
        return np.column_stack([np.broadcast_to(xs, t.shape), np.broadcast_to(ys, t.shape)])

    def reset(self) -> None:
        self.plugin.reset()
        self.progress.reset()
        self.recovery.active = False
        self.give_way.reset()
        self.smoother.last = (0.0, 0.0)

    def set_estop(self, stop: bool) -> None:
        self.estop = bool(stop)

    def load_model(self, data) -> None:
        """New weights for a learned plugin; raises ValueError for a plugin without a model or a
        model for another plugin/network (the old one stays)."""
        self.plugin.load_model(data)

    # ------------------------------------------------------------ the decision

    def halt(self, status: str) -> tuple[float, float, str]:
        """Stop now, unsmoothed (as an e-stop), and start again from rest: ``(0, 0, status)``."""
        self.status, self.last_cmd = status, (0.0, 0.0)
        self.smoother.last = (0.0, 0.0)
        return 0.0, 0.0, status

    def compute(self, now: float, pose, vel, scan: Scan | None, scan_stamp: float | None = None,
                odom_stamp: float | None = None) -> tuple[float, float, str]:
        """One control decision: ``(v, w, status)``."""
        if self.estop:
            self.progress.reset()
            return self.halt("estop")
        if scan is None or pose is None:
            self.progress.reset()
            return self.halt("no_data")
        scan_stamp = scan.stamp if scan_stamp is None else scan_stamp
        odom_stamp = now if odom_stamp is None else odom_stamp
        if now - scan_stamp > self.p.stale_after or now - odom_stamp > self.p.stale_after:
            self.progress.reset()
            return self.halt("stale")
        if self.plan is None:
            self.progress.reset()
            return self.halt("idle")
        x, y, yaw = map(float, pose)
        index = self.goal_checker.index
        if self.goal_checker.update(x, y):
            self.progress.reset()
            return self.halt("arrived")
        if self.goal_checker.index != index:      # an intermediate goal reached: steer for the next
            self.plugin.set_plan(self.plan, self.goals[self.goal_checker.index:])

        status = "driving"
        away = self.give_way.command((x, y, yaw), vel, scan, self.bounds)
        if away is not None:
            v, w = away
            status = "give_way"
        elif self.recovery.active:
            v, w = self.recovery.command(now, (x, y, yaw))
            status = "recovery"
            if not self.recovery.active:       # done: the plugin starts afresh
                self.plugin.reset()
                self.progress.reset()
        elif not self.progress.check(now, x, y):
            self.recovery.start(now, (x, y, yaw), scan)
            v, w = self.recovery.command(now, (x, y, yaw))
            status = "recovery"
        else:
            try:
                v, w = self.plugin.compute_velocity((x, y, yaw), tuple(map(float, vel)), scan)
                v, w = float(v), float(w)
                if not (math.isfinite(v) and math.isfinite(w)):
                    raise ValueError(f"non-finite command ({v}, {w})")
            except Exception as e:   # a plugin fault stops the robot, never the server
                self.plugin_errors += 1
                self.last_error = f"{type(e).__name__}: {e}"
                return self.halt("plugin_error")

        v, w = self.profile.clamp(v, w)
        if self.p.smoother:
            v, w = self.smoother(v, w)
        v, zone = safety_limit(v, scan, self.profile, self.p, (x, y, yaw), self.bounds)
        if zone != "ok":
            status = zone
        self.smoother.last = (v, w)
        self.status, self.last_cmd = status, (v, w)
        return v, w, status
