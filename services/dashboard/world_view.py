"""An episode's world for drawing: bounds, walls, goals, the global plan and the obstacles' tracks.

A training episode carries only its scenario name and seed; the run is drawn again from the scenario
file with that seed (``Scenario.draw`` is deterministic), so the boxes are where they were and their
tracks follow the closed-form motion law, sampled on the trajectory's own clock.
"""

from __future__ import annotations

import functools

import numpy as np

from rlnav.profile import get_profile
from rlnav.scenario import SCENARIO_DIR, ScenarioError, load_scenario
from rlnav import global_planner

TRACK_STEP_S = 0.5


def shipped_scenarios() -> list[str]:
    return sorted(p.stem for p in SCENARIO_DIR.glob("*.yaml"))


@functools.lru_cache(maxsize=64)
def scenario_info(name: str) -> dict | None:
    """The map of a shipped scenario (None for any other name: the page then fits what it has)."""
    if name not in shipped_scenarios():
        return None
    try:
        sc = load_scenario(name)
    except ScenarioError:
        return None
    (x0, y0), (x1, y1) = sc.bounds
    return {"name": sc.name, "description": sc.description, "bounds": [[x0, y0], [x1, y1]],
            "walls": [{"size": list(w.size), "position": list(w.position), "yaw": w.yaw} for w in sc.walls],
            "goal_tolerance": sc.goal_tolerance, "time_limit": sc.time_limit, "runs": sc.runs}


@functools.lru_cache(maxsize=256)
def _drawn(name: str, seed: int, t_end: float) -> dict | None:
    info = scenario_info(name)
    if info is None:
        return None
    sc = load_scenario(name)
    setup = sc.draw(seed)
    points = [tuple(setup.start[:2])] + list(setup.goals)
    try:
        plan = global_planner.plan(sc.global_planner, sc.bounds, sc.walls, points,
                                   inflation=get_profile("burger_sim").radius)
    except (global_planner.NoPathError, ValueError):
        plan = np.asarray(points, float)
    ts = np.arange(0.0, max(t_end, 0.0) + TRACK_STEP_S, TRACK_STEP_S)
    obstacles = [{"size": list(b.size), "track": [[round(float(t), 3), *map(float, b.position(float(t)))]
                                                  for t in ts]} for b in setup.obstacles]
    return {**info, "seed": seed, "start": list(setup.start), "goals": [list(g) for g in setup.goals],
            "planned_path": np.round(plan, 3).tolist(), "obstacles": obstacles}


def episode_world(scenario: str, seed: int, trajectory: list, extra: dict) -> dict | None:
    """The world of one episode: what its record carries (sim and evaluation runs) wins over a redraw."""
    t_end = float(trajectory[-1][0]) if trajectory else 0.0
    world = _drawn(scenario, int(seed), round(t_end, 1))
    world = dict(world) if world else {"name": scenario, "bounds": None, "walls": []}
    for key in ("planned_path", "goals", "obstacles"):
        if extra.get(key):
            world[key] = extra[key]
    return world
