"""The figures the page shows, free of I/O: the reward curve's moving average (paper Fig. 5), the
episode CSV, and the paper's Table 3 to set beside our evaluations."""

from __future__ import annotations

import csv
import io
import math

import numpy as np

from rlnav.protocol import EPISODE_SUMMARY_FIELDS

DEFAULT_WINDOW = 100   # Fig. 5 spans 10050 episodes; a 100-episode window smooths it the same way

# The paper's Table 3 (Sect. 5): dqn_local_planner, five runs per scenario; time and area over the
# reached runs ("–" where none reached). Plan lengths are its "Global plan length (m)" row.
PAPER_TABLE3 = [
    # scenario, plan length m, reached of 5, time mean, std (s), area mean, std (m^2)
    ("scn1a", 5.9, 0, None, None, None, None),
    ("scn1b", 7.9, 4, 33.59, 3.47, 12.03, 1.12),
    ("scn1c", 14.9, 5, 57.39, 1.49, 14.18, 1.88),
    ("scn2", 7.9, 4, 38.88, 11.04, 13.07, 16.86),
    ("scn3", 13.9, 5, 49.23, 0.96, 22.02, 5.17),
    ("scn4", 13.9, 5, 49.34, 0.93, 20.58, 3.59),
]
PAPER_RUNS = 5


def paper_table() -> list[dict]:
    rows = []
    for name, length, reached, tm, ts, am, as_ in PAPER_TABLE3:
        rows.append({"scenario": name, "plan_length_m": length, "reached": reached, "runs": PAPER_RUNS,
                     "time_s": None if tm is None else {"mean": tm, "std": ts, "n": reached},
                     "path_area_m2": None if am is None else {"mean": am, "std": as_, "n": reached}})
    return rows


def moving_average(values: list, window: int) -> list:
    """Trailing mean of the last ``window`` values (fewer at the start); None entries are skipped."""
    out, acc, n = [], 0.0, 0
    buf: list = []
    for v in values:
        ok = v is not None and math.isfinite(v)
        buf.append(v if ok else None)
        if ok:
            acc, n = acc + v, n + 1
        if len(buf) > window:
            old = buf.pop(0)
            if old is not None:
                acc, n = acc - old, n - 1
        out.append(acc / n if n else None)
    return out


def moving_average_np(values: list, window: int) -> list:
    """The same as :func:`moving_average` in numpy, for long runs (10k episodes)."""
    v = np.array([np.nan if x is None else x for x in values], dtype=float)
    ok = np.isfinite(v)
    s = np.concatenate([[0.0], np.cumsum(np.where(ok, v, 0.0))])
    c = np.concatenate([[0], np.cumsum(ok)])
    i = np.arange(1, len(v) + 1)
    lo = np.maximum(i - window, 0)
    n = c[i] - c[lo]
    with np.errstate(invalid="ignore", divide="ignore"):
        m = (s[i] - s[lo]) / n
    return [float(x) if k else None for x, k in zip(m, n > 0)]


CSV_FIELDS = ["id", *EPISODE_SUMMARY_FIELDS]


def episodes_csv(rows: list[dict]) -> str:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=CSV_FIELDS, extrasaction="ignore", lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: ("" if r.get(k) is None else r.get(k)) for k in CSV_FIELDS})
    return buf.getvalue()
