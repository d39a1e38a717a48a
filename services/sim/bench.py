"""``rlnav bench sim`` and ``rlnav bench loop``: the simulator's figures.

- sim: steps per second of one World (360-beam lidar, one box) in this process with the sim's lidar
  (the analytic one) and with PyBullet's, and a cProfile breakdown of where a step's time goes; then worlds of many bodies (generated ones with ``--family``
  and ``--seeds``, and a synthetic clutter field of ``--clutter`` boxes) with PyBullet's lidar and the
  analytic one, and what building a world costs (a new PyBullet client, another scenario loaded into
  one, a new run of the same scenario).
- loop: the lockstep loop between a real ``rlnav sim --lockstep`` process and this process as the
  client (each scan answered with a cmd_vel), peer to peer and through a router, against its floor
  measured in the same run (the sim's step alone plus a bare zenoh-python round trip in a tight loop
  through the same router), the sim's own time per step in that loop (from its status), and a bare
  lockstep (a round trip whose far end steps the world from its callback: the same parts, in a loop);
  then the real-time latency from a scan's publication to the cmd_vel's arrival between two processes,
  rlnav's echo against a bare one that replies from its callback.
"""

from __future__ import annotations

import cProfile
import math
import os
import pstats
import signal
import subprocess
import sys
import time

import numpy as np

from rlnav import messages as msg
from rlnav.bus import Bus
from rlnav.log import progress
from rlnav.procs import free_port, wait_port
from rlnav.protocol import RobotKeys


PAPER_TARGET, MANY_TARGET = 3000, 1000     # steps/s: the paper's worlds, a world of 250 bodies
PING, PONG = "bench/floor/ping", "bench/floor/pong"     # the bare round trip's keys
MANY_TARGET_BODIES = 250


def add_sim_arguments(p) -> None:
    p.add_argument("--steps", type=int, default=5000)
    p.add_argument("--scenario", default="scn1b", help="a shipped name or a scenario file")
    p.add_argument("--beams", type=int, default=360)
    p.add_argument("--family", help="also bench generated worlds of this family (rlnav worlds)")
    p.add_argument("--seeds", default="20000", help="the generated worlds' seeds, A:B or A (with --family)")
    p.add_argument("--clutter", type=int, default=250, help="boxes in the synthetic clutter world (0: none)")


def clutter_world(n: int, seed: int = 0):
    """A synthetic clutter field of ``n`` boxes the sizes of merged BARN cells (0.15 to 0.45 m), as
    dense as a BARN world (3.5 boxes per square metre), none within 0.5 m of the robot's start."""
    from rlnav.scenario import parse_scenario
    rng = np.random.default_rng(seed)
    half = math.sqrt(n / 3.5) / 2
    boxes = []
    while len(boxes) < n:
        x, y = rng.uniform(-half, half, 2)
        if math.hypot(x, y) >= 0.5:
            sx, sy = rng.choice([0.15, 0.3, 0.45], 2)
            boxes.append({"size": [float(sx), float(sy), 1.0], "position": [float(x), float(y)]})
    edge = half + 1.0
    return parse_scenario({"name": f"clutter{n}", "world": {"bounds": [[-edge, -edge], [edge, edge]]},
                           "robot": {"start": [0.0, 0.0, 0.0]}, "goals": [[half + 0.5, 0.0]],
                           "global_planner": "straight", "obstacles": boxes, "runs": 1})


def _rss_mib() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


def _stepping(world, cmds, scan) -> float:
    """Steps per second of step + scan alone (a run that ends is restarted outside the clock)."""
    world.reset(0)
    spent = 0.0
    for i, (v, w) in enumerate(cmds):
        if world.outcome is not None:
            world.reset(i)
        t0 = time.perf_counter()
        world.step(v, w)
        scan()
        spent += time.perf_counter() - t0
    return len(cmds) / spent


def _generated(args) -> list:
    """The worlds of ``--family`` and ``--seeds``, as ``rlnav worlds`` writes them."""
    if not args.family:
        return []
    import yaml
    from rlnav.scenario import parse_scenario
    from rlnav.worlds.cli import parse_seeds
    from rlnav.worlds.make import make_world
    return [parse_scenario(yaml.safe_load(make_world(args.family, s)[0]), f"{args.family} {s}")
            for s in parse_seeds(args.seeds)]


def _many_bodies(args, worlds: list, cmds, bar) -> None:
    from rlnav.sim.world import LidarConfig, World
    for sc in worlds:
        world = World(sc, lidar=LidarConfig(beams=args.beams))
        n = len(sc.obstacles) + len(sc.walls)
        for name, scan in (("PyBullet lidar", world.pybullet_ranges), ("analytic lidar", world.analytic_ranges)):
            rate = _stepping(world, cmds, scan)
            print(f"bench sim: {sc.name} ({n} bodies), {name}: {rate:,.0f} steps/s (target >= {MANY_TARGET:,} "
                  f"with {MANY_TARGET_BODIES} bodies)")
            bar.update()
        world.close()
    if worlds:
        _builds(worlds[-1], World)
        bar.update()


def _builds(sc, World, n: int = 20) -> None:
    """What a world costs to build: a new PyBullet client per world, against one client that loads
    each world in turn (a mixed stage of many scenarios) or moves its bodies for a new run."""
    other = clutter_world(len(sc.obstacles), seed=1)
    rss = _rss_mib()
    t0 = time.perf_counter()
    fresh = [World(sc) for _ in range(n)]
    for w in fresh:
        w.reset(0)
    new_ms = (time.perf_counter() - t0) / n * 1e3
    new_mib = (_rss_mib() - rss) / n
    for w in fresh:
        w.close()
    world = World(sc)
    world.reset(0)
    rss = _rss_mib()
    t0 = time.perf_counter()
    for i in range(n):
        world.load(other if i % 2 == 0 else sc)
        world.reset(i)
    load_ms = (time.perf_counter() - t0) / n * 1e3
    load_mib = _rss_mib() - rss
    t0 = time.perf_counter()
    for i in range(n):
        world.reset(i)
    reset_ms = (time.perf_counter() - t0) / n * 1e3
    world.close()
    print(f"bench sim: building {sc.name}: a new PyBullet world {new_ms:.1f} ms and {new_mib:.1f} MiB each; "
          f"another scenario loaded into one world {load_ms:.1f} ms, {load_mib:+.1f} MiB over {n} loads; "
          f"a new run of the same scenario {reset_ms:.2f} ms")


def run_sim(args) -> int:
    from rlnav.scenario import load_scenario
    from rlnav.sim.world import LidarConfig, World
    from rlnav.worlds.make import WorldError

    try:
        worlds = _generated(args)
    except WorldError as e:
        print(f"rlnav bench sim: {e}", file=sys.stderr)
        return 2
    if args.clutter > 0:
        worlds.append(clutter_world(args.clutter))
    # the measurements: the summary, one scan, the profile; two lidars in each world, their builds
    bar = progress(4 + 2 * len(worlds) + bool(worlds), "bench sim", unit="measurement")
    world = World(load_scenario(args.scenario), lidar=LidarConfig(beams=args.beams))
    rng = np.random.default_rng(0)
    cmds = rng.uniform([0.0, -1.0], [1.0, 1.0], size=(max(args.steps, 200), 2))

    def loop(n, scan=world.ranges):
        world.reset(0)
        for i in range(n):
            if world.outcome is not None:
                world.reset(i)
            world.step(*cmds[i])
            scan()

    loop(200)  # warm up
    t0 = time.perf_counter()
    loop(args.steps)
    dt = time.perf_counter() - t0
    print(f"bench sim: {args.steps} steps ({args.beams}-beam {world.lidar_model} lidar, {args.scenario}, random commands) "
          f"in {dt:.2f} s = {args.steps / dt:,.0f} steps/s ({dt / args.steps * 1e3:.3f} ms/step) "
          f"(target >= {PAPER_TARGET:,} in the paper's worlds)")
    bar.update()
    world.casts = 0
    t0 = time.perf_counter()
    loop(args.steps, world.pybullet_ranges)
    dt = time.perf_counter() - t0
    print(f"bench sim: the same with PyBullet's lidar (rayTestBatch, the referee) {args.steps / dt:,.0f} steps/s; "
          f"the box was in lidar range (rays cast) on {world.casts / args.steps:.0%} of steps")
    bar.update()
    # Worst case: the box always in range, every step casts its rays.
    world.reset(0)
    world.x, world.y = -1.5, 0.3
    for name, scan in (("analytic", world.analytic_ranges), ("rayTestBatch + numpy", world.pybullet_ranges)):
        t0 = time.perf_counter()
        for _ in range(args.steps):
            scan()
        ray = (time.perf_counter() - t0) / args.steps
        print(f"bench sim: one {args.beams}-beam scan with the box in range ({name}) {ray * 1e3:.3f} ms")
    bar.update()
    prof = cProfile.Profile()
    prof.enable()
    loop(min(args.steps, 3000))
    prof.disable()
    st = pstats.Stats(prof)
    rows = sorted(st.stats.items(), key=lambda kv: kv[1][2], reverse=True)[:8]
    print("bench sim: profile (own time, top 8):")
    tt = sum(v[2] for v in st.stats.values())
    for (f, line, name), v in rows:
        print(f"  {v[2] / tt * 100:5.1f}%  {name} ({os.path.basename(f)}:{line})")
    bar.update()
    world.close()
    _many_bodies(args, worlds, cmds[:args.steps], bar)
    bar.close()
    return 0


# ---------------------------------------------------------------- loop


def add_loop_arguments(p) -> None:
    p.add_argument("--steps", type=int, default=3000, help="lockstep steps per measurement")
    p.add_argument("--scans", type=int, default=2500, help="scans for the real-time latency")
    p.add_argument("--rate", type=float, default=100.0, help="scan rate (Hz) for the latency measurement")


def _spawn(*args) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", *args], start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def _kill(*ps):
    for p in ps:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGTERM)
    for p in ps:
        try:
            p.wait(5)
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)


def _lockstep_client(bus: Bus, steps: int) -> float:
    """Answers each state with a command that carries its stamp, as a lockstep client does; a state it
    did not get (the first, published before this client subscribed, or a lost one) it asks for."""
    keys = RobotKeys("bench")
    scans = bus.inbox(keys.scan, maxsize=64, keep_latest=False)
    end = time.monotonic() + 30
    first = []
    while not first and time.monotonic() < end:
        time.sleep(0.1)                                   # the sim is starting
        first = bus.get_latest(keys.scan)
    if not first:
        raise RuntimeError("no scan from the sim")
    stamp = msg.decode_scan(first[0][1]).stamp
    n, t0 = 0, time.perf_counter()
    while n < steps:
        bus.put(keys.cmd_vel, msg.encode_twist(msg.Twist(0.3, 0.2, stamp=stamp)))
        item = scans.get(timeout=2.0) or next(iter(bus.get_latest(keys.scan)), None)
        if item is None:
            raise RuntimeError(f"the sim stopped answering after {n} steps")
        new = msg.decode_scan(item[1]).stamp
        n += new != stamp
        stamp = new
    return n / (time.perf_counter() - t0)


def _sim_work(status, wait_s: float = 3.0) -> dict | None:
    """The sim's own time per step (``step_work_ms`` of its 1 Hz status) over the run's last 1,000
    steps: from the first status sent after the run."""
    status.latest()                            # those sent while it ran
    item = status.get(timeout=wait_s)
    return msg.unpack(item[1]).get("step_work_ms") if item else None


def _sim_step_ms(steps: int) -> float:
    """The floor's first part: one step of the lockstep's world (scn1c, the client's command) and its
    scan in this process, resets outside the clock."""
    from rlnav.scenario import load_scenario
    from rlnav.sim.world import World
    world = World(load_scenario("scn1c"))
    rate = _stepping(world, [(0.3, 0.2)] * steps, world.ranges)
    world.close()
    return 1e3 / rate


def _bare_session(ep: str, mode: str = "client"):
    import zenoh
    from rlnav.bus import make_config
    return zenoh.open(make_config(connect=[ep], mode=mode))


def _bare_round_trips(ep: str, n: int, payload: bytes | None = None) -> np.ndarray:
    """The floor's second part: a bare zenoh-python ping-pong in a tight loop through ``ep``: a scan's
    payload out (or ``payload``), the pong process's reply back (sent from its subscriber callback)."""
    import queue
    import zenoh
    session = _bare_session(ep)
    try:
        got: queue.SimpleQueue = queue.SimpleQueue()
        sub = session.declare_subscriber(PONG, lambda sample: got.put(None))
        pub = session.declare_publisher(PING, express=True, congestion_control=zenoh.CongestionControl.DROP)
        if payload is None:
            payload = msg.encode_scan(msg.Scan(0.0, -np.pi, np.pi / 180, 0.12, 3.5, np.full(360, 2.0, dtype=np.float32)))
        end = time.monotonic() + 20
        while time.monotonic() < end:         # until the pong answers
            pub.put(payload)
            try:
                got.get(timeout=0.2)
                break
            except queue.Empty:
                pass
        out = []
        for _ in range(n):
            t0 = time.perf_counter()
            pub.put(payload)
            try:
                got.get(timeout=1.0)
            except queue.Empty:
                continue
            out.append(time.perf_counter() - t0)
        sub.undeclare()
        return np.array(out)
    finally:
        session.close()


def _pong(ep: str, inbound: str, outbound: str, mode: str = "client") -> None:
    """The bare reply: each sample on ``inbound`` answered with a twist on ``outbound`` from the
    subscriber callback itself, no decoding, no queue."""
    import zenoh
    session = _bare_session(ep, mode)
    pub = session.declare_publisher(outbound, express=True, congestion_control=zenoh.CongestionControl.DROP)
    reply = msg.encode_twist(msg.Twist(0.2, 0.0))
    sub = session.declare_subscriber(inbound, lambda sample: pub.put(reply))  # noqa: F841 (kept alive)
    while True:
        time.sleep(1.0)


def _stepping_pong(ep: str, inbound: str, outbound: str) -> None:
    """The bare lockstep's far end: each sample on ``inbound`` answered, from the subscriber callback,
    by one step of the lockstep's world (scn1c, the client's command) and that step's ranges as raw
    float32 bytes: the physics, the lidar and the bus, without a message, a queue or a record."""
    import zenoh
    from rlnav.scenario import load_scenario
    from rlnav.sim.world import World
    world = World(load_scenario("scn1c"))
    world.reset(0)
    session = _bare_session(ep)
    pub = session.declare_publisher(outbound, express=True, congestion_control=zenoh.CongestionControl.DROP)

    def step(sample) -> None:
        if world.outcome is not None:
            world.reset(world.seed + 1)
        world.step(0.3, 0.2)
        pub.put(world.ranges().tobytes())

    sub = session.declare_subscriber(inbound, step)  # noqa: F841 (kept alive)
    while True:
        time.sleep(1.0)


def run_loop(args) -> int:
    bar = progress(8, "bench loop", unit="measurement")
    # Peer to peer: the sim listens, this client connects to it directly (no router).
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    sim = _spawn("rlnav.cli", "sim", "--scenario", "scn1c", "--lockstep", "--robot", "bench",
                 "--mode", "peer", "--listen", ep, "--connect", ep)
    try:
        wait_port(port)
        with Bus(connect=[ep], mode="peer") as bus:
            p2p = _lockstep_client(bus, args.steps)
    finally:
        _kill(sim)
    print(f"bench loop: lockstep peer to peer   {p2p:,.0f} steps/s (target >= 800)")
    bar.update()
    # Through a router.
    rport = free_port()
    rep = f"tcp/127.0.0.1:{rport}"
    router = _spawn("rlnav.cli", "router", "--listen", rep)
    try:
        wait_port(rport)
        sim = _spawn("rlnav.cli", "sim", "--scenario", "scn1c", "--lockstep", "--robot", "bench", "--connect", rep)
        try:
            with Bus(connect=[rep]) as bus:
                status = bus.inbox(RobotKeys("bench").sim_status, maxsize=8)
                via = _lockstep_client(bus, args.steps)
                work = _sim_work(status)
        finally:
            _kill(sim)
        print(f"bench loop: lockstep via router     {via:,.0f} steps/s (target >= 500)")
        bar.update()
        # The floor, in the same run: the sim's step alone, and a bare round trip through the same router.
        step_ms = _sim_step_ms(args.steps)
        bar.update()
        pong = _spawn("services.sim.bench", "pong", rep, PING, PONG)
        try:
            rtt_ms = float(np.median(_bare_round_trips(rep, args.steps))) * 1e3
        finally:
            _kill(pong)
        bar.update()
        floor = 1e3 / (step_ms + rtt_ms)
        print(f"bench loop: floor via router        {floor:,.0f} steps/s (the sim's step {step_ms:.3f} ms + a bare "
              f"round trip {rtt_ms:.3f} ms, median in a tight loop); lockstep takes {floor / via:.2f}x the floor's "
              f"time per step (target <= 1.15)")
        if work:
            print(f"bench loop: the sim's own work per step in the lockstep via router (its status): p50 {work['p50']:.3f} ms, "
                  f"p99 {work['p99']:.3f} ms, against {step_ms:.3f} ms for the step alone")
        # The same parts in a loop: a step measured back to back is faster than one that follows a wait
        # for the bus (a core that idled), so the sum above is below what any lockstep can reach.
        pong = _spawn("services.sim.bench", "stepping-pong", rep, PING, PONG)
        try:
            trips = _bare_round_trips(rep, args.steps, msg.encode_twist(msg.Twist(0.3, 0.2)))
        finally:
            _kill(pong)
        bar.update()
        bare = len(trips) / trips.sum()         # as the lockstep's figure: steps over the time they took
        print(f"bench loop: bare lockstep via router {bare:,.0f} steps/s (a round trip whose far end steps the world "
              f"and sends its ranges from the callback; median {np.median(trips) * 1e3:.3f} ms): lockstep takes "
              f"{bare / via:.2f}x its time per step")
        # Real time: scans published faster than 10 Hz; an echo process answers each with a cmd_vel, rlnav's
        # (decode, then put from the service's thread) and the bare one (put from the callback).
        lat = {}
        for name, argv in (("via router", ("echo", rep)), ("bare via router", ("pong", rep, RobotKeys("bench").scan,
                                                                               RobotKeys("bench").cmd_vel))):
            echo = _spawn("services.sim.bench", *argv)
            try:
                lat[name] = _latency(rep, args.scans, args.rate)
                bar.update()
            finally:
                _kill(echo)
    finally:
        _kill(router)
    # The same peer to peer: the echo listens, this process connects to it.
    port = free_port()
    pep = f"tcp/127.0.0.1:{port}"
    echo = _spawn("services.sim.bench", "echo", pep, "peer")
    try:
        wait_port(port)
        p2p_lat = _latency(pep, args.scans, args.rate, mode="peer")
        bar.update()
    finally:
        _kill(echo)
    bar.close()
    lat["peer to peer"] = p2p_lat
    for name in ("via router", "peer to peer"):
        p50, p99 = np.percentile(lat[name], [50, 99]) * 1e3
        print(f"bench loop: real-time scan -> cmd_vel latency over {len(lat[name])} scans at {args.rate:.0f} Hz, "
              f"{name}: p50 {p50:.3f} ms, p99 {p99:.3f} ms (target p99 < 2 ms)")
    b50, b99 = np.percentile(lat["bare via router"], [50, 99]) * 1e3
    print(f"bench loop: the bare ping-pong via router at {args.rate:.0f} Hz (reply from the callback): p50 {b50:.3f} ms, "
          f"p99 {b99:.3f} ms; rlnav's p99 is {np.percentile(lat['via router'], 99) * 1e3 / b99:.2f}x it (target <= 1.15)")
    return 0


def _latency(ep: str, scans: int, rate: float, mode: str = "client") -> np.ndarray:
    """Publish scans (real 360-beam payloads) at ``rate`` and time each echoed cmd_vel's arrival."""
    keys = RobotKeys("bench")
    with Bus(connect=[ep], mode=mode) as bus:
        box = bus.inbox(keys.cmd_vel, maxsize=4096, keep_latest=False)
        ranges = np.full(360, 2.0, dtype=np.float32)
        out = []
        # wait until the echo answers
        end = time.time() + 20
        while time.time() < end:
            bus.put(keys.scan, msg.encode_scan(msg.Scan(-1.0, -np.pi, np.pi / 180, 0.12, 3.5, ranges)))
            if box.get(timeout=0.2):
                break
        box.drain()
        period = 1.0 / rate
        for i in range(scans):
            payload = msg.encode_scan(msg.Scan(float(i), -np.pi, np.pi / 180, 0.12, 3.5, ranges))
            t0 = time.perf_counter()
            bus.put(keys.scan, payload)
            item = box.get(timeout=1.0)
            if item is not None:
                out.append(time.perf_counter() - t0)
            time.sleep(max(0.0, period - (time.perf_counter() - t0)))
        return np.array(out)


def _echo(ep: str, mode: str = "client") -> None:
    """The client side of the latency benchmark: decode each scan, answer with a cmd_vel."""
    keys = RobotKeys("bench")
    bus = Bus(listen=[ep], connect=[ep], mode="peer") if mode == "peer" else Bus(connect=[ep])
    with bus:
        scans = bus.inbox(keys.scan, maxsize=64, keep_latest=False)
        cmd = msg.encode_twist(msg.Twist(0.2, 0.0))
        while True:
            item = scans.get(timeout=1.0)
            if item is not None:
                msg.decode_scan(item[1])
                bus.put(keys.cmd_vel, cmd)


add_arguments, run = add_sim_arguments, run_sim

if __name__ == "__main__" and sys.argv[1:2] in (["echo"], ["pong"], ["stepping-pong"]):
    signal.signal(signal.SIGTERM, lambda *a: sys.exit(0))
    {"echo": _echo, "pong": _pong, "stepping-pong": _stepping_pong}[sys.argv[1]](*sys.argv[2:])
