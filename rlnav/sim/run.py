"""One simulated run as the referee records it, and the timing rules every simulated robot obeys."""

from __future__ import annotations

import math

from rlnav.metrics import run_metrics
from rlnav.sim.world import World

CMD_TIMEOUT_S = 0.5        # real time: the base stops when commands stop (motor-controller watchdog)


class RunRecorder:
    """Ground-truth record of one run: the evaluation JSON's per-run fields."""

    def __init__(self, world: World):
        self.world = world
        self.traj: list[list[float]] = []
        self.tracks: list[list[list[float]]] = [[] for _ in world.setup.obstacles]
        # a box that stands still keeps its one place: a BARN world's hundreds of cells, each sampled
        # every period, made a long run's record bigger than a message may be
        self.moves = [o.motion is not None and o.motion.speed > 0.0 for o in world.setup.obstacles]
        self.min_clearance = math.inf
        self.sample()

    def sample(self) -> None:
        w = self.world
        self.traj.append([round(w.t, 4), w.x, w.y, w.yaw])
        for track, moves, (px, py) in zip(self.tracks, self.moves, w.obstacle_positions()):
            if moves or not track:
                track.append([round(w.t, 4), px, py])
        self.min_clearance = min(self.min_clearance, w.clearance)

    def record(self) -> dict:
        w = self.world
        rec = {"seed": w.seed, "outcome": w.outcome, "trajectory": self.traj,
               "planned_path": w.plan.tolist(), "goals": [list(g) for g in w.goals],
               "obstacles": [{"size": list(o.size), "track": tr} for o, tr in zip(w.setup.obstacles, self.tracks)],
               "min_clearance_m": self.min_clearance if math.isfinite(self.min_clearance) else 1e9}
        rec.update(run_metrics(rec))
        return rec
