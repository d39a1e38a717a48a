"""``rlnav bench dashboard``: how fast the dashboard stores episode records and answers the page's reads.

A private router (in this process) and a real ``rlnav dashboard`` process on a temporary database;
N training episode records (each with a trajectory of S samples) published over Zenoh at a fixed rate;
then the time until all are stored, the database bytes per episode, and the latency of the reads the
page makes (median and 95th percentile over repeated requests), and the live stream's frame rate.
"""

from __future__ import annotations

import json
import statistics
import sys
import tempfile
import threading
import time
import urllib.request
from pathlib import Path

from rlnav import messages as msg
from rlnav.bus import Bus, run_router
from rlnav.log import progress
from rlnav.procs import Supervisor, free_port, rlnav_argv, wait_port
from rlnav.protocol import EpisodeRecord, Outcome, TrainerKeys


def add_arguments(p) -> None:
    p.add_argument("--episodes", type=int, default=2000, help="episode records to publish")
    p.add_argument("--steps", type=int, default=300, help="trajectory samples per episode")
    p.add_argument("--rate", type=float, default=200.0, help="records published per second")
    p.add_argument("--repeat", type=int, default=30, help="requests per read measured")
    p.add_argument("--block", action="store_true",
                   help="publish with congestion control BLOCK (records must not be dropped) instead of the bus's DROP")


def _get(url: str) -> bytes:
    with urllib.request.urlopen(url, timeout=30) as r:
        return r.read()


def _latency(url: str, n: int) -> tuple[float, float]:
    ts = []
    for _ in range(n):
        t0 = time.perf_counter()
        _get(url)
        ts.append((time.perf_counter() - t0) * 1000.0)
    ts.sort()
    return statistics.median(ts), ts[min(len(ts) - 1, int(0.95 * len(ts)))]


def _record(i: int, steps: int) -> bytes:
    traj = [[round(0.1 * k, 2), -3.9 + 0.03 * k, 0.001 * k, 0.01 * k] for k in range(steps)]
    return msg.pack(EpisodeRecord(
        run_id="bench", episode=i, robot="worker0", scenario="scn1b", seed=i, reward=float(i % 50), length=steps,
        outcome=Outcome.REACHED if i % 3 else Outcome.COLLISION, epsilon=0.1, loss=0.01, time_s=0.1 * steps,
        stamp=time.time(), greedy=False, trajectory=traj, rewards=[0.1] * steps).model_dump())


def run(args) -> int:
    stop = threading.Event()
    rport, hport = free_port(), free_port()
    ep = f"tcp/127.0.0.1:{rport}"
    threading.Thread(target=run_router, args=([ep], stop), daemon=True).start()
    wait_port(rport)
    with tempfile.TemporaryDirectory() as tmp:
        kids = Supervisor(quiet=True)
        dash = kids.start("dashboard", rlnav_argv("dashboard", "--port", str(hport), "--data-dir", tmp, "--connect", ep),
                          restart=False)
        base = f"http://127.0.0.1:{hport}"
        bar = progress(7, "bench dashboard", unit="measurement")      # the ingest, then the six reads
        try:
            wait_port(hport, timeout=30, alive=lambda: dash.proc.poll() is None)
            payloads = [_record(i, args.steps) for i in range(args.episodes)]
            with Bus(connect=[ep]) as bus:
                time.sleep(0.5)
                put = lambda key, payload: bus.put(key, payload, reliable=args.block)  # noqa: E731
                t0 = time.perf_counter()
                for i, p in enumerate(payloads):
                    put(TrainerKeys.episodes, p)
                    delay = t0 + (i + 1) / args.rate - time.perf_counter()
                    if delay > 0:
                        time.sleep(delay)
                t_pub = time.perf_counter() - t0
                stored, end = 0, time.time() + 20
                while time.time() < end:
                    stored = json.loads(_get(f"{base}/api/runs/bench/episodes?limit=1"))["total"] \
                        if json.loads(_get(f"{base}/api/runs")) else 0
                    if stored >= args.episodes:
                        break
                    time.sleep(0.05)
                t_store = time.perf_counter() - t0
            db = Path(tmp) / "dashboard.sqlite"
            size = sum(f.stat().st_size for f in Path(tmp).glob("dashboard.sqlite*"))
            print(f"ingest: {stored}/{args.episodes} episode records of {args.steps} samples "
                  f"({len(payloads[0]) / 1024:.1f} KiB each) published in {t_pub:.2f} s, all stored after "
                  f"{t_store:.2f} s: {stored / t_store:.0f} records/s; database {size / 1e6:.1f} MB, "
                  f"{size / max(stored, 1) / 1024:.1f} KiB per episode ({db.name} + WAL)")
            bar.update()
            got = {e["episode"] for e in json.loads(_get(f"{base}/api/runs/bench/export.json"))} if stored else set()
            missing = sorted(set(range(args.episodes)) - got)
            if missing:
                print(f"missing episodes: {missing[:20]}{' ...' if len(missing) > 20 else ''}")
            health = json.loads(_get(f"{base}/api/health"))
            print(f"dashboard health: written {health['written']}, write failures {health['write_failures']}, "
                  f"writer overflow {health['writer_overflow']}, dropped {health['dropped']}")
            first = json.loads(_get(f"{base}/api/runs/bench/episodes?limit=1"))["items"][0]["id"]
            for name, path in (("runs", "/api/runs"), ("episodes page (50)", "/api/runs/bench/episodes?limit=50"),
                               ("episodes filtered", "/api/runs/bench/episodes?outcome=collision&episode_min=100&limit=50"),
                               (f"curve ({stored} episodes)", "/api/runs/bench/curve"),
                               ("one episode + world", f"/api/episodes/{first}"), ("robots", "/api/robots")):
                med, p95 = _latency(base + path, args.repeat)
                print(f"GET {name:<28} median {med:7.2f} ms   p95 {p95:7.2f} ms")
                bar.update()
        finally:
            bar.close()
            kids.stop_all(timeout=30)
            stop.set()
    return 0


if __name__ == "__main__":
    import argparse
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_arguments(parser)
    sys.exit(run(parser.parse_args()))
