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


def _seg_intersections(P: np.ndarray, Q: np.ndarray):
    """All proper crossings between polyline P and polyline Q: (i, tp, j, tq, point)."""
    out = []
    for i in range(len(P) - 1):
        p, r = P[i], P[i + 1] - P[i]
        qa, qb = Q[:-1], Q[1:]
        s = qb - qa
        denom = r[0] * s[:, 1] - r[1] * s[:, 0]
        ok = np.abs(denom) > 1e-12
        qp = qa - p
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (qp[:, 0] * s[:, 1] - qp[:, 1] * s[:, 0]) / denom
            u = (qp[:, 0] * r[1] - qp[:, 1] * r[0]) / denom
        hit = ok & (t >= 0) & (t < 1) & (u >= 0) & (u < 1)
        for j in np.nonzero(hit)[0]:
            out.append((i, float(t[j]), int(j), float(u[j]), p + r * t[j]))
    return out


def _shoelace(poly: np.ndarray) -> float:
    x, y = poly[:, 0], poly[:, 1]
    return 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))


def area_between_paths(planned, executed) -> float:
    """Sum of the absolute areas of the regions enclosed between two polylines (paper's Table 3).

    The executed path is projected onto the planned one; between two consecutive crossings of the
    polylines (and the start and end, closed by straight segments to the planned path) each region is
    a simple polygon whose absolute shoelace area is counted positive."""
    P = np.asarray(planned, dtype=float).reshape(-1, 2)
    E = np.asarray(executed, dtype=float).reshape(-1, 2)
    if len(P) < 2 or len(E) < 2:
        return 0.0
    # Cut points along E: its ends and every crossing with P, each with its arc position on P.
    _, _, s0, _ = closest_point_on_path(P, E[0])
    _, _, s1, _ = closest_point_on_path(P, E[-1])
    Pl = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(P, axis=0), axis=1))])
    cuts = [(0, 0.0, s0, E[0])]
    for (j, tq, i, tp, pt) in _seg_intersections(E, P):
        cuts.append((j, tq, Pl[i] + tp * (Pl[i + 1] - Pl[i]), pt))
    cuts.append((len(E) - 2, 1.0, s1, E[-1]))
    cuts.sort(key=lambda c: c[0] + c[1])
    total = 0.0
    for (ja, ta, sa, pa), (jb, tb, sb, pb) in zip(cuts[:-1], cuts[1:]):
        # executed piece from cut a to cut b
        piece = [pa] + [E[k] for k in range(ja + 1, jb + 1)] + [pb]
        # planned piece from arc sb back to arc sa
        lo, hi = sorted((sa, sb))
        inner = [P[k] for k in range(len(P)) if lo < Pl[k] < hi]
        back = [point_at_arclength(P, lo)] + inner + [point_at_arclength(P, hi)]
        if sb > sa:
            back = back[::-1]
        poly = np.array(piece + back)
        if len(poly) >= 3:
            total += _shoelace(poly)
    return total
