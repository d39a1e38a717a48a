"""``dwa``: the Dynamic Window Approach (Fox, Burgard, Thrun 1997), the paper's Eq. 3.

Circular trajectories (v, w) are sampled over the dynamic window, the velocities reachable within one
control period under the profile's accelerations. A pair is admissible when the robot can still stop
before the first obstacle on its arc (v <= sqrt(2 * dist * acc_v)). Each admissible pair is scored

    G(v, w) = sigma(alpha * heading(v, w) + beta * dist(v, w) + gamma * vel(v, w))      (Eq. 3)

with ``heading`` = 1 - |angle to the target| / pi at the arc's end (the target is the carrot on the
global plan, as ROS' dwa_local_planner follows the plan, not the bare goal), ``dist`` the clearance of
the arc to the nearest scanned point, capped, and ``vel`` = v / max_v. As in Fox et al. each term is
normalised over the window and sigma smooths the sum over neighbouring samples. Obstacles come only
from the scan (the box is not in the map, paper Sect. 5).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rlnav.control.plugin import LocalPlanner, carrot, scan_points_world
from rlnav.geometry import wrap_angle


def _smooth(G: np.ndarray) -> np.ndarray:
    """Fox et al.'s sigma: a 3x3 box blur over the (v, w) grid, admissibility kept as -inf."""
    ok = np.isfinite(G)
    g = np.where(ok, G, 0.0)
    pad = np.pad(g, 1, mode="edge")
    wpad = np.pad(ok.astype(float), 1, mode="edge")
    acc = sum(pad[i:i + g.shape[0], j:j + g.shape[1]] for i in range(3) for j in range(3))
    cnt = sum(wpad[i:i + g.shape[0], j:j + g.shape[1]] for i in range(3) for j in range(3))
    return np.where(ok, acc / np.maximum(cnt, 1.0), -np.inf)


@dataclass(frozen=True)
class DWAParams:
    sim_time: float = 1.7         # s of forward simulation (dwa_local_planner default sim_time)
    sim_dt: float = 0.1           # s between simulated poses
    window_dt: float = 0.1        # s: the window is what the accelerations reach in one control period
    v_samples: int = 11           # dwa_local_planner vx_samples (raised from 3 for a finer window)
    w_samples: int = 21           # dwa_local_planner vth_samples default 20
    alpha: float = 0.8            # heading weight (Fox et al. use 2 : 0.2 : 0.2 on normalised terms;
    beta: float = 0.1             # clearance weight    we keep their ratio of heading to the others
    gamma: float = 0.1            # velocity weight     but with the sum of weights 1)
    dist_cap: float = 1.0         # m: clearance beyond this scores the same
    lookahead: float = 0.5        # m: carrot distance along the plan beyond the arc's reach (max_v * sim_time)
    min_clearance: float = 0.02   # m: arcs passing closer than this to a scanned point collide
    brake_fraction: float = 0.8   # of max_acc_v assumed for the admissibility test


class DWAPlanner(LocalPlanner):
    name = "dwa"
    Params = DWAParams

    def reset(self) -> None:
        self.last_scores = None

    def compute_velocity(self, pose, velocity, scan):
        p, prof = self.params, self.profile
        x, y, yaw = pose
        v0, w0 = velocity
        dv, dw = prof.max_acc_v * p.window_dt, prof.max_acc_w * p.window_dt
        vs = np.linspace(max(0.0, v0 - dv), max(min(prof.max_v, v0 + dv), 0.0), p.v_samples)
        ws = np.linspace(max(-prof.max_w, w0 - dw), min(prof.max_w, w0 + dw), p.w_samples)
        V, W = np.meshgrid(vs, ws, indexing="ij")
        t = np.arange(1, int(round(p.sim_time / p.sim_dt)) + 1) * p.sim_dt
        # exact arcs from the current pose: (nv, nw, T)
        th = yaw + W[..., None] * t
        straight = np.abs(W) < 1e-6
        Wsafe = np.where(straight, 1.0, W)[..., None]
        X = np.where(straight[..., None], x + V[..., None] * t * math.cos(yaw),
                     x + V[..., None] / Wsafe * (np.sin(th) - math.sin(yaw)))
        Y = np.where(straight[..., None], y + V[..., None] * t * math.sin(yaw),
                     y - V[..., None] / Wsafe * (np.cos(th) - math.cos(yaw)))

        reach = prof.max_v * p.sim_time + prof.radius + p.dist_cap
        pts = scan_points_world(scan, pose, max_range=reach)
        if len(pts):
            d = np.sqrt((X[..., None] - pts[:, 0]) ** 2 + (Y[..., None] - pts[:, 1]) ** 2).min(axis=-1)
            d -= prof.radius                                      # clearance of the body: (nv, nw, T)
            # the robot's current clearance bounds an arc that only turns in place
            hit = d < p.min_clearance
            first = np.where(hit.any(-1), hit.argmax(-1), len(t))           # index of first contact
            t_hit = np.where(first < len(t), t[np.minimum(first, len(t) - 1)] - p.sim_dt, np.inf)
            with np.errstate(invalid="ignore"):
                travel = np.where(V > 0, V * t_hit, np.inf)
            admissible = V <= np.sqrt(2.0 * np.maximum(travel, 0.0) * prof.max_acc_v * p.brake_fraction)
            admissible |= (V == 0.0) & (first > 0)
            clear = np.minimum(d.min(-1), p.dist_cap)
        else:
            admissible = np.ones_like(V, dtype=bool)
            clear = np.full(V.shape, p.dist_cap)

        look = prof.max_v * p.sim_time + p.lookahead
        gx, gy = self.goals[0] if self.goals else self.plan[-1]       # the next goal, not cut
        target, _, _ = carrot(self.plan, pose, look, (gx, gy))
        if math.hypot(gx - x, gy - y) < look:
            target = np.array([gx, gy])
        # heading at the arc's end, or earlier where the arc would reach the target (near the goal)
        reach_t = (math.hypot(target[0] - x, target[1] - y) - p.lookahead) / np.maximum(V, 1e-6)
        k = np.clip(np.round(reach_t / p.sim_dt).astype(int) - 1, 0, len(t) - 1)[..., None]
        Xe, Ye, The = (np.take_along_axis(a, k, -1)[..., 0] for a in (X, Y, th))
        ang = np.arctan2(target[1] - Ye, target[0] - Xe) - The
        heading = 1.0 - np.abs(wrap_angle(ang)) / math.pi
        vel = V / max(prof.max_v, 1e-9)

        def norm(a):   # Fox et al.: each term normalised over the window
            a = np.where(admissible, a, np.nan)
            lo, hi = np.nanmin(a), np.nanmax(a)
            return np.nan_to_num((a - lo) / (hi - lo), nan=0.0) if hi > lo else np.zeros_like(V)

        if not admissible.any():
            return 0.0, 0.0
        G = p.alpha * norm(heading) + p.beta * norm(clear) + p.gamma * norm(vel)
        G = _smooth(np.where(admissible, G, -np.inf))
        i, j = np.unravel_index(int(np.argmax(G)), G.shape)
        self.last_scores = G
        return float(V[i, j]), float(W[i, j])
