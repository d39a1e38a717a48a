"""Scenario files (format: docs/scenarios.md): loading with validation, and per-run draws.

A scenario is validated as a whole when loaded: a missing or wrong field raises
:class:`ScenarioError` naming the file and the field. ``Scenario.draw(seed)`` turns its ranges into
one concrete run (start, goals, obstacles with their motion law), reproducibly from the seed.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from rlnav.mapfile import MapError, load_map
from rlnav.resources import SCENARIO_DIR

GLOBAL_PLANNERS = ("navfn", "straight")
FIRST = ("away", "toward", "increasing", "decreasing")


class ScenarioError(ValueError):
    pass


@dataclass(frozen=True)
class Wall:
    size: tuple[float, float, float]
    position: tuple[float, float]
    yaw: float = 0.0


@dataclass(frozen=True)
class Motion:
    axis: str                      # "x" | "y"
    range: tuple[float, float]     # (lo, hi) on that axis
    speed: float                   # m/s
    first: str = "increasing"


@dataclass
class ObstacleSpec:
    size: tuple[float, float, float]
    position: list                 # each coordinate a number or [lo, hi]
    motion: Motion | None = None


@dataclass(frozen=True)
class MovingBox:
    """One obstacle as drawn for a run, with its closed-form motion law."""
    size: tuple[float, float, float]
    start: tuple[float, float]
    motion: Motion | None = None
    direction: int = 1             # first direction along the axis (+1 increasing)

    def position(self, t: float) -> tuple[float, float]:
        if self.motion is None or self.motion.speed <= 0.0:
            return self.start
        m = self.motion
        ax = 0 if m.axis == "x" else 1
        lo, hi = m.range
        p0 = self.start[ax]
        d = self.direction
        # Already at or beyond the end it heads for: it turns at once (docs/scenarios.md).
        if (d > 0 and p0 >= hi) or (d < 0 and p0 <= lo):
            d = -d
        end = hi if d > 0 else lo
        s = m.speed * max(t, 0.0)
        first_leg = abs(end - p0)
        if s <= first_leg or hi <= lo:
            p = p0 + d * min(s, first_leg)
        else:
            span = hi - lo
            u = (s - first_leg) % (2.0 * span)         # triangle wave starting at `end`, going back
            off = u if u <= span else 2.0 * span - u
            p = end - d * off
        out = list(self.start)
        out[ax] = p
        return out[0], out[1]


@dataclass
class RunSetup:
    seed: int
    start: tuple[float, float, float]
    goals: list[tuple[float, float]]
    obstacles: list[MovingBox]


@dataclass(frozen=True)
class RobotPlace:
    """One robot's part of a shared world (the file's ``robots`` section): its start and its goals."""
    start: list                    # x, y, yaw, each a number or [lo, hi]
    goals: list


@dataclass
class Scenario:
    name: str
    bounds: tuple[tuple[float, float], tuple[float, float]]
    start: list
    goals: list
    goal_tolerance: float = 0.2
    global_planner: str = "navfn"
    walls: list[Wall] = field(default_factory=list)
    obstacles: list[ObstacleSpec] = field(default_factory=list)
    runs: int = 5
    time_limit: float = 120.0
    replan: bool = True            # the planner may replan the global path on what its lidar sees
    description: str = ""
    path: str = ""
    robots: list[RobotPlace] = field(default_factory=list)   # several robots in this one world

    def for_robot(self, i: int) -> "Scenario":
        """The scenario as robot ``i`` of a shared world drives it: the same world, its own start and goals."""
        place = self.robots[i]
        return dataclasses.replace(self, start=place.start, goals=place.goals)

    def check_places(self, n: int) -> None:
        """ScenarioError unless ``n`` robots can share this one world (rlnav/sim/shared.py)."""
        if not self.robots:
            raise ScenarioError(f"{self.name}: no 'robots' section, so no places for several robots in one world")
        if n > len(self.robots):
            raise ScenarioError(f"{self.name}: places for {len(self.robots)} robots in its 'robots' section, not {n}")
        if self.obstacles:
            raise ScenarioError(f"{self.name}: a shared world takes no 'obstacles' (its moving obstacles are the "
                                f"robots): put shelves and pallets under world.walls")

    def draw(self, seed: int) -> RunSetup:
        rng = np.random.default_rng(seed)
        start = tuple(_draw(v, rng) for v in self.start)
        goals = [tuple(_draw(v, rng) for v in g) for g in self.goals]
        boxes = []
        for o in self.obstacles:
            pos = tuple(_draw(v, rng) for v in o.position)
            d = 1
            if o.motion is not None:
                ax = 0 if o.motion.axis == "x" else 1
                first = o.motion.first
                if first in ("away", "toward"):
                    away = 1 if pos[ax] >= start[ax] else -1
                    d = away if first == "away" else -away
                else:
                    d = 1 if first == "increasing" else -1
            boxes.append(MovingBox(size=o.size, start=pos, motion=o.motion, direction=d))
        return RunSetup(seed=seed, start=start, goals=goals, obstacles=boxes)

    def to_dict(self) -> dict:
        """The scenario back as the file's data (for reports and the model file)."""
        return yaml.safe_load(Path(self.path).read_text()) if self.path else {"name": self.name}


def _draw(v, rng) -> float:
    if isinstance(v, (list, tuple)):
        return float(rng.uniform(v[0], v[1]))
    return float(v)


# ---------------------------------------------------------------- validation


class _Checker:
    def __init__(self, where: str):
        self.where = where

    def fail(self, fld: str, msg: str):
        raise ScenarioError(f"{self.where}: field '{fld}': {msg}")

    def num(self, v, fld, positive=False, allow_range=False):
        if allow_range and isinstance(v, list):
            if len(v) != 2:
                self.fail(fld, f"a range must be [lo, hi], got {v!r}")
            lo, hi = (self.num(x, fld) for x in v)
            if lo > hi:
                self.fail(fld, f"range [lo, hi] has lo > hi: {v!r}")
            return [lo, hi]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            self.fail(fld, f"expected a finite number, got {v!r}")
        if positive and v <= 0:
            self.fail(fld, f"must be > 0, got {v!r}")
        return float(v)

    def vec(self, v, fld, n, positive=False, allow_range=False):
        if not isinstance(v, list) or len(v) != n:
            self.fail(fld, f"expected a list of {n} numbers, got {v!r}")
        return [self.num(x, f"{fld}[{i}]", positive, allow_range) for i, x in enumerate(v)]

    def req(self, d, key, prefix=""):
        if not isinstance(d, dict) or key not in d:
            self.fail(prefix + key, "missing")
        return d[key]


_TOP = {"name", "description", "world", "robot", "goals", "goal_tolerance", "global_planner",
        "obstacles", "runs", "time_limit", "replan", "robots"}


def parse_scenario(data, where: str = "<scenario>", base=".") -> Scenario:
    """A scenario from its file's data; ``world.map`` is read relative to ``base``."""
    c = _Checker(where)
    if not isinstance(data, dict):
        raise ScenarioError(f"{where}: expected a YAML map at the top level")
    unknown = set(data) - _TOP
    if unknown:
        c.fail(sorted(unknown)[0], f"unknown field (known: {', '.join(sorted(_TOP))})")
    name = c.req(data, "name")
    if not isinstance(name, str) or not name:
        c.fail("name", "expected a non-empty string")
    world = c.req(data, "world")
    if not isinstance(world, dict):
        c.fail("world", "expected a map")
    walls = []
    if world.get("map") is not None:
        # A map_server map's occupied cells are walls; its extent is the default bounds.
        if not isinstance(world["map"], str):
            c.fail("world.map", f"expected the path of a map_server YAML, got {world['map']!r}")
        try:
            grid = load_map(Path(base) / world["map"])
        except MapError as e:
            c.fail("world.map", str(e))
        walls = [Wall(size=size, position=pos, yaw=yaw) for size, pos, yaw in grid.boxes()]
        b = world.get("bounds") or [list(v) for v in grid.bounds()]
    else:
        b = c.req(world, "bounds", "world.")
    if not isinstance(b, list) or len(b) != 2:
        c.fail("world.bounds", "expected [[xmin, ymin], [xmax, ymax]]")
    (x0, y0), (x1, y1) = c.vec(b[0], "world.bounds[0]", 2), c.vec(b[1], "world.bounds[1]", 2)
    if not (x0 < x1 and y0 < y1):
        c.fail("world.bounds", "needs xmin < xmax and ymin < ymax")
    for i, w in enumerate(world.get("walls") or []):
        f = f"world.walls[{i}]"
        if not isinstance(w, dict):
            c.fail(f, "expected a map")
        walls.append(Wall(size=tuple(c.vec(c.req(w, "size", f + "."), f + ".size", 3, positive=True)),
                          position=tuple(c.vec(c.req(w, "position", f + "."), f + ".position", 2)),
                          yaw=c.num(w.get("yaw", 0.0), f + ".yaw")))
    robots = _robot_places(c, data.get("robots"))
    if robots and "robot" not in data and "goals" not in data:
        start, goals = robots[0].start, robots[0].goals      # one robot alone drives robot0's part
    else:
        start, goals = _place(c, data, "")
    gp = data.get("global_planner", "navfn")
    if gp not in GLOBAL_PLANNERS:
        c.fail("global_planner", f"unknown planner {gp!r} (known: {', '.join(GLOBAL_PLANNERS)})")
    obstacles = []
    for i, o in enumerate(data.get("obstacles") or []):
        f = f"obstacles[{i}]"
        if not isinstance(o, dict):
            c.fail(f, "expected a map")
        size = tuple(c.vec(c.req(o, "size", f + "."), f + ".size", 3, positive=True))
        pos = c.vec(c.req(o, "position", f + "."), f + ".position", 2, allow_range=True)
        motion = None
        if o.get("motion") is not None:
            m, fm = o["motion"], f + ".motion"
            if not isinstance(m, dict):
                c.fail(fm, "expected a map")
            axis = c.req(m, "axis", fm + ".")
            if axis not in ("x", "y"):
                c.fail(fm + ".axis", f"expected x or y, got {axis!r}")
            rng = c.vec(c.req(m, "range", fm + "."), fm + ".range", 2)
            if rng[0] > rng[1]:
                c.fail(fm + ".range", "needs lo <= hi")
            first = m.get("first", "increasing")
            if first not in FIRST:
                c.fail(fm + ".first", f"expected one of {', '.join(FIRST)}, got {first!r}")
            speed = c.num(c.req(m, "speed", fm + "."), fm + ".speed")
            if speed < 0:
                c.fail(fm + ".speed", "must be >= 0")
            motion = Motion(axis=axis, range=(rng[0], rng[1]), speed=speed, first=first)
        obstacles.append(ObstacleSpec(size=size, position=pos, motion=motion))
    runs = data.get("runs", 5)
    if isinstance(runs, bool) or not isinstance(runs, int) or runs < 1:
        c.fail("runs", f"expected a positive integer, got {runs!r}")
    replan = data.get("replan", True)
    if not isinstance(replan, bool):
        c.fail("replan", f"expected true or false, got {replan!r}")
    desc = data.get("description", "")
    if not isinstance(desc, str):
        c.fail("description", "expected a string")
    return Scenario(name=name, description=desc, bounds=((x0, y0), (x1, y1)), start=start, goals=goals,
                    goal_tolerance=c.num(data.get("goal_tolerance", 0.2), "goal_tolerance", positive=True),
                    global_planner=gp, walls=walls, obstacles=obstacles, runs=runs, replan=replan,
                    time_limit=c.num(data.get("time_limit", 120.0), "time_limit", positive=True),
                    robots=robots)


def _place(c: _Checker, d, prefix: str) -> tuple[list, list]:
    """A start (``robot.start``) and goals, checked, from the map ``d``; field names under ``prefix``."""
    robot = c.req(d, "robot", prefix)
    start = c.vec(c.req(robot, "start", prefix + "robot."), prefix + "robot.start", 3, allow_range=True)
    goals_raw = c.req(d, "goals", prefix)
    if not isinstance(goals_raw, list) or not goals_raw:
        c.fail(prefix + "goals", "expected a non-empty list of [x, y]")
    return start, [c.vec(g, f"{prefix}goals[{i}]", 2, allow_range=True) for i, g in enumerate(goals_raw)]


def _robot_places(c: _Checker, raw) -> list[RobotPlace]:
    """The ``robots`` section: a list of ``{robot: {start}, goals}``, each as the top level gives them."""
    if raw is None:
        return []
    if not isinstance(raw, list) or not raw:
        c.fail("robots", "expected a non-empty list of {robot: {start: [x, y, yaw]}, goals: [[x, y], ...]}")
    return [RobotPlace(*_place(c, r, f"robots[{i}].")) for i, r in enumerate(raw)]


def load_scenario(path) -> Scenario:
    p = Path(path)
    if not p.is_file():
        # A bare name (scn1b) resolves to the shipped file.
        shipped = SCENARIO_DIR / f"{path}.yaml"
        if shipped.is_file():
            p = shipped
        else:
            raise ScenarioError(f"{path}: no such scenario file")
    try:
        data = yaml.safe_load(p.read_text())
    except yaml.YAMLError as e:
        raise ScenarioError(f"{p}: not valid YAML: {e}") from None
    sc = parse_scenario(data, str(p), base=p.parent)
    sc.path = str(p)
    return sc


def scenario_label(path) -> str:
    """How a result file names a scenario: a shipped file by its name (scn1b), a file inside the
    repository by its path from there, any other by the path as given; never an absolute path that
    differs between two checkouts."""
    p = Path(path)
    try:
        resolved = p.resolve()
    except OSError:
        return str(path)
    if resolved.parent == SCENARIO_DIR.resolve() and resolved.suffix == ".yaml":
        return resolved.stem
    try:
        return str(resolved.relative_to(SCENARIO_DIR.resolve().parent))
    except ValueError:
        return str(path)


PAPER_SCENARIOS = ("scn1a", "scn1b", "scn1c", "scn2", "scn3", "scn4")
