"""Faults on the hardware bridge, on real processes: a real ``roscore``, the rospy stand-in
robot (services/bridges/ros1/standin.py: the PyBullet world behind /scan, /odom, /cmd_vel), ``rlnav
bridge ros1``, a real-time planner and a Zenoh router.

- ``kill -9`` of the bridge while the planner drives the robot through it: the planner's cmd_vel is
  zero at most 0.5 s after the last scan or odom the bridge forwarded, and the robot drives again when
  a new bridge starts; the same through ``rlnav bridge ros2``, with the ROS 2 robot (the same PyBullet
  world, CDR on Zenoh) played by this test, as tests/test_bridge_ros2.py does;
- a fuzz of the bridge's Zenoh subscribers (``cmd_vel``, ``goal_status``, ``planner/state``): the
  bridge does not die, counts what it dropped (``bridge/status``) and keeps forwarding scans at the
  robot's rate.

Marker ``slow`` (like the other fault tests); the ROS 1 ones also ``ros`` (Debian's ros-core).
"""

from __future__ import annotations

import json
import math
import os
import shutil
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from rlnav import messages as m
from rlnav.bus import Bus
from rlnav.protocol import RobotKeys
from test_bridge_ros1 import roscore, ros_python, start_py  # noqa: F401  (fixtures)
from test_reliability_faults import Arrivals, moving, stop_after_loss, wait_for

pytestmark = pytest.mark.slow


def ROS1(f):
    """A test on a real ROS 1 master."""
    f = pytest.mark.skipif(shutil.which("roscore") is None,
                           reason="roscore is not installed (Debian's ros-core; CI installs it)")(f)
    return pytest.mark.ros(f)


KEYS = RobotKeys("robot0")


def start_bridge(procs, router, roscore):
    return procs.start("bridge", "ros1", "--connect", router, "--profile", "burger_sim", env=roscore.env)


def start_robot(procs, ros_python, roscore):
    return start_py(procs, ros_python, ["-m", "services.bridges.ros1.standin", "--scenario", "scn1b"], roscore.env)


def count_since(arr: Arrivals, key: str, t0: float) -> int:
    return sum(1 for _, k, _ in arr.since(t0) if k == key)


def bridge_killed_under_the_planner(bus: Bus, name: str, bridge, restart, alive) -> None:
    """Wait until the planner drives the robot through ``bridge``, ``kill -9`` it, measure the stop from
    the arrivals at this client, ``restart()`` a bridge and wait until the robot drives again."""
    arr = Arrivals(bus, KEYS.cmd_vel, KEYS.scan, KEYS.odom)
    states = bus.inbox(KEYS.planner_state, maxsize=8)

    def driving(since: float) -> bool:
        """The planner commands motion and the robot's odometry (through the bridge) shows it."""
        got = arr.since(since)
        cmd = any(k == KEYS.cmd_vel and moving(m.decode_twist(p)) for _, k, p in got)
        odom = any(k == KEYS.odom and abs(m.decode_odom(p).v) > 0.05 for _, k, p in got)
        return cmd and odom

    assert wait_for(lambda: driving(time.monotonic() - 1.0), 120), alive()
    time.sleep(1.0)
    os.kill(bridge.pid, signal.SIGKILL)     # kill -9 (the ROS 1 launcher exec'd the rospy node: same pid)
    t_kill = time.monotonic()
    bridge.wait(10)
    time.sleep(2.0)
    zeros = sum(1 for t, k, p in arr.since(t_kill) if k == KEYS.cmd_vel and not moving(m.decode_twist(p)))
    t_new = time.monotonic()
    restart()
    back = wait_for(lambda: driving(t_new), 60)
    again = time.monotonic() - t_new
    r = stop_after_loss(arr, KEYS, t_kill, (KEYS.scan, KEYS.odom))
    first_data = r["data_again_after_kill"] and r["data_again_after_kill"] - (t_new - t_kill)
    st = {}
    for _, p in states.drain():
        st = m.unpack(p)
    print(f"\nFAULT bridge ({name}) kill -9 under the planner (DWA, 10 Hz): last scan/odom "
          f"{r['last_datum_before_kill']:.3f} s before the kill; first zero cmd_vel "
          f"{r['first_zero_after_datum']:.3f} s after it ({r['first_zero_after_kill']:.3f} s after the kill), "
          f"{zeros} zeros in 2 s, moving commands while lost: {r['moved_while_lost']}; watchdog stops "
          f"{st.get('stale_stops')}; new bridge: first data {first_data if first_data is None else round(first_data, 2)} s "
          f"after its start, a moving command {r['moving_after_data_again'] if first_data is None else round(r['moving_after_data_again'], 2)} s "
          f"after that data, the robot's odometry showing motion {again:.1f} s after the bridge's start")
    assert r["first_zero_after_kill"] is not None, "the planner did not publish a zero after losing the bridge"
    assert r["first_zero_after_datum"] <= 0.5, "the robot was still commanded to move 0.5 s after its last data"
    assert r["first_zero_after_kill"] <= 0.5
    assert not r["moved_while_lost"], "a moving command after the stop while the bridge was away"
    assert back, "the robot did not drive again through a new bridge"


@ROS1
def test_planner_stops_within_half_a_second_of_losing_the_bridge_and_resumes(procs, router, roscore, ros_python):
    robot = start_robot(procs, ros_python, roscore)
    bridge = start_bridge(procs, router, roscore)
    planner = procs.start("planner", "--planner", "dwa", "--profile", "burger_sim", "--connect", router)
    with Bus(connect=[router]) as bus:
        bridge_killed_under_the_planner(bus, "ROS 1", bridge, lambda: start_bridge(procs, router, roscore),
                                        lambda: (robot.poll(), bridge.poll(), planner.poll()))
    assert robot.poll() is None and planner.poll() is None


class Ros2Robot:
    """The ROS 2 robot's side, played by this test as tests/test_bridge_ros2.py plays it, here driving:
    scn1b's PyBullet world (rlnav.sim.world.World) stepped every 0.1 s in real time with the commands
    that come back on /cmd_vel (zeros after 0.5 s without one, like a motor watchdog), /scan and /odom
    out as CDR on zenoh-bridge-ros2dds's keys, the global plan on /plan every second (Nav2's names)."""

    def __init__(self, bus: Bus):
        from rlnav.profile import get_profile
        from rlnav.scenario import load_scenario
        from rlnav.sim.world import LidarConfig, World
        from test_bridge_ros2 import CODEC, RosSide, wire
        self.codec, self.wire = CODEC, wire
        self.world = World(load_scenario("scn1b"), get_profile("burger_sim"), LidarConfig(), dt=0.1)
        self.world.reset(0)
        layout = wire.Layout("zenoh-bridge-ros2dds", CODEC, zid="ffff")
        self.ros = RosSide(bus, layout)
        bus.session.declare_subscriber(layout.subscribe_key(layout.endpoint("/cmd_vel", wire.TWIST, "MS")),
                                       self._on_cmd)
        self.cmd = (0.0, 0.0, -math.inf)
        self.steps = 0
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, name="ros2-robot", daemon=True)

    def _on_cmd(self, sample) -> None:
        tw = self.codec.deserialize(sample.payload.to_bytes(), self.wire.TWIST)
        self.cmd = (float(tw.linear.x), float(tw.angular.z), time.monotonic())

    def _run(self) -> None:
        from test_bridge_ros2 import T, header, odom_msg, path_msg
        w, wire = self.world, self.wire
        L = w.lidar
        next_tick, last_plan = time.monotonic(), -math.inf
        while not self.stop.is_set():
            next_tick += 0.1
            self.stop.wait(max(0.0, next_tick - time.monotonic()))
            v, om, at = self.cmd
            if time.monotonic() - at > 0.5:
                v = om = 0.0
            if w.outcome is None:
                w.step(v, om)
                self.steps += 1
            now = time.time()
            if time.monotonic() - last_plan >= 1.0:
                self.ros.put("/plan", wire.PATH, path_msg(now, [tuple(p) for p in w.plan], frame="odom"))
                last_plan = time.monotonic()
            self.ros.put("/odom", wire.ODOM, odom_msg(now, w.x, w.y, w.yaw, w.v, w.w))
            self.ros.put("/scan", wire.SCAN, T[wire.SCAN](
                header=header(now, "base_scan"), angle_min=float(w.beam_angles[0]),
                angle_max=float(w.beam_angles[-1]), angle_increment=float(w.angle_increment), time_increment=0.0,
                scan_time=0.1, range_min=float(L.range_min), range_max=float(L.range_max),
                ranges=np.asarray(w.ranges(), dtype=np.float32), intensities=np.zeros(0, dtype=np.float32)))

    def __enter__(self):
        self.thread.start()
        return self

    def __exit__(self, *exc):
        self.stop.set()
        self.thread.join(5)
        self.world.close()


def test_planner_stops_within_half_a_second_of_losing_the_ros2_bridge_and_resumes(procs, router):
    """The same through ``rlnav bridge ros2`` (zenoh-bridge-ros2dds layout), the robot played here."""
    def start():
        return procs.start("bridge", "ros2", "--connect", router, "--profile", "burger_sim")
    bridge = start()
    planner = procs.start("planner", "--planner", "dwa", "--profile", "burger_sim", "--connect", router)
    with Bus(connect=[router]) as bus, Ros2Robot(bus) as robot:
        bridge_killed_under_the_planner(bus, "ROS 2", bridge, start,
                                        lambda: (robot.steps, robot.world.outcome, bridge.poll(), planner.poll()))
        assert robot.world.outcome is None, robot.world.outcome
    assert planner.poll() is None


NEVER_DECODE = ("random_bytes", "truncated", "wrong_type", "huge_array")   # refused by every shared decoder
STATUS_TEMPLATE = m.pack({"status": "driving", "cmd": [0.1, 0.0], "stamp": 1.0})


@ROS1
def test_ros1_bridge_survives_fuzz_of_its_zenoh_subscribers(procs, router, roscore, ros_python, tmp_path):
    robot = start_robot(procs, ros_python, roscore)
    bridge = start_bridge(procs, router, roscore)
    template = tmp_path / "status.msgpack"
    template.write_bytes(STATUS_TEMPLATE)
    keys = [KEYS.cmd_vel, KEYS.goal_status, KEYS.planner_state]
    with Bus(connect=[router]) as bus:
        arr = Arrivals(bus, KEYS.scan)
        status = bus.inbox(f"rlnav/{KEYS.robot}/bridge/status", maxsize=8)
        assert wait_for(lambda: count_since(arr, KEYS.scan, 0.0) > 10, 90), (robot.poll(), bridge.poll())
        t0 = time.monotonic()
        time.sleep(4.0)
        before = count_since(arr, KEYS.scan, t0) / (time.monotonic() - t0)
        fz = subprocess.Popen([sys.executable, "-m", "rlnav.fuzz", "--connect", router, "--count", "2000",
                               "--seed", "3", "--template-file", str(template), *sum((["--key", k] for k in keys), [])],
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True)
        procs.procs.append(fz)
        time.sleep(0.5)   # its session opens
        t0 = time.monotonic()
        out, _ = fz.communicate(timeout=300)
        during = count_since(arr, KEYS.scan, t0) / (time.monotonic() - t0)
        assert fz.returncode == 0, out
        report = json.loads(out.strip().splitlines()[-1])
        time.sleep(1.5)
        status.drain()    # statuses from before the fuzz ended
        t1 = time.monotonic()
        time.sleep(3.0)
        after = count_since(arr, KEYS.scan, t1) / (time.monotonic() - t1)
        st = {}
        assert wait_for(lambda: [st.update(m.unpack(p)) for _, p in status.drain()] and st, 5)
        dropped, overflow = st["bus_dropped"], st["bus_overflow"]
        sent = report["sent"]
        never = {k: sum(n for kind, n in sent[k].items() if kind in NEVER_DECODE) for k in keys}
        print(f"\nFUZZ bridge (ROS 1): {sum(sum(c.values()) for c in sent.values())} payloads on {len(keys)} keys "
              f"in {report['seconds']} s; scans forwarded per s before {before:.1f}, during {during:.1f}, "
              f"after {after:.1f}; malformed dropped and counted {dropped}; discarded unread (queue full) "
              f"{overflow}; sent that can never decode {never}")
        assert bridge.poll() is None, "the bridge died under fuzz"
        assert robot.poll() is None
        for k in keys:
            # each Zenoh subscriber keeps the latest few (cmd_vel 4, statuses 8): a payload that can never
            # decode is either read, refused and counted, or discarded unread and counted
            assert dropped.get(k, 0) > 0, (k, dropped, sent[k])
            assert dropped.get(k, 0) + overflow.get(k, 0) >= never[k], (k, dropped, overflow, sent[k])
        assert during >= 0.5 * before, (before, during)
        assert after >= 0.8 * before, (before, after)
