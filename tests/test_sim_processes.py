"""Real separate processes: a router, `rlnav sim`, and a scripted client that only uses the Zenoh keys."""

import math
import time

from rlnav import messages as m
from rlnav.bus import Bus
from rlnav.protocol import RobotKeys
from tests.conftest import first_state, wait_for

# Around the (1,3,1) box at the origin by its +y side, then along the path to (11, 0).
WAYPOINTS = [(-1.4, 0.0), (-0.9, 2.1), (0.9, 2.1), (1.8, 0.0), (11.0, 0.0)]


def follow(odom, wp_i):
    x, y = WAYPOINTS[wp_i]
    if math.hypot(x - odom.x, y - odom.y) < 0.25 and wp_i < len(WAYPOINTS) - 1:
        wp_i += 1
        x, y = WAYPOINTS[wp_i]
    err = math.atan2(y - odom.y, x - odom.x) - odom.yaw
    err = (err + math.pi) % (2 * math.pi) - math.pi
    v = 0.8 if abs(err) < 0.4 else 0.1
    return m.Twist(v, max(-2.0, min(2.0, 3.0 * err))), wp_i


def test_scripted_client_drives_scn1c_through_zenoh_lockstep(router, procs):
    keys = RobotKeys("robot0")
    with Bus(connect=[router]) as bus:
        scans = bus.inbox(keys.scan, maxsize=16, keep_latest=False)
        odoms = bus.inbox(keys.odom, maxsize=16)
        episodes = bus.inbox(keys.episode, maxsize=16, keep_latest=False)
        plans = bus.inbox(keys.plan, maxsize=4)
        procs.start("sim", "--scenario", "scn1c", "--lockstep", "--runs", "1", "--connect", router)
        wp, outcome, n, odom, stamps, sent = 0, None, 0, None, [], None
        end = time.time() + 90
        waited = 0
        while outcome is None and time.time() < end:
            for _, payload in odoms.drain():
                odom = m.decode_odom(payload)
            item = scans.get(timeout=0.2)
            for _, payload in episodes.drain():
                e = m.decode_episode(payload)
                if e.event == "outcome":
                    outcome, record = e.outcome, e.extra["record"]
            waited = 0 if item is not None else waited + 1
            if waited >= 5 or (item is None and not stamps):
                # a late join or a lost sample: ask; a state still the one answered lost our command
                item = next(iter(bus.get_latest(keys.scan)), None)
                odom = next((m.decode_odom(p) for _, p in bus.get_latest(keys.odom)), odom)
                waited = 0
                if item is not None and sent is not None and m.decode_scan(item[1]).stamp == stamps[-1]:
                    bus.put(keys.cmd_vel, sent)
            if item is None or odom is None:
                continue
            scan = m.decode_scan(item[1])
            if stamps and scan.stamp == stamps[-1]:
                continue                                        # answered already
            stamps.append(scan.stamp)
            cmd, wp = follow(odom, wp)
            cmd.stamp = scan.stamp
            sent = m.encode_twist(cmd)
            bus.put(keys.cmd_vel, sent)
            n += 1
        assert outcome == "reached", (outcome, n, odom)
        plan = m.decode_path(plans.get(timeout=2)[1])
        assert abs(plan.points[-1][0] - 11.0) < 1e-6 and abs(plan.points[0][0] + 3.9) < 1e-6
        # lockstep: scans stamped with simulated time, 0.1 s apart, each once
        steps = [b - a for a, b in zip(stamps, stamps[1:])]
        assert [round(s, 6) for s in steps[:50]] == [0.1] * 50
        assert record["outcome"] == "reached" and record["min_clearance_m"] > 0
        assert record["time_s"] > 14.9 / 1.0 and record["path_area_m2"] > 2.0
        assert len(record["trajectory"]) > 100 and record["obstacles"][0]["size"] == [1.0, 3.0, 1.0]


def test_sim_drops_malformed_cmd_vel_and_goes_on(router, procs):
    keys = RobotKeys("robot0")
    with Bus(connect=[router]) as bus:
        scans = bus.inbox(keys.scan, maxsize=64, keep_latest=False)
        status = bus.inbox("rlnav/robot0/sim/status", maxsize=4)
        procs.start("sim", "--scenario", "scn1b", "--lockstep", "--connect", router)
        first = first_state(bus, scans, keys.scan)
        assert first is not None
        for bad in (b"garbage", m.pack([1, 2]), m.pack({"linear": {"x": "a"}, "angular": {"z": 0}})):
            bus.put(keys.cmd_vel, bad)
        # then commands as a lockstep client sends them: each answers the latest state by its stamp, and
        # is sent again when no new state comes (a command is best effort: a loaded machine may lose one)
        got, stamp = [], m.decode_scan(first[1]).stamp
        for v in [float("inf")] + [0.5] * 5:                                 # inf stops, still a step
            payload = m.encode_twist(m.Twist(v, 0.0, stamp=stamp))
            end = time.time() + 20
            while time.time() < end:
                bus.put(keys.cmd_vel, payload)
                it = scans.get(timeout=1.0) or next(iter(bus.get_latest(keys.scan)), None)   # or a lost state
                if it is not None and m.decode_scan(it[1]).stamp != stamp:
                    break
            else:
                raise AssertionError(f"no state after the one stamped {stamp}")
            stamp = m.decode_scan(it[1]).stamp
            got.append(stamp)
        assert len(set(got)) == 6
        end = time.time() + 5
        while time.time() < end:
            it = status.get(timeout=1.5)
            if it and m.unpack(it[1])["dropped"].get(keys.cmd_vel, 0) >= 3:
                break
        else:
            raise AssertionError("sim did not count the dropped messages")
        work = m.unpack(it[1])["step_work_ms"]         # its own time per step, for the six it made
        assert 0 < work["p50"] <= work["p99"] < 1000


def _latest(bus, key, timeout=30.0):
    """The sim's answer to a get on ``key`` (once the sim is up)."""
    end = time.time() + timeout
    while time.time() < end:
        got = bus.get_latest(key)
        if got:
            return got[0][1]
        time.sleep(0.2)
    raise AssertionError(f"no answer to a get on {key}")


def test_lockstep_sim_steps_only_on_a_command_for_its_latest_state(router, procs):
    keys = RobotKeys("robot5")
    with Bus(connect=[router]) as bus:
        scans = bus.inbox(keys.scan, maxsize=64, keep_latest=False)
        status = bus.inbox(keys.sim_status, maxsize=4)
        procs.start("sim", "--scenario", "scn1b", "--lockstep", "--robot", "robot5", "--connect", router)
        # a client that joins late asks: the run's start (plan and goals), its first odom and scan
        start = m.decode_episode(_latest(bus, keys.episode))
        odom, scan = m.decode_odom(_latest(bus, keys.odom)), m.decode_scan(_latest(bus, keys.scan))
        assert start.event == "start" and start.run == 0 and odom.run == 0
        assert start.stamp == odom.stamp == scan.stamp == 0.0
        assert len(start.extra["plan"]) > 10 and start.extra["goals"] == [[4.0, 0.0]]
        scans.drain()

        def step_with(stamp):
            bus.put(keys.cmd_vel, m.encode_twist(m.Twist(0.5, 0.0, stamp=stamp)))
            it = scans.get(timeout=1.0)
            return None if it is None else m.decode_scan(it[1]).stamp

        assert step_with(0.3) is None                  # a command for another state: ignored
        assert step_with(0.0) == 0.1                   # for the latest: one period
        assert step_with(0.0) is None                  # the same command again: ignored
        assert step_with(0.1) == 0.2
        assert m.decode_scan(_latest(bus, keys.scan)).stamp == 0.2
        moved = m.decode_odom(_latest(bus, keys.odom))
        assert moved.stamp == 0.2 and moved.x > odom.x and moved.run == 0
        end = time.time() + 5
        while time.time() < end:
            it = status.get(timeout=1.5)
            if it and m.unpack(it[1])["ignored_cmds"] == 2:
                break
        else:
            raise AssertionError("the sim did not count the two ignored commands")



def test_ground_truth_goes_out_only_while_someone_subscribes(router, procs):
    truth = RobotKeys("robot0").truth
    with Bus(connect=[router]) as bus:
        assert not bus.listened(truth)                  # no one: the sim neither makes nor sends it
        dashboard = Bus(connect=[router])
        box = dashboard.inbox("rlnav/*/truth", maxsize=256, keep_latest=False)    # the dashboard's key
        assert wait_for(lambda: bus.listened(truth), 10)
        procs.start("sim", "--scenario", "scn1b", "--connect", router)   # real time: a state each period
        item = box.get(timeout=30)
        assert item is not None and item[0] == truth and len(m.unpack(item[1])["pose"]) == 3
        dashboard.close()
        assert wait_for(lambda: not bus.listened(truth), 10)
