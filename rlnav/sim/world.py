"""The simulated world of one scenario on PyBullet (DIRECT mode): robot, boxes, walls, lidar, outcomes.

The robot is a differential-drive base the size of a TurtleBot3 Burger. Its motion is the unicycle
model integrated exactly over each control period, with the profile's acceleration limits standing in
for the motors; PyBullet holds every body and decides contact (``getClosestPoints`` of the robot's
cylinder against each box and wall) and casts the lidar (``rayTestBatch``). The boxes move by their
closed-form law (docs/scenarios.md), so the same seed gives the same run whatever the clock. A profile
with a footprint polygon (the Waffles) is the prism over it, in contact and clearance alike.

Many bodies stay cheap: every body is a box standing on the floor, so the angle a body spans tells
which beams can hit anything (only those are cast), and its distance which bodies can touch the robot
(only those are asked); PyBullet's answer for each beam and body it is asked about is the same as without the cull.
One PyBullet client serves any number of scenarios (``load``), and a new run of the same scenario
moves the bodies it has instead of making new ones. ``box_ranges`` casts the same scan in closed form
(the training environment's lidar), equal to ``rayTestBatch`` within a millimetre (tests/test_lidar.py).
No I/O here: ``services/sim/service.py`` puts this world on the bus, ``env.py`` behind Gymnasium.

Several robots can share one world (``World(..., host=first)``, rlnav/sim/shared.py): each is a body
in the same PyBullet client, and each robot's ``peers`` are the others, which its rays hit and its
contact test touches. A world with no peers computes exactly what it did before they existed.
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
from rlnav.sim import LIDAR_MODELS
from rlnav import global_planner

REACHED, COLLISION, OUT_OF_BOUNDS, TIMEOUT = (Outcome.REACHED.value, Outcome.COLLISION.value,
                                              Outcome.OUT_OF_BOUNDS.value, Outcome.TIMEOUT.value)
TOUCH_MARGIN = 0.05     # m: a body farther than this from the robot's disc cannot be in contact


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


def box_ranges(ox: float, oy: float, cos_d: np.ndarray, sin_d: np.ndarray, boxes, rmin: float,
               rmax: float) -> tuple[np.ndarray, np.ndarray]:
    """Closest hit along each ray ``o + t d`` with t in [rmin, rmax] against oriented boxes
    ``(cx, cy, sx, sy, yaw)`` (slab method, 2-D at the lidar's height). Returns (t, hit); a ray whose
    start lies inside a box hits it at ``rmin``, as PyBullet's ray test does."""
    b = np.asarray(boxes, dtype=float).reshape(-1, 5)
    yaw = b[:, 4].tolist()
    g = np.column_stack([b[:, 0], b[:, 1], b[:, 2] / 2.0, b[:, 3] / 2.0, [math.cos(a) for a in yaw],
                         [math.sin(a) for a in yaw]]).reshape(-1, 6)
    t = _slab(ox, oy, cos_d, sin_d, g[:, :, None], rmin, rmax)
    best = t.min(axis=0) if len(t) else np.full(np.shape(cos_d), np.inf)
    return best, np.isfinite(best)


def _slab(ox, oy, cos_d, sin_d, g, rmin, rmax) -> np.ndarray:
    """The hit distance of rays from ``o`` along ``d`` on boxes given as columns ``g`` (cx, cy, hx,
    hy, cos, sin of the yaw), broadcast together; inf where a ray misses its box."""
    cx, cy, hx, hy, c, s = g[:, 0], g[:, 1], g[:, 2], g[:, 3], g[:, 4], g[:, 5]
    px, py = ox - cx, oy - cy
    lx, ly = c * px + s * py, -s * px + c * py                          # origin in the box frame
    dx, dy = c * cos_d + s * sin_d, -s * cos_d + c * sin_d              # directions in the box frame
    with np.errstate(divide="ignore", invalid="ignore"):
        ix, iy = 1.0 / dx, 1.0 / dy
        t1x, t2x = (-hx - lx) * ix, (hx - lx) * ix
        t1y, t2y = (-hy - ly) * iy, (hy - ly) * iy
    tmin = np.maximum(np.minimum(t1x, t2x), np.minimum(t1y, t2y))
    tmax = np.minimum(np.maximum(t1x, t2x), np.maximum(t1y, t2y))
    # a ray that starts inside the box (the body within range_min of it) hits at once, as in PyBullet
    t = np.maximum(tmin, rmin)
    return np.where((t <= tmax) & (t <= rmax), t, np.inf)


def _circle_boxes(x, y, r, g: np.ndarray) -> np.ndarray:
    """``circle_box_distance`` to every box of the columns ``g`` (cx, cy, hx, hy, cos, sin) at once."""
    dx, dy = x - g[:, 0], y - g[:, 1]
    lx, ly = g[:, 4] * dx + g[:, 5] * dy, -g[:, 5] * dx + g[:, 4] * dy
    qx, qy = np.abs(lx) - g[:, 2], np.abs(ly) - g[:, 3]
    return np.hypot(np.maximum(qx, 0.0), np.maximum(qy, 0.0)) + np.minimum(np.maximum(qx, qy), 0.0) - r


_CORNER_U, _CORNER_V = np.array([1.0, 1.0, -1.0, -1.0]), np.array([1.0, -1.0, 1.0, -1.0])


def _columns(size, position, yaw=0.0) -> list[float]:
    return [position[0], position[1], size[0] / 2.0, size[1] / 2.0, math.cos(yaw), math.sin(yaw)]


class World:
    def __init__(self, scenario: Scenario, profile: RobotProfile = PROFILES["burger_sim"],
                 lidar: LidarConfig | None = None, dt: float = 0.1,
                 perturbation: Perturbation | None = None, host: "World | None" = None,
                 lidar_model: str = "analytic"):
        """``host``: the world of another robot whose PyBullet client and walls this robot shares (it
        takes no boxes of its own: a shared world's scenario has none). ``lidar_model``: how ``ranges``
        casts the scan, ``"analytic"`` (closed form, PyBullet's for the beams that can meet another
        robot) or ``"pybullet"`` (``rayTestBatch`` for every beam that can meet a body)."""
        if lidar_model not in LIDAR_MODELS:
            raise ValueError(f"lidar_model must be one of {', '.join(LIDAR_MODELS)}, got {lidar_model!r}")
        self.lidar_model = lidar_model
        self.base_profile = profile
        self.profile = profile
        self.lidar = lidar or LidarConfig()
        self.perturb = perturbation or Perturbation()
        self.dt = dt
        self.host = host
        self.peers: list[World] = []    # the other robots in this PyBullet world
        self._boxes: list[int] = []
        self._box_sizes: list = []
        if host is None:
            self.client = pb.connect(pb.DIRECT)
            self._shapes: dict[tuple, int] = {}
            self._walls: list[int] = []
            self.load(scenario)
        else:
            if scenario.obstacles or scenario.walls != host.scenario.walls:
                raise ValueError("a robot sharing a world takes its host's walls and no boxes of its own")
            self.client, self._shapes, self._walls, self._wall_geo = host.client, host._shapes, host._walls, host._wall_geo
            self.scenario = scenario
        self._robot = pb.createMultiBody(
            baseMass=0.0, physicsClientId=self.client, baseCollisionShapeIndex=self._robot_shape(profile),
            basePosition=[0, 0, profile.height / 2])
        n = self.lidar.beams
        self.angle_increment = 2.0 * math.pi / n
        self.beam_angles = -math.pi + self.angle_increment * np.arange(n)
        self._cos, self._sin = np.cos(self.beam_angles), np.sin(self.beam_angles)
        self.setup: RunSetup | None = None
        self._reach_at = None           # the pose of the distances _reach keeps
        self._last_plan = None          # ((scenario, points, inflation), plan) of the last run
        self.casts = 0                  # ray batches actually cast (benchmarks report it)
        self.rng = np.random.default_rng(0)

    # ------------------------------------------------------------ building

    def _robot_shape(self, p: RobotProfile) -> int:
        """A cylinder of the profile's radius, or the prism over its footprint polygon (PyBullet makes a
        convex hull of the corners: ROBOTIS' footprints are rectangles)."""
        if not p.footprint:
            return pb.createCollisionShape(pb.GEOM_CYLINDER, radius=p.radius, height=p.height,
                                           physicsClientId=self.client)
        h = p.height / 2
        return pb.createCollisionShape(pb.GEOM_MESH, vertices=[[x, y, z] for x, y in p.footprint for z in (-h, h)],
                                       physicsClientId=self.client)

    def load(self, scenario: Scenario) -> None:
        """Make ``scenario`` this world's (its walls now, its boxes on ``reset``): training on many
        worlds keeps one PyBullet client, not one per world."""
        for b in self._walls + self._boxes:
            pb.removeBody(b, physicsClientId=self.client)
        self._boxes, self._box_sizes = [], []
        self.scenario = scenario
        self._walls = [self._box(w.size, w.position, w.yaw) for w in scenario.walls]
        self._wall_geo = np.array([_columns(w.size, w.position, w.yaw) for w in scenario.walls]).reshape(-1, 6)
        self.setup = None

    def _box(self, size, position, yaw=0.0) -> int:
        half = [s / 2.0 for s in size]
        key = tuple(half)
        if key not in self._shapes:     # one shape per size: a run's new bodies share them
            self._shapes[key] = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=half, physicsClientId=self.client)
        shape = self._shapes[key]
        return pb.createMultiBody(baseMass=0.0, baseCollisionShapeIndex=shape, physicsClientId=self.client,
                                  basePosition=[position[0], position[1], half[2]],
                                  baseOrientation=pb.getQuaternionFromEuler([0, 0, yaw]))

    def close(self) -> None:
        if self.host is not None:       # the host's client: it closes it
            self.client = None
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
        obstacles = self.setup.obstacles
        sizes = [o.size for o in obstacles]
        if sizes == self._box_sizes:    # the same scenario's next run: move the bodies it has
            for b, o in zip(self._boxes, obstacles):
                pb.resetBasePositionAndOrientation(b, [o.start[0], o.start[1], o.size[2] / 2], [0, 0, 0, 1],
                                                   physicsClientId=self.client)
        else:
            for b in self._boxes:
                pb.removeBody(b, physicsClientId=self.client)
            self._boxes, self._box_sizes = [self._box(o.size, o.start) for o in obstacles], sizes
        self._moving = [i for i, o in enumerate(obstacles) if o.motion is not None]
        # every body's box as columns (cx, cy, hx, hy, cos, sin): the obstacles', then the walls'
        self._geo = np.vstack([np.array([_columns(o.size, o.start) for o in obstacles]).reshape(-1, 6),
                               self._wall_geo])
        # the rows the lidar's plane cuts (a body lower than the lidar is felt, never seen); None: all
        heights = np.array([o.size[2] for o in obstacles] + [w.size[2] for w in self.scenario.walls], dtype=float)
        low = heights <= self.base_profile.lidar_height
        self._seen_rows = np.flatnonzero(~low) if low.any() else None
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
        self.plan = self._plan_for([(x, y)] + list(self.setup.goals))
        self._place()
        self.clearance = self._clearance()

    def _plan_for(self, points: list) -> np.ndarray:
        """The global plan through ``points``; the last one is kept, so that runs from the same start to
        the same goals (a shared world's, which restart while the others drive) do not plan again."""
        key = (self.scenario, points, self.profile.radius)
        last = self._last_plan
        if last is None or last[0][0] is not key[0] or last[0][1:] != key[1:]:
            plan = global_planner.plan(self.scenario.global_planner, self.scenario.bounds, self.scenario.walls,
                                       points, inflation=self.profile.radius)
            last = self._last_plan = (key, plan)
        return last[1].copy()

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
        self._reach_at = None
        pb.resetBasePositionAndOrientation(self._robot, [self.x, self.y, self.profile.height / 2],
                                           pb.getQuaternionFromEuler([0, 0, self.yaw]),
                                           physicsClientId=self.client)
        for i in self._moving:
            o = self.setup.obstacles[i]
            px, py = o.position(self.t)
            self._geo[i, :2] = px, py
            pb.resetBasePositionAndOrientation(self._boxes[i], [px, py, o.size[2] / 2], [0, 0, 0, 1],
                                               physicsClientId=self.client)

    def step(self, v_cmd: float, w_cmd: float) -> StepInfo:
        """Advance one control period under a velocity command (clamped; non-finite stops)."""
        if self.outcome is not None:
            return StepInfo(self.outcome, False, self.clearance)
        self.move(v_cmd, w_cmd)
        return self.judge()

    def move(self, v_cmd: float, w_cmd: float) -> None:
        """The motion of one period, without its outcome (a shared world moves every robot, then judges)."""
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

    def judge(self) -> StepInfo:
        """The outcome of the period just moved: contact, bounds, goals, time."""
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
        """PyBullet's contact test, asked only of the bodies within a few centimetres of the robot."""
        near = np.flatnonzero(self._distances() <= TOUCH_MARGIN)
        bodies = self._boxes + self._walls
        return any(pb.getClosestPoints(self._robot, bodies[i], distance=0.0, physicsClientId=self.client)
                   for i in near) or any(self._peer_distance(p, 0.0) <= 0.0 for p in self._near_peers(TOUCH_MARGIN))

    # ------------------------------------------------------------ other robots

    def body_columns(self) -> list[float]:
        """This robot's body as a box's columns (cx, cy, hx, hy, cos, sin): the square around its disc, or
        the rectangle around its footprint; what another robot's culls take it for."""
        if not self.profile.footprint:
            r = self.profile.radius
            return [self.x, self.y, r, r, 1.0, 0.0]
        fx, fy = np.asarray(self.profile.footprint, dtype=float).T
        bx, by = (fx.min() + fx.max()) / 2.0, (fy.min() + fy.max()) / 2.0
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return [self.x + c * bx - s * by, self.y + s * bx + c * by, (fx.max() - fx.min()) / 2.0,
                (fy.max() - fy.min()) / 2.0, c, s]

    def set_peers(self, peers: list["World"]) -> None:
        """The other robots in this PyBullet world, each placed by a ``reset`` of its own."""
        self.peers = list(peers)
        if self.setup is not None:
            self.clearance = self._clearance()

    def _peer_geo(self) -> np.ndarray:
        """The other robots' bodies as box columns, one row each."""
        return np.array([p.body_columns() for p in self.peers]).reshape(-1, 6)

    def _seen_geo(self) -> np.ndarray:
        """Every body the lidar may meet as columns: the boxes, the walls, then the other robots."""
        return np.vstack([self._geo, self._peer_geo()]) if self.peers else self._geo

    def _peer_box_distances(self) -> np.ndarray:
        """From this robot's disc to each other robot's box (never more than to its body)."""
        return _circle_boxes(self.x, self.y, self.profile.radius, self._peer_geo())

    def clear_of_peers(self, x: float, y: float, margin: float) -> bool:
        """Whether this robot's disc at (x, y) would lie farther than ``margin`` from every other robot."""
        return bool(np.all(_circle_boxes(x, y, self.profile.radius, self._peer_geo()) > margin))

    def _near_peers(self, reach: float) -> list["World"]:
        """The other robots whose box lies within ``reach`` of this robot's disc."""
        if not self.peers:
            return []
        return [p for p, d in zip(self.peers, self._peer_box_distances()) if d <= reach]

    def _peer_distance(self, peer: "World", reach: float) -> float:
        """PyBullet's distance between the two bodies (<= 0 in contact), inf beyond ``reach``."""
        pts = pb.getClosestPoints(self._robot, peer._robot, distance=reach, physicsClientId=self.client)
        return min((q[8] for q in pts), default=math.inf)

    def _peer_clearance(self, reach: float) -> float:
        """Distance from this robot's body to the nearest other robot, if it is within ``reach``."""
        return min((self._peer_distance(p, reach) for p in self._near_peers(reach)), default=math.inf)

    def _reach(self) -> np.ndarray:
        """From the robot's centre to each box and wall: contact, clearance and the lidar's cull all
        ask for it, so it is computed once for each pose (``_place`` forgets it as the boxes move)."""
        if self._reach_at != (self.x, self.y):
            self._reach_at, self._reach_d = (self.x, self.y), _circle_boxes(self.x, self.y, 0.0, self._geo)
        return self._reach_d

    def _distances(self) -> np.ndarray:
        """From the robot's disc to each box and wall (``_circle_boxes`` subtracts the radius last too)."""
        return self._reach() - self.profile.radius

    def _clearance(self) -> float:
        """Distance from the robot's body to the nearest box, wall or other robot."""
        out = self._polygon_clearance() if self.profile.footprint else self._circle_clearance()
        if self.peers:
            out = min(out, self._peer_clearance(min(out, self.lidar.range_max)))
        return out

    def _polygon_clearance(self) -> float:
        """A polygon body's clearance, PyBullet's distance of its prism: asked of the body nearest the
        circumscribed circle, then of every one no farther from that circle than the answer (the
        polygon lies inside the circle and holds its centre, so no other can be nearer)."""
        d = self._distances()
        if not len(d):
            return math.inf
        bodies = self._boxes + self._walls

        def dist(i: int, reach: float) -> float:
            pts = pb.getClosestPoints(self._robot, bodies[i], distance=reach, physicsClientId=self.client)
            return min((q[8] for q in pts), default=math.inf)
        j = int(np.argmin(d))
        out = dist(j, float(d[j]) + self.profile.radius + 1e-3)
        for i in np.flatnonzero(d < out).tolist():
            out = min(out, dist(i, out))
        return out

    def _circle_clearance(self) -> float:
        """Distance from the circle of the profile's radius to the nearest box or wall (analytic, exact for boxes): the
        nearest few found all at once, then measured one by one, so the figure is the scalar one."""
        d = self._distances()
        if not len(d):
            return math.inf
        r, obstacles, walls = self.profile.radius, self.setup.obstacles, self.scenario.walls
        out = math.inf
        for i in np.flatnonzero(d <= d.min() + 1e-6).tolist():
            if i < len(obstacles):
                px, py = self._geo[i, :2].tolist()
                out = min(out, circle_box_distance(self.x, self.y, r, px, py, *obstacles[i].size[:2]))
            else:
                w = walls[i - len(obstacles)]
                out = min(out, circle_box_distance(self.x, self.y, r, *w.position, w.size[0], w.size[1], w.yaw))
        return out

    # ------------------------------------------------------------ sensors

    def ranges(self) -> np.ndarray:
        """One lidar sweep by the world's ``lidar_model``."""
        return self.analytic_ranges() if self.lidar_model == "analytic" else self.pybullet_ranges()

    def pybullet_ranges(self) -> np.ndarray:
        """One lidar sweep: PyBullet's rayTestBatch from the lidar's height, cast only for the beams
        that can meet some body (the others hit nothing); the referee of the analytic one."""
        L = self.lidar
        nearest = self._circle_clearance()
        if self.peers:
            nearest = min(nearest, float(self._peer_box_distances().min()))
        if nearest + self.profile.radius > L.range_max + 1e-6:
            # nothing lies within range, so no ray can hit (saves the batch)
            return L.drop(np.full(L.beams, np.inf), self.rng)
        cast = self._beams_near()
        r = np.full(L.beams, L.range_max)
        hit = np.zeros(L.beams, dtype=bool)
        if cast.any():
            self._cast(cast, r, hit)
        return L.measure(r, hit, self.rng)

    def _sectors(self, geo: np.ndarray | None = None, reach: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The bodies a beam can meet and the beams each can: body ``i`` of ``near`` (rows of ``geo``,
        default every body the lidar may meet) can be met by
        the beams ``lo[i]`` to ``lo[i] + width[i] - 1`` (mod the beam count), those within the angle
        its corners span (the box grown by a millimetre) widened by a beam either side; every beam
        where the box holds the lidar. ``reach``: the distances from the lidar to ``geo``'s bodies, if known."""
        L, n = self.lidar, self.lidar.beams
        if geo is None:
            geo = self._seen_geo()
            reach = None if self.peers else self._reach()
        if reach is None:
            reach = _circle_boxes(self.x, self.y, 0.0, geo)
        near = np.flatnonzero(reach <= L.range_max + 1e-3)
        g = geo[near]
        px, py = g[:, 0] - self.x, g[:, 1] - self.y
        hx, hy, c, s = g[:, 2:3] + 1e-3, g[:, 3:4] + 1e-3, g[:, 4:5], g[:, 5:6]
        u, v = hx * _CORNER_U, hy * _CORNER_V                          # the four corners, one row a body
        centre = np.arctan2(py, px)
        rel = np.arctan2(py[:, None] + s * u + c * v, px[:, None] + c * u - s * v) - centre[:, None]
        rel = (rel + np.pi) % (2.0 * np.pi) - np.pi                   # each corner's angle from the centre's
        low, high = rel.min(axis=1), rel.max(axis=1)
        start = centre + low - self.yaw - self.beam_angles[0]
        lo = (np.floor(start / self.angle_increment).astype(int) - 1) % n
        width = np.ceil((high - low) / self.angle_increment).astype(int) + 3
        hx, hy, c, s = hx[:, 0], hy[:, 0], c[:, 0], s[:, 0]
        holds = (np.abs(c * px + s * py) <= hx) & (np.abs(-s * px + c * py) <= hy)
        width[holds | (width > n)] = n
        return near, lo, width

    def _beams_near(self, geo: np.ndarray | None = None) -> np.ndarray:
        """The beams whose ray can meet some body of ``geo`` (default: any; the others hit nothing)."""
        n = self.lidar.beams
        _, lo, width = self._sectors(geo)
        # each body's beams [lo, lo + width) on two turns of the circle, counted by a running sum
        marks = np.zeros(2 * n + 1, dtype=int)
        np.add.at(marks, lo, 1)
        np.add.at(marks, lo + width, -1)
        inside = np.cumsum(marks)[:2 * n] > 0
        return inside[:n] | inside[n:]

    def _cast(self, cast: np.ndarray, r: np.ndarray, hit: np.ndarray) -> None:
        """PyBullet's ray test for the beams ``cast`` (a mask), written into ``r`` and ``hit``."""
        L = self.lidar
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        dx = c * self._cos[cast] - s * self._sin[cast]
        dy = s * self._cos[cast] + c * self._sin[cast]
        # Rays start at range_min, outside the robot's own body, which they must not see.
        f, t = np.empty((len(dx), 3)), np.empty((len(dx), 3))
        f[:, 0] = self.x + dx * L.range_min
        f[:, 1] = self.y + dy * L.range_min
        f[:, 2] = t[:, 2] = self.profile.lidar_height
        t[:, 0] = self.x + dx * L.range_max
        t[:, 1] = self.y + dy * L.range_max
        hits = pb.rayTestBatch(f, t, numThreads=0, physicsClientId=self.client)
        self.casts += 1
        ids, _, frac = list(zip(*hits))[:3]
        r[cast] = L.range_min + np.asarray(frac) * (L.range_max - L.range_min)
        hit[cast] = np.asarray(ids) >= 0

    def analytic_ranges(self) -> np.ndarray:
        """The same sweep in closed form (``box_ranges``) against the boxes and walls the lidar's plane
        cuts, each cast only by the beams that can meet it, with the same noise and dropout. Another
        robot (a cylinder or a prism, not a box) is left to PyBullet: the beams that can meet it are
        cast by ``rayTestBatch``, whose answer for them counts every body."""
        L, rows = self.lidar, self._seen_rows
        geo, reach = (self._geo, self._reach()) if rows is None else (self._geo[rows], self._reach()[rows])
        near, lo, width = self._sectors(geo, reach)
        body = np.repeat(near, width)
        beam = (np.repeat(lo, width) + np.arange(len(body)) - np.repeat(np.cumsum(width) - width, width)) % L.beams
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        cos_d = c * self._cos[beam] - s * self._sin[beam]
        sin_d = s * self._cos[beam] + c * self._sin[beam]
        r = np.full(L.beams, np.inf)
        np.minimum.at(r, beam, _slab(self.x, self.y, cos_d, sin_d, geo[body], L.range_min, L.range_max))
        hit = np.isfinite(r)
        if self.peers:
            cast = self._beams_near(self._peer_geo())
            if cast.any():
                self._cast(cast, r, hit)
        return L.measure(r, hit, self.rng)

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
