"""Several robots in one PyBullet world (a warehouse), each an obstacle in the others' lidar.

Each robot is a ``World`` of its own (its pose, motors, lidar, goals, runs and outcome), all in the
first robot's PyBullet client and walls; each robot's ``peers`` are the others, so its rays hit their
bodies and its contact test touches them. The scenario's ``robots`` section gives robot ``i`` its start
and goals (docs/scenarios.md). A shared world has no unmapped boxes: its moving obstacles are the
robots (shelves are walls, in the map as a warehouse's are).

The world steps all its robots together: each moves its period, then each is judged, so two robots
that drive into each other both end their run in a collision, whichever moved first. A robot whose run
has ended stands where it stopped, a body the others see and may hit, until its next run puts it back
at its start (``clear_at`` says when nothing stands there).
"""

from __future__ import annotations

from rlnav.profile import PROFILES, RobotProfile
from rlnav.scenario import Scenario
from rlnav.sim.world import LidarConfig, StepInfo, World

START_MARGIN = 0.1      # m: a run starts only where no other robot's body lies this close


class SharedWorld:
    def __init__(self, scenario: Scenario, n: int, profile: RobotProfile = PROFILES["burger_sim"],
                 lidar: LidarConfig | None = None, dt: float = 0.1, seed: int = 0, lidar_model: str = "analytic"):
        scenario.check_places(n)
        first = World(scenario.for_robot(0), profile, lidar, dt=dt, lidar_model=lidar_model)
        self.robots = [first] + [World(scenario.for_robot(i), profile, lidar, dt=dt, host=first, lidar_model=lidar_model)
                                 for i in range(1, n)]
        # every body at its start before any robot looks at the others (a robot never reset has no pose)
        for w in self.robots:
            w.reset(seed)
        for w in self.robots:
            w.set_peers([p for p in self.robots if p is not w])

    def step(self, commands: dict[int, tuple[float, float]]) -> dict[int, StepInfo]:
        """One control period for the robots named (index -> (v, w)) whose run goes on; the others
        stand still. Returns each moved robot's step."""
        moving = [i for i in commands if self.robots[i].outcome is None]
        for i in moving:
            self.robots[i].move(*commands[i])
        return {i: self.robots[i].judge() for i in moving}

    def clear_at(self, i: int, x: float, y: float) -> bool:
        """Whether robot ``i`` may stand at (x, y): no other robot's body within ``START_MARGIN``."""
        return self.robots[i].clear_of_peers(x, y, START_MARGIN)

    def close(self) -> None:
        for w in reversed(self.robots):     # the first holds the client
            w.close()

