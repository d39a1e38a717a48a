"""Helpers of the dashboard tests: start `rlnav dashboard`, real episode records from the PyBullet world,
and a plain follower that drives a real-time `rlnav sim` along its plan over Zenoh.

The episodes are real: a pure-pursuit controller with epsilon-random actions drives the World, and
epsilon falls from one episode to the next, so the reward curve grows the way a learning curve does.
"""

from __future__ import annotations

import math
import os
import threading
import time
from pathlib import Path

import numpy as np

from conftest import free_port, wait_port
from rlnav import messages as m
from rlnav.bus import Bus
from rlnav.geometry import wrap_angle
from rlnav.protocol import RobotKeys, TrainerKeys
from rlnav.scenario import load_scenario
from rlnav.sim.world import LidarConfig, World


def start_dashboard(procs, router: str, data_dir: Path, port: int | None = None, env=None):
    """A real `rlnav dashboard` process; returns (base_url, process, port)."""
    port = port or free_port()
    p = procs.start("dashboard", "--port", str(port), "--data-dir", str(data_dir), "--connect", router,
                    env=env)
    wait_port(port, timeout=30)
    return f"http://127.0.0.1:{port}", p, port


def read_token(data_dir: Path) -> str:
    return (Path(data_dir) / "dashboard.token").read_text().strip()


def pursue(x, y, yaw, plan: np.ndarray, ranges=None, angles=None, lookahead: float = 0.6, v_max: float = 0.6):
    """Pure pursuit on the plan: (v, w) toward the point ``lookahead`` ahead of the closest one; with a
    scan, it turns to the free heading nearest that direction when something is within 1 m ahead."""
    d = np.hypot(plan[:, 0] - x, plan[:, 1] - y)
    i = int(np.argmin(d))
    j = min(i + max(1, int(lookahead / 0.2)), len(plan) - 1)
    tx, ty = plan[j]
    err = wrap_angle(math.atan2(ty - y, tx - x) - yaw)
    if ranges is not None:
        r = np.asarray(ranges, float)
        a = np.asarray(angles, float)
        r = np.where(np.isfinite(r), r, 10.0)
        def clear(h, dist):
            off = np.abs((a - h + np.pi) % (2 * np.pi) - np.pi)
            ahead, side = off < 0.45, off < 1.3
            return (not ahead.any() or r[ahead].min() > dist) and (not side.any() or r[side].min() > 0.4)
        if not clear(err, 1.0):
            cands = sorted(np.linspace(-1.6, 1.6, 33), key=lambda h: abs(h - err))
            err = next((h for h in cands if clear(h, 1.2)), 1.6)
    v = v_max if abs(err) < 0.5 else 0.1
    return v, max(-2.0, min(2.0, 2.5 * err))


def run_episode(world: World, seed: int, epsilon: float, rng, max_steps: int = 400) -> dict:
    """One real episode in the PyBullet world; reward: progress to the goal, +10 reached, -10 failed."""
    world.reset(seed)
    angles = world.scan(0.0).angles()
    traj, rewards = [[0.0, world.x, world.y, world.yaw]], []
    gx, gy = world.goal
    dist = math.hypot(gx - world.x, gy - world.y)
    for _ in range(max_steps):
        if rng.random() < epsilon:
            v, w = rng.uniform(0.0, 0.6), rng.uniform(-2.0, 2.0)
        else:
            v, w = pursue(world.x, world.y, world.yaw, world.plan, world.ranges(), angles)
        info = world.step(v, w)
        gx, gy = world.goal
        nd = math.hypot(gx - world.x, gy - world.y)
        r = (dist - nd) * 5.0 - 0.05
        dist = nd
        if info.outcome == "reached":
            r += 10.0
        elif info.outcome in ("collision", "out_of_bounds"):
            r -= 10.0
        rewards.append(round(r, 4))
        traj.append([round(world.t, 3), world.x, world.y, world.yaw])
        if info.outcome is not None:
            break
    outcome = world.outcome or "timeout"
    return {"outcome": outcome, "trajectory": traj, "rewards": rewards, "reward": float(sum(rewards)),
            "length": len(rewards), "time_s": world.t}


def episode_record(run_id: str, i: int, scenario: str, seed: int, ep: dict, epsilon: float) -> dict:
    return {"run_id": run_id, "episode": i, "robot": "worker0", "scenario": scenario, "seed": seed,
            "reward": ep["reward"], "length": ep["length"], "outcome": ep["outcome"], "epsilon": epsilon,
            "loss": None if i == 0 else 1.0 / (i + 1), "time_s": ep["time_s"], "stamp": time.time(),
            "greedy": i % 10 == 9, "trajectory": ep["trajectory"], "rewards": ep["rewards"]}


class TrainingFeed:
    """Publishes a training run's status and real episode records on the trainer's keys, in a thread."""

    def __init__(self, router: str, run_id: str = "feed-run", scenario: str = "scn1b", episodes: int = 40,
                 period_s: float = 0.3):
        self.router, self.run_id, self.scenario = router, run_id, scenario
        self.episodes, self.period_s = episodes, period_s
        self.sent = 0
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)

    def _run(self):
        world = World(load_scenario(self.scenario), lidar=LidarConfig(beams=24))
        rng = np.random.default_rng(0)
        try:
            with Bus(connect=[self.router]) as bus:
                time.sleep(0.5)
                for i in range(self.episodes):
                    if self.stop.is_set():
                        break
                    eps = max(0.05, 0.9 * (1 - i / (0.7 * self.episodes)))
                    ep = run_episode(world, seed=i, epsilon=eps, rng=rng)
                    bus.put(TrainerKeys.episodes, m.pack(episode_record(self.run_id, i, self.scenario, i, ep, eps)), reliable=True)
                    bus.put(TrainerKeys.status, m.pack({
                        "run_id": self.run_id, "agent": "dqn", "config": {"scenario": self.scenario},
                        "state": "running" if i < self.episodes - 1 else "finished", "episodes": i + 1,
                        "updates": 10 * i, "transitions": 150 * (i + 1), "dropped": 0,
                        "stamp": time.time()}), reliable=True)
                    self.sent = i + 1
                    self.stop.wait(self.period_s)
        finally:
            world.close()

    def __enter__(self):
        self.thread.start()
        return self

    def __exit__(self, *exc):
        self.stop.set()
        self.thread.join(timeout=30)


class Follower:
    """Drives a real-time `rlnav sim` along its plan: reads odom and plan, sends cmd_vel at 10 Hz."""

    def __init__(self, router: str, robot: str = "robot0"):
        self.router, self.keys = router, RobotKeys(robot)
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)

    def _run(self):
        with Bus(connect=[self.router]) as bus:
            odoms, plans = bus.inbox(self.keys.odom, maxsize=4), bus.inbox(self.keys.plan, maxsize=2)
            scans = bus.inbox(self.keys.scan, maxsize=2)
            odom = plan = scan = None
            while not self.stop.wait(0.1):
                for _, p in odoms.drain():
                    odom = m.decode_odom(p)
                for _, p in plans.drain():
                    plan = m.decode_path(p).points
                for _, p in scans.drain():
                    scan = m.decode_scan(p)
                if odom is None or plan is None:
                    continue
                v, w = pursue(odom.x, odom.y, odom.yaw, plan, scan and scan.clean_ranges(), scan and scan.angles(),
                              v_max=0.5)
                bus.put(self.keys.cmd_vel, m.encode_twist(m.Twist(v, w)))

    def __enter__(self):
        self.thread.start()
        return self

    def __exit__(self, *exc):
        self.stop.set()
        self.thread.join(timeout=5)


def browser_path() -> str | None:
    for p in ("/usr/bin/chromium", "/usr/bin/chromium-browser"):
        if os.path.exists(p):
            return p
    return None
