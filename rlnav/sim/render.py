"""The world seen from above as an RGB image (numpy only): what ``NavigationEnv(render_mode="rgb_array")``
returns each frame. Walls dark grey, obstacles orange, the global path blue, the goals green (their
tolerance circle), the lidar's hits red dots, the robot a black disc with a white heading line."""

from __future__ import annotations

import math

import numpy as np

WALL, OBSTACLE, PATH, GOAL, SCAN, ROBOT, HEADING = (
    (90, 90, 90), (240, 150, 40), (40, 90, 220), (40, 170, 70), (220, 30, 30), (20, 20, 20), (255, 255, 255))
BACKGROUND = 250


class TopView:
    """Pixels of one scenario's bounds, ``size`` pixels along its longer side (both sides even, as
    video encoders want)."""

    def __init__(self, bounds, size: int = 480):
        (x0, y0), (x1, y1) = bounds
        self.x0, self.y1 = float(x0), float(y1)
        self.res = max(x1 - x0, y1 - y0) / size                 # metres a pixel
        self.w = 2 * math.ceil((x1 - x0) / self.res / 2)
        self.h = 2 * math.ceil((y1 - y0) / self.res / 2)
        self.xs = self.x0 + (np.arange(self.w) + 0.5) * self.res   # pixel centres
        self.ys = self.y1 - (np.arange(self.h) + 0.5) * self.res

    def _window(self, x, y, r):
        """Rows and columns of the pixels within ``r`` of (x, y), as slices, and their centres."""
        c0, c1 = (np.clip([(x - r - self.x0) / self.res, (x + r - self.x0) / self.res + 1], 0, self.w)).astype(int)
        r0, r1 = (np.clip([(self.y1 - y - r) / self.res, (self.y1 - y + r) / self.res + 1], 0, self.h)).astype(int)
        return slice(r0, r1), slice(c0, c1), self.xs[c0:c1][None, :], self.ys[r0:r1][:, None]

    def box(self, img, x, y, sx, sy, yaw, color) -> None:
        rs, cs, X, Y = self._window(x, y, math.hypot(sx, sy) / 2)
        c, s = math.cos(yaw), math.sin(yaw)
        u, v = (X - x) * c + (Y - y) * s, -(X - x) * s + (Y - y) * c
        img[rs, cs][(np.abs(u) <= sx / 2) & (np.abs(v) <= sy / 2)] = color

    def disc(self, img, x, y, r, color, ring: float = 0.0) -> None:
        """A filled disc, or a ring ``ring`` metres wide."""
        rs, cs, X, Y = self._window(x, y, r)
        d2 = (X - x) ** 2 + (Y - y) ** 2
        mask = d2 <= r * r if not ring else (d2 <= r * r) & (d2 >= (r - ring) ** 2)
        img[rs, cs][mask] = color

    def points(self, img, pts, color, radius_px: int = 1) -> None:
        pts = np.asarray(pts, dtype=float).reshape(-1, 2)
        cols = ((pts[:, 0] - self.x0) / self.res).astype(int)
        rows = ((self.y1 - pts[:, 1]) / self.res).astype(int)
        for dr in range(-radius_px + 1, radius_px):
            for dc in range(-radius_px + 1, radius_px):
                r, c = rows + dr, cols + dc
                ok = (r >= 0) & (r < self.h) & (c >= 0) & (c < self.w)
                img[r[ok], c[ok]] = color

    def line(self, img, pts, color, radius_px: int = 2) -> None:
        """A polyline through ``pts`` ((N, 2) metres), drawn as points half a pixel apart."""
        pts = np.asarray(pts, dtype=float).reshape(-1, 2)
        if len(pts) < 2:
            return self.points(img, pts, color, radius_px)
        seg = np.diff(pts, axis=0)
        n = np.maximum(1, np.ceil(np.hypot(seg[:, 0], seg[:, 1]) / (self.res / 2))).astype(int)
        t = np.concatenate([np.arange(k) / k for k in n])
        i = np.repeat(np.arange(len(seg)), n)
        self.points(img, np.vstack([pts[i] + seg[i] * t[:, None], pts[-1:]]), color, radius_px)

    def draw(self, world, plan=None, scan=None) -> np.ndarray:
        """The frame of ``world`` (a :class:`rlnav.sim.world.World`): its walls always; the run's
        obstacles, goals and robot once it is reset; ``plan`` ((N, 2)) and ``scan`` (a Scan from the
        robot's lidar) when given."""
        img = np.full((self.h, self.w, 3), BACKGROUND, dtype=np.uint8)
        for wl in world.scenario.walls:
            self.box(img, *wl.position, wl.size[0], wl.size[1], wl.yaw, WALL)
        if world.setup is None:
            return img
        for o, (x, y) in zip(world.setup.obstacles, world.obstacle_positions()):
            self.box(img, x, y, o.size[0], o.size[1], 0.0, OBSTACLE)
        if plan is not None:
            self.line(img, plan, PATH)
        tol = world.scenario.goal_tolerance
        for gx, gy in world.goals:
            self.disc(img, gx, gy, tol, GOAL, ring=max(self.res * 2, tol / 4))
        if scan is not None:
            r = np.asarray(scan.ranges, dtype=float)
            a = world.yaw + scan.angle_min + scan.angle_increment * np.arange(len(r))
            hit = np.isfinite(r) & (r < scan.range_max)
            self.points(img, np.c_[world.x + r[hit] * np.cos(a[hit]), world.y + r[hit] * np.sin(a[hit])], SCAN)
        rad = max(world.profile.radius, 3 * self.res)          # seen at any scale
        self.disc(img, world.x, world.y, rad, ROBOT)
        self.line(img, [(world.x, world.y), (world.x + rad * math.cos(world.yaw), world.y + rad * math.sin(world.yaw))],
                  HEADING, 1)
        return img
