"""The reward and the agent's own episode ends (paper, Sect. 3), with every constant written down.

The paper: "rewarded with an inverse ratio to the closest distance to the global path, an inverse ratio
to the angular difference and a reward if the robot reaches the goal. However, a negative reward is
given if it is 3 m away from the global path, if it got too close to the obstacle or if the angle
difference was more than 2.44 rad. Except for the first two rewards, the episode ends in the other
positive/negative reward cases." It gives no magnitudes; ours are the fields of :class:`RewardConfig`.

Per step (not terminal):
    r = path_weight / (1 + d / path_scale) + angle_weight / (1 + |a| / angle_scale)
        + progress_weight * (metres gained along the path this step) - step_cost
        - clearance_weight * (clearance_range - m) / (clearance_range - too_close)   [only while m < clearance_range]
        - area_weight * d * (metres gained along the path this step, if any)
with ``d`` the distance to the path, ``a`` the angle to the lookahead point (unquantised) and ``m`` the
smallest lidar range. The paper's reward is the first two terms; ``progress_weight``, ``step_cost`` and
``clearance_weight`` are 0 in its config. The last term is the area of Table 3's metric swept this step
(the strip between the path and the robot over the metres gained along it): the paper's path term pays
per step, so it costs a wide detour by the time it takes, not by the area it sweeps.

Ends (terminal, the value is the whole reward of that step):
- the goal (the last one) reached: ``goal_reward``;
- farther than ``max_path_distance`` (3 m) from the path: ``fail_reward`` (``off_path``);
- any lidar range below ``too_close`` (m, from the lidar's centre; the body's radius is 0.105 m):
  ``fail_reward`` (``too_close``), and so is a collision or leaving the world's bounds;
- |angle| above ``max_angle`` (2.44 rad): ``fail_reward`` (``off_heading``);
- not in the paper, off in its configuration: no new progress along the path for ``stall_time``
  seconds: ``fail_reward`` (``stalled``). Without it an agent that fears the obstacle learns to circle
  until the timeout, which it bootstraps through and so values above a likely collision.
A timeout is a truncation, not an end: the learner bootstraps through it.

Magnitudes: the paper's step rewards are positive, so merely staying alive is worth up to
``(path_weight + angle_weight) / (1 - gamma)`` = 10 at gamma 0.99; an agent that values that above the
goal learns to dawdle (we saw it: timeouts circling the goal with a goal reward of 10). The goal reward
must beat it even discounted over a run of ~100 steps (0.99^100 = 0.37): 50 does. ``step_cost``, with
``progress_weight``, removes the dawdling incentive altogether (the default configuration).

Each end maps to one of the world's outcomes for the records: ``too_close`` -> ``collision``,
``off_path`` and ``off_heading`` -> ``out_of_bounds``, ``stalled`` -> ``timeout``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from rlnav.agent.encoding import Features, checked_fields
from rlnav.protocol import Outcome

REACHED, COLLISION, OUT_OF_BOUNDS, TIMEOUT = (Outcome.REACHED.value, Outcome.COLLISION.value,
                                              Outcome.OUT_OF_BOUNDS.value, Outcome.TIMEOUT.value)
OUTCOME_OF = {"too_close": COLLISION, "off_path": OUT_OF_BOUNDS, "off_heading": OUT_OF_BOUNDS, "stalled": TIMEOUT,
              COLLISION: COLLISION, OUT_OF_BOUNDS: OUT_OF_BOUNDS, REACHED: REACHED, TIMEOUT: TIMEOUT}


@dataclass(frozen=True)
class RewardConfig:
    path_weight: float = 0.05       # per-step reward on the path (inverse ratio to the distance)
    path_scale: float = 0.5         # m: the path term halves at this distance
    angle_weight: float = 0.05      # per-step reward heading at the lookahead point
    angle_scale: float = 0.35       # rad (one angle bin): the angle term halves here
    progress_weight: float = 0.0    # per metre gained along the path (0 in the paper)
    step_cost: float = 0.0          # per step (0 in the paper)
    goal_reward: float = 50.0       # reaching the (last) goal (see "Magnitudes" above)
    fail_reward: float = -20.0      # every failure end
    max_path_distance: float = 3.0  # m (paper, Sect. 3)
    max_angle: float = 2.44         # rad (paper, Sect. 3)
    too_close: float = 0.2          # m of lidar range (Table 1's first band edge)
    stall_time: float = 0.0         # s without new progress along the path that ends a run (0: never)
    clearance_weight: float = 0.0   # per-step cost at too_close, falling linearly to 0 at clearance_range (0 in the paper)
    clearance_range: float = 0.5    # m of lidar range where the clearance cost starts
    area_weight: float = 0.0        # per m² swept between the path and the robot (0 in the paper)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "RewardConfig":
        return cls(**checked_fields(cls, d, "reward"))


def agent_end(f: Features, cfg: RewardConfig) -> str | None:
    """The agent's own failure ends, from the state's quantities (None: go on)."""
    if f.min_range < cfg.too_close:
        return "too_close"
    if f.path_distance > cfg.max_path_distance:
        return "off_path"
    if abs(f.angle) > cfg.max_angle:
        return "off_heading"
    return None


def reward(f: Features, prev_progress: float, world_outcome: str | None, cfg: RewardConfig,
           stalled_s: float = 0.0) -> tuple[float, bool, str | None]:
    """(reward, terminal, end reason) of one step, from the features after it and the world's outcome.

    ``world_outcome`` is the simulator's (reached, collision, out_of_bounds, timeout or None);
    ``stalled_s`` the seconds since the run last got farther along the path."""
    if world_outcome == REACHED:
        return cfg.goal_reward, True, REACHED
    if world_outcome in (COLLISION, OUT_OF_BOUNDS):
        return cfg.fail_reward, True, world_outcome
    end = agent_end(f, cfg)
    if end is None and cfg.stall_time > 0 and stalled_s >= cfg.stall_time:
        end = "stalled"
    if end is not None:
        return cfg.fail_reward, True, end
    r = (cfg.path_weight / (1.0 + f.path_distance / cfg.path_scale)
         + cfg.angle_weight / (1.0 + abs(f.angle) / cfg.angle_scale)
         + cfg.progress_weight * (f.progress - prev_progress) - cfg.step_cost)
    if cfg.clearance_weight > 0 and f.min_range < cfg.clearance_range:
        r -= cfg.clearance_weight * (cfg.clearance_range - f.min_range) / max(cfg.clearance_range - cfg.too_close, 1e-9)
    if cfg.area_weight > 0:
        r -= cfg.area_weight * f.path_distance * max(f.progress - prev_progress, 0.0)
    return float(r), False, (TIMEOUT if world_outcome == TIMEOUT else None)
