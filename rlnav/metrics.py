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
