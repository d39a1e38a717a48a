"""The rolling costmap (marking, inflation, clearing by raytrace) and the replanning on it."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rlnav import global_planner
from rlnav.control.core import PlannerCore
from rlnav.control.costmap import NO_PLAN_AFTER_S, Costmap, Replanner, StaticLayer, plan_on_costmap
from rlnav.control.goals import GoalHandler, RunStart
from rlnav.messages import Episode, Scan
from rlnav.profile import PROFILES
from rlnav.scenario import parse_scenario
from rlnav.sim.world import World

PROFILE = PROFILES["burger_sim"]


def scan_of(ranges) -> Scan:
    """360 beams, counter-clockwise from straight ahead; inf is no return."""
    return Scan(stamp=0.0, angle_min=0.0, angle_increment=2 * math.pi / 360, range_min=0.12, range_max=3.5,
                ranges=np.asarray(ranges, dtype=np.float32))


def one_return(r: float) -> Scan:
    ranges = np.full(360, np.inf)
    ranges[0] = r
    return scan_of(ranges)


def lethal_at(cm: Costmap, x: float, y: float) -> bool:
    return cm.blocked([(x, y)])


def test_a_return_is_marked_and_inflated_by_the_radius():
    cm = Costmap(inflation=0.2)
    cm.update((0.0, 0.0, 0.0), one_return(1.0))
    i, j = np.floor(np.array([1.0, 0.0]) / cm.res).astype(int) - np.asarray(cm.corner)
    assert cm.marks[i, j] and cm.marks.sum() == 1
    assert lethal_at(cm, 1.0, 0.0) and lethal_at(cm, 1.0, 0.17) and lethal_at(cm, 0.85, 0.0)
    assert not lethal_at(cm, 1.0, 0.3) and not lethal_at(cm, 0.7, 0.0)


def test_the_scan_in_the_robots_frame_lands_where_it_is_in_the_world():
    cm = Costmap(inflation=0.0)
    cm.update((2.0, -1.0, math.pi / 2), one_return(1.5))      # facing +y
    assert lethal_at(cm, 2.0, 0.5) and not lethal_at(cm, 3.5, -1.0)


def test_a_walker_who_has_passed_is_cleared_by_the_beams_through_it():
    cm = Costmap(inflation=0.1)
    cm.update((0.0, 0.0, 0.0), one_return(1.0))
    assert lethal_at(cm, 1.0, 0.0)
    cm.update((0.0, 0.0, 0.0), one_return(2.5))                 # the beam now passes where it stood
    assert not lethal_at(cm, 1.0, 0.0) and lethal_at(cm, 2.5, 0.0)
    cm.update((0.0, 0.0, 0.0), scan_of(np.full(360, np.inf)))   # no return clears up to raytrace_range
    assert not lethal_at(cm, 2.5, 0.0)


def test_marks_behind_a_nearer_return_stay_and_leave_with_the_window():
    cm = Costmap(inflation=0.0, size=4.0)
    cm.update((0.0, 0.0, 0.0), one_return(1.0))
    near = scan_of(np.full(360, 0.3))                           # every beam stops short of it
    cm.update((0.0, 0.0, 0.0), near)
    assert lethal_at(cm, 1.0, 0.0)
    cm.update((-0.5, 0.0, 0.0), near)                           # the window moves by whole cells
    assert lethal_at(cm, 1.0, 0.0)
    cm.update((-3.5, 0.0, 0.0), near)                           # out of the window: forgotten
    cm.update((0.0, 0.0, 0.0), near)
    assert not lethal_at(cm, 1.0, 0.0)


BOX = [{"size": [0.4, 1.2, 1.0], "position": [1.5, 0.0]}]   # across the straight way, not in the map


def handler(obstacles, goal, replan: bool = True, background: bool = False):
    """A world whose map has none of ``obstacles``, and a goal handler following its run."""
    w = World(parse_scenario({
        "name": "replan", "world": {"bounds": [[-3.0, -3.0], [6.0, 3.0]], "walls": []},
        "robot": {"start": [0.0, 0.0, 0.0]}, "goals": [goal], "obstacles": obstacles, "runs": 1}), PROFILE)
    w.reset(0)
    g = GoalHandler(PlannerCore("dwa", PROFILE), replan=replan, background=background)
    g.start_run(RunStart(0, 0.0, w.plan, w.goals), lockstep=False)
    return w, g


def test_the_plan_is_replanned_around_an_unmapped_box():
    w, g = handler(BOX, [3.5, 0.0])
    through = g.core.plan
    assert (np.abs(through[:, 1]) < 0.3).all()                 # the map has no box: straight through it
    g.maybe_replan(0.0, (w.x, w.y, w.yaw), w.scan())
    plan = g.core.plan
    assert plan is not through and np.allclose(plan[-1], (3.5, 0.0))
    # it passes the face the lidar sees (x = 1.3, |y| <= 0.6) the robot's radius beyond its end
    k = np.argmax(plan[:, 0] >= 1.3)
    y = np.interp(1.3, plan[k - 1:k + 1, 0], plan[k - 1:k + 1, 1])
    assert abs(y) >= 0.6 + PROFILE.radius - 0.05
    g.maybe_replan(0.5, (w.x, w.y, w.yaw), w.scan())           # within the period: nothing new
    assert g.core.plan is plan
    g.maybe_replan(1.0, (w.x, w.y, w.yaw), w.scan())           # a plan clear of the marks is kept
    assert g.core.plan is plan


def test_a_background_search_hands_over_the_same_plan_on_a_later_step():
    """Real time: the search runs beside the control loop, so the step that starts it keeps the old
    plan, and a later one takes the search's plan: the one the search in line finds."""
    w, inline = handler(BOX, [3.5, 0.0])
    inline.maybe_replan(0.0, (w.x, w.y, w.yaw), w.scan())
    _, g = handler(BOX, [3.5, 0.0], background=True)
    through = g.core.plan
    g.maybe_replan(0.0, (w.x, w.y, w.yaw), w.scan())
    assert g.core.plan is through                              # searching: the old plan drives on
    g.replanner._job[0].result(timeout=30)
    g.maybe_replan(0.1, (w.x, w.y, w.yaw), w.scan())
    assert np.array_equal(g.core.plan, inline.core.plan)
    # a new run drops a search under way for the run before
    g.replanner.last = -math.inf
    g.core.replace_plan(through)
    g.maybe_replan(2.0, (w.x, w.y, w.yaw), w.scan())
    job = g.replanner._job[0]
    g.start_run(RunStart(1, 3.0, through, w.goals), lockstep=False)
    job.result(timeout=30)
    g.maybe_replan(3.1, (w.x, w.y, w.yaw), w.scan())
    assert np.array_equal(g.core.plan, through)                # not the dropped search's plan


def test_a_replan_stays_inside_the_maps_bounds():
    """A wall across the world from one side to the other, open at the map's edge: round its end runs
    outside the map, so with the run's bounds there is no plan (without them, a path off the map)."""
    wall = [{"size": [0.2, 6.0, 1.0], "position": [1.5, 0.0]}]       # y from -3 to 3: the world's height
    w, g = handler(wall, [3.5, 0.0])
    g.costmap.update((w.x, w.y, w.yaw), w.scan())
    off = plan_on_costmap(g.costmap, (w.x, w.y), w.goals)
    assert np.abs(off[:, 1]).max() > 3.0                            # round the wall's end, off the map
    with pytest.raises(global_planner.NoPathError):
        plan_on_costmap(g.costmap, (w.x, w.y), w.goals, bounds=((-3.0, -3.0), (6.0, 3.0)))
    # the sim's run start carries the bounds, and the goal handler's replans keep to them
    start = RunStart.of(Episode("start", "robot0", 1, 0, "replan", 0.0, extra={
        "plan": w.plan.tolist(), "goals": [[3.5, 0.0]], "bounds": [[-3.0, -3.0], [6.0, 3.0]]}))
    g.start_run(start, lockstep=False)
    assert g.replanner.bounds == ((-3.0, -3.0), (6.0, 3.0))
    g.maybe_replan(0.0, (w.x, w.y, w.yaw), w.scan())
    assert np.array_equal(g.core.plan, start.plan) and g.replanner.failing_since == 0.0   # no path inside
    for bad in ([[0.0, 0.0]], [[1.0, 0.0], [0.0, 1.0]], [[0.0, 0.0], [1.0, float("nan")]], "map"):
        with pytest.raises(ValueError, match="bounds"):
            RunStart.of(Episode("start", "robot0", 1, 0, "replan", 0.0, extra={
                "plan": w.plan.tolist(), "goals": [[3.5, 0.0]], "bounds": bad}))


def test_a_replan_keeps_off_the_maps_walls_beyond_the_lidar():
    """A mapped wall 5 m on (beyond the lidar's 3.5 m) leaves a gap at its top end: a replan round an
    unmapped box near the robot goes through that gap with the run's walls, and through the wall (the
    lidar has not seen it) without them."""
    wall = {"size": [0.2, 4.0, 1.0], "position": [5.0, -1.0]}        # y from -3 to 1; open above
    w = World(parse_scenario({
        "name": "static", "world": {"bounds": [[-3.0, -3.0], [9.0, 3.0]], "walls": [wall]},
        "robot": {"start": [0.0, 0.0, 0.0]}, "goals": [[7.0, 0.0]], "obstacles": BOX, "runs": 1}), PROFILE)
    w.reset(0)
    extra = {"plan": w.plan.tolist(), "goals": [[7.0, 0.0]], "bounds": [[-3.0, -3.0], [9.0, 3.0]]}

    def crossing(walls):
        g = GoalHandler(PlannerCore("dwa", PROFILE), replan=True)
        g.start_run(RunStart.of(Episode("start", "robot0", 1, 0, "static", 0.0,
                                        extra={**extra, **({"walls": walls} if walls else {})})), lockstep=False)
        g.maybe_replan(0.0, (w.x, w.y, w.yaw), w.scan())
        plan = g.core.plan
        assert not np.array_equal(plan, w.plan)                         # the box blocked the map's plan
        k = np.argmax(plan[:, 0] >= 5.0)
        return np.interp(5.0, plan[k - 1:k + 1, 0], plan[k - 1:k + 1, 1])

    assert crossing([wall]) >= 1.0 + PROFILE.radius - 0.05
    assert crossing(None) < 1.0
    # a bare goal (a click on the dashboard) is planned on the run's map too: round the wall's end
    g = GoalHandler(PlannerCore("dwa", PROFILE), replan=True)
    g.start_run(RunStart.of(Episode("start", "robot0", 1, 0, "static", 0.0, extra={**extra, "walls": [wall]})), lockstep=False)
    g.take_goal((7.0, -2.0), 1.0, (0.0, 0.0))
    k = np.argmax(g.core.plan[:, 0] >= 5.0)
    assert np.allclose(g.core.plan[-1], (7.0, -2.0)) and g.core.plan[k, 1] >= 1.0
    for bad in ("walls", [{"size": [0.0, 1.0], "position": [0.0, 0.0]}], [{"size": [1.0, 1.0], "position": [0.0]}],
                [{"size": [1.0, 1.0], "position": [0.0, float("inf")]}], [{"size": [1.0, 1.0], "position": [0.0, 0.0], "yaw": "n"}]):
        with pytest.raises(ValueError, match="walls"):
            RunStart.of(Episode("start", "robot0", 1, 0, "static", 0.0, extra={**extra, "walls": bad}))


def test_a_static_layer_without_bounds_holds_a_turned_wall_whole_and_is_made_once_a_map():
    """Without the map's bounds the layer spans its walls as each is turned: a 2 m wall at 45 degrees
    reaches 0.71 m either way of its centre, beyond its unturned half-width of 0.05 m."""
    from rlnav.scenario import Wall
    wall = Wall(size=(2.0, 0.1, 1.0), position=(0.0, 0.0), yaw=math.pi / 4)
    layer = StaticLayer([wall], Costmap(inflation=0.1))
    cell = lambda x, y: tuple(np.floor((np.array([x, y]) - layer.origin) / 0.05).astype(int))
    assert layer.occ[cell(0.65, 0.65)] and layer.occ[cell(-0.65, -0.65)] and not layer.occ[cell(0.65, -0.65)]
    r = Replanner(0.1)
    r.set_map(((-3.0, -3.0), (3.0, 3.0)), [wall])
    first = r.static
    r.set_map(((-3.0, -3.0), (3.0, 3.0)), [Wall(size=(2.0, 0.1, 1.0), position=(0.0, 0.0), yaw=math.pi / 4)])
    assert r.static is first                                        # the same map: the same layer
    r.set_map(((-3.0, -3.0), (3.0, 3.0)), None)
    assert r.static is None and r.bounds == ((-3.0, -3.0), (3.0, 3.0))


def test_replanning_off_keeps_the_plan():
    w, g = handler(BOX, [3.5, 0.0], replan=False)
    plan = g.core.plan
    g.maybe_replan(0.0, (w.x, w.y, w.yaw), w.scan())
    assert g.core.plan is plan


def test_a_goal_that_cannot_be_reached_is_no_plan_after_replans_fail():
    # a pen of boxes the map does not have, all around the robot; the scan sees it whole
    pen = [{"size": [2.2, 0.2, 1.0], "position": [0.0, y]} for y in (-1.0, 1.0)] + \
          [{"size": [0.2, 2.2, 1.0], "position": [x, 0.0]} for x in (-1.0, 1.0)]
    w, g = handler(pen, [3.5, 0.0])
    with pytest.raises(global_planner.NoPathError):
        g.costmap.update((w.x, w.y, w.yaw), w.scan())
        plan_on_costmap(g.costmap, (w.x, w.y), w.goals)
    t = 0.0
    while g.no_plan is None and t <= NO_PLAN_AFTER_S + 1.0:
        g.maybe_replan(t, (w.x, w.y, w.yaw), w.scan())
        t += 0.5
    assert g.no_plan is not None and "(3.5, 0)" in g.no_plan
    assert t == pytest.approx(NO_PLAN_AFTER_S + 0.5)           # not before the replans failed that long
    g.start_run(RunStart(1, w.t, w.plan, [(-2.0, 0.0)]), lockstep=False)   # a new run starts afresh
    assert g.no_plan is None


def wall_with_gaps(gaps):
    """Mapped walls along x = 1.5 from y = -3 to 3, open at each (lo, hi) of ``gaps``."""
    edges = [-3.0] + [y for g in gaps for y in g] + [3.0]
    return [{"size": [0.1, hi - lo, 1.0], "position": [1.5, (lo + hi) / 2]} for lo, hi in zip(edges[::2], edges[1::2])]


def stuck_before(gaps):
    """A goal handler whose robot stands 0.3 m before the gap at y = 0 and whose core has just given up
    on its way (a recovery started)."""
    walls = wall_with_gaps(gaps)
    w = World(parse_scenario({
        "name": "gaps", "world": {"bounds": [[-3.0, -3.0], [6.0, 3.0]], "walls": walls},
        "robot": {"start": [1.2, 0.0, 0.0]}, "goals": [[3.5, 0.0]], "runs": 1}), PROFILE)
    w.reset(0)
    g = GoalHandler(PlannerCore("dwa", PROFILE), replan=True)
    g.start_run(RunStart.of(Episode("start", "robot0", 0, 0, "gaps", 0.0, extra={
        "plan": w.plan.tolist(), "goals": [[3.5, 0.0]], "bounds": [[-3.0, -3.0], [6.0, 3.0]], "walls": walls})),
        lockstep=False)
    g.maybe_replan(0.0, (w.x, w.y, w.yaw), w.scan())
    assert np.array_equal(g.core.plan, w.plan)                  # nothing blocks the map's plan
    g.core.recovery.start(0.5, (w.x, w.y, w.yaw), w.scan())
    return w, g


def crossing_y(plan) -> float:
    k = np.argmax(plan[:, 0] >= 1.5)
    return float(np.interp(1.5, plan[k - 1:k + 1, 0], plan[k - 1:k + 1, 1]))


def test_a_dead_end_sends_the_replans_through_another_gap():
    w, g = stuck_before([(-0.2, 0.2), (1.3, 1.8)])
    assert abs(crossing_y(w.plan)) < 0.05                       # the map's plan: the gap straight ahead
    g.maybe_replan(0.6, (w.x, w.y, w.yaw), w.scan())           # the next step, within the replan period
    plan = g.core.plan
    assert 1.3 + PROFILE.radius - 0.05 <= crossing_y(plan) <= 1.8 - PROFILE.radius + 0.05
    assert len(g.replanner.keepouts) == 1 and np.hypot(*(np.array(g.replanner.keepouts[0]) - (1.5, 0.0))) < 0.05
    g.maybe_replan(2.0, (w.x, w.y, w.yaw), w.scan())           # the run's replans keep it
    assert g.core.plan is plan
    g.start_run(RunStart(1, 3.0, w.plan, w.goals), lockstep=False)   # a new run forgets it
    assert g.replanner.keepouts == []


def test_a_dead_end_that_is_the_only_way_stays_the_way():
    w, g = stuck_before([(-0.2, 0.2)])
    g.maybe_replan(0.6, (w.x, w.y, w.yaw), w.scan())
    assert abs(crossing_y(g.core.plan)) < 0.05 and g.replanner.keepouts == []
    assert g.no_plan is None
