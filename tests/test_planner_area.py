"""The paper's area metric (Table 3) against polygons computed by hand."""

import numpy as np
import pytest

from rlnav.geometry import area_between_paths, resample_polyline
from rlnav.metrics import run_metrics

PLAN = resample_polyline([(0.0, 0.0), (10.0, 0.0)], 0.2)


def densify(points, step=0.05):
    """Sample a polyline every ``step`` along each segment, keeping its corners (like a trajectory)."""
    pts = np.asarray(points, dtype=float)
    out = [pts[0]]
    for a, b in zip(pts[:-1], pts[1:]):
        k = max(int(np.ceil(np.linalg.norm(b - a) / step)), 1)
        out.extend(a + (b - a) * (i / k) for i in range(1, k + 1))
    return np.array(out)


@pytest.mark.parametrize("executed,area", [
    ([(0, 0), (2, 0), (2, 1), (5, 1), (5, 0), (10, 0)], 3.0),             # a 3 x 1 rectangular detour
    ([(0, 0), (2, 2), (4, 0), (10, 0)], 4.0),                             # a triangle, base 4, height 2
    ([(0, 0), (1, 1), (3, -1), (4, 0), (10, 0)], 2.0),                    # crosses the path: 1 + 1, not 0
    ([(0, 0), (3, 0), (3, -2), (6, -2), (6, 0), (10, 0)], 6.0),           # a detour on the right side
    ([(0, 0), (10, 0)], 0.0),                                             # on the path
    ([(0, 1), (10, 1)], 10.0),                                            # ends off the path: joined to it
    # a loop behind a box that crosses itself: [1,3]x[1,3] + [2,3]x[0,1] + [3,4]x[1,2], each face once
    ([(0, 0), (2, 0), (2, 2), (4, 2), (4, 1), (1, 1), (1, 3), (3, 3), (3, 0), (10, 0)], 6.0),
    # a full circle of radius 1 (a 399-gon) driven from a point of the path, then on: the disc once
    ([(0, 0), (4, 0)] + [(4 + np.sin(a), 1 - np.cos(a)) for a in np.linspace(0, 2 * np.pi, 400)[1:]]
     + [(10, 0)], 0.5 * 399 * np.sin(2 * np.pi / 399)),
])
def test_area_of_detours_of_known_shape(executed, area):
    ex = densify(executed)
    assert area_between_paths(PLAN, ex) == pytest.approx(area, abs=1e-6)


def test_a_loop_crossing_the_plan_twice_counts_every_face_once():
    """A figure-eight across the path: two lobes of 1 m^2 on either side, plus the executed path's
    own crossing; the union is 2 m^2 whichever way round the lobes are driven."""
    lobes = [(0, 0), (1, 0), (1, 1), (2, 1), (2, -1), (3, -1), (3, 0), (10, 0)]
    back = [(0, 0), (3, 0), (3, -1), (2, -1), (2, 1), (1, 1), (1, 0), (10, 0)]
    assert area_between_paths(PLAN, densify(lobes)) == pytest.approx(2.0, abs=1e-6)
    assert area_between_paths(PLAN, densify(back)) == pytest.approx(2.0, abs=1e-6)


def test_detour_around_a_box_like_scenario_1b():
    # around the (1, 3) box at the origin: out to y = 2 between x = -1 and x = 1, back on the path at 2
    plan = resample_polyline([(-3.9, 0), (4, 0)], 0.2)
    ex = [(-3.9, 0), (-1, 0), (-1, 2), (1, 2), (2, 0), (4, 0)]
    # a trapezoid: (2 + 3) / 2 * 2 = 5 m^2
    assert area_between_paths(plan, densify(ex)) == pytest.approx(5.0, abs=1e-6)


def test_run_metrics_count_time_only_for_reached_runs():
    traj = [[0.1 * i, x, 0.0, 0.0] for i, x in enumerate(np.linspace(0, 10, 101))]
    rec = {"outcome": "reached", "trajectory": traj, "planned_path": PLAN.tolist(), "min_clearance_m": 0.5}
    m = run_metrics(rec)
    assert m["time_s"] == pytest.approx(10.0) and m["path_area_m2"] == pytest.approx(0.0)
    assert m["path_length_m"] == pytest.approx(10.0)
    assert run_metrics({**rec, "outcome": "timeout"})["time_s"] is None
