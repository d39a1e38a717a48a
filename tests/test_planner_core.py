"""The planner core: plugin registry, safety layer (stale data, stop / slow-down zone), e-stop, goal and
progress checkers, smoother, and the learned plugins' refusal of the wrong model."""

import math
from dataclasses import dataclass

import numpy as np
import pytest

from rlnav.agent.actions import ActionSet
from rlnav.agent.encoding import EncodingConfig
from rlnav.agent.model import ModelFile, NetworkSpec
from rlnav.messages import Scan
from rlnav.profile import PROFILES
from rlnav.control import plugin as plugin_mod
from rlnav.control.core import CoreParams, PlannerCore, safety_limit
from rlnav.control.plugin import LocalPlanner

P = PROFILES["burger_sim"]
PLAN = np.column_stack([np.linspace(0, 6, 31), np.zeros(31)])


@dataclass(frozen=True)
class RecklessParams:
    w: float = 0.0


class Reckless(LocalPlanner):
    """A plugin that always asks for full speed ahead (and a turn when told): the safety layer must
    stop it whatever it says."""
    name = "reckless"
    Params = RecklessParams

    def compute_velocity(self, pose, velocity, scan):
        return self.profile.max_v, self.params.w


@pytest.fixture
def reckless(monkeypatch):
    monkeypatch.setitem(plugin_mod.PLUGINS, "reckless", f"{__name__}:Reckless")
    return "reckless"


def scan_with(points=(), stamp=0.0, n=360):
    """A 360-beam scan (angle_min -pi) with returns at the given robot-frame points."""
    r = np.full(n, np.inf, dtype=np.float32)
    inc = 2 * math.pi / n
    for x, y in points:
        i = int(round((math.atan2(y, x) + math.pi) / inc)) % n
        r[i] = math.hypot(x, y)
    return Scan(stamp=stamp, angle_min=-math.pi, angle_increment=inc, range_min=0.12, range_max=3.5, ranges=r)


def test_unknown_plugin_lists_the_known_ones():
    with pytest.raises(ValueError) as e:
        PlannerCore("mppi", P)
    for name in ("dqn", "qlearning", "dwa", "teb"):
        assert name in str(e.value)


def test_unknown_parameter_or_a_value_of_the_wrong_type_is_refused():
    with pytest.raises(ValueError, match="dwa: unknown parameter.*alpah.*known: alpha"):
        PlannerCore("dwa", P, params={"alpah": 1.0})
    with pytest.raises(ValueError, match="core: unknown parameter"):
        PlannerCore("dwa", P, core_params={"goal_tol": 0.1})
    for bad in ({"iterations": 4.5}, {"homotopy": 1}, {"dt_ref": "0.3"}, {"dt_ref": float("nan")}):
        with pytest.raises(ValueError, match="teb: parameter"):
            PlannerCore("teb", P, params=bad)
    with pytest.raises(ValueError, match="takes no model"):
        PlannerCore("dwa", P, model="models/dqn_default.rlnav")


def test_parameters_are_typed_and_default_to_the_documented_values():
    teb = PlannerCore("teb", P, params={"iterations": 4, "dt_ref": 1}).plugin.params
    assert (teb.iterations, teb.dt_ref, teb.max_lookahead) == (4, 1.0, 3.0) and isinstance(teb.dt_ref, float)
    c = PlannerCore("dwa", P, core_params={"smoother": False})
    assert c.p == CoreParams(smoother=False) and c.plugin.params.sim_time == 1.7


def test_free_scan_lets_reckless_plugin_drive(reckless):
    c = PlannerCore(reckless, P, core_params={"smoother": False})
    c.set_plan(PLAN)
    v, w, st = c.compute(1.0, (0, 0, 0), (0, 0), scan_with(stamp=1.0))
    assert st == "driving" and v == pytest.approx(P.max_v)


@pytest.mark.parametrize("scan_age,odom_age", [(0.6, 0.0), (0.0, 0.6), (5.0, 5.0)])
def test_stale_scan_or_odom_stops_the_robot(reckless, scan_age, odom_age):
    c = PlannerCore(reckless, P, core_params={"smoother": False})
    c.set_plan(PLAN)
    now = 10.0
    v, w, st = c.compute(now, (0, 0, 0), (0, 0), scan_with(stamp=now - scan_age), odom_stamp=now - odom_age)
    assert (v, w, st) == (0.0, 0.0, "stale")
    v, w, st = c.compute(now, (0, 0, 0), (0, 0), scan_with(stamp=now - 0.4), odom_stamp=now - 0.4)
    assert st == "driving" and v > 0


def test_no_scan_keeps_the_robot_still(reckless):
    c = PlannerCore(reckless, P)
    c.set_plan(PLAN)
    assert c.compute(0.0, (0, 0, 0), (0, 0), None) == (0.0, 0.0, "no_data")


def test_obstacle_in_stop_zone_stops_forward_but_allows_turning(reckless):
    c = PlannerCore(reckless, P, params={"w": 1.5}, core_params={"smoother": False})
    c.set_plan(PLAN)
    # a return 0.03 m ahead of the body (radius 0.105): inside the 0.05 m stop zone
    scan = scan_with([(P.radius + 0.03 + 0.0, 0.0), (0.14, 0.02)])
    v, w, st = c.compute(0.0, (0, 0, 0), (0, 0), scan)
    assert st == "safety_stop" and v == 0.0 and w == pytest.approx(1.5)


def test_slowdown_zone_caps_speed_to_what_can_still_stop():
    p = CoreParams()
    near = scan_with([(P.radius + 0.3, 0.0)])
    v, zone = safety_limit(1.0, near, P, p)
    assert zone == "slowdown" and 0.0 < v < 1.0
    # from that speed the robot stops (at max decel, one period late) before the stop zone
    d = v * p.control_period + v * v / (2 * P.max_acc_v)
    assert d <= 0.3 - p.stop_distance + 1e-6       # (ranges are float32)
    # a return beside the corridor does not slow it; one behind only matters when reversing
    assert safety_limit(1.0, scan_with([(0.3, P.radius + 0.1)]), P, p) == (1.0, "ok")
    assert safety_limit(1.0, scan_with([(-0.16, 0.0)]), P, p) == (1.0, "ok")
    assert safety_limit(-0.1, scan_with([(-0.14, 0.0)]), P, p) == (0.0, "safety_stop")


def test_the_maps_edge_is_a_zone_the_robot_cannot_cross(reckless):
    """With the map's bounds, the edge stops and slows the robot as a return would (its centre never
    crosses it), ahead or behind, while it may still turn in place; without them nothing changes."""
    p, empty = CoreParams(), scan_with([])
    box = ((0.0, -2.0), (6.0, 2.0))
    assert safety_limit(1.0, empty, P, p, (5.97, 0.0, 0.0), box) == (0.0, "safety_stop")
    v, zone = safety_limit(1.0, empty, P, p, (5.8, 0.0, 0.0), box)
    assert zone == "slowdown" and v * p.control_period + v * v / (2 * P.max_acc_v) <= 0.2 - p.stop_distance + 1e-9
    assert safety_limit(1.0, empty, P, p, (5.97, 0.0, math.pi), box) == (1.0, "ok")       # heading inward
    assert safety_limit(-0.2, empty, P, p, (0.02, 0.0, 0.0), box) == (0.0, "safety_stop")  # backing out
    assert safety_limit(1.0, empty, P, p, (3.0, 1.97, math.pi / 2 - 0.3), box)[1] == "safety_stop"
    assert safety_limit(1.0, empty, P, p, (5.97, 0.0, 0.0), None) == (1.0, "ok")
    # the nearer of the edge and a return decides
    assert safety_limit(1.0, scan_with([(P.radius + 0.02, 0.0)]), P, p, (3.0, 0.0, 0.0), box) == (0.0, "safety_stop")
    # in the core: the bounds of the run, a reckless plugin at the edge turns but does not leave
    c = PlannerCore(reckless, P, params={"w": 1.5}, core_params={"smoother": False})
    c.set_plan(PLAN)
    c.set_bounds(box)
    v, w, st = c.compute(0.0, (5.97, 1.0, 0.0), (0, 0), empty)
    assert (v, w, st) == (0.0, 1.5, "safety_stop")
    c.set_bounds(None)
    assert c.compute(0.1, (5.97, 1.0, 0.0), (0, 0), empty)[2] == "driving"


def test_estop_wins_and_releases(reckless):
    c = PlannerCore(reckless, P, core_params={"smoother": False})
    c.set_plan(PLAN)
    c.set_estop(True)
    assert c.compute(0.0, (0, 0, 0), (0, 0), scan_with()) == (0.0, 0.0, "estop")
    c.set_estop(False)
    assert c.compute(0.0, (0, 0, 0), (0, 0), scan_with())[2] == "driving"


def test_goal_checker_stops_within_tolerance_and_goes_through_goals(reckless):
    c = PlannerCore(reckless, P)
    c.set_plan(PLAN, [(3.0, 0.0), (6.0, 0.0)])
    assert c.compute(0.0, (2.9, 0.05, 0), (0, 0), scan_with())[2] == "driving"
    assert c.goal_checker.index == 1
    assert c.compute(0.0, (5.85, 0.1, 0), (0, 0), scan_with()) == (0.0, 0.0, "arrived")


def test_no_plan_is_idle(reckless):
    c = PlannerCore(reckless, P)
    assert c.compute(0.0, (0, 0, 0), (0, 0), scan_with()) == (0.0, 0.0, "idle")


def test_smoother_bounds_acceleration(reckless):
    c = PlannerCore(reckless, P)
    c.set_plan(PLAN)
    v1 = c.compute(0.0, (0, 0, 0), (0, 0), scan_with())[0]
    v2 = c.compute(0.1, (0, 0, 0), (0, 0), scan_with(stamp=0.1))[0]
    assert v1 == pytest.approx(P.max_acc_v * 0.1) and v2 == pytest.approx(2 * P.max_acc_v * 0.1)


def test_progress_checker_starts_a_recovery_that_backs_up_then_turns(reckless):
    c = PlannerCore(reckless, P, core_params={"smoother": False})
    c.set_plan(PLAN)
    wall = lambda t: scan_with([(P.radius + 0.02, 0.0)], stamp=t)   # pinned: safety stops every step
    statuses = [c.compute(t * 0.1, (0, 0, 0), (0, 0), wall(t * 0.1))[2] for t in range(105)]
    assert statuses[0] == "safety_stop" and statuses[-1] == "recovery"
    v, w, _ = c.compute(10.6, (0, 0, 0), (0, 0), wall(10.6))
    assert v < 0 and w == 0                         # backing up (the rear is free)
    v, w, _ = c.compute(10.7, (-0.2, 0, 0), (0, 0), scan_with([(P.radius + 0.22, 0.0)], stamp=10.7))
    assert v == 0 and abs(w) > 0                    # then turning in place


def _dqn_model_bytes(agent="dqn"):
    enc = EncodingConfig()
    rng = np.random.default_rng(0)
    if agent == "dqn":
        net = NetworkSpec()
        params = {k: rng.normal(0, 0.3, s).astype(np.float32) for k, s in net.shapes(enc.dim, 3).items()}
        return ModelFile("dqn", enc, ActionSet.named("paper"), P, network=net, params=params).to_bytes()
    keys = np.zeros((1, enc.dim), dtype=np.int16)
    return ModelFile("qlearning", enc, ActionSet.named("paper"), P, qkeys=keys,
                     qvalues=np.zeros((1, 3), dtype=np.float32)).to_bytes()


def test_learned_plugins_refuse_the_other_agents_model(tmp_path):
    dqn, ql = tmp_path / "d.rlnav", tmp_path / "q.rlnav"
    dqn.write_bytes(_dqn_model_bytes("dqn"))
    ql.write_bytes(_dqn_model_bytes("qlearning"))
    with pytest.raises(ValueError, match="qlearning"):
        PlannerCore("dqn", P, model=str(ql))
    with pytest.raises(ValueError, match="dqn"):
        PlannerCore("qlearning", P, model=str(dqn))
    with pytest.raises(ValueError):
        PlannerCore("dqn", P, model=str(tmp_path / "missing.rlnav"))
    c = PlannerCore("dqn", P, model=str(dqn))
    c.set_plan(PLAN)
    v, w, st = c.compute(0.0, (0, 0, 0), (0, 0), scan_with())
    assert st == "driving" and math.isfinite(v) and math.isfinite(w)
    with pytest.raises(ValueError):                 # new weights of another agent: refused, old ones kept
        c.load_model(_dqn_model_bytes("qlearning"))
    c.load_model(_dqn_model_bytes("dqn"))
    with pytest.raises(ValueError, match="takes no model"):
        PlannerCore("dwa", P).load_model(b"x")


def test_arrival_holds_only_while_the_robot_is_at_the_goal(reckless):
    # a robot put back at the start (a new run whose plan is the same) must drive again, not stay "arrived"
    c = PlannerCore(reckless, P, core_params={"smoother": False})
    c.set_plan(PLAN)
    assert c.compute(0.0, (6.0, 0.0, 0), (0, 0), scan_with())[2] == "arrived"
    assert c.compute(0.1, (6.05, 0.0, 0), (0, 0), scan_with(stamp=0.1))[2] == "arrived"
    assert c.compute(0.2, (0.0, 0.0, 0), (0, 0), scan_with(stamp=0.2))[2] == "driving"


def _drive_past(c, walker, robot=lambda t: (0.0, 0.0, 0.0), steps=6):
    """Statuses and commands of ``c`` with one return at ``walker(t)`` (world) seen from ``robot(t)``,
    at 10 Hz."""
    out = []
    for k in range(steps):
        t = 0.1 * k
        x, y, yaw = robot(t)
        wx, wy = walker(t)
        cs, sn = math.cos(yaw), math.sin(yaw)
        rel = ((wx - x) * cs + (wy - y) * sn, -(wx - x) * sn + (wy - y) * cs)
        out.append(c.compute(t, (x, y, yaw), (0, 0), scan_with([rel], stamp=t)))
    return out


def test_the_core_gives_way_to_what_walks_at_the_robot(reckless):
    """Something closing in on a robot that stands still, ahead of it or beside it, is given way to: it
    reverses from what comes at it ahead and goes forward from what comes at its side."""
    c = PlannerCore(reckless, P, core_params={"smoother": False})
    c.set_plan(PLAN)
    head_on = _drive_past(c, lambda t: (0.6 - 0.8 * t, 0.0))
    assert head_on[0][2] != "give_way" and head_on[-1][2] == "give_way"
    assert head_on[-1][0] < 0 and head_on[-1][1] == 0.0
    c.set_plan(PLAN)
    beside = _drive_past(c, lambda t: (0.0, -0.6 + 0.8 * t))
    assert beside[-1][2] == "give_way" and beside[-1][0] > 0


def test_what_stands_still_is_not_given_way_however_the_robot_drives(reckless):
    """The robot's own motion toward a wall, turning near it or passing it, is not something moving; nor
    is the same scan twice; and a distance of 0 turns giving way off."""
    c = PlannerCore(reckless, P, core_params={"smoother": False})
    c.set_plan(PLAN)
    wall = lambda t: (0.6, 0.0)
    ahead = _drive_past(c, wall, robot=lambda t: (0.8 * t, 0.0, 0.0), steps=5)
    assert all(st != "give_way" for _, _, st in ahead)
    c.set_plan(PLAN)
    turning = _drive_past(c, wall, robot=lambda t: (0.2, 0.0, 3.0 * t), steps=8)
    assert all(st != "give_way" for _, _, st in turning)
    c.set_plan(PLAN)
    s = scan_with([(0.4, 0.0)], stamp=1.0)
    assert all(c.compute(1.0, (0, 0, 0), (0, 0), s)[2] != "give_way" for _ in range(3))
    off = PlannerCore(reckless, P, core_params={"smoother": False, "give_way_distance": 0.0})
    off.set_plan(PLAN)
    assert all(st != "give_way" for _, _, st in _drive_past(off, lambda t: (0.6 - 0.8 * t, 0.0)))
