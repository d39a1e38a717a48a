"""The agents' state: the paper's 14 discretised values (Sect. 3, Table 1), plus optional extras.

Value by value (paper, Sect. 3 and Figs. 1-2), in this order:

0. ``angle``: the angle between the robot's heading and the vector from the robot to the *lookahead
   point* (the point of the global path ``lookahead`` metres past the robot's closest point, or the
   path's end), wrapped to [-pi, pi), at 0.35 rad resolution. Bins are centred on 0 (``0.35 *
   round(a / 0.35)``), so "heading straight at the lookahead point" is one state and the encoding is
   left/right symmetric; the paper does not say where its bin edges lie.
1. ``path_distance``: the distance to the closest point of the global path, at 0.2 m resolution
   (``0.2 * floor(d / 0.2)``), clipped at ``max_path_distance`` (3 m: farther ends the episode).
2-13. ``sector_k``: the minimum lidar range in each of 12 equal sectors, discretised by Table 1
   (each band's lower edge plus a whole number of its resolution; see :func:`quantise_range`). Sector 0
   is centred straight ahead, ``[-15 deg, +15 deg)``, and they go counter-clockwise (REP-103): sector
   k covers ``[30k - 15, 30k + 15)`` degrees, so sector 3 is the left side, 6 behind, 9 the right. A
   beam on a boundary belongs to the sector counter-clockwise of it. No return (inf, NaN, at or above
   ``range_max``) reads ``range_max``: the range of the lidar the model was trained with.

Optional extras (the paper's future work and its scenario-1a failure, all off in the paper's config):

- ``goal_features``: the distance to the current goal (0.2 m resolution, clipped at 10 m) and its
  bearing relative to the heading (0.35 rad, centred bins), after the 14 values;
- ``motion_features``: for each sector, the obstacle's own radial speed, estimated as the change of that
  sector's (unquantised) minimum range over one control period plus what the robot's own motion
  explains (a static point at bearing phi closes at ``v * cos(phi)``), at 0.1 m/s resolution, clipped
  at +-1 m/s; positive = moving away.
- ``path_features``: the signed distance to the path (m, positive when the path lies to the robot's
  right, i.e. the robot is left of it, REP-103) and the heading relative to the path's direction at the
  closest point (rad), after the motion features; unquantised they resolve what the unsigned distance
  and the lookahead angle leave open (which side of the path the robot is on, and how steeply it is
  closing on it), which a smooth merge back onto the path needs.
- ``path_points``: the global path ahead as that many points ``path_spacing`` metres apart along it
  past the closest point (the path's end repeats), each as (x, y) in the robot's frame (x ahead, y
  left), after the path features. One lookahead angle says where the path goes 1 m on; the points say
  how it bends on the way (a corridor's turn, a door in a wall), which a robot among walls must follow
  closely rather than cut.

The encoder is numpy only (a robot runs it without torch). :meth:`Encoder.encode` returns the
physical, quantised values (radians, metres, m/s); networks multiply them by :attr:`Encoder.scale`
first, and tabular Q-learning keys on :meth:`Encoder.key` (the integer bin indices).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from dataclasses import dataclass

import numpy as np

from rlnav.geometry import wrap_angle

# Table 1 of the paper: (min distance, max distance, resolution) in metres; the last band runs to
# the lidar's maximum range.
TABLE1 = ((0.0, 0.2, 0.05), (0.2, 1.0, 0.1), (1.0, 5.0, 0.5), (5.0, 15.0, 1.0), (15.0, math.inf, 5.0))

_EPS = 1e-9          # float guard on bin edges: 0.3 / 0.1 is 2.9999999999999996 in binary


def checked_fields(cls, d: dict, what: str) -> dict:
    """A copy of ``d`` for ``cls(**d)``, refusing fields the dataclass does not have (a config from a
    model file or the bus is untrusted)."""
    unknown = set(d) - {f.name for f in dataclasses.fields(cls)}
    if unknown:
        raise ValueError(f"{what}: unknown field(s) {sorted(unknown)}")
    return dict(d)


@dataclass(frozen=True)
class EncodingConfig:
    """How a (pose, scan, path) becomes the agent's state; stored in every model file."""
    lookahead: float = 1.0               # m along the path past the closest point (not given in the paper)
    angle_resolution: float = 0.35       # rad (paper, Sect. 3)
    distance_resolution: float = 0.2     # m (paper, Sect. 3)
    max_path_distance: float = 3.0       # m: farther from the path ends the episode (paper, Sect. 3)
    sectors: int = 12                    # equal lidar sectors (paper, Fig. 2)
    range_max: float = 3.5               # m: the trained lidar's range (LDS-01); no return reads this
    bands: tuple = TABLE1                # Table 1
    quantise: bool = True                # False: the same values unquantised (an option for DQN)
    goal_features: bool = False          # + goal distance and bearing
    motion_features: bool = False        # + per-sector obstacle radial speed
    path_features: bool = False          # + signed path offset and heading relative to the path
    path_points: int = 0                 # + this many points of the path ahead, in the robot's frame
    path_spacing: float = 0.3            # m between two path points along the path
    goal_distance_max: float = 10.0      # m, clip of the goal distance feature
    motion_resolution: float = 0.1       # m/s
    motion_max: float = 1.0              # m/s, clip of the motion feature

    @property
    def dim(self) -> int:
        return 2 + self.sectors + (2 if self.goal_features else 0) + (self.sectors if self.motion_features else 0) \
            + (2 if self.path_features else 0) + 2 * self.path_points

    def names(self) -> list[str]:
        n = ["angle", "path_distance"] + [f"sector_{k}" for k in range(self.sectors)]
        if self.goal_features:
            n += ["goal_distance", "goal_bearing"]
        if self.motion_features:
            n += [f"motion_{k}" for k in range(self.sectors)]
        if self.path_features:
            n += ["path_offset", "path_heading"]
        for k in range(self.path_points):
            n += [f"path_x_{k}", f"path_y_{k}"]
        return n

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["bands"] = [[lo, hi if math.isfinite(hi) else None, res] for lo, hi, res in self.bands]
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "EncodingConfig":
        d = checked_fields(cls, d, "encoding")
        if "bands" in d:
            d["bands"] = tuple((float(lo), math.inf if hi is None else float(hi), float(res))
                               for lo, hi, res in d["bands"])
        return cls(**d)


def quantise_range(r, bands=TABLE1, range_max: float = 3.5):
    """Table 1: a range becomes its band's lower edge plus a whole number of the band's resolution.

    ``0.37 -> 0.3`` (band 0.2-1.0 at 0.1), ``1.2 -> 1.0`` (band 1-5 at 0.5), ``0.2 -> 0.2`` (a band's
    lower edge belongs to it). Ranges at or above ``range_max`` (and inf/NaN) read ``range_max``."""
    r = np.asarray(r, dtype=np.float64)
    r = np.where(np.isfinite(r), np.clip(r, 0.0, range_max), range_max)
    out = np.full_like(r, range_max)
    for lo, hi, res in bands:
        m = (r >= lo) & (r < hi) & (r < range_max)
        out = np.where(m, lo + res * np.floor((r - lo) / res + _EPS), out)
    return np.minimum(out, range_max)


@functools.lru_cache(maxsize=16)
def range_levels(bands=TABLE1, range_max: float = 3.5) -> np.ndarray:
    """Every value :func:`quantise_range` can return, ascending (``range_max`` last)."""
    lv = []
    for lo, hi, res in bands:
        j = 0
        while lo + res * j < min(hi, range_max) - _EPS:
            lv.append(round(lo + res * j, 9))
            j += 1
    return np.array(sorted(set(lv + [range_max])))


def range_bin(q, bands=TABLE1, range_max: float = 3.5) -> np.ndarray:
    """Integer index of a quantised range among :func:`range_levels` (0.0 -> 0, 0.05 -> 1, ...)."""
    return np.searchsorted(range_levels(tuple(bands), range_max), np.asarray(q, dtype=np.float64) - 1e-6)


def sector_of(angles, sectors: int = 12) -> np.ndarray:
    """Sector index of beam angles in the robot frame: sector 0 is centred ahead, counter-clockwise."""
    width = 2.0 * math.pi / sectors
    a = np.mod(np.asarray(angles, dtype=np.float64) + width / 2.0, 2.0 * math.pi)
    return np.floor(a / width + _EPS).astype(np.int64) % sectors


@dataclass
class Features:
    """The unquantised quantities behind one state, for the reward and for tests."""
    angle: float                 # rad, heading vs. lookahead vector
    path_distance: float         # m
    min_range: float             # m, over all beams (clean)
    sector_min: np.ndarray       # m, per sector (clean, unquantised)
    goal_distance: float         # m, to the current goal
    goal_bearing: float          # rad
    progress: float              # m, arc length of the closest path point
    path_length: float           # m
    path_offset: float = 0.0     # m, signed path_distance: + when the robot is left of the path
    path_heading: float = 0.0    # rad, heading minus the path's direction at the closest point
    path_ahead: np.ndarray | None = None   # (path_points, 2) m, the path ahead in the robot's frame


class Encoder:
    """Turns (pose, velocity, scan) into the state along one global plan; keeps the little memory
    the extras need (current goal, previous sector ranges). ``reset`` for each new plan."""

    def __init__(self, config: EncodingConfig = EncodingConfig(), dt: float = 0.1):
        self.cfg = config
        self.dt = dt
        c = config
        scale = [1.0 / math.pi, 1.0 / c.max_path_distance] + [1.0 / c.range_max] * c.sectors
        if c.goal_features:
            scale += [1.0 / c.goal_distance_max, 1.0 / math.pi]
        if c.motion_features:
            scale += [1.0 / c.motion_max] * c.sectors
        if c.path_features:
            scale += [1.0 / c.max_path_distance, 1.0 / math.pi]
        scale += [1.0 / max(c.path_points * c.path_spacing, 1e-9)] * (2 * c.path_points)
        self.scale = np.asarray(scale, dtype=np.float32)
        self._geometry: tuple | None = None
        self._cos_sector = np.cos(2.0 * math.pi / c.sectors * np.arange(c.sectors))   # of each sector's bearing
        # arc lengths past the closest point: the lookahead point's, then the path points'
        self._offsets = np.array([c.lookahead] + [c.path_spacing * k for k in range(1, c.path_points + 1)])
        self.plan = np.zeros((1, 2))
        self.goals: list = []
        self.goal_tolerance = 0.2
        self.reset(np.zeros((1, 2)), None)

    # ------------------------------------------------------------ plan

    def reset(self, plan, goals=None, goal_tolerance: float = 0.2) -> None:
        """A new global plan ((N, 2) waypoints) and its goals (default: the plan's last point)."""
        self._set_plan(plan)
        self.goals = [tuple(map(float, g)) for g in goals] if goals is not None and len(goals) else [tuple(self.plan[-1])]
        self.goal_index = 0
        self.goal_tolerance = goal_tolerance
        self._prev_sector: np.ndarray | None = None

    def replace_plan(self, plan) -> None:
        """Another path to the same goals (a replan): the goals reached and the motion memory stay."""
        self._set_plan(plan)

    def _set_plan(self, plan) -> None:
        p = np.asarray(plan, dtype=np.float64).reshape(-1, 2)
        if len(p) == 0:
            raise ValueError("empty plan")
        self.plan = p
        seg = p[1:] - p[:-1]
        L2 = np.einsum("ij,ij->i", seg, seg)
        self._seglen = np.sqrt(L2)
        self._cum = np.concatenate([[0.0], np.cumsum(self._seglen)])
        # once per plan, not per step: the closest-point search's columns (contiguous), np.interp's
        # tables, and each segment's start, direction and squared length for the one a step reads
        self._ax, self._ay = p[:-1, 0].copy(), p[:-1, 1].copy()
        self._bx, self._by = seg[:, 0].copy(), seg[:, 1].copy()
        self._L2_div = np.where(L2 > 0, L2, 1.0)      # a zero-length segment divides by 1
        self._px, self._py = p[:, 0].copy(), p[:, 1].copy()
        self._segments = np.column_stack([self._ax, self._ay, self._bx, self._by, L2])

    @property
    def goal(self) -> tuple[float, float]:
        return self.goals[min(self.goal_index, len(self.goals) - 1)]

    def _closest(self, x: float, y: float) -> tuple[float, float, int]:
        """(distance to the path, arc length of the closest point, its segment): rlnav.geometry's
        closest_point_on_path with the plan's segments computed once per plan, not per step, and the
        arithmetic in place on contiguous columns (fewer, cheaper numpy calls; the same operations in
        the same order, so the same numbers). A one-point plan has segment -1."""
        if len(self.plan) == 1:
            return math.hypot(x - self.plan[0, 0], y - self.plan[0, 1]), 0.0, -1
        px = x - self._ax
        py = y - self._ay
        t = px * self._bx
        t += py * self._by
        t /= self._L2_div
        np.maximum(t, 0.0, out=t)
        np.minimum(t, 1.0, out=t)
        px -= self._bx * t
        py -= self._by * t
        px *= px
        py *= py
        px += py
        i = int(px.argmin())
        return math.sqrt(px[i]), float(self._cum[i] + t[i] * self._seglen[i]), i

    def _signed(self, x: float, y: float, yaw: float, d: float, i: int) -> tuple[float, float]:
        """(path_offset, path_heading) at segment ``i``: the side from the cross product with the
        segment's direction (the path's last direction for a zero-length segment or a one-point plan:
        heading 0 and the unsigned distance)."""
        if i < 0:
            return d, 0.0
        ax, ay, bx, by, L2 = self._segments[i].tolist()
        if L2 <= 0:
            return d, 0.0
        side = bx * (y - ay) - by * (x - ax)
        return (d if side >= 0 else -d), wrap_angle(yaw - math.atan2(by, bx))

    def _along(self, x: float, y: float, yaw: float, s: float) -> tuple[float, float, np.ndarray | None]:
        """The lookahead point (world frame) and the path points past arc length ``s`` (see the module
        docstring; robot frame), from one interpolation of the plan."""
        n = self.cfg.path_points
        if len(self.plan) == 1:
            px, py = [float(self.plan[0, 0])] * (n + 1), [float(self.plan[0, 1])] * (n + 1)
        elif n:
            arc = s + self._offsets
            arc[0] = max(arc[0], 0.0)
            np.minimum(arc, self._cum[-1], out=arc)
            px, py = np.interp(arc, self._cum, self._px).tolist(), np.interp(arc, self._cum, self._py).tolist()
        else:       # the lookahead point alone: a scalar interpolation, no array around it
            s = min(max(s + self.cfg.lookahead, 0.0), self._cum[-1])
            px, py = [float(np.interp(s, self._cum, self._px))], [float(np.interp(s, self._cum, self._py))]
        if not n:
            return px[0], py[0], None
        # a handful of points: Python floats (the same arithmetic as numpy's, without a call per operation)
        cy, sy = math.cos(yaw), math.sin(yaw)
        ahead = []
        for k in range(1, n + 1):
            dx, dy = px[k] - x, py[k] - y
            ahead += (cy * dx + sy * dy, -sy * dx + cy * dy)
        return px[0], py[0], np.array(ahead).reshape(n, 2)

    # ------------------------------------------------------------ scan

    def _scan_tables(self, angle_min: float, angle_increment: float, n: int):
        """(beam order by sector, each sector's first beam in that order, the sectors with a beam or
        None when all have one) of one scan geometry, kept until the geometry changes."""
        key = (angle_min, angle_increment, n)
        if self._geometry is None or self._geometry[0] != key:
            k = sector_of(angle_min + angle_increment * np.arange(n), self.cfg.sectors)
            order = np.argsort(k, kind="stable")
            ks = k[order]
            present = np.unique(ks)
            starts = np.searchsorted(ks, present)
            self._geometry = (key, order, starts, None if len(present) == self.cfg.sectors else present)
        return self._geometry[1:]

    def sector_ranges(self, scan) -> np.ndarray:
        """Minimum clean range per sector (m, unquantised); a sector with no beam reads range_max."""
        rmax = self.cfg.range_max
        r = np.asarray(scan.ranges, dtype=np.float64)
        order, starts, present = self._scan_tables(float(scan.angle_min), float(scan.angle_increment), len(r))
        valid = np.isfinite(r)
        valid &= r < scan.range_max
        r = np.where(valid, np.maximum(r, 0.0), rmax)
        # clipped at range_max after the minimum, not before: the same numbers, one a sector
        m = np.minimum.reduceat(r[order], starts)
        np.minimum(m, rmax, out=m)
        if present is None:
            return m
        out = np.full(self.cfg.sectors, rmax)
        out[present] = m
        return out

    # ------------------------------------------------------------ state

    def features(self, pose, scan) -> Features:
        x, y, yaw = map(float, pose)
        c = self.cfg
        # advance through the goals as the robot reaches them (multi-goal runs)
        goals = self.goals
        while self.goal_index < len(goals) - 1 and \
                math.hypot(x - goals[self.goal_index][0], y - goals[self.goal_index][1]) <= self.goal_tolerance:
            self.goal_index += 1
        d, s, i = self._closest(x, y)
        off, head = self._signed(x, y, yaw, d, i) if c.path_features else (0.0, 0.0)
        lx, ly, ahead = self._along(x, y, yaw, s)
        if math.hypot(lx - x, ly - y) > 1e-9:
            angle = wrap_angle(math.atan2(ly - y, lx - x) - yaw)
        else:
            angle = 0.0
        sec = self.sector_ranges(scan)
        gx, gy = self.goal
        gd = math.hypot(gx - x, gy - y)
        gb = wrap_angle(math.atan2(gy - y, gx - x) - yaw) if gd > 1e-9 else 0.0
        return Features(angle=angle, path_distance=d, min_range=float(np.minimum.reduce(sec)), sector_min=sec,
                        goal_distance=gd, goal_bearing=gb, progress=s, path_length=float(self._cum[-1]),
                        path_offset=off, path_heading=head, path_ahead=ahead)

    def encode(self, pose, vel, scan, features: Features | None = None) -> np.ndarray:
        """The state vector (float32, physical units, quantised unless configured otherwise)."""
        f = features or self.features(pose, scan)
        c = self.cfg
        q = c.quantise
        out = np.empty(c.dim, dtype=np.float32)
        out[0] = quantise_angle(f.angle, c.angle_resolution) if q else f.angle
        out[1] = min(quantise_step(f.path_distance, c.distance_resolution) if q else f.path_distance,
                     c.max_path_distance)
        out[2:2 + c.sectors] = quantise_range(f.sector_min, c.bands, c.range_max) if q else f.sector_min
        i = 2 + c.sectors
        if c.goal_features:
            gd = min(f.goal_distance, c.goal_distance_max)
            out[i] = quantise_step(gd, c.distance_resolution) if q else gd
            out[i + 1] = quantise_angle(f.goal_bearing, c.angle_resolution) if q else f.goal_bearing
            i += 2
        if c.motion_features:
            out[i:i + c.sectors] = self._motion(f.sector_min, vel)
            i += c.sectors
        if c.path_features:
            off = max(-c.max_path_distance, min(c.max_path_distance, f.path_offset))
            out[i] = math.copysign(quantise_step(abs(off), c.distance_resolution), off) if q else off
            out[i + 1] = quantise_angle(f.path_heading, c.angle_resolution) if q else f.path_heading
            i += 2
        if c.path_points:
            pts = f.path_ahead.reshape(-1)
            out[i:i + 2 * c.path_points] = np.round(pts / c.distance_resolution) * c.distance_resolution if q else pts
        return out

    def _motion(self, sec: np.ndarray, vel) -> np.ndarray:
        """The motion features of this step's sector minima (see the module docstring)."""
        c = self.cfg
        v = float(vel[0]) if vel is not None else 0.0
        blank = sec >= c.range_max
        if self._prev_sector is None:
            m = np.zeros(c.sectors)
        else:
            m = sec - self._prev_sector
            m /= self.dt
            m += v * self._cos_sector
            # a sector at range_max (nothing seen) now or before carries no motion information
            m[blank | self._prev_blank] = 0.0
        np.clip(m, -c.motion_max, c.motion_max, out=m)
        self._prev_sector, self._prev_blank = sec.copy(), blank
        return np.round(m / c.motion_resolution) * c.motion_resolution if c.quantise else m

    def key(self, state: np.ndarray) -> bytes:
        """The integer bin indices of a quantised state, as bytes: the Q-table's key."""
        c = self.cfg
        idx = np.empty(c.dim, dtype=np.int16)
        idx[0] = round(float(state[0]) / c.angle_resolution)
        idx[1] = round(float(state[1]) / c.distance_resolution)
        idx[2:2 + c.sectors] = range_bin(state[2:2 + c.sectors], c.bands, c.range_max)
        i = 2 + c.sectors
        if c.goal_features:
            idx[i] = round(float(state[i]) / c.distance_resolution)
            idx[i + 1] = round(float(state[i + 1]) / c.angle_resolution)
            i += 2
        if c.motion_features:
            idx[i:i + c.sectors] = np.round(state[i:i + c.sectors] / c.motion_resolution)
            i += c.sectors
        if c.path_features:
            idx[i] = round(float(state[i]) / c.distance_resolution)
            idx[i + 1] = round(float(state[i + 1]) / c.angle_resolution)
            i += 2
        if c.path_points:
            idx[i:i + 2 * c.path_points] = np.round(state[i:i + 2 * c.path_points] / c.distance_resolution)
        return idx.tobytes()


def quantise_angle(a: float, res: float) -> float:
    """Centred bins: ``res * round(a / res)`` of the wrapped angle."""
    return res * round(wrap_angle(a) / res)


def quantise_step(d: float, res: float) -> float:
    """``res * floor(d / res)`` (a bin's lower edge belongs to it)."""
    return res * math.floor(d / res + _EPS)
