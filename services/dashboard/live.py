"""Live robot state for the page: the latest odom, scan, plan, goal, ground truth and the executed trail.

Fed from the bus threads (each update is a short critical section, never I/O); read by the HTTP and
live-stream handlers as JSON-ready snapshots. ``version`` grows with every change, so a stream sends
only when something moved.
"""

from __future__ import annotations

import collections
import math
import threading
import time

import numpy as np

from rlnav.messages import DecodeError, Episode, Goal, Odom, Path, Scan

MAX_PLAN_POINTS = 400       # the page draws a decimated plan: 0.2 m spacing over 80 m
MAX_SCAN_POINTS = 360
TRAIL_STEP_M = 0.05         # a new trail sample once the robot moved this far (or turned)
_STATE_LIMIT = 64           # planner/state: this many scalar fields at most


def _r(v: float, nd: int = 3) -> float:
    return round(float(v), nd)


def decimate(points: np.ndarray, n: int) -> np.ndarray:
    if len(points) <= n:
        return points
    idx = np.linspace(0, len(points) - 1, n).round().astype(int)
    return points[idx]


def validate_truth(m: dict) -> dict:
    """The sim's ground truth ``{t, pose:[x,y,yaw], obstacles:[{size, position}], clearance, ...}``."""
    def nums(v, n, field):
        if not isinstance(v, (list, tuple)) or len(v) != n or not all(
                isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) for x in v):
            raise DecodeError(f"truth field {field!r} is not {n} finite numbers")
        return [float(x) for x in v]

    pose = nums(m.get("pose"), 3, "pose")
    obstacles = m.get("obstacles", [])
    if not isinstance(obstacles, list) or len(obstacles) > 256:
        raise DecodeError("truth field 'obstacles' is not a list")
    obs = []
    for i, o in enumerate(obstacles):
        if not isinstance(o, dict):
            raise DecodeError(f"truth field 'obstacles[{i}]' is not a map")
        obs.append({"size": nums(o.get("size"), 3, f"obstacles[{i}].size"),
                    "position": nums(o.get("position"), 2, f"obstacles[{i}].position")})
    clearance = m.get("clearance")
    clearance = float(clearance) if isinstance(clearance, (int, float)) and math.isfinite(clearance) else None
    t = m.get("t")
    gi = m.get("goal_index")
    return {"t": float(t) if isinstance(t, (int, float)) and math.isfinite(t) else None, "pose": pose,
            "obstacles": obs, "clearance": clearance,
            "goal_index": gi if isinstance(gi, int) and not isinstance(gi, bool) else None}


def scalar_fields(m: dict) -> dict:
    """A planner's state map reduced to JSON-safe scalars (it is shown, not interpreted)."""
    out = {}
    for k, v in list(m.items())[:_STATE_LIMIT]:
        if isinstance(v, bool) or v is None or (isinstance(v, str) and len(v) <= 200):
            out[str(k)] = v
        elif isinstance(v, (int, float)):
            out[str(k)] = v if math.isfinite(v) else None
    return out


class RobotLive:
    def __init__(self, name: str, trail_points: int):
        self.name = name
        self.odom: dict | None = None
        self.scan: list | None = None        # world-frame [x, y] points (by the odom pose of the scan)
        self.scan_stamp: float | None = None
        self.plan: list | None = None
        self.goal: list | None = None
        self.truth: dict | None = None
        self.planner: dict | None = None
        self.estop = False
        self.lockstep: bool | None = None
        self.scenario: str | None = None
        self.run: int | None = None
        self.seed: int | None = None
        self.last_outcome: dict | None = None
        self.trail: collections.deque = collections.deque(maxlen=trail_points)
        self.counts: collections.Counter = collections.Counter()
        self.last_seen = 0.0

    def pose(self) -> list | None:
        if self.truth is not None:
            return self.truth["pose"]
        if self.odom is not None:
            return [self.odom["x"], self.odom["y"], self.odom["yaw"]]
        return None

    def add_trail(self, x: float, y: float) -> None:
        if self.trail:
            px, py = self.trail[-1]
            if math.hypot(x - px, y - py) < TRAIL_STEP_M:
                return
        self.trail.append((_r(x), _r(y)))


class LiveHub:
    def __init__(self, trail_points: int = 3000, robot_timeout_s: float = 3.0):
        self.trail_points = trail_points
        self.robot_timeout_s = robot_timeout_s
        self.robots: dict[str, RobotLive] = {}
        self.lock = threading.Lock()
        self.version = 0

    def _robot(self, name: str) -> RobotLive:
        r = self.robots.get(name)
        if r is None:
            r = self.robots[name] = RobotLive(name, self.trail_points)
        return r

    def _touch(self, r: RobotLive, kind: str) -> None:
        r.counts[kind] += 1
        r.last_seen = time.time()
        self.version += 1

    # ------------------------------------------------------------ updates (from the bus threads)

    def on_odom(self, name: str, o: Odom) -> None:
        with self.lock:
            r = self._robot(name)
            r.odom = {"x": _r(o.x), "y": _r(o.y), "yaw": _r(o.yaw), "v": _r(o.v), "w": _r(o.w), "stamp": o.stamp}
            if r.truth is None:   # a real robot: its trail is its odometry
                r.add_trail(o.x, o.y)
            self._touch(r, "odom")

    def on_scan(self, name: str, s: Scan) -> None:
        ranges = s.clean_ranges()
        hit = ranges < s.range_max
        ang = s.angles()[hit]
        rr = ranges[hit].astype(np.float64)
        with self.lock:
            r = self._robot(name)
            pose = r.pose()
            if pose is not None:
                x, y, yaw = pose
                pts = np.stack([x + rr * np.cos(yaw + ang), y + rr * np.sin(yaw + ang)], axis=1)
                r.scan = np.round(decimate(pts, MAX_SCAN_POINTS), 3).tolist()
                r.scan_stamp = s.stamp
            self._touch(r, "scan")

    def on_plan(self, name: str, p: Path) -> None:
        pts = np.round(decimate(np.asarray(p.points, float), MAX_PLAN_POINTS), 3).tolist()
        with self.lock:
            r = self._robot(name)
            r.plan = pts
            self._touch(r, "plan")

    def on_goal(self, name: str, g: Goal) -> None:
        with self.lock:
            r = self._robot(name)
            r.goal = [_r(g.x), _r(g.y), _r(g.yaw)]
            self._touch(r, "goal")

    def on_truth(self, name: str, t: dict) -> None:
        with self.lock:
            r = self._robot(name)
            r.truth = t
            x, y, _ = t["pose"]
            r.add_trail(x, y)
            self._touch(r, "truth")

    def on_planner(self, name: str, state: dict) -> None:
        with self.lock:
            r = self._robot(name)
            r.planner = state
            self._touch(r, "planner")

    def on_episode(self, name: str, e: Episode) -> None:
        with self.lock:
            r = self._robot(name)
            r.scenario, r.run, r.seed = e.scenario, e.run, e.seed
            if e.event == "start":
                r.trail.clear()
            else:
                r.last_outcome = {"run": e.run, "seed": e.seed, "outcome": e.outcome, "time_s": e.time_s,
                                  "stamp": e.stamp}
            self._touch(r, "episode")

    def on_sim_status(self, name: str, status: dict) -> None:
        """The sim's 1 Hz status: lockstep or not, and its scenario where it says (a late joiner's map)."""
        with self.lock:
            r = self._robot(name)
            r.lockstep = bool(status.get("lockstep"))
            if isinstance(status.get("scenario"), str) and r.scenario is None:
                r.scenario = status["scenario"]

    def set_estop(self, name: str, stop: bool) -> None:
        with self.lock:
            r = self._robot(name)
            r.estop = stop
            self.version += 1

    # ------------------------------------------------------------ reads

    def names(self) -> list[str]:
        with self.lock:
            return sorted(self.robots)

    def summary(self, name: str) -> dict | None:
        with self.lock:
            r = self.robots.get(name)
            return None if r is None else self._summary(r)

    def _summary(self, r: RobotLive) -> dict:
        return {"name": r.name, "online": time.time() - r.last_seen <= self.robot_timeout_s,
                "last_seen": r.last_seen or None, "pose": r.pose(), "odom": r.odom, "goal": r.goal,
                "estop": r.estop, "lockstep": r.lockstep, "scenario": r.scenario, "run": r.run, "seed": r.seed,
                "clearance": r.truth["clearance"] if r.truth else None,
                "sim_time": r.truth["t"] if r.truth else None,
                "last_outcome": r.last_outcome, "planner": r.planner, "counts": dict(r.counts)}

    def detail(self, name: str) -> dict | None:
        with self.lock:
            r = self.robots.get(name)
            if r is None:
                return None
            return {**self._summary(r), "scan": r.scan, "plan": r.plan, "trail": [list(p) for p in r.trail],
                    "obstacles": r.truth["obstacles"] if r.truth else []}

    def snapshot(self) -> dict:
        with self.lock:
            names = sorted(self.robots)
        return {"version": self.version, "robots": [d for d in (self.detail(n) for n in names) if d]}
