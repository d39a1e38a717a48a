"""The world families: each a layout drawn from a seed (walls, start, goals) plus unmapped extras
(boxes, posts, walkers) placed along the robot's way, as data in :data:`FAMILIES`.

A layout returns a :class:`Draft`: the scenario file's data, not yet checked. Grid layouts fill cells
and merge them into boxes (:func:`rlnav.mapfile.merge_cells`), so a world has few bodies.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from rlnav.global_planner import GridMap
from rlnav.mapfile import WALL_HEIGHT, OccupancyMap
from rlnav.scenario import Wall

WALL = 0.1            # m, thickness of drawn walls
WALKER = 0.4          # m, side of a walker's box (about a person, as a lidar low down sees one)
WALKER_SPEED = (0.5, 1.0)   # m/s, a person crossing
BOX_SIDE = (0.3, 0.8)       # m, unmapped boxes (bins, chairs, carts)
POST_SIDE = (0.1, 0.2)      # m, unmapped posts (table legs, poles)


def rounded(v) -> float:
    """To 0.1 mm: short numbers in the file, and what is checked is exactly what is written."""
    return round(float(v), 4) + 0.0


def box(size, position, yaw: float = 0.0, motion: dict | None = None) -> dict:
    d = {"size": [rounded(s) for s in size], "position": [rounded(p) if not isinstance(p, list) else [rounded(q) for q in p]
                                                     for p in position]}
    if yaw:
        d["yaw"] = rounded(yaw)
    if motion is not None:
        d["motion"] = motion
    return d


@dataclass
class Draft:
    """A world before it is checked: the scenario file's world, start, goals and boxes."""
    bounds: tuple[tuple[float, float], tuple[float, float]]
    start: tuple[float, float, float]
    goals: list[tuple[float, float]]
    walls: list[dict] = field(default_factory=list)        # in the map
    obstacles: list[dict] = field(default_factory=list)    # not in the map: the lidar sees them


def _cells(occ: np.ndarray, origin, cell: float) -> list[dict]:
    return [box(size, pos, yaw) for size, pos, yaw in OccupancyMap(occ, cell, (*origin, 0.0)).boxes(WALL_HEIGHT)]


def _dilate(occ: np.ndarray, n: int) -> np.ndarray:
    out = occ.copy()
    for _ in range(n):
        p = np.pad(out, 1)
        out = p[1:-1, 1:-1] | p[:-2, 1:-1] | p[2:, 1:-1] | p[1:-1, :-2] | p[1:-1, 2:] \
            | p[:-2, :-2] | p[:-2, 2:] | p[2:, :-2] | p[2:, 2:]
    return out


# ---------------------------------------------------------------- layouts


BARN_CELL = 0.15      # m, BARN's cell
BARN_LANE = 10        # cells of open lane before and after the field


def _smooth(f: np.ndarray) -> np.ndarray:
    """One cellular-automaton step: a cell fills with 5 or more of its 8 neighbours filled and clears
    with 1 or fewer, which turns noise into clumps with gaps between them."""
    p = np.pad(f, 1).astype(np.int8)
    n = sum(p[1 + di:p.shape[0] - 1 + di, 1 + dj:p.shape[1] - 1 + dj]
            for di in (-1, 0, 1) for dj in (-1, 0, 1) if di or dj)
    return (n >= 5) | (f & (n >= 2))


def barn(rng: np.random.Generator, size: float, mapped: bool) -> Draft:
    """A BARN-style clutter field: size x size m of 0.15 m cells filled at random and smoothed, between
    two side walls, with an open lane before it (start) and after it (goal)."""
    n = max(int(round(size / BARN_CELL)), 3)
    field_ = rng.random((n, n - 2)) < rng.uniform(0.20, 0.35)
    for _ in range(int(rng.integers(1, 5))):
        field_ = _smooth(field_)
    clutter = np.zeros((n + 2 * BARN_LANE, n), bool)
    clutter[BARN_LANE:BARN_LANE + n, 1:-1] = field_
    sides = np.zeros_like(clutter)
    sides[:, [0, -1]] = True
    lane, w = BARN_LANE * BARN_CELL, n * BARN_CELL
    origin = (-lane, -w / 2)
    half = w / 2 - BARN_CELL
    d = Draft(bounds=((-lane, -w / 2), (w + lane, w / 2)),
              start=(-lane / 2, rounded(rng.uniform(-half, half) / 2), 0.0),
              goals=[(w + lane / 2, rounded(rng.uniform(-half, half) / 2))],
              walls=_cells(sides | clutter if mapped else sides, origin, BARN_CELL))
    if not mapped:
        d.obstacles = _cells(clutter, origin, BARN_CELL)
    return d


CELL = 0.05           # m, grid of the corridor and room layouts


def corridor(rng: np.random.Generator, size: float) -> Draft:
    """A corridor 0.8 to 1.4 m wide that turns 1 to 3 times at right angles across a size x size m
    square; the robot starts at one dead end and drives to the other."""
    w = rng.uniform(0.8, 1.4)
    m = w / 2 + 0.2
    legs = int(rng.integers(2, 5))
    n_x = (legs + 1) // 2
    x, y = m, rng.uniform(m, size - m)
    pts = [(x, y)]
    for k in range(legs):
        if k % 2 == 0:   # along x, always forward, so the corridor never crosses itself
            x = m + (size - 2 * m) * (k // 2 + 1) / n_x
        else:
            far = m if y > size / 2 else size - m
            y = far + (y - far) * rng.uniform(0.0, 0.3)
        pts.append((x, y))
    N = int(round(size / CELL))
    c = (np.arange(N) + 0.5) * CELL
    X, Y = np.meshgrid(c, c, indexing="ij")
    free = np.zeros((N, N), bool)
    for (ax, ay), (bx, by) in zip(pts[:-1], pts[1:]):
        free |= ((X >= min(ax, bx) - w / 2) & (X <= max(ax, bx) + w / 2)
                 & (Y >= min(ay, by) - w / 2) & (Y <= max(ay, by) + w / 2))
    walls = _dilate(free, int(round(WALL / CELL))) & ~free
    (sx, sy), (gx, gy) = pts[0], pts[-1]
    return Draft(bounds=((0.0, 0.0), (size, size)), start=(rounded(sx), rounded(sy), 0.0), goals=[(rounded(gx), rounded(gy))],
                 walls=_cells(walls, (0.0, 0.0), CELL))


def rooms(rng: np.random.Generator, size: float) -> Draft:
    """A size x size m building of k x k rooms 2.5 to 4 m across (2 x 2 or 3 x 3 in 8 m), joined by 0.8
    to 1.0 m doors along a random spanning tree (and sometimes one door more); the goal lies in the room
    farthest through the doors."""
    k = min(max(int(round(size / rng.uniform(2.5, 4.0))), 2), int(size // 2.0))
    side, t = size / k, int(round(WALL / CELL))
    N = int(round(size / CELL))
    occ = np.zeros((N, N), bool)
    lines = [min(int(round(r * side / CELL)), N - t) for r in range(k + 1)]
    for i in lines:
        occ[i:i + t, :] = True
        occ[:, i:i + t] = True
    # A random spanning tree of the rooms' grid (depth-first), so every room is reachable.
    rooms_ = [(a, b) for a in range(k) for b in range(k)]
    root = rooms_[int(rng.integers(len(rooms_)))]
    seen, stack, doors = {root}, [root], []
    while stack:
        a, b = stack[-1]
        nbrs = [(a + da, b + db) for da, db in ((1, 0), (-1, 0), (0, 1), (0, -1))
                if 0 <= a + da < k and 0 <= b + db < k and (a + da, b + db) not in seen]
        if not nbrs:
            stack.pop()
            continue
        nxt = nbrs[int(rng.integers(len(nbrs)))]
        doors.append(((a, b), nxt))
        seen.add(nxt)
        stack.append(nxt)
    if rng.random() < 0.5:
        r = rooms_[int(rng.integers(len(rooms_)))]
        q = (r[0] + 1, r[1]) if rng.random() < 0.5 else (r[0], r[1] + 1)
        if max(q) < k and (r, q) not in doors and (q, r) not in doors:
            doors.append((r, q))
    margin = int(round(0.2 / CELL))
    for (a, b), (c, d) in doors:
        width = int(round(rng.uniform(0.8, 1.0) / CELL))
        r = b if a != c else a          # the room row (or column) the door's wall belongs to
        lo = int(round(r * side / CELL)) + t + margin
        hi = int(round((r + 1) * side / CELL)) - margin - width
        s = int(rng.integers(lo, max(hi, lo) + 1))
        if a != c:       # side by side along x: the door is in the wall x = const between them
            i = lines[max(a, c)]
            occ[i:i + t, s:s + width] = False
        else:
            j = lines[max(b, d)]
            occ[s:s + width, j:j + t] = False
    # The goal's room: the farthest from the start's through the doors (breadth first).
    adj = {r: [] for r in rooms_}
    for p, q in doors:
        adj[p].append(q)
        adj[q].append(p)
    first = rooms_[int(rng.integers(len(rooms_)))]
    dist, queue = {first: 0}, [first]
    for r in queue:
        for q in adj[r]:
            if q not in dist:
                dist[q] = dist[r] + 1
                queue.append(q)
    far = max(dist.values())
    ends = [r for r in rooms_ if dist[r] == far]
    last = ends[int(rng.integers(len(ends)))]
    q = side / 2 - 0.5

    def spot(room):
        return tuple(rounded((room[i] + 0.5) * side + rng.uniform(-q, q)) for i in (0, 1))

    return Draft(bounds=((0.0, 0.0), (size, size)), start=(*spot(first), rounded(rng.uniform(-math.pi, math.pi))),
                 goals=[spot(last)], walls=_cells(occ, (0.0, 0.0), CELL))


PILLAR = 0.3          # m, side of a pillar (the TurtleBot3 world's are 0.15 m in radius)


def pillars(rng: np.random.Generator, size: float) -> Draft:
    """A hexagonal arena size m across with a 3 x 3 grid of pillars, like the TurtleBot3 world; start
    and goal anywhere between the pillars, far apart."""
    R = size / 2
    a = R * math.cos(math.pi / 6)
    walls = []
    for k in range(6):
        phi = math.pi / 6 + k * math.pi / 3
        walls.append(box((WALL, R + WALL, WALL_HEIGHT), ((a + WALL / 2) * math.cos(phi), (a + WALL / 2) * math.sin(phi)),
                         yaw=phi))
    s = size / 4
    centres = [(i * s + rng.uniform(-0.1, 0.1), j * s + rng.uniform(-0.1, 0.1)) for i in (-1, 0, 1) for j in (-1, 0, 1)]
    walls += [box((PILLAR, PILLAR, WALL_HEIGHT), c) for c in centres]

    def spot():
        while True:
            r, th = (a - 0.4) * math.sqrt(rng.random()), rng.uniform(-math.pi, math.pi)
            p = (r * math.cos(th), r * math.sin(th))
            if all(math.hypot(p[0] - cx, p[1] - cy) > PILLAR + 0.2 for cx, cy in centres):
                return p

    start = spot()
    goal = spot()
    while math.hypot(goal[0] - start[0], goal[1] - start[1]) < a - 0.4:
        goal = spot()
    return Draft(bounds=((-R - WALL, -a - WALL), (R + WALL, a + WALL)),
                 start=(rounded(start[0]), rounded(start[1]), rounded(rng.uniform(-math.pi, math.pi))),
                 goals=[(rounded(goal[0]), rounded(goal[1]))], walls=walls)


def open_field(rng: np.random.Generator, size: float) -> Draft:
    """The paper's world: an empty size x size m field (12 m: its start at (-3.9, 0)), one or two
    unmapped boxes between start and goal, the first sweeping across the way at 0.2 to 0.5 m/s half the
    time (the paper's motion law)."""
    h = size / 2
    start = (-0.325 * size, 0.0)
    goal = (rng.uniform(0.167, 0.375) * size, rng.uniform(-size / 6, size / 6))
    obstacles = []
    for i in range(int(rng.integers(1, 3))):
        f = rng.uniform(0.35, 0.65)
        p = (start[0] + f * (goal[0] - start[0]), start[1] + f * (goal[1] - start[1]) + rng.uniform(-1.0, 1.0))
        sx, sy = [(1.0, 3.0), (1.0, 1.0), (0.5, 2.0)][int(rng.integers(3))]
        if i == 0 and rng.random() < 0.5:
            span = size / 6
            motion = {"axis": "y", "range": [rounded(p[1] - span), rounded(p[1] + span)], "speed": rounded(rng.uniform(0.2, 0.5)),
                      "first": ("increasing", "decreasing")[int(rng.integers(2))]}
            obstacles.append(box((sx, sy, 1.0), [p[0], [p[1] - span, p[1] + span]], motion=motion))
        else:
            obstacles.append(box((sx, sy, 1.0), p))
    return Draft(bounds=((-h, -h), (h, h)), start=(rounded(start[0]), 0.0, 0.0), goals=[(rounded(goal[0]), rounded(goal[1]))],
                 obstacles=obstacles)


# ---------------------------------------------------------------- extras


def _free(grid: GridMap, centre, half) -> bool:
    """Whether a box of half-sides ``half`` at ``centre`` lies inside the bounds on free cells."""
    lo, hi = np.asarray(centre) - half, np.asarray(centre) + half
    if (lo < grid.origin).any() or (hi > grid.origin + grid.res * np.array([grid.nx, grid.ny])).any():
        return False
    (i0, j0), (i1, j1) = grid.cell(lo), grid.cell(hi)
    return not grid.occ[i0:i1 + 1, j0:j1 + 1].any()


def _along(route: np.ndarray, rng, lo: float, hi: float):
    """A point of the route at a random fraction of its length in [lo, hi], and the route's direction."""
    seg = np.diff(route, axis=0)
    cs = np.concatenate([[0.0], np.cumsum(np.hypot(*seg.T))])
    s = rng.uniform(lo, hi) * cs[-1]
    k = min(int(np.searchsorted(cs, s, side="right")) - 1, len(seg) - 1)
    d = seg[k] / max(np.hypot(*seg[k]), 1e-9)
    return route[k] + d * (s - cs[k]), d


TRIES = 50            # placements tried for one extra before the world is given up


def add_extras(d: Draft, rng: np.random.Generator, route: np.ndarray, still: list[Wall],
               boxes: int, posts: int, walkers: int) -> bool:
    """Place unmapped boxes, posts and walkers near ``route`` clear of ``still`` (what stands still);
    False when one finds no room."""
    grid = GridMap(d.bounds, still, inflation=0.05)
    for kind in ["box"] * boxes + ["post"] * posts + ["walker"] * walkers:
        for _ in range(TRIES):
            p, u = _along(route, rng, 0.2, 0.8)
            n = np.array([-u[1], u[0]])
            if kind == "walker":
                spec = _walker(grid, rng, p, u)
            else:
                side = BOX_SIDE if kind == "box" else POST_SIDE
                size = (rng.uniform(*side), rng.uniform(*side)) if kind == "box" else (rng.uniform(*side),) * 2
                c = p + n * rng.uniform(-0.5, 0.5)
                spec = box((*size, 1.0), c) if _free(grid, c, np.array(size) / 2) else None
            if spec is not None:
                break
        else:
            return False
        d.obstacles.append(spec)
        if kind != "walker":
            grid.occ |= GridMap(d.bounds, [Wall(tuple(spec["size"]), tuple(spec["position"]))], 0.05).occ
    return True


def _walker(grid: GridMap, rng, p, u) -> dict | None:
    """A person crossing the route at ``p`` (or, a third of the time, walking along it), sweeping 1 to
    5 m of free space back and forth; None where there is not 1 m of it."""
    cross = int(abs(u[0]) >= abs(u[1]))       # the axis (0 = x, 1 = y) most across the route
    ax = 1 - cross if rng.random() < 1 / 3 else cross
    half, reach = WALKER / 2, rng.uniform(0.5, 2.5)
    if not _free(grid, p, np.array([half, half])):
        return None
    ends = []
    for sign in (-1, 1):
        k = 0.0
        while k < reach:
            q = np.array(p, float)
            q[ax] += sign * (k + CELL)
            if not _free(grid, q, np.array([half, half])):
                break
            k += CELL
        ends.append(p[ax] + sign * k)
    if ends[1] - ends[0] < 1.0:
        return None
    pos = [float(p[0]), float(p[1])]
    pos[ax] = [ends[0], ends[1]]
    motion = {"axis": "xy"[ax], "range": [rounded(ends[0]), rounded(ends[1])], "speed": rounded(rng.uniform(*WALKER_SPEED)),
              "first": ("increasing", "decreasing")[int(rng.integers(2))]}
    return box((WALKER, WALKER, 1.0), pos, motion=motion)


# ---------------------------------------------------------------- the families


@dataclass(frozen=True)
class Family:
    layout: Callable[[np.random.Generator, float], Draft]
    size: float               # m, the layout's default size
    min_size: float           # m, the smallest that still holds a start, a goal and a way for the robot
    about: str
    boxes: tuple[int, int] = (0, 0)     # unmapped extras per world, drawn from lo..hi
    posts: tuple[int, int] = (0, 0)
    walkers: tuple[int, int] = (0, 0)


FAMILIES: dict[str, Family] = {
    "open_field": Family(open_field, 12.0, 4.0, "the paper's open field with one or two unmapped boxes",
                         walkers=(0, 1)),
    "barn_mapped": Family(functools.partial(barn, mapped=True), 4.5, 1.5,
                          "a BARN-style clutter field whose cells are in the map"),
    "barn_unmapped": Family(functools.partial(barn, mapped=False), 4.5, 1.5,
                            "a BARN-style clutter field whose cells only the lidar sees"),
    "corridor": Family(corridor, 8.0, 3.0, "a corridor with turns", boxes=(0, 2), walkers=(0, 1)),
    "rooms": Family(rooms, 8.0, 4.0, "rooms joined by doors", boxes=(0, 3), posts=(0, 2), walkers=(0, 1)),
    "pillars": Family(pillars, 4.4, 3.0, "a hexagonal arena with 3 x 3 pillars (the TurtleBot3 world)",
                      boxes=(0, 1), walkers=(0, 1)),
}
