"""The agents' discrete actions, and how they scale onto a robot with lower limits.

The paper's three (Sect. 3): forward at 1.0 m/s; turn right slowly, 0.3 m/s at -0.5 rad/s; turn left
slowly, 0.3 m/s at +0.5 rad/s. ``fine`` is its future work ("a subspace of each action ... with a
certain resolution", Sect. 6): three speeds times five turn rates. ``nav`` is the set for walls and
clutter: four speeds (turning in place among them) times five turn rates, up to 1.5 rad/s.

Scaling: an action set is written for a *reference* top speed and turn rate (the largest |v| and |w|
in the set). On a robot whose profile cannot reach them (a real TurtleBot3 Burger: 0.22 m/s), every
action is multiplied by one factor ``k = min(1, max_v / v_ref, max_w / w_ref)``. One factor for both
keeps each action's curvature ``w / v``, so the robot drives the same arcs, only slower: the state is
geometric, so one model drives both the simulated robot and the real one.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rlnav.profile import RobotProfile

ACTION_SETS: dict[str, tuple[tuple[float, float], ...]] = {
    # (v m/s, w rad/s); paper, Sect. 3
    "paper": ((1.0, 0.0), (0.3, -0.5), (0.3, 0.5)),
    # 3 speeds x 5 turn rates (paper's future work, Sect. 6)
    "fine": tuple((v, w) for v in (0.3, 0.65, 1.0) for w in (-1.0, -0.5, 0.0, 0.5, 1.0)),
    # among walls: turning in place (a dead end, a door beside the robot), a crawl through a gap, and
    # turn rates to take a corridor's corner at speed; standing still is left to the safety layer
    "nav": tuple((v, w) for v in (0.0, 0.25, 0.5, 1.0) for w in (-1.5, -0.75, 0.0, 0.75, 1.5) if (v, w) != (0.0, 0.0)),
}


@dataclass(frozen=True)
class ActionSet:
    name: str
    table: tuple[tuple[float, float], ...]

    @classmethod
    def named(cls, name: str) -> "ActionSet":
        if name not in ACTION_SETS:
            raise ValueError(f"unknown action set {name!r}; known: {', '.join(ACTION_SETS)}")
        return cls(name, ACTION_SETS[name])

    def __len__(self) -> int:
        return len(self.table)

    @property
    def reference(self) -> tuple[float, float]:
        """The largest |v| and |w| in the set: what a robot needs to run it unscaled."""
        a = np.abs(np.asarray(self.table, dtype=float))
        return float(a[:, 0].max()), float(a[:, 1].max())

    def scale_for(self, profile: RobotProfile) -> float:
        v_ref, w_ref = self.reference
        k = 1.0
        if v_ref > 0:
            k = min(k, profile.max_v / v_ref)
        if w_ref > 0:
            k = min(k, profile.max_w / w_ref)
        return max(k, 0.0)

    def scaled(self, profile: RobotProfile) -> np.ndarray:
        """(n, 2) array of (v, w) for this robot."""
        return np.asarray(self.table, dtype=float) * self.scale_for(profile)

    def to_dict(self) -> dict:
        return {"name": self.name, "table": [list(a) for a in self.table]}

    @classmethod
    def from_dict(cls, d: dict) -> "ActionSet":
        table = tuple((float(v), float(w)) for v, w in d["table"])
        if not table:
            raise ValueError("action set: empty table")
        return cls(str(d["name"]), table)
