"""Drive a :class:`rlnav.sim.world.World` with a :class:`PlannerCore` in one process (tests, bench,
quick looks). The evaluation proper runs sim and planner as separate processes (``evaluate.py``)."""

from __future__ import annotations

from rlnav.control.core import PlannerCore
from rlnav.sim.world import World


def drive(core: PlannerCore, world: World, seed: int, max_steps: int | None = None) -> dict:
    """One run: returns the outcome, steps, the statuses seen and the executed (x, y) path."""
    world.reset(seed)
    core.set_plan(world.plan, world.goals)
    steps = int(max_steps or round(world.scenario.time_limit / world.dt) + 1)
    statuses: dict[str, int] = {}
    xy = [(world.x, world.y)]
    min_clear = world.clearance
    for _ in range(steps):
        scan = world.scan()
        v, w, status = core.compute(world.t, (world.x, world.y, world.yaw), (world.v, world.w), scan)
        statuses[status] = statuses.get(status, 0) + 1
        info = world.step(v, w)
        xy.append((world.x, world.y))
        min_clear = min(min_clear, world.clearance)
        if info.outcome is not None:
            break
    return {"outcome": world.outcome, "t": world.t, "statuses": statuses, "xy": xy,
            "min_clearance": min_clear}
