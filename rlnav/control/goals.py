"""Goal handling for the controller server, free of I/O: which plan and goals the core follows.

Nav2 splits this between its BT navigator (goals) and its planner server (a global plan for a goal);
here one :class:`GoalHandler` takes what arrives on the bus and sets the core's plan:

- **Runs.** A run's start (the sim's episode event) carries its first state's stamp, its plan and its
  goals. In lockstep every state says which run it belongs to, and :meth:`GoalHandler.enter_run`
  switches to that run's plan before the state is answered, so an answer never depends on which of
  the start and the state arrived first; in real time a start takes effect when it arrives.
- **Plans** (the sim's, or a robot's global planner): taken, unless it is the one followed (plans are
  republished at 1 Hz) or older than the current run's start.
- **Goals**: one the core already steers for changes nothing; one on the followed plan says which of
  its goals is next; any other is a bare goal, planned for from the robot's position (navfn on the
  run's map where its start gave walls and bounds, else straight), refused beyond
  :data:`MAX_GOAL_DISTANCE_M`.
- **Replanning** (as move_base and Nav2 replan, for every plugin): each state's scan is marked in a
  rolling :class:`~rlnav.control.costmap.Costmap`; every ``replan_period`` seconds on the clock of the
  states (the sim's in lockstep, so a run replans the same every time), if the followed plan runs
  through a lethal cell, A* plans again from the robot through the goals left, on the costmap over
  the map's walls where the run's start gives them (the static layer: beyond the lidar's window a
  building's walls still stand). A plan that stays clear is kept, so the path does not flip
  between the two sides of an obstacle at each replan. Replans failing for :data:`rlnav.control.costmap.NO_PLAN_AFTER_S`
  in a row set :attr:`GoalHandler.no_plan`: the goals cannot be reached.
- **Dead ends.** When the core starts a recovery (the robot made no progress for its allowance), the
  plan's point :data:`DEAD_END_AHEAD_M` ahead of the robot is a dead end for the rest of the run: the
  replans keep off it while another way exists (a robot that cannot take a gap tries the next), and
  the way through it stays when none does (a corridor).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rlnav import global_planner
from rlnav.control.core import PlannerCore
from rlnav.control.costmap import Costmap, Replanner
from rlnav.geometry import closest_point_on_path, resample_polyline
from rlnav.messages import MAX_PATH_POSES, Episode, Scan
from rlnav.scenario import Wall

MAX_GOAL_DISTANCE_M = 1000.0  # a local planner's plan, not a road trip
MAX_WALLS = 20_000            # a run start's map: a building's walls merged into boxes
DEAD_END_AHEAD_M = 0.3        # where on the plan a stuck robot's way is taken to be closed


def _finite(c) -> bool:
    return isinstance(c, (int, float)) and not isinstance(c, bool) and math.isfinite(c)


def _points(v, what: str, limit: int) -> list[tuple[float, float]]:
    if not isinstance(v, list) or not v or len(v) > limit:
        raise ValueError(f"a run start needs {what}: a list of 1 to {limit} [x, y]")
    out = []
    for p in v:
        if not (isinstance(p, list) and len(p) == 2 and all(_finite(c) for c in p)):
            raise ValueError(f"a run start's {what} holds {p!r}, not a finite [x, y]")
        out.append((float(p[0]), float(p[1])))
    return out


def _walls(v) -> list[Wall]:
    """A run start's ``walls``: [{size: [sx, sy, ...], position: [x, y, ...], yaw}], finite, sizes > 0."""
    if not isinstance(v, list) or len(v) > MAX_WALLS:
        raise ValueError(f"a run start's walls are a list of at most {MAX_WALLS} {{size, position, yaw}}")
    out = []
    for w in v:
        size, pos = (w.get("size"), w.get("position")) if isinstance(w, dict) else (None, None)
        yaw = w.get("yaw", 0.0) if isinstance(w, dict) else None
        if not (isinstance(size, list) and len(size) >= 2 and all(_finite(c) for c in size) and size[0] > 0
                and size[1] > 0 and isinstance(pos, list) and len(pos) >= 2 and all(_finite(c) for c in pos)
                and _finite(yaw)):
            raise ValueError(f"a run start's walls hold {w!r}, not {{size: [sx, sy], position: [x, y], yaw}}")
        out.append(Wall(size=(float(size[0]), float(size[1]), 1.0), position=(float(pos[0]), float(pos[1])), yaw=float(yaw)))
    return out


@dataclass
class RunStart:
    """What a planner needs of a run before it answers the run's first state."""
    run: int
    stamp: float                  # the stamp of the run's first state
    plan: np.ndarray              # (N, 2)
    goals: list[tuple[float, float]]
    bounds: tuple | None = None   # the map's extent ((x0, y0), (x1, y1)), where the sender has one
    walls: list[Wall] | None = None   # the map's walls, where the sender has them

    @classmethod
    def of(cls, e: Episode) -> "RunStart":
        """From a ``start`` episode event; ValueError when its plan, goals, bounds or walls are malformed."""
        bounds = e.extra.get("bounds")
        if bounds is not None:
            b = _points(bounds, "bounds", 2)
            if len(b) != 2 or not (b[0][0] < b[1][0] and b[0][1] < b[1][1]):
                raise ValueError(f"a run start's bounds {bounds!r} are not [[x0, y0], [x1, y1]] with x0 < x1, y0 < y1")
            bounds = (b[0], b[1])
        return cls(e.run, e.stamp, np.asarray(_points(e.extra.get("plan"), "plan", MAX_PATH_POSES), dtype=float),
                   _points(e.extra.get("goals"), "goals", 1000), bounds,
                   None if e.extra.get("walls") is None else _walls(e.extra["walls"]))


class GoalHandler:
    """See the module docstring. A plan or goal it cannot use raises ValueError (or the global
    planner's NoPathError): the caller drops and counts it."""

    def __init__(self, core: PlannerCore, replan: bool = False, replan_period: float = 1.0, background: bool = False):
        """``background``: search in a thread beside the control loop (real time; see :class:`Replanner`)."""
        self.core = core
        self.replan = replan
        self.replanner = Replanner(core.profile.radius, replan_period, background)
        self.run: RunStart | None = None          # the run followed
        self.pending: dict[int, RunStart] = {}    # lockstep: runs started whose first state is yet to come
        self.followed: np.ndarray | None = None   # the last plan given from outside (not a replan)
        self.goal: tuple[float, float] | None = None   # the last goal message taken
        self._recoveries = 0                      # the core's recoveries seen

    # ------------------------------------------------------------ runs

    def start_run(self, start: RunStart, lockstep: bool) -> None:
        if self.run is not None and (start.run, start.stamp) == (self.run.run, self.run.stamp):
            return                                 # this run again (a get's answer)
        if lockstep:
            self.pending[start.run] = start
        else:
            self._enter(start)

    def enter_run(self, run: int) -> bool:
        """Lockstep: make ``run`` the one followed before one of its states is answered; False while its
        start has not arrived."""
        start = self.pending.pop(run, None)
        if start is None:
            return self.run is not None and self.run.run == run
        self._enter(start)
        self.pending = {k: s for k, s in self.pending.items() if k > run}
        return True

    def _enter(self, start: RunStart) -> None:
        self.run = start
        self._follow(start.plan, start.goals)
        self.core.set_bounds(start.bounds)
        self.replanner.set_map(start.bounds, start.walls)

    def _follow(self, plan: np.ndarray, goals) -> None:
        self.followed, self.goal = plan, None
        self.core.set_plan(plan, goals)
        self.replanner.reset()                     # a run replans the same whatever ran before it

    def _older(self, stamp: float) -> bool:
        return self.run is not None and stamp < self.run.stamp

    # ------------------------------------------------------------ plans and goals

    def take_plan(self, points, stamp: float) -> None:
        points = np.asarray(points, dtype=float)
        if self._older(stamp):
            return
        f = self.followed
        if f is not None and len(points) == len(f) and np.allclose(points, f):
            return
        self._follow(points, [tuple(points[-1])])

    def take_goal(self, goal, stamp: float, position) -> None:
        """``position``: the robot's (x, y), None while unknown (a bare goal waits for it)."""
        goal = (float(goal[0]), float(goal[1]))
        if self._older(stamp) or (self.goal is not None and np.allclose(goal, self.goal)):
            return
        if any(np.allclose(goal, g) for g in self.core.goals):
            self.goal = goal                       # the plan's own goal, as the sim republishes it
            return
        plan = self.followed
        if plan is not None and closest_point_on_path(plan, goal)[0] <= self.core.p.goal_tolerance:
            goals = [goal] + ([tuple(plan[-1])] if np.hypot(*(plan[-1] - goal)) > 1e-6 else [])
            self.core.set_plan(plan, goals)        # which of the plan's goals is next
            self.goal = goal
            return
        if position is None:
            return                                 # planned once we know where we are
        if math.hypot(goal[0] - position[0], goal[1] - position[1]) > MAX_GOAL_DISTANCE_M:
            raise ValueError(f"goal ({goal[0]:.3g}, {goal[1]:.3g}) is more than {MAX_GOAL_DISTANCE_M:g} m away; ignored")
        # navfn on the run's map where its start gave one; else free space, where navfn's path is the straight one
        run = self.run
        points, radius = [tuple(position), goal], self.core.profile.radius
        if run is not None and run.walls and run.bounds is not None:
            plan = global_planner.plan("navfn", run.bounds, run.walls, points, inflation=radius)
        else:
            plan = global_planner.plan("straight", None, [], points, inflation=radius)
        self._follow(plan, [goal])
        self.goal = goal

    @property
    def costmap(self) -> Costmap:
        return self.replanner.costmap

    @property
    def no_plan(self) -> str | None:
        """Why the goals cannot be reached, once they cannot (None until then)."""
        return self.replanner.no_plan

    def maybe_replan(self, now: float, pose, scan: Scan) -> None:
        """The :class:`Replanner`'s step on the core's plan and the goals left; a new plan replaces
        the core's."""
        c = self.core
        if not self.replan or c.plan is None:
            return
        if c.recovery.count != self._recoveries:      # stuck: the way ahead is closed to this robot
            self._recoveries = c.recovery.count
            _, i, _, here = closest_point_on_path(c.plan, pose[:2])
            ahead = resample_polyline(np.vstack([here, c.plan[i + 1:]]), DEAD_END_AHEAD_M)
            self.replanner.avoid(ahead[min(1, len(ahead) - 1)])
        plan = self.replanner.step(now, pose, scan, c.plan, c.goals[c.goal_checker.index:])
        if plan is not None:
            c.replace_plan(plan)
