"""A world from a family and a seed, checked, as the bytes of an ordinary scenario file.

Each seed's world is the first of its draws (numpy's generator seeded with [seed, draw]) that passes
the checks: the robot's disc finds a way from the start through every goal around everything that
stands still (an inflated grid and A*, the global planner's), start and goals clear of obstacles, no
walker sweeping over the start, none that leaves no way past it, and the scenario's global planner finding its path on the map. The
draws that fail are counted, never written. Same family, seed and options: the same bytes.
"""

from __future__ import annotations

import functools
import math
from collections import Counter

import numpy as np
import yaml

from rlnav import global_planner
from rlnav.geometry import circle_box_distance, path_length
from rlnav.global_planner import GridMap, NoPathError, astar
from rlnav.profile import PROFILES
from rlnav.scenario import Scenario, Wall, parse_scenario
from rlnav.worlds.families import FAMILIES, Draft, Family, add_extras, rounded

RADIUS = PROFILES["burger_sim"].radius
RES = 0.025           # m, the passability grid: fine enough that a 0.3 m gap (2 BARN cells) is open
# A path through free cell centres keeps the disc clear between them too: a point of a step is within
# half a diagonal of a centre (distances are 1-Lipschitz).
FOOTPRINT = RADIUS + RES * math.sqrt(2) / 2
WALKER_CLEARANCE = 0.3      # m between the robot's body at its start and any walker's sweep
MAX_SIZE = 30.0       # m: the check's grid grows with the square of the size
DRAWS = 200           # draws tried for one seed before the options are called impossible
REAL_SPEED = 0.22     # m/s, the real Burger: time limits leave it 4 times the shortest way's time

# Splits by seed range and family; nothing is chosen on test (docs/worlds.md).
SPLITS = {"train": (0, 10_000), "val": (10_000, 11_000), "test": (20_000, 21_000)}
TEST_ONLY = ("pillars",)    # never trained on nor chosen by: the held-out layout


class WorldError(ValueError):
    """Bad options: one line for the user."""


class Rejected(Exception):
    """A draw that fails a check; its message is the reason counted."""


def get_family(name: str) -> Family:
    try:
        return FAMILIES[name]
    except KeyError:
        raise WorldError(f"unknown family {name!r}; known: {', '.join(FAMILIES)}") from None


def split_of(family: str, seed: int) -> str | None:
    for name, (lo, hi) in SPLITS.items():
        if lo <= seed < hi and (family not in TEST_ONLY or name == "test"):
            return name
    return None


def still(sc: Scenario) -> list[Wall]:
    """Everything that stands still, in the map or not."""
    return sc.walls + [Wall(size=o.size, position=tuple(o.position)) for o in sc.obstacles if o.motion is None]


def footprint_path(sc: Scenario, standing: list[Wall] = ()) -> np.ndarray:
    """The robot's way from the start through every goal around the walls and the boxes that stand
    still (walkers move out of the way), and ``standing`` too; raises Rejected with the reason where
    there is none."""
    grid = GridMap(sc.bounds, still(sc) + list(standing), inflation=FOOTPRINT, resolution=RES)
    points = [tuple(sc.start[:2])] + [tuple(g) for g in sc.goals]
    (x0, y0), (x1, y1) = sc.bounds
    for p in points:
        if not (x0 <= p[0] <= x1 and y0 <= p[1] <= y1) or grid.occ[grid.cell(p)]:
            raise Rejected("start or goal on an obstacle")
    try:
        legs = [astar(grid, a, b, clearance=0.0) for a, b in zip(points[:-1], points[1:])]
    except NoPathError:
        raise Rejected("no way for the robot's footprint") from None
    return np.concatenate([legs[0]] + [leg[1:] for leg in legs[1:]])


def _sweep(o) -> tuple[list[float], list[float]]:
    """A walker's sweep as one box: its centre and size."""
    ax = 0 if o.motion.axis == "x" else 1
    lo, hi = o.motion.range
    c, size = list(o.position), list(o.size[:2])
    c[ax] = (lo + hi) / 2
    size[ax] += hi - lo
    return c, size


def _at_end(o, end: float) -> Wall:
    c = list(o.position)
    c[0 if o.motion.axis == "x" else 1] = end
    return Wall(size=o.size, position=tuple(c))


def check_walkers(sc: Scenario) -> None:
    """Each walker leaves the robot a way: its sweep stays clear of the robot's body at the start (it
    could not get out of the way there), and with the walker standing at one end of its sweep the
    footprint finds a way past it (a robot can wait for it to go there; a walker pacing a corridor too
    narrow to pass it is never out of the way)."""
    x, y = sc.start[:2]
    for o in sc.obstacles:
        if o.motion is None:
            continue
        c, size = _sweep(o)
        if circle_box_distance(x, y, RADIUS, c[0], c[1], size[0], size[1]) < WALKER_CLEARANCE:
            raise Rejected("a walker's sweep over the start")
        for end in o.motion.range:
            try:
                footprint_path(sc, [_at_end(o, end)])
                break
            except Rejected:
                pass
        else:
            raise Rejected("a walker that leaves no way past it")


class _Flow(dict):
    pass


class _FlowList(list):
    pass


class _Dumper(yaml.SafeDumper):
    pass


_Dumper.add_representer(_Flow, lambda d, v: d.represent_mapping("tag:yaml.org,2002:map", v, flow_style=True))
_Dumper.add_representer(_FlowList, lambda d, v: d.represent_sequence("tag:yaml.org,2002:seq", v, flow_style=True))


def _data(d: Draft, name: str, description: str, runs: int, time_limit: float) -> dict:
    return {"name": name, "description": description,
            "world": {"bounds": _FlowList([[rounded(v) for v in corner] for corner in d.bounds]),
                      "walls": [_Flow(w) for w in d.walls]},
            "robot": {"start": _FlowList([rounded(v) for v in d.start])},
            "goals": _FlowList([[rounded(v) for v in g] for g in d.goals]),
            "goal_tolerance": 0.2, "global_planner": "navfn",
            "obstacles": [_Flow(o) for o in d.obstacles], "runs": runs, "time_limit": time_limit}


def world_name(family: str, seed: int, options: dict) -> str:
    return "-".join([family] + [f"{k}{v:g}" for k, v in options.items() if v is not None] + [str(seed)])


def make_world(family: str, seed: int, *, size: float | None = None, boxes: int | None = None,
               posts: int | None = None, walkers: int | None = None, runs: int = 2) -> tuple[str, Counter]:
    """The scenario file of world ``seed`` of ``family``, and why the draws before it were rejected."""
    fam = get_family(family)
    size = fam.size if size is None else size
    if size < fam.min_size:
        raise WorldError(f"a {family} world of size {size:g} m is too small for the robot (radius {RADIUS} m): "
                         f"it needs {fam.min_size:g} m or more")
    if size > MAX_SIZE:
        raise WorldError(f"a {family} world of size {size:g} m is larger than the {MAX_SIZE:g} m its checks' "
                         f"{RES} m grid allows")
    name = world_name(family, seed, {"size": None if size == fam.size else size,
                                     "boxes": boxes, "posts": posts, "walkers": walkers})
    rejected: Counter = Counter()
    for draw in range(DRAWS):
        rng = np.random.default_rng([seed, draw])
        draft = fam.layout(rng, size)
        counts = {k: int(rng.integers(lo, hi + 1)) for k, (lo, hi) in
                  (("boxes", fam.boxes), ("posts", fam.posts), ("walkers", fam.walkers))}
        counts.update({k: v for k, v in (("boxes", boxes), ("posts", posts), ("walkers", walkers)) if v is not None})
        try:
            if any(counts.values()):
                layout = parse_scenario(_data(draft, name, "", runs, 1.0))
                if not add_extras(draft, rng, footprint_path(layout), still(layout), **counts):
                    raise Rejected("no room for the extras")
            sc = parse_scenario(_data(draft, name, "", runs, 1.0))
            length = path_length(footprint_path(sc))
            check_walkers(sc)
            points = [tuple(sc.start[:2])] + [tuple(g) for g in sc.goals]
            try:
                global_planner.plan(sc.global_planner, sc.bounds, sc.walls, points, inflation=RADIUS)
            except NoPathError:
                raise Rejected("no global plan on the map") from None
        except Rejected as e:
            rejected[str(e)] += 1
            continue
        split = split_of(family, seed)
        extras = ", ".join(f"{v} {k[:-1] if v == 1 else k}" for k, v in counts.items() if v) or "no extras"
        description = (f"{family} world {seed} ({f'{split} split' if split else 'outside the splits'}), "
                       f"made by rlnav worlds: {fam.about}, {size:g} m; {extras}; the robot's shortest way "
                       f"{length:.2f} m.")
        time_limit = max(60.0, float(10 * math.ceil(4 * length / REAL_SPEED / 10)))
        text = yaml.dump(_data(draft, name, description, runs, time_limit), Dumper=_Dumper, sort_keys=False,
                         default_flow_style=False, width=10_000, allow_unicode=True)
        parse_scenario(yaml.safe_load(text), name)
        return text, rejected
    raise WorldError(f"no {family} world passed its checks in {DRAWS} draws for seed {seed} ({dict(rejected)})")


@functools.lru_cache(maxsize=4096)
def world_scenario(family: str, seed: int) -> Scenario:
    """World ``seed`` of ``family`` as a parsed scenario (what a training stage drives), made once."""
    text, _ = make_world(family, seed)
    return parse_scenario(yaml.safe_load(text))


def parse_generated(item: str) -> tuple[str, str] | None:
    """``FAMILY:SPLIT`` (a stage's item: that family's worlds on that split) -> (family, split); None
    for anything else (a scenario's name or file); WorldError for an unknown family or split, or a
    family the split does not hold."""
    if ":" not in item or item.endswith((".yaml", ".yml")):
        return None
    family, split = item.split(":", 1)
    get_family(family)
    if split not in SPLITS:
        raise WorldError(f"{item}: unknown split {split!r}; known: {', '.join(SPLITS)}")
    if family in TEST_ONLY and split != "test":
        raise WorldError(f"{item}: {family} worlds are on the test split only")
    return family, split
