"""Scale-out over network namespaces made by the test, marker ``slow``; needs root (ip netns).

Three "hosts", each a network namespace with its own loopback: host A runs a router and the trainer;
hosts B and C each run a router of their own, linked to A's over a veth pair (10.77.1.0/24 and
10.77.2.0/24, addresses of this test only), and sim workers that connect to their local router only.
The trainer's episode rate (from its RUN_DIR/episodes.jsonl) is measured with B's workers alone, then
with C's as well, in the same run. Learning and evaluation are held off (``learning_starts``,
``eval_every``) so the figure is the collection path's (workers -> two routers -> the trainer's
ingest), not the share of a shared CPU that gradient steps take. Everything is removed in a finally.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from conftest import REPO

pytestmark = [pytest.mark.slow,
              pytest.mark.skipif(os.geteuid() != 0 or shutil.which("ip") is None, reason="needs root and iproute2")]

PORT = 7447
HOSTS = {"B": ("10.77.1.1", "10.77.1.2"), "C": ("10.77.2.1", "10.77.2.2")}   # (A's side, the host's side)


def sh(*argv, check=True):
    return subprocess.run(argv, check=check, capture_output=True, text=True)


class Net:
    """Namespaces A, B, C and veth links A-B, A-C; names carry our pid so parallel runs do not collide."""

    def __init__(self):
        tag = str(os.getpid() % 100000)
        self.ns = {h: f"rlnav-{h}-{tag}" for h in "ABC"}
        self.links = []
        self.procs: list[subprocess.Popen] = []

    def up(self):
        for ns in self.ns.values():
            sh("ip", "netns", "add", ns)
            sh("ip", "-n", ns, "link", "set", "lo", "up")
        for h, (a_ip, h_ip) in HOSTS.items():
            va, vh = f"rla{h}{os.getpid() % 10000}", f"rlh{h}{os.getpid() % 10000}"
            sh("ip", "link", "add", va, "type", "veth", "peer", "name", vh)
            self.links.append(va)
            sh("ip", "link", "set", va, "netns", self.ns["A"])
            sh("ip", "link", "set", vh, "netns", self.ns[h])
            sh("ip", "-n", self.ns["A"], "addr", "add", f"{a_ip}/24", "dev", va)
            sh("ip", "-n", self.ns[h], "addr", "add", f"{h_ip}/24", "dev", vh)
            sh("ip", "-n", self.ns["A"], "link", "set", va, "up")
            sh("ip", "-n", self.ns[h], "link", "set", vh, "up")

    def start(self, host: str, log: Path, *args: str, env=None) -> subprocess.Popen:
        argv = ["ip", "netns", "exec", self.ns[host], sys.executable, "-m", "rlnav.cli", *args]
        p = subprocess.Popen(argv, cwd=REPO, start_new_session=True, stdout=open(log, "w"), stderr=subprocess.STDOUT,
                             env={**os.environ, "PYTHONUNBUFFERED": "1", **(env or {})})
        self.procs.append(p)
        return p

    def wait_port(self, host: str, ip: str, port: int, timeout=20.0):
        end = time.monotonic() + timeout
        code = f"import socket,sys; s=socket.socket(); s.settimeout(0.5); sys.exit(s.connect_ex(({ip!r},{port})))"
        while time.monotonic() < end:
            if sh("ip", "netns", "exec", self.ns[host], sys.executable, "-c", code, check=False).returncode == 0:
                return
            time.sleep(0.2)
        raise TimeoutError(f"nothing listens on {ip}:{port} in host {host}")

    def down(self):
        for p in reversed(self.procs):
            with contextlib.suppress(ProcessLookupError):
                os.killpg(p.pid, signal.SIGTERM)
        for p in reversed(self.procs):
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(p.pid, signal.SIGKILL)
                p.wait()
        for ns in self.ns.values():   # deleting a namespace deletes the veth ends in it
            sh("ip", "netns", "del", ns, check=False)


@pytest.fixture
def net():
    n = Net()
    try:
        n.up()
        yield n
    finally:
        n.down()


def episodes(run_dir: Path) -> list[dict]:
    try:
        lines = (run_dir / "episodes.jsonl").read_text().splitlines()
    except FileNotFoundError:
        return []
    out = []
    for ln in lines:
        with contextlib.suppress(ValueError):
            out.append(json.loads(ln))
    return out


def rate(run_dir: Path, seconds: float) -> tuple[float, float, dict]:
    """Episodes/s and transitions/s over ``seconds``, and episodes by robot."""
    e0 = len(episodes(run_dir))
    time.sleep(seconds)
    eps = episodes(run_dir)[e0:]
    by_robot: dict[str, int] = {}
    for e in eps:
        by_robot[e.get("robot", "?")] = by_robot.get(e.get("robot", "?"), 0) + 1
    return len(eps) / seconds, sum(int(e.get("length", 0)) for e in eps) / seconds, by_robot


def router_config(path: Path, upstream: str) -> str:
    path.write_text(json.dumps({"connect": {"endpoints": [upstream]}}))
    return str(path)


def test_workers_on_two_hosts_reach_the_trainer_through_their_routers(net, tmp_path):
    run_dir = tmp_path / "trainer"
    workers = int(os.environ.get("RLNAV_SCALEOUT_WORKERS", "1"))   # per host
    window = float(os.environ.get("RLNAV_SCALEOUT_SECONDS", "40"))
    # host A: router on both of its veth addresses, the trainer on its loopback
    net.start("A", tmp_path / "routerA.log", "router", "--listen", f"tcp/0.0.0.0:{PORT}")
    net.wait_port("A", "127.0.0.1", PORT)
    net.start("A", tmp_path / "trainer.log", "trainer", "--agent", "dqn", "--run-dir", str(run_dir),
              "--connect", f"tcp/127.0.0.1:{PORT}", "--threads", "1",
              "--episodes", "1000000", "--set", "learning_starts=100000000", "--set", "eval_every=100000")
    # hosts B and C: a router linked to A's, workers on the local router only
    for h, (a_ip, _) in HOSTS.items():
        cfg = router_config(tmp_path / f"router{h}.json", f"tcp/{a_ip}:{PORT}")
        net.start(h, tmp_path / f"router{h}.log", "router", "--listen", f"tcp/127.0.0.1:{PORT}",
                  env={"RLNAV_ZENOH_CONFIG": cfg})
        net.wait_port(h, "127.0.0.1", PORT)

    def start_workers(h):
        for i in range(workers):
            net.start(h, tmp_path / f"worker{h}{i}.log", "worker", "--robot", f"w{h.lower()}{i}",
                      "--connect", f"tcp/127.0.0.1:{PORT}")

    start_workers("B")
    end = time.monotonic() + 90
    while len(episodes(run_dir)) < 5 and time.monotonic() < end:
        time.sleep(0.5)
    assert episodes(run_dir), "no episode reached the trainer from host B: " + \
        (tmp_path / "trainer.log").read_text()[-2000:]
    one_eps, one_steps, one_by = rate(run_dir, window)
    start_workers("C")
    time.sleep(10.0)  # C's workers join the run (status, weights) before we count
    two_eps, two_steps, two_by = rate(run_dir, window)
    print(f"\nSCALE-OUT ({workers} worker(s) per host, {window:.0f} s windows): host B alone {one_eps:.2f} episodes/s, "
          f"{one_steps:.0f} transitions/s {one_by}; hosts B+C {two_eps:.2f} episodes/s, {two_steps:.0f} "
          f"transitions/s {two_by}; ratio {two_steps / max(one_steps, 1e-9):.2f} (transitions)")
    assert any(r.startswith("wc") for r in two_by), "host C's workers never reached the trainer"
    assert any(r.startswith("wb") for r in two_by)
    assert two_steps > 1.2 * one_steps


def test_a_worker_host_reaches_the_trainer_over_mutual_tls_between_routers(net, tmp_path):
    """The shipped deploy/zenoh configs between hosts: A's router listens on TLS (mTLS, access control)
    on its veth address; B's router dials it with a certificate of its own; B's worker stays on B's
    loopback and its episodes reach the trainer on A."""
    from test_reliability_security import DEPLOY, with_cert_dir
    if shutil.which("openssl") is None:
        pytest.skip("needs openssl")
    a_ip = HOSTS["B"][0]
    certs = tmp_path / "tls"
    sh("sh", str(DEPLOY / "make-certs.sh"), str(certs), a_ip, "router", "routerb")
    ra = tmp_path / "routerA.json5"
    ra.write_text(with_cert_dir((DEPLOY / "router.json5").read_text(), certs))
    rb = tmp_path / "routerB.json5"
    rb.write_text(with_cert_dir((DEPLOY / "client.json5").read_text(), certs)
                  .replace("/planner", "/routerb").replace("tls/localhost:7447", f"tls/{a_ip}:{PORT}"))
    run_dir = tmp_path / "trainer"
    net.start("A", tmp_path / "routerA.log", "router", "--listen", f"tls/{a_ip}:{PORT}",
              "--listen", f"tcp/127.0.0.1:{PORT}", env={"RLNAV_ZENOH_CONFIG": str(ra)})
    net.wait_port("A", "127.0.0.1", PORT)
    net.start("A", tmp_path / "trainer.log", "trainer", "--agent", "dqn", "--run-dir", str(run_dir),
              "--connect", f"tcp/127.0.0.1:{PORT}", "--threads", "1", "--episodes", "1000000",
              "--set", "learning_starts=100000000", "--set", "eval_every=100000")
    net.start("B", tmp_path / "routerB.log", "router", "--listen", f"tcp/127.0.0.1:{PORT}",
              env={"RLNAV_ZENOH_CONFIG": str(rb)})
    net.wait_port("B", "127.0.0.1", PORT)
    net.start("B", tmp_path / "workerB.log", "worker", "--robot", "wb0", "--connect", f"tcp/127.0.0.1:{PORT}")
    end = time.monotonic() + 90
    while len(episodes(run_dir)) < 5 and time.monotonic() < end:
        time.sleep(0.5)
    eps, steps, by = rate(run_dir, 10.0)
    print(f"\nSCALE-OUT over mTLS between routers: host B's worker -> trainer {eps:.1f} episodes/s, "
          f"{steps:.0f} transitions/s {by}")
    assert by.get("wb0", 0) > 0, (tmp_path / "routerB.log").read_text()[-2000:]
