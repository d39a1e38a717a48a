"""A rolling costmap from the lidar, as Nav2's obstacle and inflation layers build one, free of I/O.

The grid is a square window centred on the robot that moves with it by whole cells (Nav2's
``rolling_window``: marks that leave the window are forgotten). Each scan first clears the cells its
beams pass through (raytracing, so a walker who has moved on stops blocking), then marks the cells its
returns fall in; a beam with no return clears up to ``raytrace_range``. :meth:`Costmap.lethal` is the
marks inflated by the robot's radius: a cell there is one the robot's centre cannot take.
Everything is on the scan's own numbers, so the same scans give the same map.
"""

from __future__ import annotations

import math

import numpy as np

from rlnav.messages import Scan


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

    def lethal(self) -> np.ndarray:
        """The marks inflated by the robot's radius (bool, [i, j] = x, y)."""
        out = self.marks.copy()
        for di, dj in self._disk:
            if di or dj:
                out |= _shift(self.marks, di, dj)
        return out

    def blocked(self, points) -> bool:
        """Whether any of ``points`` (world (x, y)) lies in a lethal cell of the window."""
        p = np.asarray(points, dtype=float).reshape(-1, 2)
        i, j = self._cells(p[:, 0], p[:, 1])
        return bool(self.lethal()[i, j].any()) if len(i) else False
