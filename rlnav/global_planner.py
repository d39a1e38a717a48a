"""Global planners on the static map (the scenario's walls only; obstacles are NOT in the map, as in
the paper). Both return waypoints 0.2 m apart (paper, Sect. 4).

- ``straight``: the straight segments start -> goal 1 -> goal 2 ...
- ``navfn``: A* on an 8-connected occupancy grid of the walls inflated by the robot radius, then
  string-pulled (line-of-sight shortcuts, as navfn's gradient descent smooths its potential) and
  resampled. With no walls in the way it gives the straight line, like navfn in the paper's empty world.
"""

from __future__ import annotations

import heapq
import math

import numpy as np

from rlnav.geometry import resample_polyline
from rlnav.scenario import Wall

SPACING = 0.2       # m between waypoints (paper, Sect. 4)
RESOLUTION = 0.05   # m per grid cell (navfn/costmap default)


class NoPathError(RuntimeError):
    pass


def straight(points) -> np.ndarray:
    return _chain(points, lambda a, b: np.array([a, b]))


def _chain(points, leg) -> np.ndarray:
    out = [np.asarray(points[0], dtype=float)[None]]
    for a, b in zip(points[:-1], points[1:]):
        out.append(leg(np.asarray(a, float), np.asarray(b, float))[1:])
    return resample_polyline(np.concatenate(out), SPACING)


class GridMap:
    """Occupancy grid of the walls, inflated by ``inflation`` metres."""

    def __init__(self, bounds, walls: list[Wall], inflation: float, resolution: float = RESOLUTION):
        (x0, y0), (x1, y1) = bounds
        self.origin = np.array([x0, y0])
        self.res = resolution
        self.nx, self.ny = int(math.ceil((x1 - x0) / resolution)), int(math.ceil((y1 - y0) / resolution))
        xs = x0 + (np.arange(self.nx) + 0.5) * resolution
        ys = y0 + (np.arange(self.ny) + 0.5) * resolution
        X, Y = np.meshgrid(xs, ys, indexing="ij")
        occ = np.zeros((self.nx, self.ny), dtype=bool)
        for w in walls:
            c, s = math.cos(w.yaw), math.sin(w.yaw)
            dx, dy = X - w.position[0], Y - w.position[1]
            lx, ly = np.abs(c * dx + s * dy), np.abs(-s * dx + c * dy)
            qx, qy = lx - w.size[0] / 2, ly - w.size[1] / 2
            dist = np.hypot(np.maximum(qx, 0), np.maximum(qy, 0)) + np.minimum(np.maximum(qx, qy), 0)
            occ |= dist <= inflation
        self.occ = occ

    def cell(self, p) -> tuple[int, int]:
        i, j = ((np.asarray(p) - self.origin) / self.res).astype(int)
        return int(np.clip(i, 0, self.nx - 1)), int(np.clip(j, 0, self.ny - 1))

    def point(self, c) -> np.ndarray:
        return self.origin + (np.asarray(c, dtype=float) + 0.5) * self.res

    def free_line(self, a, b) -> bool:
        n = int(max(abs(b[0] - a[0]), abs(b[1] - a[1]))) + 1
        ii = np.rint(np.linspace(a[0], b[0], n + 1)).astype(int)
        jj = np.rint(np.linspace(a[1], b[1], n + 1)).astype(int)
        return not self.occ[ii, jj].any()


def astar(grid: GridMap, start, goal) -> np.ndarray:
    s, g = grid.cell(start), grid.cell(goal)
    if grid.occ[g]:
        raise NoPathError(f"goal {tuple(np.round(goal, 2))} lies inside a wall")
    occ = grid.occ.copy()
    occ[s] = False  # a start touching the inflation must still be able to leave
    if grid.free_line(s, g) or (not occ[s] and _line_free(occ, s, g)):
        cells = [s, g]
    else:
        cells = _search(occ, s, g)
        cells = _string_pull(occ, cells)
    pts = [grid.point(c) for c in cells]
    pts[0], pts[-1] = np.asarray(start, float), np.asarray(goal, float)
    return np.array(pts)


def _line_free(occ, a, b) -> bool:
    n = int(max(abs(b[0] - a[0]), abs(b[1] - a[1]))) + 1
    ii = np.rint(np.linspace(a[0], b[0], n + 1)).astype(int)
    jj = np.rint(np.linspace(a[1], b[1], n + 1)).astype(int)
    return not occ[ii, jj].any()


_MOVES = [(1, 0, 1.0), (-1, 0, 1.0), (0, 1, 1.0), (0, -1, 1.0),
          (1, 1, math.sqrt(2)), (1, -1, math.sqrt(2)), (-1, 1, math.sqrt(2)), (-1, -1, math.sqrt(2))]


def _search(occ, s, g):
    nx, ny = occ.shape
    h = lambda c: math.hypot(c[0] - g[0], c[1] - g[1])
    best = {s: 0.0}
    parent = {s: None}
    openq = [(h(s), 0.0, s)]
    while openq:
        _, cost, c = heapq.heappop(openq)
        if c == g:
            path = []
            while c is not None:
                path.append(c)
                c = parent[c]
            return path[::-1]
        if cost > best.get(c, math.inf):
            continue
        for dx, dy, w in _MOVES:
            n = (c[0] + dx, c[1] + dy)
            if not (0 <= n[0] < nx and 0 <= n[1] < ny) or occ[n]:
                continue
            nc = cost + w
            if nc < best.get(n, math.inf):
                best[n] = nc
                parent[n] = c
                heapq.heappush(openq, (nc + h(n), nc, n))
    raise NoPathError("no path between start and goal on the map")


def _string_pull(occ, cells):
    out = [cells[0]]
    i = 0
    while i < len(cells) - 1:
        j = len(cells) - 1
        while j > i + 1 and not _line_free(occ, cells[i], cells[j]):
            j -= 1
        out.append(cells[j])
        i = j
    return out


def plan_on_grid(grid: GridMap, points) -> np.ndarray:
    """A* on ``grid`` from the first point through the others, string-pulled and resampled."""
    return _chain(points, lambda a, b: astar(grid, a, b))


def navfn(bounds, walls: list[Wall], points, inflation: float) -> np.ndarray:
    return plan_on_grid(GridMap(bounds, walls, inflation), points)


def plan(kind: str, bounds, walls, points, inflation: float) -> np.ndarray:
    """Plan through ``points`` (start, goal 1, goal 2 ...) with the scenario's global planner."""
    if kind == "straight":
        return straight(points)
    if kind == "navfn":
        return navfn(bounds, walls, points, inflation)
    raise ValueError(f"unknown global planner {kind!r}; known: navfn, straight")
