"""A rolling costmap from the lidar, as Nav2's obstacle and inflation layers build one, free of I/O.

The grid is a square window centred on the robot that moves with it by whole cells (Nav2's
``rolling_window``: marks that leave the window are forgotten). Each scan first clears the cells its
beams pass through (raytracing, so a walker who has moved on stops blocking), then marks the cells its
returns fall in; a beam with no return clears up to ``raytrace_range``. :meth:`Costmap.lethal` is the
marks inflated by the robot's radius: a cell there is one the robot's centre cannot take.
Everything is on the scan's own numbers, so the same scans give the same map.

A replan searches the costmap over the map's static layer (:class:`StaticLayer`: its walls, inflated
alike), as Nav2's global costmap puts its obstacle layer over the map's: without it, space the lidar has
not seen is free, and a replan in a building runs through the walls beyond the window.
"""

from __future__ import annotations

import math

import numpy as np

from rlnav import global_planner
from rlnav.geometry import closest_point_on_path, resample_polyline
from rlnav.messages import Scan

NO_PLAN_AFTER_S = 5.0         # replans failing this long in a row: the goals cannot be reached
KEEPOUT_RADIUS_M = 0.3        # what a dead end marks: a gap between two obstacles and its mouth


def _disk(radius: float, res: float) -> list[tuple[int, int]]:
    r = int(math.ceil(radius / res))
    return [(i, j) for i in range(-r, r + 1) for j in range(-r, r + 1) if math.hypot(i, j) * res <= radius]


def _shift(a: np.ndarray, di: int, dj: int) -> np.ndarray:
    """``a`` moved by (di, dj) cells; what comes in is False."""
    out = np.zeros_like(a)
    n, m = a.shape
    if abs(di) < n and abs(dj) < m:
        out[max(di, 0):n + min(di, 0), max(dj, 0):m + min(dj, 0)] = \
            a[max(-di, 0):n + min(-di, 0), max(-dj, 0):m + min(-dj, 0)]
    return out


class Costmap:
    """``size`` m across at ``resolution`` m a cell, marks inflated by ``inflation`` m."""

    def __init__(self, inflation: float, size: float = 8.0, resolution: float = 0.05,
                 raytrace_range: float = 3.0):
        if not (inflation >= 0 and size > 0 and resolution > 0 and raytrace_range > 0):
            raise ValueError("a costmap needs inflation >= 0 and a positive size, resolution and raytrace range")
        self.res, self.n = resolution, int(round(size / resolution))
        self.inflation, self.raytrace_range = inflation, raytrace_range
        self.marks = np.zeros((self.n, self.n), dtype=bool)
        self.corner = None                 # cell index (world) of the grid's [0, 0]
        self._disk = _disk(inflation, resolution)
        # what a plan may not run through: the inflation less a cell, so that a plan that keeps to the
        # edge of the inflation (as A* around an obstacle does) is not taken for one that hits it
        self._blocking_disk = _disk(max(inflation - resolution, 0.0), resolution)
        self._steps = np.arange(0.0, raytrace_range, resolution / 2)   # samples along a beam, two a cell

    def reset(self) -> None:
        self.marks[:] = False
        self.corner = None

    @property
    def origin(self) -> np.ndarray:
        """The world position of the grid's lower-left corner."""
        return np.asarray(self.corner, dtype=float) * self.res

    def _recentre(self, x: float, y: float) -> None:
        corner = (math.floor(x / self.res) - self.n // 2, math.floor(y / self.res) - self.n // 2)
        if self.corner is not None and corner != self.corner:
            self.marks = _shift(self.marks, self.corner[0] - corner[0], self.corner[1] - corner[1])
        self.corner = corner

    def _cells(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Grid indices of world points, only those inside the window."""
        i = np.floor(x / self.res).astype(np.int64) - self.corner[0]
        j = np.floor(y / self.res).astype(np.int64) - self.corner[1]
        ok = (i >= 0) & (i < self.n) & (j >= 0) & (j < self.n)
        return i[ok], j[ok]

    def update(self, pose, scan: Scan) -> None:
        """Clear along every beam, then mark its return (a return beyond the window only clears)."""
        x, y, yaw = pose
        self._recentre(x, y)
        r = np.asarray(scan.ranges, dtype=np.float64)
        hit = np.isfinite(r) & (r >= scan.range_min) & (r < scan.range_max)
        a = scan.angles() + yaw
        c, s = np.cos(a), np.sin(a)
        # a beam clears up to one cell short of its return, or raytrace_range without one
        reach = np.clip(np.where(hit, r - self.res, self.raytrace_range), 0.0, self.raytrace_range)
        t = np.minimum(self._steps[None, :], reach[:, None])       # past its reach a beam repeats its end
        self.marks[self._cells(x + t * c[:, None], y + t * s[:, None])] = False
        self.marks[self._cells(x + r[hit] * c[hit], y + r[hit] * s[hit])] = True

    def lethal(self, disk=None) -> np.ndarray:
        """The marks inflated by the robot's radius (bool, [i, j] = x, y)."""
        out = self.marks.copy()
        for di, dj in self._disk if disk is None else disk:
            if di or dj:
                out |= _shift(self.marks, di, dj)
        return out

    def blocked(self, points) -> bool:
        """Whether any of ``points`` (world (x, y)) lies within the inflation, less a cell, of a mark."""
        p = np.asarray(points, dtype=float).reshape(-1, 2)
        i, j = self._cells(p[:, 0], p[:, 1])
        return bool(self.lethal(self._blocking_disk)[i, j].any()) if len(i) else False


class StaticLayer:
    """The map's walls on the costmap's cells (whole multiples of its resolution), inflated by its
    inflation: what a replan keeps off beyond what the lidar has marked."""

    def __init__(self, walls, costmap: Costmap, bounds=None):
        res = costmap.res
        if bounds is None:                      # the walls' own extent, each turned by its yaw
            ext = np.array([[w.position[0], w.position[1], *global_planner.half_extent(w)] for w in walls])
            bounds = (tuple((ext[:, :2] - ext[:, 2:]).min(axis=0)), tuple((ext[:, :2] + ext[:, 2:]).max(axis=0)))
        (x0, y0), (x1, y1) = bounds
        pad = costmap.inflation + res
        lo = np.floor((np.array([x0, y0]) - pad) / res) * res
        hi = np.ceil((np.array([x1, y1]) + pad) / res) * res
        grid = global_planner.GridMap(((lo[0], lo[1]), (hi[0], hi[1])), list(walls), costmap.inflation, resolution=res)
        self.origin, self.occ = grid.origin, grid.occ


def plan_on_costmap(costmap: Costmap, start, goals, bounds=None, static: StaticLayer | None = None,
                    keepouts=()) -> np.ndarray:
    """A global plan from ``start`` through ``goals`` on the costmap's lethal cells and the ``static``
    layer's (other unknown space is free, as Nav2's with ``track_unknown_space: false``) and, given the
    map's ``bounds`` ((x0, y0), (x1, y1)), inside them, as a global costmap the size of the map keeps it
    (else a path round the clutter can leave the map), off the disks of :data:`KEEPOUT_RADIUS_M` around
    ``keepouts`` ((x, y) points); NoPathError if there is none."""
    pts = np.vstack([np.asarray(start[:2], float), np.asarray(goals, float).reshape(-1, 2)])
    res, o = costmap.res, costmap.origin
    lo = np.minimum(pts.min(axis=0), o)
    hi = np.maximum(pts.max(axis=0), o + costmap.n * res)
    if static is not None:
        lo = np.minimum(lo, static.origin)
        hi = np.maximum(hi, static.origin + np.array(static.occ.shape) * res)
    lo = np.floor((lo - 1.0) / res) * res              # the grid's cells are the costmap's
    hi = hi + 1.0
    grid = global_planner.GridMap(((lo[0], lo[1]), (hi[0], hi[1])), [], 0.0, resolution=res)
    i0, j0 = np.rint((o - lo) / res).astype(int)
    grid.occ[i0:i0 + costmap.n, j0:j0 + costmap.n] = costmap.lethal()
    if static is not None:
        si, sj = np.rint((static.origin - lo) / res).astype(int)
        n, m = static.occ.shape
        grid.occ[si:si + n, sj:sj + m] |= static.occ
    x = lo[0] + (np.arange(grid.nx) + 0.5) * res       # the cells' centres
    y = lo[1] + (np.arange(grid.ny) + 0.5) * res
    if bounds is not None:
        (bx0, by0), (bx1, by1) = bounds
        grid.occ[(x < bx0) | (x > bx1), :] = True
        grid.occ[:, (y < by0) | (y > by1)] = True
    if len(keepouts):
        for kx, ky in keepouts:
            grid.occ |= (x[:, None] - kx) ** 2 + (y[None, :] - ky) ** 2 <= KEEPOUT_RADIUS_M ** 2
    # The robot stands in the inflation of what it passes: it must be able to leave it.
    ci, cj = grid.cell(start[:2])
    r = int(math.ceil(costmap.inflation / res))
    grid.occ[max(ci - r, 0):ci + r + 1, max(cj - r, 0):cj + r + 1] = False
    return global_planner.plan_on_grid(grid, list(pts))


class Replanner:
    """Replanning on a rolling costmap, for the planner's goal handler and the training environment
    alike (rlnav/control/goals.py says how): each scan is marked; every ``period`` seconds on the clock of
    ``now``, a plan that runs through a lethal cell ahead of the robot is planned again, from the robot
    through the goals left.

    ``background``: the search runs in a thread of its own on a copy of the costmap, and its plan is
    handed over by a later step (as Nav2's planner server runs beside its controller): a search takes
    tens to hundreds of milliseconds, longer than a control period, and a real-time loop must not
    wait for it. Lockstep and training keep it in line, so that a run is the same every time.

    :meth:`avoid` marks a dead end (the controller stuck in front of it): the next step plans again
    around it, and so does every replan of the run while a way round exists; where none does, the
    plan goes through it as before."""

    def __init__(self, inflation: float, period: float = 1.0, background: bool = False):
        self.period = period
        self.costmap = Costmap(inflation)
        self.background = background
        self._pool = None
        self._job = None                          # background: the search under way
        self.bounds = None                        # the map's extent, where the run gives one
        self.static: StaticLayer | None = None    # the map's walls, where the run gives them
        self._map = None                          # (bounds, walls) the static layer was made of
        self.reset()

    def set_map(self, bounds, walls=None) -> None:
        """The run's map: its extent (replans stay inside it) and its walls (replans keep off them). The
        same map as the last run's keeps its static layer: runs in one world do not rasterise it again."""
        self.bounds = bounds
        if (bounds, walls) != self._map:
            self.static = StaticLayer(walls, self.costmap, bounds) if walls else None
            self._map = (bounds, walls)

    def reset(self) -> None:
        self.costmap.reset()
        self.last = -math.inf
        self.failing_since: float | None = None   # the first of the replans failing in a row
        self.no_plan: str | None = None           # why the goals cannot be reached, once they cannot
        self._job = None                          # a search for the run before is not this run's
        self.keepouts: list[tuple[float, float]] = []   # the run's dead ends (:meth:`avoid`)
        self._avoided = False                     # a dead end marked since the last step

    def avoid(self, point) -> None:
        """Keep the run's replans off ``point`` (world (x, y)), from the next step on."""
        self.keepouts.append((float(point[0]), float(point[1])))
        self._avoided = True

    def _kept_out(self, points) -> bool:
        if not self.keepouts:
            return False
        d2 = ((points[:, None, :] - np.asarray(self.keepouts)[None]) ** 2).sum(axis=2)
        return bool((d2 <= KEEPOUT_RADIUS_M ** 2).any())

    def _search(self, pose, goals):
        """A plan (or the NoPathError) for ``pose`` and ``goals`` now; None while it runs in the background."""
        if not self.background:
            return _search_or_error(self.costmap, pose, goals, self.bounds, self.static, self.keepouts)
        if self._pool is None:
            import concurrent.futures
            self._pool = concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="replan")
        snapshot = Costmap.__new__(Costmap)
        snapshot.__dict__.update(self.costmap.__dict__, marks=self.costmap.marks.copy())
        self._job = (self._pool.submit(_search_or_error, snapshot, tuple(pose), list(goals), self.bounds, self.static,
                                       list(self.keepouts)), list(goals))
        return None

    def _outcome(self, now: float, goals, found) -> np.ndarray | None:
        result, off_dead_ends = found
        if not off_dead_ends:
            self.keepouts = []                    # no way round them: they are the way, not dead ends
        if isinstance(result, global_planner.NoPathError):
            self.failing_since = now if self.failing_since is None else self.failing_since
            if now - self.failing_since >= NO_PLAN_AFTER_S:
                self.no_plan = f"no path to goal ({goals[-1][0]:.3g}, {goals[-1][1]:.3g}) for {NO_PLAN_AFTER_S:g} s: {result}"
            return None
        self.failing_since = None
        return result

    def step(self, now: float, pose, scan: Scan, plan: np.ndarray, goals) -> np.ndarray | None:
        """The new plan, or None to keep ``plan``; replans failing for :data:`NO_PLAN_AFTER_S` set
        :attr:`no_plan` (and nothing is replanned after)."""
        if self.no_plan is not None:
            return None
        self.costmap.update(pose, scan)
        if self._job is not None:
            job, asked = self._job
            if not job.done():
                return None
            self._job = None
            if asked == list(goals):
                return self._outcome(now, goals, job.result())
            self.last = -math.inf                  # a goal was reached meanwhile: search again
        if now - self.last < self.period and not self._avoided:
            return None
        self.last, avoided, self._avoided = now, self._avoided, False
        # the path on from the robot's closest point, every half cell: a segment between two of the
        # plan's points can cross an obstacle that neither point touches
        _, i, _, here = closest_point_on_path(plan, pose[:2])
        ahead = resample_polyline(np.vstack([here, plan[i + 1:]]), self.costmap.res / 2)
        ahead = ahead[np.hypot(*(ahead - np.asarray(pose[:2])).T) > 2 * self.costmap.inflation]
        if not (avoided or self.costmap.blocked(ahead) or self._kept_out(ahead)):
            self.failing_since = None
            return None
        result = self._search(pose, goals)
        return None if result is None else self._outcome(now, goals, result)


def _search_or_error(costmap: Costmap, pose, goals, bounds, static, keepouts=()):
    """(the plan or the NoPathError, whether it keeps off the dead ends): off them where it can, else
    through them, the only way left."""
    for avoid in ([keepouts, ()] if len(keepouts) else [()]):
        try:
            return plan_on_costmap(costmap, pose, goals, bounds, static, avoid), len(avoid) == len(keepouts)
        except global_planner.NoPathError as e:
            error = e
    return error, False
