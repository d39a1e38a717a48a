"""Robot profiles: footprint and velocity/acceleration limits of a differential-drive robot.

The default profile is a TurtleBot3 Burger *in simulation* with the paper's limits widened so that its
action set (forward at 1.0 m/s, Sect. 3) fits inside it; ``turtlebot3_burger`` is the real robot
(0.22 m/s, 2.84 rad/s from ROBOTIS' e-Manual), onto which the agents' actions are scaled.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass


@dataclass(frozen=True)
class RobotProfile:
    name: str = "burger_sim"
    radius: float = 0.105          # m, circumscribed radius of the Burger's 0.138 x 0.178 m base
    height: float = 0.192          # m
    lidar_height: float = 0.172    # m, LDS-01 on top of the Burger
    max_v: float = 1.0             # m/s forward limit (paper's forward action, Sect. 3)
    min_v: float = -0.2            # m/s reverse limit (recoveries back up)
    max_w: float = 2.84            # rad/s (Burger's spec)
    max_acc_v: float = 2.5         # m/s^2
    max_acc_w: float = 3.2         # rad/s^2

    def clamp(self, v: float, w: float) -> tuple[float, float]:
        """Clamp a command into the profile's velocity box."""
        return min(max(v, self.min_v), self.max_v), min(max(w, -self.max_w), self.max_w)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "RobotProfile":
        fields = {f.name for f in dataclasses.fields(cls)}
        unknown = set(d) - fields
        if unknown:
            raise ValueError(f"robot profile: unknown field(s) {sorted(unknown)}")
        return cls(**d)


PROFILES: dict[str, RobotProfile] = {
    "burger_sim": RobotProfile(),
    # The real TurtleBot3 Burger (ROBOTIS e-Manual: max 0.22 m/s, 2.84 rad/s).
    "turtlebot3_burger": RobotProfile(name="turtlebot3_burger", max_v=0.22, min_v=-0.22, max_w=2.84,
                                      max_acc_v=2.5, max_acc_w=3.2),
}


def get_profile(name: str) -> RobotProfile:
    try:
        return PROFILES[name]
    except KeyError:
        raise ValueError(f"unknown robot profile {name!r}; known: {', '.join(sorted(PROFILES))}") from None
