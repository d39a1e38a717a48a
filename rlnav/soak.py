"""``rlnav bench soak --minutes M``: ``rlnav up`` with sim workers for M minutes, watched from outside.

Starts ``rlnav up`` (router, dashboard, trainer, ``--workers`` sim workers, robot0's sim and planner) on
free loopback ports with its data in a fresh folder, and reports, from the processes and the bus only:
the resident memory (RSS) of every process at the start (after a warm-up) and at the end, the episode
rate (the trainer's episode records, robot0's outcomes), the dropped (malformed) messages each service
counts, and the restarts the supervisor had to make. Memory must not grow beyond the replay buffer's
bound.
"""

from __future__ import annotations

import collections
import json
import os
import signal
import tempfile
import time
import urllib.request
from pathlib import Path

from rlnav import messages as msg
from rlnav.bus import Bus
from rlnav.log import progress
from rlnav.procs import Supervisor, free_port, rlnav_argv, wait_port
from rlnav.protocol import ANY_ROBOT, TrainerKeys, robot_of
from rlnav.runtime import atomic_write
from rlnav.up import child_name


def children_of(pid: int) -> dict[str, int]:
    """The rlnav processes a supervisor started, by name: router, sim, planner, trainer, worker0, ...,
    sim-robot1, planner-robot1 ... (``rlnav up --robots N``)."""
    out = {}
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            ppid = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
            if ppid != pid:
                continue
            argv = [a.decode() for a in (d / "cmdline").read_bytes().split(b"\0") if a]
        except (OSError, IndexError, ValueError):
            continue
        if len(argv) > 3 and argv[1:3] == ["-m", "rlnav.cli"]:
            name = argv[3]
            robot = argv[argv.index("--robot") + 1] if "--robot" in argv[:-1] else None
            if name == "worker" and robot:
                name = robot
            elif robot:
                name = child_name(name, robot)     # the supervisor's names: sim, planner, sim-robot1...
            out[name] = int(d.name)
    return out


def rss_mib(pid: int) -> float | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        return None
    return None


def kill_seen(pids) -> None:
    """SIGKILL every process ``rlnav up`` was seen to start: none may outlive the bench."""
    for pid in pids:
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass


class BusWatch:
    """Counts episodes and keeps the latest status of every service, from the bus alone."""

    def __init__(self, bus: Bus):
        self.trainer_episodes = 0          # training episodes (the workers')
        self.eval_episodes = 0             # the trainer's own greedy evaluation runs
        self.outcomes: collections.Counter = collections.Counter()   # robot -> outcome events
        self.status: dict[str, dict] = {}                              # key -> latest status map
        bus.on(TrainerKeys.episodes, msg.unpack, self._episode, maxsize=4096, keep_latest=False)
        bus.on(ANY_ROBOT.episode, msg.decode_episode, self._outcome, maxsize=1024, keep_latest=False)
        for key in (TrainerKeys.status, ANY_ROBOT.sim_status, ANY_ROBOT.planner_state):
            bus.on(key, msg.unpack, self._status, maxsize=256)

    def _episode(self, key, rec) -> None:
        if rec.get("greedy") or rec.get("robot") == "eval":
            self.eval_episodes += 1
        else:
            self.trainer_episodes += 1

    def _outcome(self, key, e: msg.Episode) -> None:
        if e.event == "outcome":
            self.outcomes[robot_of(key)] += 1

    def _status(self, key, st) -> None:
        self.status[key] = st

    def dropped(self) -> dict[str, int]:
        """Malformed messages each service says it dropped (sum over its keys)."""
        out = {}
        for key, st in self.status.items():
            d = st.get("dropped")
            if isinstance(d, dict):
                out[key] = sum(v for v in d.values() if isinstance(v, int))
            elif isinstance(d, int):
                out[key] = d
        return out


def supervisor_restarts(up_log: str) -> collections.Counter:
    """Children that died, by name, from the supervisor's own lines ("<name> exited with ...")."""
    c: collections.Counter = collections.Counter()
    try:
        for line in Path(up_log).read_text(errors="replace").splitlines():
            if line.startswith("[rlnav up] ") and " exited with " in line:
                c[line.split()[2]] += 1
    except OSError:
        pass
    return c


def dashboard_health(port: int) -> dict | None:
    try:
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/api/health", timeout=3) as r:
            return json.loads(r.read())
    except (OSError, ValueError):
        return None


def snapshot(up_pid: int) -> dict[str, dict]:
    procs = {"up": up_pid, **children_of(up_pid)}
    return {name: {"pid": pid, "rss_mib": rss_mib(pid)} for name, pid in procs.items()}


def _growth_after(series: list, t: float) -> float | None:
    """RSS growth from the first sample at or after ``t`` seconds to the last: what a leak shows once
    the imports, the pools and the replay buffer's first pages are in."""
    pts = [(s, v) for s, v in series if v is not None]
    later = [v for s, v in pts if s >= t]
    return round(pts[-1][1] - later[0], 1) if later and pts[-1][0] > t else None


def add_soak_arguments(p) -> None:
    p.add_argument("--minutes", type=float, default=10.0, help="how long to run")
    p.add_argument("--workers", type=int, default=4, help="lockstep sim workers feeding the trainer")
    p.add_argument("--warmup", type=float, default=30.0, help="seconds before the start figures are taken")
    p.add_argument("--sample", type=float, default=30.0, help="seconds between two RSS samples of every process")
    p.add_argument("--data", default=None, help="folder for rlnav up's data (default: a new temporary one)")
    p.add_argument("--json", default=None, help="write the figures here as JSON")
    p.add_argument("--up-arg", action="append", default=[], help="one more option for rlnav up (repeatable)")


def run_soak(args) -> int:
    data = args.data or tempfile.mkdtemp(prefix="rlnav-soak-")
    port, http = free_port(), free_port()
    ep = f"tcp/127.0.0.1:{port}"
    # training runs on for the whole soak (the default run ends after the config's 1,200 episodes)
    argv = rlnav_argv("up", "--listen", ep, "--port", str(http), "--workers", str(args.workers), "--data", data,
                      "--episodes", "1000000", *args.up_arg)
    kids = Supervisor(log_dir=data)
    up = kids.start("up", argv, restart=False).proc
    up_log = kids.log_path("up")
    seen: set[int] = set()
    report: dict = {"minutes": args.minutes, "workers": args.workers, "data": data}
    try:
        wait_port(port, timeout=60)
        with Bus(connect=[ep]) as bus:
            watch = BusWatch(bus)
            time.sleep(args.warmup)
            start = snapshot(up.pid)
            seen.update(v["pid"] for v in start.values())
            t0, ep0, out0 = time.monotonic(), watch.trainer_episodes, sum(watch.outcomes.values())
            ev0 = watch.eval_episodes
            end = t0 + 60.0 * args.minutes
            dead0 = supervisor_restarts(up_log)
            series = {n: [(0.0, v["rss_mib"])] for n, v in start.items()}
            next_sample = t0 + args.sample
            bar = progress(round(60.0 * args.minutes), "bench soak", unit="s")
            while time.monotonic() < end and up.poll() is None:
                time.sleep(min(2.0, max(0.0, end - time.monotonic())))
                bar.update(min(round(time.monotonic() - t0), bar.total) - bar.n)
                seen.update(children_of(up.pid).values())
                if time.monotonic() >= next_sample:
                    next_sample += args.sample
                    for n, v in snapshot(up.pid).items():
                        series.setdefault(n, []).append((round(time.monotonic() - t0), v["rss_mib"]))
            bar.close()
            restarts = supervisor_restarts(up_log) - dead0
            elapsed = time.monotonic() - t0
            final = snapshot(up.pid)
            seen.update(v["pid"] for v in final.values())
            eps = watch.trainer_episodes - ep0
            outs = sum(watch.outcomes.values()) - out0
            health = dashboard_health(http) or {}
            report.update({
                "seconds": round(elapsed, 1),
                "rss_mib": {n: {"start": start.get(n, {}).get("rss_mib"), "end": final.get(n, {}).get("rss_mib")}
                            for n in sorted(set(start) | set(final))},
                "rss_series_mib": series,
                "growth_after_2min_mib": {n: _growth_after(pts, 120.0) for n, pts in series.items()},
                "trainer_episodes": eps, "trainer_episodes_per_min": round(60.0 * eps / elapsed, 2),
                "eval_episodes": watch.eval_episodes - ev0,
                "robot_outcomes": outs, "robot_outcomes_per_min": round(60.0 * outs / elapsed, 2),
                "dropped": {**watch.dropped(), "dashboard": sum((health.get("dropped") or {}).values())},
                "dashboard_write_failures": health.get("write_failures"),
                "trainer_status": {k: v for k, v in watch.status.get(TrainerKeys.status, {}).items()
                                   if isinstance(v, (int, float, str))},
                "restarts": dict(restarts), "up_alive": up.poll() is None,
            })
    finally:
        kids.stop_all(timeout=30)
        kill_seen(seen)
    print_report(report)
    if args.json:
        atomic_write(args.json, json.dumps(report, indent=1))
    return 0 if report.get("up_alive") and not report.get("restarts") else 1


def print_report(r: dict) -> None:
    print(f"rlnav bench soak: {r['minutes']} min, {r['workers']} workers, data in {r['data']}")
    if "seconds" not in r:
        print("  (no figures: rlnav up did not come up)")
        return
    print(f"  {'process':<12} {'RSS start MiB':>14} {'RSS end MiB':>12} {'growth':>8} {'after 2 min':>12}")
    late = r.get("growth_after_2min_mib", {})
    for name, v in r["rss_mib"].items():
        s, e = v["start"], v["end"]
        g = f"{e - s:+.1f}" if s is not None and e is not None else "-"
        a = f"{late[name]:+.1f}" if late.get(name) is not None else "-"
        print(f"  {name:<12} {s if s is None else round(s, 1)!s:>14} {e if e is None else round(e, 1)!s:>12} {g:>8} {a:>12}")
    for name, pts in r.get("rss_series_mib", {}).items():
        vals = [v for _, v in pts if v is not None]
        if vals and max(vals) - min(vals) > 5.0:   # the curve of whatever grew: a plateau or a leak
            print(f"  {name} RSS every {pts[1][0] if len(pts) > 1 else 0} s: "
                  + " ".join(f"{v:.0f}" for v in vals))
    print(f"  training episodes: {r['trainer_episodes']} in {r['seconds']} s ({r['trainer_episodes_per_min']}/min), "
          f"plus {r['eval_episodes']} greedy evaluation runs; "
          f"robot0 outcomes: {r['robot_outcomes']} ({r['robot_outcomes_per_min']}/min)")
    print(f"  dropped messages: {r['dropped']}; dashboard write failures: {r['dashboard_write_failures']}")
    print(f"  restarts: {r['restarts'] or 'none'}; trainer status: {r['trainer_status']}")


add_arguments, run = add_soak_arguments, run_soak
