"""``rlnav bench fleet``: many robots on one bus, as ``rlnav up --robots N`` runs them, watched from the bus.

For each N (``--robots 1,4,8,16``) it starts ``rlnav up --robots N --no-train`` (router, dashboard, and
per robot a real-time sim and a DQN planner on the shipped model) on free loopback ports, waits until
every robot's planner commands, and then listens for ``--seconds`` from a session of its own. Per robot:

- control rate: cmd_vel per second as they reach the bench (the planner's 10 Hz), and scans per second
  (the sim's 10 Hz);
- scan-to-cmd_vel latency: from a scan's arrival here to the arrival of that robot's next cmd_vel, the
  first command the planner can have computed from it. The sim and the planner tick on clocks of their
  own, so this includes the phase between them (0 to 100 ms, fixed per pair while both keep time): with
  an idle CPU a robot's p50 is its phase plus the decision; load shows as p99 above it;
- drops: cmd_vel the planner sent (its ``commands`` count in planner/state) that did not arrive here,
  scan gaps (a 10 Hz slot with no scan: lost on the way or stepped late), malformed messages the sim
  and planner counted, and the planner's stale stops (its safety layer stopping the robot for data
  older than 0.5 s: ``stale_stops``, or a planner/state whose status is ``stale``);
- progress: how much nearer its goal the robot got (the best over the goals it had), from odom and goal.

``--world FILE`` measures the robots in one shared world instead (``rlnav up --world``: one sim hosts
them all, each an obstacle in the others' lidar), and prints each robot's run outcomes beside.

The floor: a robot keeps real time when it commands at 9.5 Hz or more with no stale stop; the report
says, for each N, the worst robot, and the first N at which some robot does not.
"""

from __future__ import annotations

import collections
import json
import math
import os
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

import numpy as np

from rlnav import messages as msg
from rlnav.bus import Bus
from rlnav.log import progress
from rlnav.procs import Supervisor, free_port, rlnav_argv, wait_port
from rlnav.protocol import ANY_ROBOT, robot_of
from rlnav.runtime import atomic_write
from rlnav.soak import children_of, kill_seen, rss_mib
from rlnav.up import robot_count, robot_names

MIN_RATE_HZ = 9.5        # the floor: a robot below it (or stopped for stale data) does not keep real time
SCAN_PERIOD_S = 0.1
GRACE_S = 0.05          # a planner state may overtake the command sent just before it; the next is 0.1 s later
QUEUE = 1 << 16          # samples the bench may hold between two reads (16 robots x 20/s for 200 s)


class RobotStats:
    def __init__(self):
        self.scan_rx: list[float] = []         # arrival times here (monotonic)
        self.scan_stamps: list[float] = []     # the sim's stamps (its wall clock)
        self.cmd_rx: list[float] = []
        self.states: list[tuple[float, dict]] = []   # (arrival, planner/state map), in order
        self.sim_status: dict = {}
        self.goal: tuple[float, float] | None = None
        self.goal_start: float | None = None   # distance to the goal when it was first seen with an odom
        self.best_progress = 0.0               # m: the most the robot got nearer one of its goals
        self.outcomes: collections.Counter = collections.Counter()


class FleetWatch:
    """Everything the report needs, from the bus only: the samples are stamped in Zenoh's callback and
    read on our thread (``poll``), so a slow read does not delay the arrival times."""

    def __init__(self, bus: Bus):
        self.robots: dict[str, RobotStats] = collections.defaultdict(RobotStats)
        self.boxes = {name: bus.inbox(key, maxsize=QUEUE, keep_latest=False, stamped=True)
                      for name, key in (("scan", ANY_ROBOT.scan), ("cmd", ANY_ROBOT.cmd_vel),
                                        ("odom", ANY_ROBOT.odom), ("goal", ANY_ROBOT.goal),
                                        ("state", ANY_ROBOT.planner_state), ("sim", ANY_ROBOT.sim_status),
                                        ("episode", ANY_ROBOT.episode))}

    def overflow(self) -> int:
        return sum(b.overflow for b in self.boxes.values())

    def poll(self, record: bool = True) -> None:
        """Take in what arrived; with ``record`` false only the latest state and goals are kept (warm-up)."""
        b = self.boxes
        for key, payload, rx in b["scan"].drain():
            if record:
                r = self.robots[robot_of(key)]
                r.scan_rx.append(rx)
                r.scan_stamps.append(msg.decode_scan(payload).stamp)
        for key, _, rx in b["cmd"].drain():
            if record:
                self.robots[robot_of(key)].cmd_rx.append(rx)
        for key, payload, _ in b["goal"].drain():
            g = msg.decode_goal(payload)
            r = self.robots[robot_of(key)]
            if r.goal is None or math.dist(r.goal, (g.x, g.y)) > 1e-3:
                r.goal, r.goal_start = (g.x, g.y), None
        for key, payload, _ in b["odom"].drain():
            r = self.robots[robot_of(key)]
            if r.goal is None:
                continue
            o = msg.decode_odom(payload)
            d = math.dist(r.goal, (o.x, o.y))
            if r.goal_start is None:
                r.goal_start = d
            elif record:
                r.best_progress = max(r.best_progress, r.goal_start - d)
        for key, payload, rx in b["state"].drain():
            r = self.robots[robot_of(key)]
            r.states = (r.states if record else [])[-10000:] + [(rx, msg.unpack(payload))]
        for key, payload, _ in b["sim"].drain():
            self.robots[robot_of(key)].sim_status = msg.unpack(payload)
        for key, payload, _ in b["episode"].drain():
            e = msg.decode_episode(payload)
            if record and e.event == "outcome":
                self.robots[robot_of(key)].outcomes[e.outcome] += 1

    def commanding(self) -> set[str]:
        """Robots whose planner has said it drives (a state with a plugin and some commands sent)."""
        return {n for n, r in self.robots.items() if r.states and r.states[-1][1].get("commands", 0) > 0
                and r.states[-1][1].get("status") not in ("idle", "no_data")}

    def start_window(self) -> None:
        """From now on: planner states and progress count afresh (the window's first state is the baseline
        of the counts, so that commands sent before the window are not taken for lost in it)."""
        self.poll(record=False)
        for r in self.robots.values():
            r.states, r.best_progress, r.goal_start = [], 0.0, None


def latencies_ms(r: RobotStats) -> np.ndarray:
    """Each scan's latency: to the first cmd_vel of its robot that arrived after it."""
    scans, cmds = np.asarray(r.scan_rx), np.asarray(r.cmd_rx)
    if not (len(scans) and len(cmds)):
        return np.array([])
    i = np.searchsorted(cmds, scans, side="right")
    ok = i < len(cmds)
    return (cmds[i[ok]] - scans[ok]) * 1e3


def robot_report(r: RobotStats, seconds: float) -> dict:
    scans, cmds = np.asarray(r.scan_rx), np.asarray(r.cmd_rx)
    lat = latencies_ms(r)
    gaps = np.diff(np.asarray(r.scan_stamps))
    missed = int(np.maximum(np.round(gaps[gaps > 1.5 * SCAN_PERIOD_S] / SCAN_PERIOD_S) - 1, 1).sum()) if len(gaps) else 0
    (rx0, first), (rx1, last) = (r.states[0], r.states[-1]) if r.states else ((0.0, {}), (0.0, {}))
    # the cmd_vel the planner says it sent between two of its states, against those that arrived between
    arrived = int(np.searchsorted(cmds, rx1 + GRACE_S) - np.searchsorted(cmds, rx0 + GRACE_S))
    lost_cmds = max(0, last.get("commands", 0) - first.get("commands", 0) - arrived)
    dropped = sum(v for st in (last, r.sim_status) for v in (st.get("dropped") or {}).values() if isinstance(v, int))
    # stale stops between two states: the watchdog's count, or at least one if the state says "stale"; and
    # when (s into the window, by the state that said so): a stall of the whole machine hits every robot at once
    stale, stale_at = 0, []
    for (rx, st), (_, prev) in zip(r.states[1:], r.states):
        k = max(st.get("stale_stops", 0) - prev.get("stale_stops", 0), int(st.get("status") == "stale"))
        if k:
            stale += k
            stale_at.append(round(rx - rx0, 1))
    return {"cmd_hz": round(len(cmds) / seconds, 2), "scan_hz": round(len(scans) / seconds, 2),
            "latency_p50_ms": round(float(np.percentile(lat, 50)), 1) if len(lat) else None,
            "latency_p99_ms": round(float(np.percentile(lat, 99)), 1) if len(lat) else None,
            "latency_max_ms": round(float(lat.max()), 1) if len(lat) else None,
            "lost_cmds": lost_cmds, "scan_gaps": missed, "dropped": dropped, "stale_stops": stale,
            "progress_m": round(r.best_progress, 2), "outcomes": dict(r.outcomes), "stale_at_s": stale_at,
            # what the planner said it was doing, state by state (a robot that did not move says why)
            "statuses": dict(collections.Counter(st.get("status") for _, st in r.states[1:])),
            "recoveries": last.get("recoveries", 0) - first.get("recoveries", 0)}


def dashboard_online(port: int) -> list[str] | None:
    """The robots the dashboard lists as online (``GET /api/robots``)."""
    try:
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/api/robots", timeout=5) as r:
            return sorted(x["name"] for x in json.loads(r.read()) if x.get("online"))
    except (OSError, ValueError, KeyError, TypeError):
        return None


def keeps_real_time(row: dict) -> bool:
    return row["cmd_hz"] >= MIN_RATE_HZ and row["stale_stops"] == 0


def cpu_s(pid: int) -> float | None:
    """User + system CPU seconds of a process (Linux /proc)."""
    try:
        f = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(f[11]) + int(f[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return None


def measure(n: int, seconds: float, warmup: float, start_timeout: float, up_args=(), data: str | None = None,
            world: str | None = None) -> dict:
    """One fleet of ``n`` robots: start ``rlnav up``, wait for every robot, measure, stop. With ``world``
    (a scenario file) the robots share that one world."""
    data = data or tempfile.mkdtemp(prefix=f"rlnav-fleet{n}-")
    if world:
        up_args = [*up_args, "--world", world]
    port, http = free_port(), free_port()
    ep = f"tcp/127.0.0.1:{port}"
    kids = Supervisor(log_dir=data)
    up = kids.start("up", rlnav_argv("up", "--robots", str(n), "--no-train", "--listen", ep, "--port", str(http),
                                     "--data", data, *up_args), restart=False).proc
    names = set(robot_names(n))
    seen: set[int] = set()
    out: dict = {"robots": n, "data": data, "world": world}
    try:
        wait_port(port, timeout=60, alive=lambda: up.poll() is None)
        with Bus(connect=[ep]) as bus:
            watch = FleetWatch(bus)
            t0 = time.monotonic()
            while not names <= watch.commanding():
                if time.monotonic() - t0 > start_timeout or up.poll() is not None:
                    missing = sorted(names - watch.commanding())
                    raise TimeoutError(f"{len(missing)} of {n} robots not commanding after "
                                       f"{time.monotonic() - t0:.0f} s: {', '.join(missing[:8])}")
                time.sleep(0.5)
                watch.poll(record=False)
                seen.update(children_of(up.pid).values())
            out["start_s"] = round(time.monotonic() - t0, 1)
            end = time.monotonic() + warmup
            while time.monotonic() < end:
                time.sleep(0.2)
                watch.poll(record=False)
            procs = children_of(up.pid)
            seen.update(procs.values())
            cpu0 = {k: cpu_s(p) for k, p in procs.items()}
            load0 = os.getloadavg()[0]
            watch.start_window()
            w0 = time.monotonic()
            while time.monotonic() - w0 < seconds:
                time.sleep(0.2)
                watch.poll()
            window = time.monotonic() - w0
            watch.poll()
            out["dashboard_online"] = dashboard_online(http)
            cpu1 = {k: cpu_s(p) for k, p in procs.items()}
            by_kind: collections.Counter = collections.Counter()   # sim, planner, router, dashboard
            for k in procs:
                if cpu0.get(k) is not None and cpu1.get(k) is not None:
                    by_kind[k.split("-")[0]] += cpu1[k] - cpu0[k]
            cpu = sum(by_kind.values())
            out.update({
                "seconds": round(window, 1), "load_avg": [round(load0, 1), round(os.getloadavg()[0], 1)],
                "cpus": os.cpu_count(), "cpu_cores_used": round(cpu / window, 2),
                "cpu_cores_by_kind": {k: round(v / window, 3) for k, v in sorted(by_kind.items())},
                "rss_mib_total": round(sum(rss_mib(p) or 0.0 for p in procs.values()), 1),
                "bench_overflow": watch.overflow(),
                "per_robot": {name: robot_report(watch.robots[name], window)
                              for name in sorted(names, key=lambda s: int(s[5:]))},
            })
            pooled = np.concatenate([latencies_ms(watch.robots[name]) for name in names])
            out["all_latency_ms"] = {q: round(float(np.percentile(pooled, int(q[1:]))), 1) if len(pooled) else None
                                     for q in ("p50", "p99")}
    finally:
        kids.stop_all(timeout=30)
        kill_seen(seen)
    rows = list(out.get("per_robot", {}).values())
    if rows:
        out["worst"] = worst(rows)
        out["keeps_real_time"] = all(keeps_real_time(r) for r in rows)
    return out


def worst(rows: list[dict]) -> dict:
    def most(k):
        vals = [r[k] for r in rows if r[k] is not None]
        return max(vals) if vals else None
    return {"cmd_hz": min(r["cmd_hz"] for r in rows), "scan_hz": min(r["scan_hz"] for r in rows),
            **{k: most(k) for k in ("latency_p50_ms", "latency_p99_ms", "latency_max_ms", "lost_cmds",
                                    "scan_gaps", "dropped", "stale_stops")},
            "progress_m": min(r["progress_m"] for r in rows)}


# ---------------------------------------------------------------- CLI


def add_fleet_arguments(p) -> None:
    p.add_argument("--robots", default="1,4,8,16", help="fleet sizes to run, a comma list (default 1,4,8,16)")
    p.add_argument("--seconds", type=float, default=25.0, help="seconds measured per fleet")
    p.add_argument("--warmup", type=float, default=5.0, help="seconds after every robot commands, before measuring")
    p.add_argument("--start-timeout", type=float, default=240.0, help="seconds for every robot to command")
    p.add_argument("--json", default=None, help="write the figures here as JSON")
    p.add_argument("--up-arg", action="append", default=[], help="one more option for rlnav up (repeatable)")
    p.add_argument("--world", default=None, metavar="SCENARIO",
                   help="the robots in this one shared world (rlnav up --world; scenarios/warehouse.yaml)")


def fleet_sizes(text: str) -> list[int]:
    """``--robots 1,4``: each an integer of 1 or more, else ValueError with the one line to print."""
    return [robot_count(x) for x in str(text).split(",")]


def run_fleet(args) -> int:
    try:
        sizes = fleet_sizes(args.robots)
    except ValueError as e:
        print(f"rlnav bench fleet: {e}", file=sys.stderr)
        return 2
    if not (args.seconds > 0 and args.warmup >= 0):
        print("rlnav bench fleet: --seconds must be positive and --warmup not negative", file=sys.stderr)
        return 2
    report = {"command": "rlnav bench fleet " + " ".join(sys.argv[3:]), "min_rate_hz": MIN_RATE_HZ, "fleets": []}
    bar = progress(len(sizes), "bench fleet", unit="fleet")
    for n in sizes:
        try:
            r = measure(n, args.seconds, args.warmup, args.start_timeout, args.up_arg, world=args.world)
        except (TimeoutError, OSError) as e:
            r = {"robots": n, "error": str(e)}
        report["fleets"].append(r)
        bar.update()
        bar.clear()
        print_fleet(r)
        bar.refresh()
    bar.close()
    ok = [f["robots"] for f in report["fleets"] if f.get("keeps_real_time")]
    failed = [f["robots"] for f in report["fleets"] if not f.get("keeps_real_time")]
    report["floor"] = min(failed) if failed else None
    print(f"floor: {'none up to N=' + str(max(ok)) if not failed else 'N=' + str(min(failed))} "
          f"(every robot at >= {MIN_RATE_HZ} Hz of cmd_vel, no stale stop)")
    if args.json:
        atomic_write(args.json, json.dumps(report, indent=1))
    return 0


def print_fleet(r: dict) -> None:
    if "error" in r:
        print(f"N={r['robots']}: no figures: {r['error']}")
        return
    listed = len(r["dashboard_online"] or [])
    print(f"N={r['robots']}: {r['seconds']} s measured after {r['start_s']} s to start; load average "
          f"{r['load_avg'][0]} -> {r['load_avg'][1]} on {r['cpus']} CPUs; rlnav up used {r['cpu_cores_used']} "
          f"cores ({', '.join(f'{k} {v}' for k, v in r['cpu_cores_by_kind'].items())}), {r['rss_mib_total']:.0f} MiB; bench queue overflow {r['bench_overflow']}; the dashboard lists "
          f"{listed} robot{'' if listed == 1 else 's'} online")
    cols = ("cmd_hz", "scan_hz", "latency_p50_ms", "latency_p99_ms", "latency_max_ms", "lost_cmds", "scan_gaps",
            "dropped", "stale_stops", "progress_m")
    heads = ("cmd Hz", "scan Hz", "p50 ms", "p99 ms", "max ms", "lost cmd", "scan gaps", "dropped", "stale",
             "progress m")
    print("  " + f"{'robot':<9}" + "".join(f"{h:>11}" for h in heads))
    rows = [*r["per_robot"].items(), ("worst", r["worst"])]
    for name, row in rows:
        print("  " + f"{name:<9}" + "".join(f"{'-' if row[c] is None else row[c]!s:>11}" for c in cols))
    if r.get("world"):
        print(f"  in one world ({r['world']}), the runs that ended in the window: " + "; ".join(
            f"{name} {', '.join(f'{k} {v}' for k, v in sorted(row['outcomes'].items())) or 'none'}"
            for name, row in r["per_robot"].items()))
    print(f"  every robot's latencies together: p50 {r['all_latency_ms']['p50']} ms, p99 {r['all_latency_ms']['p99']} ms; "
          f"keeps real time: {'yes' if r['keeps_real_time'] else 'no'}")


add_arguments, run = add_fleet_arguments, run_fleet
