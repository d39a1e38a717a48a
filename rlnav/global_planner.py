"""Global planners on the static map (the scenario's walls only; obstacles are NOT in the map, as in
the paper). Both return waypoints 0.2 m apart (paper, Sect. 4).

- ``straight``: the straight segments start -> goal 1 -> goal 2 ...
- ``navfn``: A* on an 8-connected occupancy grid of the walls inflated by the robot radius, then
  string-pulled (line-of-sight shortcuts, as navfn's gradient descent smooths its potential) and
  resampled. With no walls in the way it gives the straight line, like navfn in the paper's empty world.
  Near walls it keeps its distance, as navfn does on Nav2's inflation layer: a step costs more the
  less clearance its cell has beyond the robot's radius (up to :data:`CLEARANCE` m), and a shortcut
  may not come closer to a wall than the A* path it replaces did. So a path runs down the middle of a
  door or a corridor and rounds a corner at a distance, rather than grazing the jambs: what a local
  planner following it needs.
"""

from __future__ import annotations

import heapq
import math

import numpy as np

from rlnav.geometry import resample_polyline
from rlnav.scenario import Wall

SPACING = 0.2       # m between waypoints (paper, Sect. 4)
RESOLUTION = 0.05   # m per grid cell (navfn/costmap default)
CLEARANCE = 0.3     # m beyond the robot's radius within which a cell costs more (Nav2's inflation radius
                    # 0.55 m less the Burger's 0.105 m and a margin)
CLEARANCE_COST = 3.0  # a step on the inflation's edge costs this much more than one in the open


class NoPathError(RuntimeError):
    pass


def straight(points) -> np.ndarray:
    return _chain(points, lambda a, b: np.array([a, b]))


def _chain(points, leg) -> np.ndarray:
    out = [np.asarray(points[0], dtype=float)[None]]
    for a, b in zip(points[:-1], points[1:]):
        out.append(leg(np.asarray(a, float), np.asarray(b, float))[1:])
    return resample_polyline(np.concatenate(out), SPACING)


def half_extent(w: Wall) -> tuple[float, float]:
    """Half the sides of the axis-aligned box around wall ``w`` (rotated by its yaw)."""
    c, s = abs(math.cos(w.yaw)), abs(math.sin(w.yaw))
    return (c * w.size[0] + s * w.size[1]) / 2, (s * w.size[0] + c * w.size[1]) / 2


class GridMap:
    """Occupancy grid of the walls, inflated by ``inflation`` metres."""

    def __init__(self, bounds, walls: list[Wall], inflation: float, resolution: float = RESOLUTION):
        (x0, y0), (x1, y1) = bounds
        self.origin = np.array([x0, y0])
        self.res = resolution
        self.nx, self.ny = int(math.ceil((x1 - x0) / resolution)), int(math.ceil((y1 - y0) / resolution))
        xs = x0 + (np.arange(self.nx) + 0.5) * resolution
        ys = y0 + (np.arange(self.ny) + 0.5) * resolution
        occ = np.zeros((self.nx, self.ny), dtype=bool)
        for w in walls:
            c, s = math.cos(w.yaw), math.sin(w.yaw)
            # only the cells near the wall can be within its inflation: a map of many walls stays cheap
            reach = [h + inflation + resolution for h in half_extent(w)]
            i = slice(*np.searchsorted(xs, [w.position[0] - reach[0], w.position[0] + reach[0]]))
            j = slice(*np.searchsorted(ys, [w.position[1] - reach[1], w.position[1] + reach[1]]))
            X, Y = np.meshgrid(xs[i], ys[j], indexing="ij")
            dx, dy = X - w.position[0], Y - w.position[1]
            lx, ly = np.abs(c * dx + s * dy), np.abs(-s * dx + c * dy)
            qx, qy = lx - w.size[0] / 2, ly - w.size[1] / 2
            dist = np.hypot(np.maximum(qx, 0), np.maximum(qy, 0)) + np.minimum(np.maximum(qx, qy), 0)
            occ[i, j] |= dist <= inflation
        self.occ = occ

    def cell(self, p) -> tuple[int, int]:
        i, j = ((np.asarray(p) - self.origin) / self.res).astype(int)
        return int(np.clip(i, 0, self.nx - 1)), int(np.clip(j, 0, self.ny - 1))

    def point(self, c) -> np.ndarray:
        return self.origin + (np.asarray(c, dtype=float) + 0.5) * self.res


def proximity(occ: np.ndarray, res: float, clearance: float) -> np.ndarray:
    """Per cell, how close it is to ``occ`` within ``clearance`` m: 1 next to it, 0 at ``clearance`` or
    farther (squared, so the cost falls off as Nav2's does); the grid's distance counted in 8-connected
    rings, within a cell of the true one."""
    n = int(math.ceil(clearance / res))
    near = np.zeros(occ.shape)
    reached = occ.copy()
    for k in range(1, n + 1):
        p = np.pad(reached, 1)
        grown = p[1:-1, 1:-1] | p[:-2, 1:-1] | p[2:, 1:-1] | p[1:-1, :-2] | p[1:-1, 2:] \
            | p[:-2, :-2] | p[:-2, 2:] | p[2:, :-2] | p[2:, 2:]
        near[grown & ~reached] = (1.0 - (k - 1) / n) ** 2
        reached = grown
    return near


def astar(grid: GridMap, start, goal, clearance: float = CLEARANCE) -> np.ndarray:
    """Cells' centres from ``start`` to ``goal`` (which stay exact); ``clearance`` 0: the shortest way."""
    s, g = grid.cell(start), grid.cell(goal)
    if grid.occ[g]:
        raise NoPathError(f"goal {tuple(np.round(goal, 2))} lies inside a wall")
    occ = grid.occ.copy()
    occ[s] = False  # a start touching the inflation must still be able to leave
    near = proximity(grid.occ, grid.res, clearance)
    if _line_ok(occ, near, s, g, 0.0):
        cells = [s, g]
    else:
        cells = _search(occ, near, s, g)
        cells = _string_pull(occ, near, cells)
    pts = [grid.point(c) for c in cells]
    pts[0], pts[-1] = np.asarray(start, float), np.asarray(goal, float)
    return np.array(pts)


def _line(a, b) -> tuple[np.ndarray, np.ndarray]:
    n = int(max(abs(b[0] - a[0]), abs(b[1] - a[1]))) + 1
    return np.rint(np.linspace(a[0], b[0], n + 1)).astype(int), np.rint(np.linspace(a[1], b[1], n + 1)).astype(int)


def _line_ok(occ, near, a, b, limit: float) -> bool:
    """The straight line from cell ``a`` to ``b`` is free and nowhere nearer a wall than ``limit``."""
    ii, jj = _line(a, b)
    return not occ[ii, jj].any() and not (near[ii, jj] > limit + 1e-12).any()


_MOVES = [(1, 0, 1.0), (-1, 0, 1.0), (0, 1, 1.0), (0, -1, 1.0),
          (1, 1, math.sqrt(2)), (1, -1, math.sqrt(2)), (-1, 1, math.sqrt(2)), (-1, -1, math.sqrt(2))]


def _search(occ, near, s, g):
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
            nc = cost + w * (1.0 + CLEARANCE_COST * near[n])
            if nc < best.get(n, math.inf):
                best[n] = nc
                parent[n] = c
                heapq.heappush(openq, (nc + h(n), nc, n))
    raise NoPathError("no path between start and goal on the map")


def _string_pull(occ, near, cells):
    """Line-of-sight shortcuts of the A* cells, each no nearer a wall than the cells it replaces."""
    c = np.asarray(cells)
    along = near[c[:, 0], c[:, 1]]
    out = [cells[0]]
    i = 0
    while i < len(cells) - 1:
        j = len(cells) - 1
        while j > i + 1 and not _line_ok(occ, near, cells[i], cells[j], float(along[i:j + 1].max())):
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
