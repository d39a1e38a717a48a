"""One drive loop: a :class:`PlannerCore` steering a simulated robot in this process.

The in-process runs (tests, quick looks), the planner's bench and the trainer's greedy evaluation all
drive through :func:`drive`; what differs is only what the robot senses and when its run is over, and
that is the :class:`Robot` they pass:

- :class:`WorldRobot`: a bare :class:`~rlnav.sim.world.World`, sensed as ground truth with a fresh
  scan each period; the run ends on the world's outcome.
- :class:`EnvRobot`: the training environment (:class:`~rlnav.sim.env.NavCore`), sensed through its
  odometry and scan; the run ends on the world's outcome or after ``stall_s`` seconds without
  progress (a timeout, to keep evaluations short).

::

    from rlnav.control.drive import WorldRobot, drive
    run = drive(PlannerCore("teb", profile), WorldRobot(world), seed=0)
    run.outcome, run.t, run.xy

The evaluation proper runs sim and planner as separate processes over the bus (``rlnav eval``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

from rlnav.control.core import PlannerCore
from rlnav.messages import Scan
from rlnav.sim.world import World

Pose = tuple[float, float, float]
Velocity = tuple[float, float]


class Robot(Protocol):
    """A simulated robot as :func:`drive` sees it."""
    world: World

    def reset(self, seed: int) -> None: ...

    def sense(self) -> tuple[Pose, Velocity, Scan]: ...

    def act(self, v: float, w: float) -> str | None:
        """One control period under (v, w); the run's outcome when it is over, else None."""
        ...


class WorldRobot:
    """A bare World: ground-truth pose, a fresh scan each period, the world's outcomes."""

    def __init__(self, world: World):
        self.world = world

    def reset(self, seed: int) -> None:
        self.world.reset(seed)

    def sense(self) -> tuple[Pose, Velocity, Scan]:
        w = self.world
        scan = w.scan()
        return (w.x, w.y, w.yaw), (w.v, w.w), scan

    def act(self, v: float, w: float) -> str | None:
        return self.world.step(v, w).outcome


class EnvRobot:
    """The training environment: its odometry and scan; the world's outcomes, or a stall of
    ``stall_s`` seconds (counted as a timeout). A deployed robot has no agent ends, so there are none."""

    def __init__(self, env, stall_s: float = 0.0):
        self.env, self.stall_s = env, stall_s

    @property
    def world(self) -> World:
        return self.env.world

    def reset(self, seed: int) -> None:
        self.env.reset(seed)

    def sense(self) -> tuple[Pose, Velocity, Scan]:
        return self.env.pose, self.env.vel, self.env.scan

    def act(self, v: float, w: float) -> str | None:
        _, _, terminated, truncated, _ = self.env.step_velocity(v, w, world_ends_only=True, stall_s=self.stall_s)
        return self.env.outcome if terminated or truncated else None


@dataclass
class Drive:
    """One run as driven: its outcome (None if ``max_steps`` came first), the simulated time, the
    core's statuses counted over the periods, the executed (x, y) path and the minimum clearance."""
    outcome: str | None
    t: float
    statuses: dict[str, int]
    xy: list[tuple[float, float]]
    min_clearance: float


def drive(core: PlannerCore, robot: Robot, seed: int, max_steps: int | None = None) -> Drive:
    """Run ``seed`` of the robot's world, one core decision per control period."""
    robot.reset(seed)
    world = robot.world
    core.set_plan(world.plan, world.goals)
    core.set_bounds(world.scenario.bounds)
    steps = int(max_steps or round(world.scenario.time_limit / world.dt) + 1)
    statuses: dict[str, int] = {}
    xy = [(world.x, world.y)]
    min_clear = world.clearance
    outcome = None
    for _ in range(steps):
        pose, vel, scan = robot.sense()
        v, w, status = core.compute(world.t, pose, vel, scan)
        statuses[status] = statuses.get(status, 0) + 1
        outcome = robot.act(v, w)
        xy.append((world.x, world.y))
        min_clear = min(min_clear, world.clearance)
        if outcome is not None:
            break
    return Drive(outcome, world.t, statuses, xy, min_clear)
