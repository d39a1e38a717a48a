"""``rlnav bench planner``: decision time per plugin in process, and scan-to-cmd_vel latency between
processes over Zenoh at 10 Hz and 100 Hz.

Decision time: each plugin's ``compute_velocity`` (wall and this thread's CPU time, which a busy
machine inflates less), and the whole core step with the safety layer, on the states a drive through
scenario 1b meets (seed 0, driven by TEB, which passes the box): PyBullet scans from before, beside
and past the box, in the order they came. The learned plugins use
``models/<agent>_default.rlnav`` when present, otherwise weights drawn at random in the same network
(inference costs the same; said in the output). Latency: a real router and ``rlnav planner --lockstep``
as separate processes; this process publishes odom and scan at the rate and times each scan's put to
the arrival of its cmd_vel.
"""

from __future__ import annotations

import math
import os
import time
from pathlib import Path

import numpy as np

from rlnav import messages as m
from rlnav.bus import Bus
from rlnav.log import progress
from rlnav.profile import PROFILES
from rlnav.protocol import RobotKeys
from rlnav.scenario import load_scenario
from rlnav.control.core import PlannerCore
from rlnav.control.drive import WorldRobot, drive
from rlnav.control.plugin import PLUGINS
from rlnav.procs import Supervisor, rlnav_argv, start_router
from rlnav.resources import MODELS_DIR
from rlnav.sim.world import World


def _random_model(agent: str, path: Path) -> Path:
    from rlnav.agent.actions import ActionSet
    from rlnav.agent.encoding import EncodingConfig
    from rlnav.agent.model import ModelFile, NetworkSpec
    enc, rng = EncodingConfig(), np.random.default_rng(0)
    if agent == "dqn":
        net = NetworkSpec()
        params = {k: rng.normal(0, 0.3, s).astype(np.float32) for k, s in net.shapes(enc.dim, 3).items()}
        mf = ModelFile("dqn", enc, ActionSet.named("paper"), PROFILES["burger_sim"], network=net, params=params)
    else:
        keys = rng.integers(0, 5, (2000, enc.dim)).astype(np.int16)
        mf = ModelFile("qlearning", enc, ActionSet.named("paper"), PROFILES["burger_sim"], qkeys=keys,
                       qvalues=rng.normal(0, 1, (2000, 3)).astype(np.float32))
    mf.save(path)
    return path


def model_for(agent: str, tmp: Path, given: str | None = None) -> tuple[str, str]:
    """The model a learned plugin is timed with: ``given`` (the dqn's), else the shipped default, else
    random weights in the default's network."""
    if given and agent == "dqn":
        return given, f"trained ({Path(given).name})"
    default = MODELS_DIR / f"{agent}_default.rlnav"
    if default.exists():
        return str(default), "trained"
    return str(_random_model(agent, tmp / f"{agent}_random.rlnav")), "random weights (no default model)"


def pct(a, q) -> float:
    return float(np.percentile(np.asarray(a) * 1e6, q))


class SensedRobot(WorldRobot):
    """A World that keeps what the drive sensed: the states a planner meets, in order."""

    def __init__(self, world: World):
        super().__init__(world)
        self.sensed: list = []

    def sense(self):
        state = super().sense()
        self.sensed.append(state)
        return state


def decision_times(plugins, n: int, tmp: Path, done=lambda: None, model: str | None = None) -> list[dict]:
    """``done()`` after each plugin is timed; ``model``: the dqn plugin's (default: the shipped one)."""
    robot = SensedRobot(World(load_scenario("scn1b"), PROFILES["burger_sim"]))
    drive(PlannerCore("teb", PROFILES["burger_sim"]), robot, seed=0)
    world, states = robot.world, robot.sensed
    out = []
    for name in plugins:
        path, note = (model_for(name, tmp, model) if name in ("dqn", "qlearning") else (None, ""))
        core = PlannerCore(name, PROFILES["burger_sim"], model=path)
        core.set_plan(world.plan, world.goals)
        plug, core_t, cpu = [], [], []
        for i in range(n + 10):
            pose, vel, scan = states[i % len(states)]
            c0 = time.thread_time()
            t0 = time.perf_counter()
            core.plugin.compute_velocity(pose, vel, scan)
            t1 = time.perf_counter()
            c1 = time.thread_time()
            core.compute(scan.stamp, pose, vel, scan)
            t2 = time.perf_counter()
            if i >= 10:
                plug.append(t1 - t0)
                core_t.append(t2 - t1)
                cpu.append(c1 - c0)
        out.append({"plugin": name, "p50_us": pct(plug, 50), "p99_us": pct(plug, 99),
                    "core_p50_us": pct(core_t, 50), "core_p99_us": pct(core_t, 99),
                    "cpu_p50_us": pct(cpu, 50), "cpu_p99_us": pct(cpu, 99), "note": note})
        done()
    world.close()
    return out


def latency(planner: str, model: str | None, rates, seconds: float, done=lambda: None) -> list[dict]:
    """``done()`` after each rate is measured."""
    kids = Supervisor(quiet=True)
    out = []
    try:
        ep = start_router(kids)
        keys = RobotKeys("bench0")
        args = ["planner", "--planner", planner, "--lockstep", "--robot", "bench0", "--connect", ep]
        if model:
            args += ["--model", model]
        kids.start("planner", rlnav_argv(*args), restart=False)
        world = World(load_scenario("scn1c"), PROFILES["burger_sim"])
        world.reset(0)
        scan_msg = world.scan()
        with Bus(connect=[ep]) as bus:
            cmds = bus.inbox(keys.cmd_vel, maxsize=64, keep_latest=False)
            plan = m.encode_path(m.Path(stamp=0.0, points=world.plan))
            stamp = 0.0
            end = time.time() + 20
            while not cmds.drain() and time.time() < end:      # until the planner answers
                bus.put(keys.plan, plan)
                bus.put(keys.odom, m.encode_odom(world.odom(stamp)))
                scan_msg.stamp = stamp
                bus.put(keys.scan, m.encode_scan(scan_msg))
                time.sleep(0.2)
                kids.check()
            for rate in rates:
                period, lat, lost = 1.0 / rate, [], 0
                t_end = time.monotonic() + seconds
                next_t = time.monotonic()
                while time.monotonic() < t_end:
                    stamp += 0.1
                    bus.put(keys.odom, m.encode_odom(world.odom(stamp)))
                    scan_msg.stamp = stamp
                    payload = m.encode_scan(scan_msg)
                    t0 = time.perf_counter()
                    bus.put(keys.scan, payload)
                    got = cmds.get(timeout=max(period, 0.2))
                    if got is None:
                        lost += 1
                    else:
                        lat.append(time.perf_counter() - t0)
                    next_t += period
                    delay = next_t - time.monotonic()
                    if delay > 0:
                        time.sleep(delay)
                    cmds.drain()
                out.append({"rate_hz": rate, "n": len(lat), "lost": lost,
                            "p50_us": pct(lat, 50) if lat else math.nan, "p99_us": pct(lat, 99) if lat else math.nan})
                done()
        world.close()
    finally:
        kids.stop_all()
    return out


def add_arguments(p) -> None:
    p.add_argument("--plugins", default=",".join(PLUGINS), help="plugins to time in process")
    p.add_argument("-n", type=int, default=300, help="decisions per plugin")
    p.add_argument("--latency-planner", default="dqn", help="plugin run by the planner process for the latency")
    p.add_argument("--seconds", type=float, default=5.0, help="seconds of traffic per rate")
    p.add_argument("--rates", default="10,100", help="scan rates in Hz")
    p.add_argument("--model", default=None, help="the dqn plugin's model (default: the shipped models/dqn_default.rlnav)")


def run(args) -> int:
    import tempfile
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        plugins, rates = [x for x in args.plugins.split(",") if x], [float(x) for x in args.rates.split(",")]
        bar = progress(len(plugins) + len(rates), "bench planner", unit="measurement")
        rows = decision_times(plugins, args.n, tmp, bar.update, args.model)
        load = os.getloadavg()[0]
        print(f"decision time in process (the states of a drive through scn1b, 360 beams; load average {load:.1f} "
              f"on {os.cpu_count()} CPUs):")
        print(f"  {'plugin':<10} {'p50 us':>9} {'p99 us':>9}   {'cpu p50':>9} {'cpu p99':>9}   "
              f"{'core p50':>9} {'core p99':>9}")
        for r in rows:
            print(f"  {r['plugin']:<10} {r['p50_us']:>9.0f} {r['p99_us']:>9.0f}   {r['cpu_p50_us']:>9.0f} "
                  f"{r['cpu_p99_us']:>9.0f}   {r['core_p50_us']:>9.0f} {r['core_p99_us']:>9.0f}   {r['note']}")
        planner = args.latency_planner
        model = model_for(planner, tmp, args.model)[0] if planner in ("dqn", "qlearning") else None
        lat = latency(planner, model, rates, args.seconds, bar.update)
        bar.close()
        print(f"scan-to-cmd_vel latency between processes over Zenoh (router, planner {planner} --lockstep):")
        for r in lat:
            print(f"  {r['rate_hz']:>5.0f} Hz: p50 {r['p50_us']:.0f} us, p99 {r['p99_us']:.0f} us "
                  f"({r['n']} answered, {r['lost']} lost)")
    return 0
