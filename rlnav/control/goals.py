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
  its goals is next; any other is a bare goal, planned for from the robot's position (straight: the
  planner holds no map), refused beyond :data:`MAX_GOAL_DISTANCE_M`.
- **Replanning** (as move_base and Nav2 replan, for every plugin): each state's scan is marked in a
  rolling :class:`~rlnav.control.costmap.Costmap`; every ``replan_period`` seconds on the clock of the
  states (the sim's in lockstep, so a run replans the same every time), if the followed plan runs
  through a lethal cell, A* plans again from the robot through the goals left, on the costmap alone:
  the planner holds no static map (the sim sends the plan it made on its walls, not the walls), and
  the lidar sees walls as it sees clutter. A plan that stays clear is kept, so the path does not flip
  between the two sides of an obstacle at each replan. Replans failing for :data:`NO_PLAN_AFTER_S`
  in a row set :attr:`GoalHandler.no_plan`: the goals cannot be reached.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rlnav import global_planner
from rlnav.control.core import PlannerCore
from rlnav.control.costmap import Costmap
from rlnav.geometry import closest_point_on_path
from rlnav.messages import MAX_PATH_POSES, Episode, Scan

MAX_GOAL_DISTANCE_M = 1000.0  # a local planner's plan, not a road trip
NO_PLAN_AFTER_S = 5.0         # replans failing this long in a row: the goals cannot be reached


def plan_on_costmap(costmap: Costmap, start, goals) -> np.ndarray:
    """A global plan from ``start`` through ``goals`` on the costmap's lethal cells (unknown space, outside
    its window, is free, as Nav2's with ``track_unknown_space: false``); NoPathError if there is none."""
    pts = np.vstack([np.asarray(start[:2], float), np.asarray(goals, float).reshape(-1, 2)])
    res, o = costmap.res, costmap.origin
    lo = np.minimum(pts.min(axis=0), o) - 1.0
    hi = np.maximum(pts.max(axis=0), o + costmap.n * res) + 1.0
    lo = np.floor(lo / res) * res                      # the grid's cells are the costmap's
    grid = global_planner.GridMap(((lo[0], lo[1]), (hi[0], hi[1])), [], 0.0, resolution=res)
    i0, j0 = np.rint((o - lo) / res).astype(int)
    grid.occ[i0:i0 + costmap.n, j0:j0 + costmap.n] = costmap.lethal()
    # The robot stands in the inflation of what it passes: it must be able to leave it.
    ci, cj = grid.cell(start[:2])
    r = int(math.ceil(costmap.inflation / res))
    grid.occ[max(ci - r, 0):ci + r + 1, max(cj - r, 0):cj + r + 1] = False
    return global_planner.plan_on_grid(grid, list(pts))


def _points(v, what: str, limit: int) -> list[tuple[float, float]]:
    if not isinstance(v, list) or not v or len(v) > limit:
        raise ValueError(f"a run start needs {what}: a list of 1 to {limit} [x, y]")
    out = []
    for p in v:
        if not (isinstance(p, list) and len(p) == 2 and all(
                isinstance(c, (int, float)) and not isinstance(c, bool) and math.isfinite(c) for c in p)):
            raise ValueError(f"a run start's {what} holds {p!r}, not a finite [x, y]")
        out.append((float(p[0]), float(p[1])))
    return out


@dataclass
class RunStart:
    """What a planner needs of a run before it answers the run's first state."""
    run: int
    stamp: float                  # the stamp of the run's first state
    plan: np.ndarray              # (N, 2)
    goals: list[tuple[float, float]]

    @classmethod
    def of(cls, e: Episode) -> "RunStart":
        """From a ``start`` episode event; ValueError when its plan or goals are missing or malformed."""
        return cls(e.run, e.stamp, np.asarray(_points(e.extra.get("plan"), "plan", MAX_PATH_POSES), dtype=float),
                   _points(e.extra.get("goals"), "goals", 1000))


class GoalHandler:
    """See the module docstring. A plan or goal it cannot use raises ValueError (or the global
    planner's NoPathError): the caller drops and counts it."""

    def __init__(self, core: PlannerCore, replan: bool = False, replan_period: float = 1.0):
        self.core = core
        self.replan, self.replan_period = replan, replan_period
        self.costmap = Costmap(core.profile.radius)
        self.no_plan: str | None = None           # why the goals cannot be reached, once they cannot
        self.failing_since: float | None = None   # the first of the replans failing in a row
        self.run: RunStart | None = None          # the run followed
        self.pending: dict[int, RunStart] = {}    # lockstep: runs started whose first state is yet to come
        self.followed: np.ndarray | None = None   # the last plan given from outside (not a replan)
        self.goal: tuple[float, float] | None = None   # the last goal message taken
        self.last_replan = -math.inf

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

    def _follow(self, plan: np.ndarray, goals) -> None:
        self.followed, self.goal = plan, None
        self.core.set_plan(plan, goals)
        # a run replans the same whatever ran before it
        self.last_replan, self.failing_since, self.no_plan = -math.inf, None, None
        self.costmap.reset()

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
        # The planner holds no map (walls are the sim's): on free space navfn's path is the straight one.
        plan = global_planner.plan("straight", None, [], [tuple(position), goal], inflation=self.core.profile.radius)
        self._follow(plan, [goal])
        self.goal = goal

    def maybe_replan(self, now: float, pose, scan: Scan) -> None:
        """Mark the scan in the costmap; every ``replan_period`` (on the clock of ``now``) plan again,
        from the robot through the goals left, if the followed plan runs through a lethal cell. Replans
        failing for :data:`NO_PLAN_AFTER_S` set :attr:`no_plan`."""
        c = self.core
        if not self.replan or c.plan is None or self.no_plan is not None:
            return
        self.costmap.update(pose, scan)
        if now - self.last_replan < self.replan_period:
            return
        self.last_replan = now
        ahead = c.plan[closest_point_on_path(c.plan, pose[:2])[1] + 1:]
        ahead = ahead[np.hypot(*(ahead - np.asarray(pose[:2])).T) > 2 * self.costmap.inflation]
        if not self.costmap.blocked(ahead):
            self.failing_since = None
            return
        goals = c.goals[c.goal_checker.index:]
        try:
            plan = plan_on_costmap(self.costmap, pose, goals)
        except global_planner.NoPathError as e:
            self.failing_since = now if self.failing_since is None else self.failing_since
            if now - self.failing_since >= NO_PLAN_AFTER_S:
                self.no_plan = f"no path to goal ({goals[-1][0]:.3g}, {goals[-1][1]:.3g}) for {NO_PLAN_AFTER_S:g} s: {e}"
            return
        self.failing_since = None
        c.replace_plan(plan)
