"""The lidar: beams culled by the angle each body spans give PyBullet's own scan bit for bit, and the analytic
lidar agrees with PyBullet's rayTestBatch (the referee) within a millimetre on 10,000 random scans,
in the paper's worlds and in clutter of 250 boxes."""

import math

import numpy as np
import pytest

from rlnav.scenario import load_scenario
from rlnav.sim.world import World, _circle_boxes
from services.sim.bench import clutter_world

PAPER = ("scn1a", "scn1b", "scn1c", "scn2", "scn3", "scn4", "train_stage2")
MM = 1e-3


def worlds():
    return [load_scenario(n) for n in PAPER] + [clutter_world(250, seed) for seed in range(5)]


def random_poses(world: World, n: int, rng: np.random.Generator):
    """``n`` random poses (and times, so moving boxes move) clear of every body by 2 cm: a ray that
    starts inside a box is where PyBullet's answer is not consistent."""
    (x0, y0), (x1, y1) = world.scenario.bounds
    done = 0
    while done < n:
        if done % 20 == 0:
            world.reset(int(rng.integers(1000)))
        world.x, world.y, world.yaw = rng.uniform(x0, x1), rng.uniform(y0, y1), rng.uniform(-math.pi, math.pi)
        world.t = rng.uniform(0.0, 60.0)
        world._place()
        if world._clearance() >= 0.02:
            done += 1
            yield


def full_scan(world: World) -> np.ndarray:
    """PyBullet's scan with every beam cast (no cull)."""
    near = world._beams_near
    world._beams_near = lambda geo=None: np.ones(world.lidar.beams, dtype=bool)
    try:
        return world.pybullet_ranges()
    finally:
        world._beams_near = near


def test_culled_beams_give_pybullets_scan_bit_for_bit():
    rng = np.random.default_rng(1)
    for sc in worlds():
        w = World(sc)
        for _ in random_poses(w, 40, rng):
            assert np.array_equal(w.pybullet_ranges(), full_scan(w)), sc.name
        w.close()


def within_a_millimetre(w: World, i: int, analytic: float, pybullet: float) -> bool:
    """Whether PyBullet's beam ``i`` fits the analytic boxes within 1 mm: its hit point (if any) lies
    within 1 mm of a box's surface, and up to it the ray enters no box by more than 1 mm. This is how
    two ranges far apart still agree: a ray that grazes a face hits it a few centimetres sooner or
    later for a sub-millimetre difference across it."""
    L = w.lidar
    a = w.yaw + w.beam_angles[i]
    end = pybullet if math.isfinite(pybullet) else L.range_max
    start = analytic if math.isfinite(analytic) else end
    def sd(t):
        return _circle_boxes(w.x + t * math.cos(a), w.y + t * math.sin(a), 0.0, w._geo)

    if math.isfinite(pybullet) and np.abs(sd(pybullet)).min() > MM:
        return False
    return all(-sd(t).min() <= MM for t in np.arange(min(start, end), end, 2 * MM))


@pytest.mark.parametrize("n", [1_000, pytest.param(10_000, marks=pytest.mark.slow)])
def test_analytic_lidar_within_a_millimetre_of_pybullet_on_random_scans(n):
    """1,000 scans by default, the 10,000 of the claim in the slow suite."""
    rng = np.random.default_rng(0)
    scans = beams = grazing = 0
    bad = []
    for sc in worlds():
        w = World(sc)
        for _ in random_poses(w, n // 12 + 1, rng):
            a, b = w.analytic_ranges(), w.pybullet_ranges()
            both = np.isfinite(a) & np.isfinite(b)
            same = (np.isinf(a) & np.isinf(b)) | (both & (np.abs(np.where(both, a, 0.0) - np.where(both, b, 0.0)) <= MM))
            for i in np.flatnonzero(~same):
                grazing += 1
                if not within_a_millimetre(w, i, float(a[i]), float(b[i])):
                    bad.append((sc.name, w.x, w.y, w.yaw, int(i), float(a[i]), float(b[i])))
            scans += 1
            beams += a.size
        w.close()
    assert scans >= n
    assert not bad, f"{len(bad)} of {beams} beams off by more than 1 mm, e.g. {bad[:3]}"
    assert grazing < beams * 2e-3       # the grazing beams are rare


def test_the_sims_lidar_is_the_analytic_one_and_pybullets_on_request():
    sc = load_scenario("scn1b")
    analytic, cast = World(sc), World(sc, lidar_model="pybullet")
    for w in (analytic, cast):
        w.reset(0)
        w.x, w.y = -1.5, 0.3            # the box in range
        w._place()
    assert np.array_equal(analytic.ranges(), analytic.analytic_ranges())
    assert np.array_equal(cast.ranges(), cast.pybullet_ranges())
    a, b = analytic.ranges(), cast.ranges()
    assert np.isfinite(a).sum() > 10 and np.array_equal(np.isfinite(a), np.isfinite(b))
    assert np.abs(a[np.isfinite(a)] - b[np.isfinite(a)]).max() <= MM
    with pytest.raises(ValueError, match="lidar_model"):
        World(sc, lidar_model="raytrace")


def test_another_robot_is_cast_by_pybullet_in_the_analytic_lidar():
    """A robot is a cylinder (or a prism), not a box: the beams that can meet it are PyBullet's, so the
    analytic scan of a shared world is PyBullet's there to the bit, and elsewhere within 1 mm."""
    from rlnav.scenario import parse_scenario
    from rlnav.sim.shared import SharedWorld
    sc = parse_scenario({"name": "hall", "world": {"bounds": [[-5, -5], [5, 5]],
                                                   "walls": [{"size": [0.2, 6.0, 1.0], "position": [2.5, 0.0]}]},
                         "global_planner": "straight",
                         "robots": [{"robot": {"start": p}, "goals": [[4.0, 4.0]]}
                                    for p in ([0, 0, 0], [1.2, 0.3, 1.0], [0.4, -1.0, 2.0])]})
    shared = SharedWorld(sc, 3)
    rng = np.random.default_rng(3)
    met = 0
    for _ in range(50):
        a = shared.robots[0]
        a.yaw = float(rng.uniform(-math.pi, math.pi))
        a._place()
        near = a._beams_near(a._peer_geo())
        got, want = a.analytic_ranges(), a.pybullet_ranges()
        assert np.array_equal(got[near], want[near])
        both = np.isfinite(got) & np.isfinite(want)
        assert np.array_equal(np.isfinite(got), np.isfinite(want))
        assert np.abs(got[both] - want[both]).max() <= MM
        met += int((np.isfinite(want) & near).sum())
    assert met > 100                  # the other robots were seen
    shared.close()


def test_a_body_lower_than_the_lidar_is_felt_and_not_seen():
    """The scan is a plane at the lidar's height: a box below it is in neither lidar, yet the robot
    driving into it collides."""
    from rlnav.scenario import parse_scenario
    low = World(parse_scenario({"name": "kerb", "world": {"bounds": [[-3, -3], [3, 3]]}, "robot": {"start": [0, 0, 0]},
                                "goals": [[2.5, 0]], "global_planner": "straight",
                                "obstacles": [{"size": [0.3, 1.0, 0.1], "position": [1.0, 0.0]}]}))
    low.reset(0)
    assert np.isinf(low.analytic_ranges()).all() and np.isinf(low.pybullet_ranges()).all()
    for _ in range(60):
        if low.step(0.2, 0.0).outcome:
            break
    assert low.outcome == "collision"
