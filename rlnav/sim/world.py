"""The simulated world of one scenario on PyBullet (DIRECT mode): robot, boxes, walls, lidar, outcomes.

The robot is a differential-drive base the size of a TurtleBot3 Burger. Its motion is the unicycle
model integrated exactly over each control period, with the profile's acceleration limits standing in
for the motors; PyBullet holds every body and decides contact (``getClosestPoints`` of the robot's
cylinder against each box and wall) and casts the lidar (``rayTestBatch``). The boxes move by their
closed-form law (docs/scenarios.md), so the same seed gives the same run whatever the clock.
No I/O here: ``services/sim/service.py`` puts this world on the bus, ``env.py`` behind Gymnasium.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pybullet as pb

from rlnav.geometry import circle_box_distance, wrap_angle
from rlnav.messages import Odom, Scan
from rlnav.profile import PROFILES, RobotProfile
from rlnav.protocol import Outcome
from rlnav.scenario import MovingBox, RunSetup, Scenario
from rlnav import global_planner

REACHED, COLLISION, OUT_OF_BOUNDS, TIMEOUT = (Outcome.REACHED.value, Outcome.COLLISION.value,
                                              Outcome.OUT_OF_BOUNDS.value, Outcome.TIMEOUT.value)


@dataclass
class LidarConfig:
    """A 2-D lidar; defaults are the Burger's LDS-01 (360 beams, 0.12-3.5 m) without noise."""
    beams: int = 360
    range_min: float = 0.12
    range_max: float = 3.5
    noise_std: float = 0.0          # m, Gaussian range noise
    dropout: float = 0.0            # probability that a beam returns nothing (inf)

    def measure(self, r: np.ndarray, hit: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """What the sensor returns for the exact ranges ``r``: noise on them, clipped to the sensor's
        range where a beam hit, inf where none did, then dropped beams."""
        if self.noise_std > 0:
            r = r + rng.normal(0.0, self.noise_std, r.shape)
        return self.drop(np.where(hit, np.clip(r, self.range_min, self.range_max), np.inf), rng)

    def drop(self, r: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Beams that return nothing (inf), each with probability ``dropout``."""
        r = r.astype(np.float32)
        if self.dropout > 0:
            r[rng.random(r.shape) < self.dropout] = np.inf
        return r


@dataclass
class Perturbation:
    """Sim-to-real randomisation applied by the world (all off by default)."""
    odom_drift: float = 0.0         # fraction of travelled distance accumulated as odometry error
    latency_steps: int = 0          # commands act this many control periods late
    limit_scale: tuple[float, float] = (1.0, 1.0)   # robot limits scaled by U(lo, hi) per run


@dataclass
class StepInfo:
    outcome: str | None
    goal_reached: bool              # an intermediate or final goal was reached on this step
    clearance: float


class World:
    def __init__(self, scenario: Scenario, profile: RobotProfile = PROFILES["burger_sim"],
                 lidar: LidarConfig | None = None, dt: float = 0.1,
                 perturbation: Perturbation | None = None):
        self.scenario = scenario
        self.base_profile = profile
        self.profile = profile
        self.lidar = lidar or LidarConfig()
        self.perturb = perturbation or Perturbation()
        self.dt = dt
        self.client = pb.connect(pb.DIRECT)
        self._walls = [self._box(w.size, w.position, w.yaw) for w in scenario.walls]
        self._boxes: list[int] = []
        self._robot = pb.createMultiBody(
            baseMass=0.0, physicsClientId=self.client,
            baseCollisionShapeIndex=pb.createCollisionShape(
                pb.GEOM_CYLINDER, radius=profile.radius, height=profile.height, physicsClientId=self.client),
            basePosition=[0, 0, profile.height / 2])
        n = self.lidar.beams
        self.angle_increment = 2.0 * math.pi / n
        self.beam_angles = -math.pi + self.angle_increment * np.arange(n)
        self._cos, self._sin = np.cos(self.beam_angles), np.sin(self.beam_angles)
        self._from = np.zeros((n, 3))
        self._to = np.zeros((n, 3))
        self.setup: RunSetup | None = None
        self.casts = 0                  # ray batches actually cast (benchmarks report it)
        self.rng = np.random.default_rng(0)

    # ------------------------------------------------------------ building

    def _box(self, size, position, yaw=0.0) -> int:
        half = [s / 2.0 for s in size]
        shape = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=half, physicsClientId=self.client)
        return pb.createMultiBody(baseMass=0.0, baseCollisionShapeIndex=shape, physicsClientId=self.client,
                                  basePosition=[position[0], position[1], half[2]],
                                  baseOrientation=pb.getQuaternionFromEuler([0, 0, yaw]))

    def close(self) -> None:
        if self.client is not None and pb.isConnected(self.client):
            pb.disconnect(self.client)
        self.client = None

    def __del__(self):
        try:
            self.close()
        except Exception:
            pass

    # ------------------------------------------------------------ episode

    def reset(self, seed: int, setup: RunSetup | None = None) -> None:
        """Start a run: draw it from the scenario (or take ``setup``), place bodies, plan the path."""
        self.setup = setup or self.scenario.draw(seed)
        self.seed = seed
        self.rng = np.random.default_rng(seed + 7919)
        for b in self._boxes:
            pb.removeBody(b, physicsClientId=self.client)
        self._boxes = [self._box(o.size, o.start) for o in self.setup.obstacles]
        lo, hi = self.perturb.limit_scale
        if (lo, hi) != (1.0, 1.0):
            k = float(self.rng.uniform(lo, hi))
            p = self.base_profile
            self.profile = RobotProfile(**{**p.to_dict(), "max_v": p.max_v * k, "max_w": p.max_w * k,
                                           "max_acc_v": p.max_acc_v * k, "max_acc_w": p.max_acc_w * k})
        else:
            self.profile = self.base_profile
        x, y, yaw = self.setup.start
        self.x, self.y, self.yaw = x, y, wrap_angle(yaw)
        self.v = self.w = 0.0
        self.t = 0.0
        self.goal_index = 0
        self.outcome: str | None = None
        self.odom_err = np.zeros(3)
        self._pending = [(0.0, 0.0)] * self.perturb.latency_steps
        self.plan = global_planner.plan(self.scenario.global_planner, self.scenario.bounds,
                                        self.scenario.walls, [(x, y)] + list(self.setup.goals),
                                        inflation=self.profile.radius)
        self._place()
        self.clearance = self._clearance()

    @property
    def goals(self) -> list[tuple[float, float]]:
        return self.setup.goals

    @property
    def goal(self) -> tuple[float, float]:
        return self.setup.goals[min(self.goal_index, len(self.setup.goals) - 1)]

    def obstacle_positions(self, t: float | None = None) -> list[tuple[float, float]]:
        t = self.t if t is None else t
        return [o.position(t) for o in self.setup.obstacles]

    def _place(self) -> None:
        pb.resetBasePositionAndOrientation(self._robot, [self.x, self.y, self.profile.height / 2],
                                           pb.getQuaternionFromEuler([0, 0, self.yaw]),
                                           physicsClientId=self.client)
        for b, o in zip(self._boxes, self.setup.obstacles):
            if o.motion is not None:
                px, py = o.position(self.t)
                pb.resetBasePositionAndOrientation(b, [px, py, o.size[2] / 2], [0, 0, 0, 1],
                                                   physicsClientId=self.client)

    def step(self, v_cmd: float, w_cmd: float) -> StepInfo:
        """Advance one control period under a velocity command (clamped; non-finite stops)."""
        if self.outcome is not None:
            return StepInfo(self.outcome, False, self.clearance)
        if not (math.isfinite(v_cmd) and math.isfinite(w_cmd)):
            v_cmd = w_cmd = 0.0
        v_cmd, w_cmd = self.profile.clamp(v_cmd, w_cmd)
        if self._pending:
            self._pending.append((v_cmd, w_cmd))
            v_cmd, w_cmd = self._pending.pop(0)
        dt, p = self.dt, self.profile
        # The motors reach the command within the acceleration limits.
        self.v += float(np.clip(v_cmd - self.v, -p.max_acc_v * dt, p.max_acc_v * dt))
        self.w += float(np.clip(w_cmd - self.w, -p.max_acc_w * dt, p.max_acc_w * dt))
        # Exact unicycle arc over dt.
        if abs(self.w) > 1e-9:
            r = self.v / self.w
            ny = self.yaw + self.w * dt
            dx, dy = r * (math.sin(ny) - math.sin(self.yaw)), -r * (math.cos(ny) - math.cos(self.yaw))
        else:
            ny = self.yaw
            dx, dy = self.v * dt * math.cos(self.yaw), self.v * dt * math.sin(self.yaw)
        self.x += dx
        self.y += dy
        self.yaw = wrap_angle(ny)
        if self.perturb.odom_drift:
            d = math.hypot(dx, dy) * self.perturb.odom_drift
            self.odom_err += self.rng.normal(0.0, 1.0, 3) * np.array([d, d, d * 0.5])
        self.t += dt
        self._place()
        self.clearance = self._clearance()
        reached = False
        (x0, y0), (x1, y1) = self.scenario.bounds
        if self._touching():
            self.outcome = COLLISION
        elif not (x0 <= self.x <= x1 and y0 <= self.y <= y1):
            self.outcome = OUT_OF_BOUNDS
        else:
            gx, gy = self.goal
            if math.hypot(self.x - gx, self.y - gy) <= self.scenario.goal_tolerance:
                reached = True
                self.goal_index += 1
                if self.goal_index >= len(self.setup.goals):
                    self.outcome = REACHED
            if self.outcome is None and self.t >= self.scenario.time_limit - 1e-9:
                self.outcome = TIMEOUT
        return StepInfo(self.outcome, reached, self.clearance)

    def _touching(self) -> bool:
        for b in self._boxes + self._walls:
            if pb.getClosestPoints(self._robot, b, distance=0.0, physicsClientId=self.client):
                return True
        return False

    def _clearance(self) -> float:
        """Distance from the robot's body to the nearest box or wall (analytic, exact for boxes)."""
        r = self.profile.radius
        d = math.inf
        for o, (px, py) in zip(self.setup.obstacles, self.obstacle_positions()):
            d = min(d, circle_box_distance(self.x, self.y, r, px, py, o.size[0], o.size[1]))
        for w in self.scenario.walls:
            d = min(d, circle_box_distance(self.x, self.y, r, *w.position, w.size[0], w.size[1], w.yaw))
        return d

    # ------------------------------------------------------------ sensors

    def ranges(self) -> np.ndarray:
        """One lidar sweep: 360 rays from the lidar's height, PyBullet's rayTestBatch."""
        L = self.lidar
        if self._clearance() + self.profile.radius > L.range_max + 1e-6:
            # Our own broadphase: nothing lies within range, so no ray can hit (saves the batch).
            return L.drop(np.full(L.beams, np.inf), self.rng)
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        dx = c * self._cos - s * self._sin
        dy = s * self._cos + c * self._sin
        # Rays start at range_min, outside the robot's own body, which they must not see.
        f, t = self._from, self._to
        f[:, 0] = self.x + dx * L.range_min
        f[:, 1] = self.y + dy * L.range_min
        f[:, 2] = t[:, 2] = self.profile.lidar_height
        t[:, 0] = self.x + dx * L.range_max
        t[:, 1] = self.y + dy * L.range_max
        hits = pb.rayTestBatch(f, t, numThreads=0, physicsClientId=self.client)
        self.casts += 1
        ids, _, frac = list(zip(*hits))[:3]
        r = L.range_min + np.asarray(frac) * (L.range_max - L.range_min)
        return L.measure(r, np.asarray(ids) >= 0, self.rng)

    def scan(self, stamp: float | None = None) -> Scan:
        return Scan(stamp=self.t if stamp is None else stamp, angle_min=float(self.beam_angles[0]),
                    angle_increment=self.angle_increment, range_min=self.lidar.range_min,
                    range_max=self.lidar.range_max, ranges=self.ranges())

    def odom(self, stamp: float | None = None) -> Odom:
        ex, ey, eyaw = self.odom_err
        return Odom(stamp=self.t if stamp is None else stamp, x=self.x + ex, y=self.y + ey,
                    yaw=wrap_angle(self.yaw + eyaw), v=self.v, w=self.w)

    def truth(self) -> dict:
        """Ground truth for evaluation and the dashboard (not something a real robot has)."""
        return {"t": self.t, "pose": [self.x, self.y, self.yaw], "seed": self.seed,
                "goal_index": self.goal_index, "clearance": self.clearance,
                "obstacles": [{"size": list(o.size), "position": list(p)}
                              for o, p in zip(self.setup.obstacles, self.obstacle_positions())]}
