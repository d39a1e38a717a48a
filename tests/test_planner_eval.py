"""`rlnav eval` end to end with real processes (router, sim, planner), and the planner service on its own."""

import json
import math
import subprocess
import sys
import time

import numpy as np
import pytest

from rlnav import messages as m
from rlnav.bus import Bus
from rlnav.protocol import RobotKeys
from services.planner.evaluate import EvalError, evaluate_worlds
from tests.conftest import REPO

SHORT = """\
name: short_test
description: a short run past a box beside the path, with a start heading and a drawn goal
world: {bounds: [[-3.0, -3.0], [4.0, 3.0]], walls: []}
robot: {start: [-1.5, 0.0, 0.4]}
goals: [[[1.4, 1.6], [-0.2, 0.2]]]
goal_tolerance: 0.2
global_planner: navfn
obstacles:
  - {size: [0.6, 0.6, 1.0], position: [0.0, 1.2]}
runs: 2
time_limit: 30.0
"""


def test_rlnav_eval_end_to_end_writes_the_contract_json(tmp_path):
    scn = tmp_path / "short.yaml"
    scn.write_text(SHORT)
    out = tmp_path / "eval.json"
    p = subprocess.run([sys.executable, "-m", "rlnav.cli", "eval", "--scenario", str(scn), "--planner", "dwa",
                        "--runs", "2", "--seed", "3", "--json", str(out)], cwd=REPO, capture_output=True,
                       text=True, timeout=150)
    assert p.returncode == 0, p.stdout + p.stderr
    res = json.loads(out.read_text())
    assert res["scenario"] == "short_test" and res["planner"] == "dwa"
    assert [r["seed"] for r in res["runs"]] == [3, 4]
    for r in res["runs"]:
        assert r["outcome"] == "reached"
        assert set(r) >= {"seed", "outcome", "time_s", "path_area_m2", "path_length_m", "min_clearance_m",
                          "max_lateral_error_m", "trajectory", "planned_path", "goals", "obstacles"}
        t = np.array(r["trajectory"])
        assert t.shape[1] == 4 and np.all(np.diff(t[:, 0]) <= 0.1 + 1e-6)
        assert abs(t[-1, 0] - r["time_s"]) < 1e-6
        gx, gy = r["goals"][0]
        assert 1.4 <= gx <= 1.6 and math.hypot(t[-1, 1] - gx, t[-1, 2] - gy) <= 0.2 + 1e-6
        assert r["obstacles"][0]["size"] == [0.6, 0.6, 1.0] and r["obstacles"][0]["track"] == [[0.0, 0.0, 1.2]]   # it stands still
        assert r["min_clearance_m"] > 0
    s = res["summary"]
    assert s["successes"] == 2 and s["collisions"] == 0 and s["time_s"]["n"] == 2
    assert "short_test" in p.stdout and "2/2" in p.stdout          # the printed Table-3 row
    # the goals differ between the two seeds (drawn per run)
    assert res["runs"][0]["goals"] != res["runs"][1]["goals"]
    # a run drives the same whether it follows another run or comes first (seed 4 alone)
    alone = tmp_path / "alone.json"
    p = subprocess.run([sys.executable, "-m", "rlnav.cli", "eval", "--scenario", str(scn), "--planner", "dwa",
                        "--runs", "1", "--seed", "4", "--json", str(alone)], cwd=REPO, capture_output=True,
                       text=True, timeout=150)
    assert p.returncode == 0, p.stdout + p.stderr
    assert json.loads(alone.read_text())["runs"][0]["trajectory"] == res["runs"][1]["trajectory"]


def test_rlnav_eval_refuses_a_bad_scenario(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text(SHORT.replace("goals:", "gaols:"))
    p = subprocess.run([sys.executable, "-m", "rlnav.cli", "eval", "--scenario", str(bad), "--planner", "dwa",
                        "--json", str(tmp_path / "x.json")], cwd=REPO, capture_output=True, text=True, timeout=60)
    assert p.returncode != 0 and "goals" in p.stderr
    assert not (tmp_path / "x.json").exists()


def _scan(stamp, ranges=None):
    r = np.full(360, np.inf, dtype=np.float32) if ranges is None else ranges
    return m.encode_scan(m.Scan(stamp=stamp, angle_min=-math.pi, angle_increment=2 * math.pi / 360,
                                range_min=0.12, range_max=3.5, ranges=r))


def _odom(stamp, x=0.0):
    return m.encode_odom(m.Odom(stamp=stamp, x=x, y=0.0, yaw=0.0))


def test_planner_service_real_time_stale_estop_and_malformed(router, procs):
    keys = RobotKeys("robot0")
    with Bus(connect=[router]) as bus:
        cmds = bus.inbox(keys.cmd_vel, maxsize=256, keep_latest=True)
        states = bus.inbox(keys.planner_state, maxsize=16)
        procs.start("planner", "--planner", "dwa", "--connect", router)
        plan = m.encode_path(m.Path(stamp=0.0, points=np.column_stack([np.linspace(0, 5, 26), np.zeros(26)])))

        def feed(seconds, fresh=True, extra=None):
            end = time.time() + seconds
            while time.time() < end:
                bus.put(keys.plan, plan)
                if fresh:
                    bus.put(keys.odom, _odom(time.time()))
                    bus.put(keys.scan, _scan(time.time()))
                if extra:
                    bus.put(*extra)
                time.sleep(0.05)

        feed(3.0)                                   # the planner connects and drives
        got = [m.decode_twist(p) for _, p in cmds.drain()]
        assert got and max(t.v for t in got) > 0.2, got[-5:]
        feed(1.0, fresh=False)                      # no new scan or odom: stale -> zeros, still published
        cmds.drain()
        feed(1.0, fresh=False)
        got = [m.decode_twist(p) for _, p in cmds.drain()]
        assert len(got) >= 5 and all(t.v == 0.0 and t.w == 0.0 for t in got)
        feed(1.0, extra=(keys.estop, m.pack({"stop": True})))
        cmds.drain()
        feed(1.0, extra=(keys.estop, m.pack({"stop": True})))
        got = [m.decode_twist(p) for _, p in cmds.drain()]
        assert got and all(t.v == 0.0 for t in got)
        bus.put(keys.estop, m.pack({"stop": False}))
        feed(1.0, extra=(keys.scan, b"\x93not a scan"))   # malformed: dropped and counted, no crash
        feed(1.0)
        got = [m.decode_twist(p) for _, p in cmds.drain()]
        assert got and got[-1].v > 0.0
        last = None
        for _, payload in states.drain():
            last = m.unpack(payload)
        assert last["plugin"] == "dwa" and last["dropped"].get(keys.scan, 0) > 0
        assert procs.procs[-1].poll() is None       # still running


def _twists(box):
    return [m.decode_twist(p) for _, p in box.drain()]


def test_planner_service_lockstep_answers_each_new_state_once_with_its_stamp(router, procs):
    keys = RobotKeys("robot1")
    with Bus(connect=[router]) as bus:
        cmds = bus.inbox(keys.cmd_vel, maxsize=256, keep_latest=False)
        procs.start("planner", "--planner", "dwa", "--lockstep", "--robot", "robot1", "--connect", router)
        plan = m.encode_path(m.Path(stamp=0.0, points=np.column_stack([np.linspace(0, 5, 26), np.zeros(26)])))
        # the same state until the planner is up and answers it: once, however long it stays the latest
        got, end = [], time.time() + 20
        while not got and time.time() < end:
            bus.put(keys.plan, plan)
            bus.put(keys.odom, _odom(0.0))
            bus.put(keys.scan, _scan(0.0))
            time.sleep(0.3)
            got = _twists(cmds)
        for _ in range(5):
            bus.put(keys.odom, _odom(0.0))
            bus.put(keys.scan, _scan(0.0))
            time.sleep(0.3)
        got += _twists(cmds)
        assert [t.stamp for t in got] == [0.0]
        for i in range(1, 21):
            bus.put(keys.odom, _odom(i * 0.1, x=0.01 * i))
            bus.put(keys.scan, _scan(i * 0.1))
            time.sleep(0.03)
        # a scan whose odom comes later is answered once its odom is in, not before
        bus.put(keys.scan, _scan(2.1))
        time.sleep(0.5)
        got = _twists(cmds)
        bus.put(keys.odom, _odom(2.1, x=0.21))
        time.sleep(0.5)
        late = _twists(cmds)
        assert [round(t.stamp, 6) for t in got] == [round(0.1 * i, 6) for i in range(1, 21)]
        assert got[-1].v > 0.0
        assert [round(t.stamp, 6) for t in late] == [2.1]


def _start(run, stamp, goal):
    """The sim's start of a run: a straight plan from the origin to ``goal``."""
    pts = np.linspace((0.0, 0.0), goal, 21)
    return m.encode_episode(m.Episode(event="start", robot="robot3", run=run, seed=run, scenario="x", stamp=stamp,
                                      extra={"goals": [list(goal)], "start": [0.0, 0.0, 0.0],
                                             "plan": pts.tolist()}))


def test_planner_service_lockstep_answers_a_state_only_with_the_plan_of_its_run(router, procs):
    """A state that says its run is answered once the start of that run is in, whichever came first,
    and by that run's plan: ahead for run 0, a turn to the left for run 1."""
    keys = RobotKeys("robot3")

    def state(stamp, run):
        bus.put(keys.odom, m.encode_odom(m.Odom(stamp=stamp, x=0.0, y=0.0, yaw=0.0, run=run)))
        bus.put(keys.scan, _scan(stamp))

    with Bus(connect=[router]) as bus:
        cmds = bus.inbox(keys.cmd_vel, maxsize=256, keep_latest=False)
        states = bus.inbox(keys.planner_state, maxsize=16)
        procs.start("planner", "--planner", "dwa", "--lockstep", "--robot", "robot3", "--connect", router)
        assert states.get(timeout=30) is not None               # it is up
        time.sleep(0.5)
        state(0.0, run=0)
        time.sleep(1.0)
        assert _twists(cmds) == []                              # its run's start is not in yet
        bus.put(keys.episode, _start(0, 0.0, (5.0, 0.0)), reliable=True)
        first = cmds.get(timeout=5)
        assert first is not None
        ahead = m.decode_twist(first[1])
        state(7.0, run=1)
        time.sleep(1.0)
        assert _twists(cmds) == []
        bus.put(keys.episode, _start(1, 7.0, (0.0, 5.0)), reliable=True)
        second = cmds.get(timeout=5)
        assert second is not None
        left = m.decode_twist(second[1])
        assert (ahead.stamp, left.stamp) == (0.0, 7.0)
        assert ahead.v > 0.0 and abs(ahead.w) < 0.05 and left.w > 0.2, (ahead, left)


def test_planner_service_loads_new_weights_and_refuses_the_wrong_ones(router, procs, tmp_path):
    from tests.test_planner_core import _dqn_model_bytes
    model = tmp_path / "d.rlnav"
    model.write_bytes(_dqn_model_bytes("dqn"))
    keys = RobotKeys("robot2")
    with Bus(connect=[router]) as bus:
        states = bus.inbox(keys.planner_state, maxsize=16)
        cmds = bus.inbox(keys.cmd_vel, maxsize=16)
        procs.start("planner", "--planner", "dqn", "--model", str(model), "--robot", "robot2", "--connect", router)
        assert cmds.get(timeout=30) is not None
        st = None
        end = time.time() + 20
        while time.time() < end and not (st and st["weights_loaded"] >= 1 and st["weights_refused"] >= 1):
            bus.put("rlnav/trainer/weights", _dqn_model_bytes("dqn"))        # same network: loaded
            bus.put("rlnav/trainer/weights", _dqn_model_bytes("qlearning"))  # another agent: refused
            item = states.get(timeout=1.0)
            if item:
                st = m.unpack(item[1])
        assert st["weights_loaded"] >= 1 and st["weights_refused"] >= 1, st
        assert st["plugin"] == "dqn" and procs.procs[-1].poll() is None


def test_planner_refuses_a_model_of_the_other_agent_at_start(tmp_path):
    from tests.test_planner_core import _dqn_model_bytes
    model = tmp_path / "q.rlnav"
    model.write_bytes(_dqn_model_bytes("qlearning"))
    p = subprocess.run([sys.executable, "-m", "rlnav.cli", "planner", "--planner", "dqn", "--model", str(model)],
                       cwd=REPO, capture_output=True, text=True, timeout=60)
    assert p.returncode == 2 and "qlearning" in p.stderr
    p = subprocess.run([sys.executable, "-m", "rlnav.cli", "planner", "--planner", "mppi"],
                       cwd=REPO, capture_output=True, text=True, timeout=60)
    assert p.returncode == 2 and "dwa" in p.stderr and "teb" in p.stderr


def test_rlnav_eval_through_a_given_router_publishes_its_results(router, tmp_path):
    scn = tmp_path / "short.yaml"
    scn.write_text(SHORT.replace("runs: 2", "runs: 1"))
    with Bus(connect=[router]) as bus:
        results = bus.inbox("rlnav/eval/results", maxsize=4, keep_latest=False)
        p = subprocess.run([sys.executable, "-m", "rlnav.cli", "eval", "--scenario", str(scn), "--planner", "teb",
                            "--runs", "1", "--connect", router, "--robot", "evalbot", "--json", str(tmp_path / "o.json")],
                           cwd=REPO, capture_output=True, text=True, timeout=150)
        assert p.returncode == 0, p.stdout + p.stderr
        item = results.get(timeout=5)
    assert item is not None
    res = m.unpack(item[1])
    assert res["eval_id"] and res["planner"] == "teb" and res["scenario"] == "short_test"
    assert res["runs"][0]["outcome"] == "reached" and res["summary"]["successes"] == 1
    assert json.loads((tmp_path / "o.json").read_text())["runs"][0]["seed"] == res["runs"][0]["seed"]


def test_evaluate_worlds_refuses_two_worlds_of_one_name(tmp_path):
    """Runs are told apart by their world's name: two files of one name are refused before anything starts."""
    (tmp_path / "a.yaml").write_text(SHORT)
    (tmp_path / "b.yaml").write_text(SHORT.replace("runs: 2", "runs: 1"))
    with pytest.raises(EvalError, match="share a name"):
        evaluate_worlds([str(tmp_path / "a.yaml"), str(tmp_path / "b.yaml")], "dwa")
    (tmp_path / "c.yaml").write_text(SHORT.replace("short_test", "other").replace("runs: 2", "runs: 1"))
    with pytest.raises(EvalError, match="different numbers of runs"):
        evaluate_worlds([str(tmp_path / "a.yaml"), str(tmp_path / "c.yaml")], "dwa")


def test_an_outcome_that_never_arrives_fails_the_evaluation_at_once(tmp_path, monkeypatch):
    """Outcomes the evaluator cannot take (here every record is over a limit made tiny) are counted as
    dropped, and once the sim has made its runs and exited the evaluation says so within seconds,
    instead of waiting out the run's wall-time budget."""
    scn = tmp_path / "short.yaml"
    scn.write_text(SHORT.replace("runs: 2", "runs: 1"))
    monkeypatch.setattr(m, "MAX_PAYLOAD_BYTES", 300)
    t0 = time.monotonic()
    with pytest.raises(EvalError, match=r"made its 1 runs but 1 outcomes did not arrive \(dropped: .*episode"):
        evaluate_worlds([str(scn)], "dwa", runs=1)
    assert time.monotonic() - t0 < 60          # the budget would be 30 s + 300 steps x 0.3 s = 120 s
