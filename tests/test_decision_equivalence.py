"""The encoder's fast path gives the same states, bit for bit, as the plain computation below, and the
policy the same actions: the shipped models' published results and every training run depend on it.

:class:`Reference` is the encoder as first written (one numpy expression per quantity, the whole plan
searched each step); rlnav/agent/encoding.py computes the same numbers with tables kept per plan and
per scan geometry. The fast test feeds both random plans, poses and scans (no returns, NaN, -inf,
negative ranges, several lidar geometries, replans, several goals); the slow one replays the decisions
of drives through the paper's scenarios (the default model) and through walls worlds with replanning
(the walls model), with the planner and the training environment both encoding."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rlnav.agent.encoding import EncodingConfig, Encoder, Features
from rlnav.geometry import wrap_angle
from rlnav.messages import Scan
from tests.conftest import REPO

_EPS = 1e-9


def quantise_range(r, bands, range_max):
    r = np.asarray(r, dtype=np.float64)
    r = np.where(np.isfinite(r), np.clip(r, 0.0, range_max), range_max)
    out = np.full_like(r, range_max)
    for lo, hi, res in bands:
        m = (r >= lo) & (r < hi) & (r < range_max)
        out = np.where(m, lo + res * np.floor((r - lo) / res + _EPS), out)
    return np.minimum(out, range_max)


def sector_of(angles, sectors):
    width = 2.0 * math.pi / sectors
    a = np.mod(np.asarray(angles, dtype=np.float64) + width / 2.0, 2.0 * math.pi)
    return np.floor(a / width + _EPS).astype(np.int64) % sectors


def quantise_angle(a, res):
    return res * round(wrap_angle(a) / res)


def quantise_step(d, res):
    return res * math.floor(d / res + _EPS)


class Reference:
    """The state of rlnav/agent/encoding.py computed plainly (see its module docstring)."""

    def __init__(self, config: EncodingConfig, dt: float = 0.1):
        self.cfg, self.dt = config, dt
        self.reset(np.zeros((1, 2)))

    def reset(self, plan, goals=None, goal_tolerance=0.2):
        self.replace_plan(plan)
        self.goals = [tuple(map(float, g)) for g in goals] if goals is not None and len(goals) else [tuple(self.plan[-1])]
        self.goal_index = 0
        self.goal_tolerance = goal_tolerance
        self.prev = None

    def replace_plan(self, plan):
        p = np.asarray(plan, dtype=np.float64).reshape(-1, 2)
        self.plan = p
        self.a, self.ab = p[:-1], p[1:] - p[:-1]
        self.L2 = np.einsum("ij,ij->i", self.ab, self.ab)
        self.seglen = np.sqrt(self.L2)
        self.L2_div = np.where(self.L2 > 0, self.L2, 1.0)
        self.cum = np.concatenate([[0.0], np.cumsum(self.seglen)])

    def closest(self, x, y):
        if len(self.plan) == 1:
            return math.hypot(x - self.plan[0, 0], y - self.plan[0, 1]), 0.0, -1
        ap = np.array([x, y]) - self.a
        t = np.clip(np.einsum("ij,ij->i", ap, self.ab) / self.L2_div, 0.0, 1.0)
        off = ap - self.ab * t[:, None]
        d2 = np.einsum("ij,ij->i", off, off)
        i = int(np.argmin(d2))
        return math.sqrt(d2[i]), float(self.cum[i] + t[i] * self.seglen[i]), i

    def signed(self, x, y, yaw, d, i):
        if i < 0 or self.L2[i] <= 0:
            return d, 0.0
        ax, ay = self.a[i]
        bx, by = self.ab[i]
        side = bx * (y - ay) - by * (x - ax)
        return (d if side >= 0 else -d), wrap_angle(yaw - math.atan2(by, bx))

    def at(self, s):
        if len(self.plan) == 1:
            return float(self.plan[0, 0]), float(self.plan[0, 1])
        s = min(max(s, 0.0), self.cum[-1])
        return float(np.interp(s, self.cum, self.plan[:, 0])), float(np.interp(s, self.cum, self.plan[:, 1]))

    def ahead(self, x, y, yaw, s):
        c = self.cfg
        arc = np.minimum(s + c.path_spacing * np.arange(1, c.path_points + 1), self.cum[-1])
        if len(self.plan) == 1:
            px, py = np.full(len(arc), self.plan[0, 0]), np.full(len(arc), self.plan[0, 1])
        else:
            px, py = np.interp(arc, self.cum, self.plan[:, 0]), np.interp(arc, self.cum, self.plan[:, 1])
        dx, dy = px - x, py - y
        cy, sy = math.cos(yaw), math.sin(yaw)
        return np.stack([cy * dx + sy * dy, -sy * dx + cy * dy], axis=1)

    def sectors(self, scan):
        k = sector_of(scan.angle_min + scan.angle_increment * np.arange(len(scan.ranges)), self.cfg.sectors)
        angles = 2.0 * math.pi / self.cfg.sectors * np.arange(self.cfg.sectors)
        return k, np.cos(angles)

    def sector_ranges(self, scan):
        rmax = self.cfg.range_max
        r = np.asarray(scan.ranges, dtype=np.float64)
        r = np.where(np.isfinite(r) & (r < scan.range_max), np.maximum(r, 0.0), rmax)
        r = np.minimum(r, rmax)
        k, _ = self.sectors(scan)
        order = np.argsort(k, kind="stable")
        present = np.unique(k[order])
        out = np.full(self.cfg.sectors, rmax)
        out[present] = np.minimum.reduceat(r[order], np.searchsorted(k[order], present))
        return out

    def features(self, pose, scan):
        x, y, yaw = (float(v) for v in pose)
        c = self.cfg
        while self.goal_index < len(self.goals) - 1 and \
                math.hypot(x - self.goals[self.goal_index][0], y - self.goals[self.goal_index][1]) <= self.goal_tolerance:
            self.goal_index += 1
        d, s, i = self.closest(x, y)
        off, head = self.signed(x, y, yaw, d, i) if c.path_features else (0.0, 0.0)
        lx, ly = self.at(s + c.lookahead)
        angle = wrap_angle(math.atan2(ly - y, lx - x) - yaw) if math.hypot(lx - x, ly - y) > 1e-9 else 0.0
        sec = self.sector_ranges(scan)
        gx, gy = self.goals[min(self.goal_index, len(self.goals) - 1)]
        gd = math.hypot(gx - x, gy - y)
        gb = wrap_angle(math.atan2(gy - y, gx - x) - yaw) if gd > 1e-9 else 0.0
        return Features(angle=angle, path_distance=d, min_range=float(sec.min()), sector_min=sec,
                        goal_distance=gd, goal_bearing=gb, progress=s, path_length=float(self.cum[-1]),
                        path_offset=off, path_heading=head,
                        path_ahead=self.ahead(x, y, yaw, s) if c.path_points else None)

    def encode(self, pose, vel, scan, f=None):
        f = f or self.features(pose, scan)
        c, q = self.cfg, self.cfg.quantise
        vals = [quantise_angle(f.angle, c.angle_resolution) if q else f.angle,
                min(quantise_step(f.path_distance, c.distance_resolution) if q else f.path_distance,
                    c.max_path_distance)]
        sec = quantise_range(f.sector_min, c.bands, c.range_max) if q else f.sector_min
        out = np.empty(c.dim, dtype=np.float32)
        out[0:2] = vals
        out[2:2 + c.sectors] = sec
        i = 2 + c.sectors
        if c.goal_features:
            gd = min(f.goal_distance, c.goal_distance_max)
            out[i] = quantise_step(gd, c.distance_resolution) if q else gd
            out[i + 1] = quantise_angle(f.goal_bearing, c.angle_resolution) if q else f.goal_bearing
            i += 2
        if c.motion_features:
            v = float(vel[0]) if vel is not None else 0.0
            if self.prev is None:
                m = np.zeros(c.sectors)
            else:
                _, cosk = self.sectors(scan)
                m = (f.sector_min - self.prev) / self.dt + v * cosk
                m = np.where((f.sector_min >= c.range_max) | (self.prev >= c.range_max), 0.0, m)
            m = np.clip(m, -c.motion_max, c.motion_max)
            out[i:i + c.sectors] = np.round(m / c.motion_resolution) * c.motion_resolution if q else m
            self.prev = f.sector_min.copy()
            i += c.sectors
        if c.path_features:
            off = max(-c.max_path_distance, min(c.max_path_distance, f.path_offset))
            out[i] = math.copysign(quantise_step(abs(off), c.distance_resolution), off) if q else off
            out[i + 1] = quantise_angle(f.path_heading, c.angle_resolution) if q else f.path_heading
            i += 2
        if c.path_points:
            pts = f.path_ahead.reshape(-1)
            out[i:i + 2 * c.path_points] = np.round(pts / c.distance_resolution) * c.distance_resolution if q else pts
        return out


def same(a, b) -> bool:
    """Equal to the bit (a NaN equals a NaN, -0.0 does not equal 0.0)."""
    a, b = np.asarray(a), np.asarray(b)
    return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()


def same_features(f: Features, g: Features) -> bool:
    return all(same(getattr(f, k), getattr(g, k)) for k in Features.__dataclass_fields__)


class Twin:
    """The encoder under test, and :class:`Reference` fed the same calls; every features and state
    they give must agree. Stands in for :class:`Encoder` where the planner and the env make one."""

    count = 0

    def __init__(self, config: EncodingConfig = EncodingConfig(), dt: float = 0.1):
        self.new, self.ref = Encoder(config, dt), Reference(config, dt)
        self.cfg, self.scale, self.pending = config, self.new.scale, {}

    def reset(self, plan, goals=None, goal_tolerance=0.2):
        self.new.reset(plan, goals, goal_tolerance)
        self.ref.reset(plan, goals, goal_tolerance)

    def replace_plan(self, plan):
        self.new.replace_plan(plan)
        self.ref.replace_plan(plan)

    plan = property(lambda self: self.new.plan)
    goals = property(lambda self: self.new.goals)
    goal_index = property(lambda self: self.new.goal_index)

    def features(self, pose, scan):
        f, g = self.new.features(pose, scan), self.ref.features(pose, scan)
        assert same_features(f, g), (f, g)
        assert self.new.goal_index == self.ref.goal_index
        self.pending = {id(f): g}
        return f

    def encode(self, pose, vel, scan, features=None):
        g = self.pending.pop(id(features)) if features is not None else None
        s, r = self.new.encode(pose, vel, scan, features), self.ref.encode(pose, vel, scan, g)
        assert same(s, r), (s, r)
        self.last_reference = r
        Twin.count += 1
        return s


CONFIGS = {
    "default": EncodingConfig(quantise=False, goal_features=True, motion_features=True, path_features=True),
    "walls": EncodingConfig(sectors=24, quantise=False, goal_features=True, motion_features=True,
                            path_features=True, path_points=6),
    "paper": EncodingConfig(),
    "all quantised": EncodingConfig(goal_features=True, motion_features=True, path_features=True, path_points=3,
                                    lookahead=0.5, path_spacing=0.4),
    "odd": EncodingConfig(sectors=7, range_max=5.0, quantise=False, motion_features=True, path_points=2),
}
GEOMETRIES = [(-math.pi, 2 * math.pi / 360, 360), (0.0, 2 * math.pi / 360, 360), (-math.pi, 2 * math.pi / 720, 720),
              (0.1, 2 * math.pi / 250, 250), (math.pi, -2 * math.pi / 360, 360)]


def random_plan(rng):
    kind = rng.integers(6)
    if kind == 0:
        return rng.normal(0, 2, (1, 2))                                   # one point
    n = int(rng.integers(2, 300))
    p = np.cumsum(rng.normal(0, 0.3, (n, 2)), axis=0)
    if kind == 1:
        p[rng.integers(n, size=n // 4)] = p[0]                            # repeated points, zero-length segments
    if kind == 2:
        p = np.concatenate([p, p[::-1] + 0.05])                           # there and back, near itself
    if kind == 3:
        p = np.repeat(p, 2, axis=0)                                       # every segment followed by a zero-length one
    return np.round(p, int(rng.integers(1, 4)))                          # ties between segments


def random_scan(rng, geometry, range_max=3.5):
    a0, inc, n = geometry
    r = rng.uniform(-0.2, 5.0, n).astype(np.float32)
    for bad in (np.inf, -np.inf, np.nan, 0.0, -0.0, range_max):
        r[rng.random(n) < 0.03] = bad
    if rng.random() < 0.1:
        r[:] = np.inf                                                      # nothing seen
    return Scan(stamp=0.0, angle_min=a0, angle_increment=inc, range_min=0.12, range_max=range_max, ranges=r)


@pytest.mark.parametrize("name", CONFIGS)
def test_random_plans_poses_and_scans_give_the_reference_states(name):
    rng = np.random.default_rng(list(CONFIGS).index(name))
    twin = Twin(CONFIGS[name], dt=0.1)
    for episode in range(15):
        plan = random_plan(rng)
        goals = None if rng.random() < 0.5 else [tuple(plan[j]) for j in sorted(rng.integers(len(plan), size=3))]
        twin.reset(plan, goals, goal_tolerance=0.3)
        geometry = GEOMETRIES[int(rng.integers(len(GEOMETRIES)))]
        pose = np.array([*plan[0] + rng.normal(0, 0.5, 2), rng.uniform(-4, 4)])
        for step in range(25):
            if rng.random() < 0.05:
                twin.replace_plan(random_plan(rng))
            if rng.random() < 0.1:
                geometry = GEOMETRIES[int(rng.integers(len(GEOMETRIES)))]
            if rng.random() < 0.05:
                pose = np.array([*rng.normal(0, 4, 2), rng.uniform(-10, 10)])           # a jump
            pose = pose + [*rng.normal(0, 0.1, 2), rng.normal(0, 0.2)]
            vel = None if rng.random() < 0.1 else (float(rng.normal(0.3, 0.3)), float(rng.normal(0, 1)))
            scan = random_scan(rng, geometry, twin.cfg.range_max if rng.random() < 0.8 else 2.0)
            if rng.random() < 0.5:
                twin.encode(tuple(pose), vel, scan)
            else:
                twin.encode(tuple(pose), vel, scan, twin.features(tuple(pose), scan))


def test_a_robot_on_a_vertex_at_zero_and_points_on_the_path():
    for c in CONFIGS.values():
        twin = Twin(c)
        twin.reset(np.array([[0.0, 0.0], [-1.0, -1.0], [-1.0, -1.0], [-2.0, 0.0]]))
        scan = random_scan(np.random.default_rng(0), GEOMETRIES[0])
        for pose in [(0.0, 0.0, 0.0), (-0.0, -0.0, -0.0), (-1.0, -1.0, math.pi), (-2.0, 0.0, -math.pi), (-0.5, -0.5, 1.0)]:
            twin.encode(pose, (0.0, 0.0), scan)


@pytest.mark.slow        # PyBullet drives: a minute or two
def test_recorded_drives_give_the_reference_states_and_actions(monkeypatch):
    """Drives of the shipped models, the planner's and the env's encoders each a :class:`Twin`, and
    each action the greedy one of the reference state."""
    import rlnav.agent.policy as policy_module
    import rlnav.sim.env as env_module
    from rlnav.agent.config import TrainConfig
    from rlnav.agent.model import ModelFile
    from rlnav.control.core import PlannerCore
    from rlnav.control.drive import WorldRobot, drive
    from rlnav.profile import PROFILES
    from rlnav.scenario import load_scenario
    from rlnav.sim.world import World
    from services.trainer.evaluation import Evaluator

    monkeypatch.setattr(policy_module, "Encoder", Twin)
    monkeypatch.setattr(env_module, "Encoder", Twin)
    command = policy_module.LearnedPolicy.command
    actions = []

    def checked(policy, pose, vel, scan):
        out = command(policy, pose, vel, scan)
        q = policy.model.qnet()(policy.encoder.last_reference)
        assert policy.last["action"] == int(np.argmax(q)), (policy.last, q)
        actions.append(policy.last["action"])
        return out
    monkeypatch.setattr(policy_module.LearnedPolicy, "command", checked)

    Twin.count = 0
    default = ModelFile.load(REPO / "models" / "dqn_default.rlnav")
    for name in ("scn1a", "scn1b", "scn1c", "scn2", "scn3", "scn4"):
        world = World(load_scenario(name), PROFILES["burger_sim"])
        try:
            drive(PlannerCore("dqn", PROFILES["burger_sim"], model=default), WorldRobot(world), seed=0)
        finally:
            world.close()
    walls = ModelFile.load(REPO / "models" / "dqn_walls.rlnav")
    ev = Evaluator(TrainConfig.from_dict(walls.training))
    try:
        for stage in ("rooms:val", "barn_unmapped:val", "corridor:val", "pillars:test"):
            ev.evaluate(walls, stage, runs=2)
    finally:
        ev.close()
    print(f"{Twin.count} states and {len(actions)} actions compared")
    assert Twin.count > 3000 and len(set(actions)) > 5, (Twin.count, len(actions))
