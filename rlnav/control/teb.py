"""``teb``: a Timed Elastic Band (Roesmann et al.), the paper's Eqs. 1-2, with alternative topologies.

The band is a sequence of poses s_i = (x_i, y_i, theta_i) from the robot to a local goal on the global
plan and the time intervals dT_i between them. It minimises (Eq. 1)

    f(B) = sum_k gamma_k f_k(B)

as a sparse least-squares problem, like teb_local_planner's g2o graph: each f_k is a squared residual,
and the bounded ones take the penalty of Eq. 2 with order n = 1 before squaring (teb's
``penaltyBoundToInterval``): e(x, x_r, eps, S=1) = max(0, x - (x_r - eps)). The terms are

- time: dT_i (fastest path);
- velocity and angular velocity above the profile's limits (v_i = projected step / dT_i);
- acceleration of both, the first one against the robot's current velocity;
- non-holonomic kinematics (consecutive poses on one arc) and forward drive;
- obstacles: clearance of each pose (and each mid-point) to the scanned points below
  ``min_obstacle_dist``, and a weak inflation term below ``inflation_dist``.

It is solved by Levenberg-Marquardt (teb uses g2o's LM) with a finite-difference Jacobian computed in
one batched numpy evaluation. Alternative topologies follow teb's HomotopyClassPlanner in its simple
"left or right of each obstacle" exploration: the scan is split into obstacles, each obstacle between
the robot and the local goal gives a keypoint on either side, every side combination seeds a band,
seeds are told apart by which side of each obstacle they pass (their homotopy class), each class is
optimised, and the cheapest feasible band wins, the current class with a hysteresis. The velocity
command is read from the first two poses (teb's control_look_ahead_poses = 1).

Parameters are teb_local_planner's defaults where they carry over, scaled to the profile's limits.
Obstacles are only what the lidar sees (the box is not in the map, paper Sect. 5).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np

from rlnav.control.plugin import LocalPlanner, goal_arclength, scan_points_world
from rlnav.geometry import closest_point_on_path, path_length, point_at_arclength, resample_polyline, wrap_angle


@dataclass(frozen=True)
class TEBParams:
    dt_ref: float = 0.3                 # s, teb default
    max_lookahead: float = 3.0          # m, teb max_global_plan_lookahead_dist default
    min_samples: int = 5                # teb min_samples (3) raised for a smoother band
    max_samples: int = 18               # teb max_samples 500; bounded for 10 Hz in numpy
    min_obstacle_dist: float = 0.12     # m of clearance from the body (teb's Burger config: 0.1)
    inflation_dist: float = 0.35        # m, teb inflation_dist (0.6 default, scaled to the Burger)
    penalty_epsilon: float = 0.05       # teb penalty_epsilon 0.1, halved for the small robot
    w_max_vel_x: float = 2.0            # teb weight_max_vel_x
    w_max_vel_theta: float = 1.0        # teb weight_max_vel_theta
    w_acc_lim_x: float = 1.0            # teb weight_acc_lim_x
    w_acc_lim_theta: float = 1.0        # teb weight_acc_lim_theta
    w_kinematics_nh: float = 1000.0     # teb weight_kinematics_nh
    w_kinematics_forward: float = 1.0   # teb weight_kinematics_forward_drive
    w_optimaltime: float = 1.0          # teb weight_optimaltime
    w_obstacle: float = 50.0            # teb weight_obstacle
    w_inflation: float = 0.1            # teb weight_inflation
    max_vel_x_backwards: float = 0.2    # m/s, teb default 0.2 (capped by the profile)
    iterations: int = 8                 # LM iterations per cycle (teb: 4 outer x 5 inner, warm-started)
    homotopy: bool = True               # teb enable_homotopy_class_planning
    max_classes: int = 4                # teb max_number_classes
    max_obstacles: int = 2              # obstacles whose sides are explored (2^k seeds)
    cluster_gap: float = 0.3            # m between scan points of one obstacle
    keypoint_offset: float = 0.3        # m beyond an obstacle's side for a keypoint (+ radius)
    selection_hysteresis: float = 0.85  # the current class's cost is scaled by this when choosing
    switching_blocking: int = 0         # cycles a newly chosen class is kept if feasible (teb default 0)
    obstacle_points: int = 150          # scan points kept (0.1 m voxel filter, nearest first)
    feasibility_poses: int = 5          # teb feasibility_check_no_poses
    shadow_depth: float = 0.5           # m: unseen space right behind a return counts as occupied
    persistent_classes: bool = True     # keep and warm-start one band per class across cycles (as teb)


class TEBPlanner(LocalPlanner):
    name = "teb"
    Params = TEBParams

    def reset(self) -> None:
        self.prev_band: np.ndarray | None = None
        self.prev_sig = None
        self.classes = 0
        self.kept = 0
        self.bands: dict = {}

    # ------------------------------------------------------------ the problem

    def _residuals(self, Z, start, goal, v0, w0):
        """Residuals of Eq. 1 but the obstacles', for a batch of variable vectors Z (B, 3(n-1) + n)."""
        p, prof = self.params, self.profile
        B = Z.shape[0]
        n = self._n
        free = Z[:, :3 * (n - 1)].reshape(B, n - 1, 3)
        poses = np.concatenate([np.broadcast_to(start, (B, 1, 3)), free, np.broadcast_to(goal, (B, 1, 3))], 1)
        dT = np.maximum(Z[:, 3 * (n - 1):], 1e-3)
        x, y, th = poses[..., 0], poses[..., 1], poses[..., 2]
        dx, dy = np.diff(x, axis=1), np.diff(y, axis=1)
        c, s = np.cos(th), np.sin(th)
        proj = dx * c[:, :-1] + dy * s[:, :-1]
        v = proj / dT
        w = wrap_angle(np.diff(th, axis=1)) / dT
        eps = p.penalty_epsilon
        vmax, vback = prof.max_v, min(p.max_vel_x_backwards, -prof.min_v if prof.min_v < 0 else 0.0)
        r = [math.sqrt(p.w_optimaltime) * dT,
             math.sqrt(p.w_max_vel_x) * (np.maximum(0, v - (vmax - eps)) + np.maximum(0, -v - (vback - eps))),
             math.sqrt(p.w_max_vel_theta) * np.maximum(0, np.abs(w) - (prof.max_w - eps)),
             math.sqrt(p.w_kinematics_nh) * ((c[:, :-1] + c[:, 1:]) * dy - (s[:, :-1] + s[:, 1:]) * dx),
             math.sqrt(p.w_kinematics_forward) * np.maximum(0, -proj)]
        tm = 0.5 * (dT[:, 1:] + dT[:, :-1])
        acc_v = np.concatenate([(v[:, :1] - v0) / dT[:, :1], np.diff(v, axis=1) / tm], 1)
        acc_w = np.concatenate([(w[:, :1] - w0) / dT[:, :1], np.diff(w, axis=1) / tm], 1)
        r.append(math.sqrt(p.w_acc_lim_x) * np.maximum(0, np.abs(acc_v) - (prof.max_acc_v - eps)))
        r.append(math.sqrt(p.w_acc_lim_theta) * np.maximum(0, np.abs(acc_w) - (prof.max_acc_w - eps)))
        return np.concatenate(r, axis=1)

    def _obstacle(self, z, start, goal, obst):
        """Obstacle and inflation residuals of one band and their Jacobian (nz, m), analytic: each
        depends only on one pose's (or one mid-point's) position, through its nearest scanned point."""
        p, n = self.params, self._n
        nz = len(z)
        if not len(obst):
            return np.zeros(0), np.zeros((nz, 0))
        xy = np.vstack([start[:2], z[:3 * (n - 1)].reshape(n - 1, 3)[:, :2], goal[:2]])
        # queries: poses 1..n-1, then mid-points of edges 0..n-1
        q = np.vstack([xy[1:-1], 0.5 * (xy[1:] + xy[:-1])])
        diff = q[:, None, :] - obst[None, :, :]
        dist = np.sqrt((diff ** 2).sum(-1))
        k = dist.argmin(1)
        dmin = dist[np.arange(len(q)), k]
        unit = diff[np.arange(len(q)), k] / np.maximum(dmin, 1e-9)[:, None]
        d = dmin - self.profile.radius
        eps = p.penalty_epsilon
        out, jac = [], []
        for w, bound in ((p.w_obstacle, p.min_obstacle_dist), (p.w_inflation, p.inflation_dist)):
            sw = math.sqrt(w)
            active = (bound + eps) - d > 0
            out.append(sw * np.maximum(0, (bound + eps) - d))
            J = np.zeros((nz, len(q)))
            g = -sw * active[:, None] * unit                       # d r / d query point
            for i in range(n - 1):                                 # pose i+1 -> variables 3i, 3i+1
                J[3 * i:3 * i + 2, i] = g[i]
            for e in range(n):                                     # mid-point of edge e: poses e, e+1
                for pose in (e, e + 1):
                    if 1 <= pose <= n - 1:
                        J[3 * (pose - 1):3 * (pose - 1) + 2, n - 1 + e] += 0.5 * g[n - 1 + e]
            jac.append(J)
        return np.concatenate(out), np.hstack(jac)

    def _optimise(self, band, start, goal, v0, w0, obst):
        """Levenberg-Marquardt on one band (N+1 poses); returns (poses, dT, cost)."""
        n = len(band) - 1
        self._n = n
        seg = np.maximum(np.linalg.norm(np.diff(band[:, :2], axis=0), axis=1), 1e-3)
        dT0 = np.maximum(seg / (0.8 * self.profile.max_v), 0.05)
        z = np.concatenate([band[1:-1].ravel(), dT0])
        f = lambda Z: self._residuals(Z, start, goal, v0, w0)

        def full(zz):
            ro, _ = self._obstacle(zz, start, goal, obst)
            return np.concatenate([f(zz[None])[0], ro])

        r = full(z)
        cost, lam, h = float(r @ r), 1e-3, 1e-5
        eye = np.eye(len(z))
        for _ in range(self.params.iterations):
            rk = f(z[None])[0]
            ro, Jo = self._obstacle(z, start, goal, obst)
            J = np.hstack([(f(z + h * eye) - rk) / h, Jo])    # (nz, m): row j = d r / d z_j
            A, g = J @ J.T, J @ r
            for _ in range(12):
                dz = np.linalg.solve(A + lam * (np.diag(np.diag(A)) + 1e-6 * eye), -g)
                zn = z + dz
                zn[3 * (n - 1):] = np.maximum(zn[3 * (n - 1):], 0.02)
                rn = full(zn)
                cn = float(rn @ rn)
                if cn < cost:
                    z, r, cost, lam = zn, rn, cn, max(lam / 3.0, 1e-7)
                    break
                lam *= 5.0
            else:
                break
        poses = np.vstack([start, z[:3 * (n - 1)].reshape(n - 1, 3), goal])
        return poses, np.maximum(z[3 * (n - 1):], 0.02), cost

    # ------------------------------------------------------------ topologies

    def _clusters(self, pts: np.ndarray) -> list[np.ndarray]:
        """Split scan points (in beam order) into obstacles at gaps wider than ``cluster_gap``."""
        if len(pts) == 0:
            return []
        gaps = np.linalg.norm(np.diff(pts, axis=0), axis=1) > self.params.cluster_gap
        cuts = np.nonzero(gaps)[0] + 1
        parts = np.split(pts, cuts)
        if len(parts) > 1 and np.linalg.norm(parts[0][0] - parts[-1][-1]) <= self.params.cluster_gap:
            parts = [np.vstack([parts[-1], parts[0]])] + parts[1:-1]   # the scan wraps around
        return parts

    def _seeds(self, start_xy, goal_xy, clusters):
        """Initial paths: one per side combination of the obstacles between robot and goal."""
        a, b = np.asarray(start_xy), np.asarray(goal_xy)
        L = float(np.linalg.norm(b - a))
        if L < 1e-6:
            return [np.array([a, b])], []
        u = (b - a) / L
        nrm = np.array([-u[1], u[0]])
        off = self.profile.radius + self.params.keypoint_offset
        relevant = []
        for c in clusters:
            al, lat = (c - a) @ u, (c - a) @ nrm
            if al.max() < 0.0 or al.min() > L or np.abs(lat).min() > 2.0 * off + 1.0:
                continue
            # does the straight line pass near it? only then is it in the way
            if lat.min() - off > 0 or lat.max() + off < 0:
                continue
            relevant.append((float(np.min(np.hypot(c[:, 0] - a[0], c[:, 1] - a[1]))), c, al, lat))
        relevant.sort(key=lambda t: t[0])
        relevant = relevant[: self.params.max_obstacles]
        seeds = []
        for sides in itertools.product((1, -1), repeat=len(relevant)):
            via = []
            for side, (_, c, al, lat) in zip(sides, relevant):
                k = int(np.argmax(lat)) if side > 0 else int(np.argmin(lat))
                along = float(np.clip(al[k], 0.05 * L, 0.95 * L))
                via.append((along, a + along * u + (lat[k] + side * off) * nrm))
            via.sort(key=lambda t: t[0])
            seeds.append(np.array([a] + [q for _, q in via] + [b]))
        return seeds, [(c, al, lat) for _, c, al, lat in relevant]

    @staticmethod
    def _signature(xy, a, u, nrm, relevant):
        """Which side of each relevant obstacle a path passes (its homotopy class, for these obstacles)."""
        sig = []
        for c, al, lat in relevant:
            m = float(np.mean(al))
            pa, pl = (xy - a) @ u, (xy - a) @ nrm
            i = int(np.argmin(np.abs(pa - m)))
            sig.append(1 if pl[i] >= float(np.mean(lat)) else -1)
        return tuple(sig)

    def _local_goal(self, pose, obst):
        """Carrot ``max_lookahead`` along the plan, moved on while it lies within clearance of a return."""
        _, _, s, _ = closest_point_on_path(self.plan, pose[:2])
        g_end = np.asarray(self.goals[0] if self.goals else self.plan[-1], dtype=float)   # the next goal
        total = goal_arclength(self.plan, g_end) if self.goals else path_length(self.plan)
        sg = s + self.params.max_lookahead
        need = self.profile.radius + self.params.min_obstacle_dist + 0.05
        while sg < total:
            q = point_at_arclength(self.plan, sg)
            if not len(obst) or np.min(np.hypot(obst[:, 0] - q[0], obst[:, 1] - q[1])) > need:
                break
            sg += 0.2
        if sg >= total:
            q, sg = g_end, total
        q2 = point_at_arclength(self.plan, min(sg + 0.2, total))
        q1 = point_at_arclength(self.plan, max(sg - 0.2, 0.0))
        yaw = math.atan2(q2[1] - q1[1], q2[0] - q1[0])
        return np.array([q[0], q[1], yaw])

    # ------------------------------------------------------------ the decision

    def compute_velocity(self, pose, velocity, scan):
        p, prof = self.params, self.profile
        x, y, yaw = pose
        reach = p.max_lookahead + 1.0
        raw = scan_points_world(scan, pose, max_range=reach)
        obst = self._voxel(self._with_shadow(raw, np.array([x, y])), np.array([x, y]))
        goal = self._local_goal(pose, obst)
        start = np.array([x, y, yaw])
        if math.hypot(goal[0] - x, goal[1] - y) < 0.05:
            return 0.0, 0.0
        a, b = start[:2], goal[:2]
        L = float(np.linalg.norm(b - a))
        u = (b - a) / L
        nrm = np.array([-u[1], u[0]])
        if p.homotopy:
            seeds, relevant = self._seeds(a, b, self._clusters(raw))
        else:
            seeds, relevant = [np.array([a, b])], []
        # warm starts: the band of every class kept from the last cycle (teb keeps one per class), else
        # only the chosen one
        warm = list(self.bands.values()) if p.persistent_classes else \
            ([self.prev_band] if self.prev_band is not None else [])
        for prev_poses in reversed(warm):
            prev = prev_poses[:, :2]
            k = int(np.argmin(np.linalg.norm(prev - a, axis=1)))
            seeds.insert(0, np.vstack([a, prev[k + 1:], b]))
        # one seed per homotopy class, the warm start first
        by_class = {}
        for sd in seeds:
            sig = self._signature(resample_polyline(sd, 0.1), a, u, nrm, relevant)
            by_class.setdefault(sig, sd)
        cands = list(by_class.items())[: p.max_classes]
        self.classes = len(cands)
        best = None
        kept_bands = {}
        for sig, sd in cands:
            band = self._init_band(sd, yaw, goal[2])
            poses, dT, cost = self._optimise(band, start, goal, velocity[0], velocity[1], obst)
            if p.persistent_classes:
                sig = self._signature(resample_polyline(poses[:, :2], 0.1), a, u, nrm, relevant)
            if not self._feasible(poses, raw):
                cost = math.inf
            elif sig not in kept_bands or cost < kept_bands[sig][0]:
                kept_bands[sig] = (cost, poses)
            if sig == self.prev_sig:
                cost *= p.selection_hysteresis
                if self.kept < p.switching_blocking and math.isfinite(cost):
                    cost = -math.inf                        # teb switching_blocking_period
            if best is None or cost < best[0]:
                best = (cost, sig, poses, dT)
        cost, sig, poses, dT = best
        self.bands = {k: v[1] for k, v in kept_bands.items()}
        if not math.isfinite(cost) and cost > 0:
            self.prev_band, self.prev_sig = None, None     # teb resets its planner when infeasible
            return 0.0, 0.0
        self.kept = self.kept + 1 if sig == self.prev_sig else 0
        self.prev_band, self.prev_sig = poses, sig
        d = poses[1] - poses[0]
        v = (d[0] * math.cos(yaw) + d[1] * math.sin(yaw)) / dT[0]
        w = wrap_angle(d[2]) / dT[0]
        return prof.clamp(v, w)

    def local_plan(self):
        return self.prev_band

    def _init_band(self, seed_xy, yaw0, yaw_goal):
        p = self.params
        length = path_length(seed_xy)
        n = int(np.clip(round(length / (self.profile.max_v * p.dt_ref)), p.min_samples, p.max_samples))
        xy = resample_polyline(seed_xy, max(length / n, 1e-3))
        if len(xy) != n + 1:     # resample_polyline rounds up: force exactly n segments
            s = np.linspace(0, length, n + 1)
            xy = np.array([point_at_arclength(seed_xy, q) for q in s])
        d = np.diff(xy, axis=0)
        th = np.concatenate([[yaw0], np.arctan2(d[1:, 1], d[1:, 0]), [yaw_goal]])
        return np.column_stack([xy, th])

    def _feasible(self, poses, raw) -> bool:
        """teb's feasibility check: the first poses (interpolated) must not touch a scanned point."""
        if not len(raw):
            return True
        k = min(self.params.feasibility_poses, len(poses) - 1)
        seg = poses[: k + 1, :2]
        q = resample_polyline(seg, 0.05)
        d = np.sqrt((q[:, None, 0] - raw[:, 0]) ** 2 + (q[:, None, 1] - raw[:, 1]) ** 2).min() - self.profile.radius
        return d > 0.0

    def _with_shadow(self, pts, centre):
        """A lidar sees an obstacle's near face only: take the space just behind each return (along
        its beam) as occupied too, so a band cannot cut through a box's unseen interior."""
        depth = self.params.shadow_depth
        if depth <= 0 or len(pts) == 0:
            return pts
        ray = pts - centre
        ray /= np.maximum(np.linalg.norm(ray, axis=1, keepdims=True), 1e-9)
        layers = [pts + ray * k for k in np.arange(0.1, depth + 1e-9, 0.1)]
        return np.vstack([pts] + layers)

    def _voxel(self, pts, centre):
        """A 0.1 m voxel filter, nearest points first, at most ``obstacle_points``."""
        if len(pts) == 0:
            return pts
        keys = np.floor(pts / 0.1).astype(np.int64)
        _, idx = np.unique(keys, axis=0, return_index=True)
        pts = pts[idx]
        order = np.argsort(np.hypot(pts[:, 0] - centre[0], pts[:, 1] - centre[1]))
        return pts[order[: self.params.obstacle_points]]
