"""Plane geometry shared by the simulator, the agents, the planners and the metrics (no I/O)."""

from __future__ import annotations

import math

import numpy as np


def wrap_angle(a):
    """Wrap to [-pi, pi)."""
    return (np.asarray(a) + math.pi) % (2.0 * math.pi) - math.pi if isinstance(a, np.ndarray) \
        else (a + math.pi) % (2.0 * math.pi) - math.pi


def resample_polyline(points, spacing: float = 0.2) -> np.ndarray:
    """Points along a polyline every ``spacing`` metres, first and last point kept."""
    pts = np.asarray(points, dtype=float).reshape(-1, 2)
    if len(pts) < 2:
        return pts.copy()
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    total = s[-1]
    if total <= 0:
        return pts[:1].copy()
    n = max(int(math.ceil(total / spacing - 1e-9)), 1)
    q = np.linspace(0.0, total, n + 1)
    return np.column_stack([np.interp(q, s, pts[:, 0]), np.interp(q, s, pts[:, 1])])


def closest_point_on_path(path: np.ndarray, p) -> tuple[float, int, float, np.ndarray]:
    """Distance from ``p`` to the polyline ``path``; the segment index, the arc length of the closest
    point along the path, and the point itself."""
    path = np.asarray(path, dtype=float)
    p = np.asarray(p, dtype=float)
    if len(path) == 1:
        return float(np.linalg.norm(p - path[0])), 0, 0.0, path[0].copy()
    a, b = path[:-1], path[1:]
    ab = b - a
    L2 = np.einsum("ij,ij->i", ab, ab)
    t = np.clip(np.einsum("ij,ij->i", p - a, ab) / np.where(L2 > 0, L2, 1.0), 0.0, 1.0)
    proj = a + ab * t[:, None]
    d = np.linalg.norm(proj - p, axis=1)
    i = int(np.argmin(d))
    seglen = np.sqrt(L2)
    s = float(np.sum(seglen[:i]) + t[i] * seglen[i])
    return float(d[i]), i, s, proj[i]


def point_at_arclength(path: np.ndarray, s: float) -> np.ndarray:
    path = np.asarray(path, dtype=float)
    if len(path) == 1:
        return path[0].copy()
    seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
    cs = np.concatenate([[0.0], np.cumsum(seg)])
    s = min(max(s, 0.0), cs[-1])
    return np.array([np.interp(s, cs, path[:, 0]), np.interp(s, cs, path[:, 1])])


def path_length(points) -> float:
    pts = np.asarray(points, dtype=float).reshape(-1, 2)
    return float(np.sum(np.linalg.norm(np.diff(pts, axis=0), axis=1))) if len(pts) > 1 else 0.0


def circle_box_distance(cx, cy, r, bx, by, sx, sy, yaw=0.0) -> float:
    """Signed distance from a circle (centre, radius) to an oriented rectangle (centre, size, yaw)."""
    c, s = math.cos(yaw), math.sin(yaw)
    dx, dy = cx - bx, cy - by
    lx, ly = c * dx + s * dy, -s * dx + c * dy
    qx, qy = abs(lx) - sx / 2.0, abs(ly) - sy / 2.0
    outside = math.hypot(max(qx, 0.0), max(qy, 0.0))
    inside = min(max(qx, qy), 0.0)
    return outside + inside - r


# ---------------------------------------------------------------- area between two paths


def area_between_paths(planned, executed) -> float:
    """The area between the planned and the executed path (the paper's Table 3): the union of the
    regions the two curves enclose, the executed path's ends joined to their closest points on the plan.

    Both curves are noded at every crossing, their own included, and polygonized; each face counts
    once, so a loop that crosses itself or the plan (a detour behind a box) is neither counted twice
    nor cancelled, as a signed sum of pieces would be."""
    import shapely          # here: the metrics' alone (the sim extra), not a robot's planner
    P = np.asarray(planned, dtype=float).reshape(-1, 2)
    E = np.asarray(executed, dtype=float).reshape(-1, 2)
    if len(P) < 2 or len(E) < 2:
        return 0.0
    joins = [np.array([e, closest_point_on_path(P, e)[3]]) for e in (E[0], E[-1])]
    curves = [shapely.LineString(c) for c in (P, E, *joins) if np.ptp(c, axis=0).any()]
    faces = shapely.get_parts(shapely.polygonize(shapely.get_parts(shapely.union_all(curves))))
    return float(shapely.union_all(faces).area) if len(faces) else 0.0
