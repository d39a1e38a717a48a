"""Robot profiles: footprint, laser mounting and velocity/acceleration limits of a differential-drive robot.

The default profile is a TurtleBot3 Burger *in simulation* with the paper's limits widened so that its
action set (forward at 1.0 m/s, Sect. 3) fits inside it; ``turtlebot3_burger``, ``turtlebot3_waffle``
and ``turtlebot3_waffle_pi`` are the real robots, onto which the agents' actions are scaled. Where a
command takes a profile for a robot (``rlnav planner``, ``rlnav bridge``), ``--profile`` names it, else
``TURTLEBOT3_MODEL`` (burger, waffle, waffle_pi: ROBOTIS' own variable) picks the TurtleBot3's.
"""

from __future__ import annotations

import dataclasses
import math
import os
from dataclasses import dataclass

import numpy as np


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
    # The laser in the base's frame (x, y, yaw of base_footprint -> base_scan), what a ROS bridge applies
    # when /tf_static does not say; (0, 0, 0) where the scan is taken at the base's centre (the sim's).
    laser_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    # The body's outline in the base's frame, counter-clockwise (x, y) corners; () for a circle of
    # ``radius``, which is then the polygon's circumscribed radius (what circle-based checks inflate by).
    footprint: tuple[tuple[float, float], ...] = ()

    def clamp(self, v: float, w: float) -> tuple[float, float]:
        """Clamp a command into the profile's velocity box."""
        return min(max(v, self.min_v), self.max_v), min(max(w, -self.max_w), self.max_w)

    def inside(self, pts) -> np.ndarray:
        """Which of the (P, 2) points in the base's frame lie within the body."""
        p = np.asarray(pts, dtype=float).reshape(-1, 2)
        if not self.footprint:
            return np.hypot(p[:, 0], p[:, 1]) < self.radius
        poly = np.asarray(self.footprint, dtype=float)
        a, b = poly, np.roll(poly, -1, axis=0)
        # even-odd rule: a ray towards +x from each point crosses the outline an odd number of times
        crosses = ((a[None, :, 1] > p[:, None, 1]) != (b[None, :, 1] > p[:, None, 1]))
        with np.errstate(divide="ignore", invalid="ignore"):
            xc = a[None, :, 0] + (p[:, None, 1] - a[None, :, 1]) * (b[None, :, 0] - a[None, :, 0]) \
                / (b[None, :, 1] - a[None, :, 1])
        return (crosses & (p[:, None, 0] < xc)).sum(axis=1) % 2 == 1

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        # a circular profile with its laser at the centre writes what it wrote before these fields existed
        for f in ("laser_offset", "footprint"):
            if d[f] == getattr(RobotProfile, f):
                del d[f]
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "RobotProfile":
        fields = {f.name for f in dataclasses.fields(cls)}
        unknown = set(d) - fields
        if unknown:
            raise ValueError(f"robot profile: unknown field(s) {sorted(unknown)}")
        d = dict(d)
        if "laser_offset" in d:
            d["laser_offset"] = tuple(float(v) for v in d["laser_offset"])
        if "footprint" in d:
            d["footprint"] = tuple((float(x), float(y)) for x, y in d["footprint"])
        return cls(**d)


# ROBOTIS' TurtleBot3 (e-Manual "Specifications": Burger 0.22 m/s, 2.84 rad/s; Waffle and Waffle Pi
# 0.26 m/s, 1.82 rad/s, 281 x 306 mm; accelerations: turtlebot3_navigation's dwa_local_planner_params_*.yaml,
# 2.5 m/s^2, 3.2 rad/s^2). Laser: turtlebot3_description's scan_joint, base_link -> base_scan at
# (-0.032, 0, 0.172) on the Burger and (-0.064, 0, 0.121) on the Waffles, base_link 0.010 above
# base_footprint. The Waffles' footprint: turtlebot3_navigation's costmap_common_params_waffle*.yaml.
WAFFLE_FOOTPRINT = ((-0.205, -0.155), (0.077, -0.155), (0.077, 0.155), (-0.205, 0.155))
_waffle = dict(radius=math.hypot(0.205, 0.155), height=0.141, lidar_height=0.131, max_v=0.26, min_v=-0.26,
               max_w=1.82, max_acc_v=2.5, max_acc_w=3.2, laser_offset=(-0.064, 0.0, 0.0), footprint=WAFFLE_FOOTPRINT)

PROFILES: dict[str, RobotProfile] = {
    "burger_sim": RobotProfile(),
    "turtlebot3_burger": RobotProfile(name="turtlebot3_burger", max_v=0.22, min_v=-0.22, max_w=2.84,
                                      max_acc_v=2.5, max_acc_w=3.2, laser_offset=(-0.032, 0.0, 0.0)),
    "turtlebot3_waffle": RobotProfile(name="turtlebot3_waffle", **_waffle),
    "turtlebot3_waffle_pi": RobotProfile(name="turtlebot3_waffle_pi", **_waffle),
}

# TURTLEBOT3_MODEL's values (ROBOTIS' launch files read the same variable) -> profile
TURTLEBOT3_MODELS = {"burger": "turtlebot3_burger", "waffle": "turtlebot3_waffle", "waffle_pi": "turtlebot3_waffle_pi"}


def get_profile(name: str) -> RobotProfile:
    try:
        return PROFILES[name]
    except KeyError:
        raise ValueError(f"unknown robot profile {name!r}; known: {', '.join(sorted(PROFILES))}") from None


def add_profile_argument(p, fallback: str, what: str) -> None:
    """``--profile`` of a command that drives a robot: unset, it is resolved by :func:`profile_name`."""
    p.add_argument("--profile", default=None, choices=sorted(PROFILES), metavar="PROFILE",
                   help=f"{what}: {', '.join(sorted(PROFILES))} (default: $TURTLEBOT3_MODEL's TurtleBot3 "
                        f"when set, else {fallback})")
    p.set_defaults(profile_fallback=fallback)


def profile_name(args) -> str:
    """The profile chosen: ``--profile``, else ``TURTLEBOT3_MODEL``'s, else the command's fallback;
    ValueError (one line) for a TURTLEBOT3_MODEL that names no TurtleBot3."""
    if args.profile:
        return args.profile
    model = os.environ.get("TURTLEBOT3_MODEL", "").strip()
    if not model:
        return args.profile_fallback
    if model not in TURTLEBOT3_MODELS:
        raise ValueError(f"TURTLEBOT3_MODEL={model!r} is not a TurtleBot3 model; "
                         f"known: {', '.join(TURTLEBOT3_MODELS)} (or pass --profile)")
    return TURTLEBOT3_MODELS[model]
