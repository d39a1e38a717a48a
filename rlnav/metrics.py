"""Per-run metrics of the paper's Table 3 and the evaluation JSON, from a run record."""

from __future__ import annotations

import math

import numpy as np

from rlnav.geometry import area_between_paths, closest_point_on_path, path_length


def run_metrics(record: dict) -> dict:
    """``record`` holds ``outcome``, ``trajectory`` [[t, x, y, yaw]...], ``planned_path`` [[x, y]...] and
    ``min_clearance_m``. Time and area count only for reached runs, as in the paper's Table 3; the others
    are reported for every run."""
    traj = np.asarray(record["trajectory"], dtype=float).reshape(-1, 4)
    plan = np.asarray(record["planned_path"], dtype=float).reshape(-1, 2)
    xy = traj[:, 1:3]
    lateral = max((closest_point_on_path(plan, p)[0] for p in xy), default=0.0)
    reached = record["outcome"] == "reached"
    return {
        "time_s": float(traj[-1, 0]) if reached and len(traj) else None,
        "path_area_m2": area_between_paths(plan, xy),
        "path_length_m": path_length(xy),
        "min_clearance_m": float(record.get("min_clearance_m", math.inf)),
        "max_lateral_error_m": float(lateral),
    }


def mean_std(values) -> dict:
    v = np.asarray([x for x in values if x is not None and math.isfinite(x)], dtype=float)
    if len(v) == 0:
        return {"mean": None, "std": None, "n": 0}
    return {"mean": float(v.mean()), "std": float(v.std(ddof=1)) if len(v) > 1 else 0.0, "n": int(len(v))}


# BARN's metric (Perille et al. 2020; the BARN Challenge): OT is the time of the footprint's shortest way
# at 2 m/s. The clip's floor of 2 OT makes 1 m/s, this robot's fastest, score the best, 0.5.
BARN_SPEED = 2.0        # m/s
BARN_CLIP = (2.0, 8.0)  # AT is clipped to [2 OT, 8 OT]


def barn_score(reached: bool, time_s: float | None, shortest_m: float) -> float:
    """success x OT / clip(AT, 2 OT, 8 OT), with OT = ``shortest_m`` / 2 m/s and AT = ``time_s``."""
    if not reached:
        return 0.0
    ot = shortest_m / BARN_SPEED
    return ot / min(max(time_s, BARN_CLIP[0] * ot), BARN_CLIP[1] * ot)


def wilson(successes: int, n: int, z: float = 1.959963984540054) -> tuple[float, float]:
    """The Wilson score interval of a binomial proportion (95% by default): unlike the normal
    approximation it stays inside [0, 1] and is not empty at 0 or n successes."""
    if n == 0:
        return 0.0, 1.0
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z / (1 + z * z / n) * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    return max(0.0, centre - half), min(1.0, centre + half)


def sign_test(wins: int, losses: int) -> float:
    """Two-sided exact sign test (ties left out; on paired successes it is the exact McNemar test): the
    probability of a split at least as uneven as wins : losses if either side were as likely."""
    n = wins + losses
    if n == 0:
        return 1.0
    tail = sum(math.comb(n, i) for i in range(min(wins, losses) + 1)) / 2 ** n
    return min(1.0, 2 * tail)
