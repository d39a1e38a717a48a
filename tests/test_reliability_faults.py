"""Faults on the real processes of ``rlnav up`` and on the disks they write, marker ``slow``.

``kill -9`` of each service in turn, a router restart, a full and a read-only disk under the database.
The test drives robot0 in lockstep with a scripted client (tests/test_reliability_fuzz.py's driver)
where no planner runs, so it measures the system's recovery and not a policy's.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import sqlite3
import subprocess
import threading
import time
from pathlib import Path

import pytest

from conftest import free_port, wait_port
from rlnav import fuzz
from rlnav import messages as m
from rlnav.bus import Bus
from rlnav.protocol import RobotKeys
from rlnav.soak import children_of
from test_reliability_fuzz import LockstepDriver

httpx = pytest.importorskip("httpx")
pytestmark = pytest.mark.slow


class Up:
    """``rlnav up`` on free ports with its data in a temporary folder."""

    def __init__(self, procs, data: Path, *extra: str):
        self.port, self.http = free_port(), free_port()
        self.ep = f"tcp/127.0.0.1:{self.port}"
        self.data = data
        self.proc = procs.start("up", "--listen", self.ep, "--port", str(self.http), "--data", str(data), *extra,
                                stdout=subprocess.DEVNULL)
        self.seen: set[int] = set()
        wait_port(self.port, timeout=30)

    def children(self) -> dict[str, int]:
        c = children_of(self.proc.pid)
        self.seen.update(c.values())
        return c

    def wait_child(self, name: str, other_than: int | None = None, timeout: float = 40.0) -> int:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            pid = self.children().get(name)
            if pid and pid != other_than:
                return pid
            time.sleep(0.2)
        raise TimeoutError(f"rlnav up has no {name} process after {timeout:.0f} s")

    def kill9(self, name: str) -> int:
        pid = self.wait_child(name)
        os.kill(pid, signal.SIGKILL)
        return pid

    def reap(self) -> None:
        """After up stopped: nothing it started may be left behind."""
        for pid in self.seen:
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)


@pytest.fixture
def up_factory(procs, tmp_path):
    ups = []

    def make(*extra):
        u = Up(procs, tmp_path / f"up{len(ups)}", *extra)
        ups.append(u)
        return u

    try:
        yield make
    finally:
        procs.stop_all()
        for u in ups:
            u.reap()


def robot_api(client, name="robot0"):
    r = client.get(f"/api/robots/{name}")
    return r.json() if r.status_code == 200 else None


def wait_for(pred, timeout: float, step: float = 0.2):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        v = pred()
        if v:
            return v
        time.sleep(step)
    return pred()


def test_router_restart_every_service_reconnects_by_itself(up_factory):
    up = up_factory("--no-train", "--lockstep-robot", "--scenarios", "scn1b")
    up.wait_child("sim")
    dash = up.wait_child("dashboard")
    wait_port(up.http, timeout=30)
    with Bus(connect=[up.ep]) as bus, httpx.Client(base_url=f"http://127.0.0.1:{up.http}", timeout=5) as client:
        drv = LockstepDriver(bus)
        drv.wait_first(60)
        assert drv.drive(2.0) > 20
        assert wait_for(lambda: (robot_api(client) or {}).get("online"), 10)
        before = {k: v for k, v in up.children().items() if k != "router"}
        old = up.kill9("router")
        t0 = time.monotonic()
        up.wait_child("router", other_than=old)
        wait_port(up.port, timeout=30)
        # the lockstep sim repeats its last scan every 0.5 s: the driver gets going again by itself
        drv.wait_first(30)
        resumed = time.monotonic() - t0
        stalls = drv.stalls
        drv.drive(1.0)   # the first commands may meet routes not yet rebuilt: a stall of 1 s each
        settle_stalls = drv.stalls - stalls
        steps = drv.drive(2.0)
        pose0 = (robot_api(client) or {}).get("pose")
        drv.drive(2.0)
        pose1 = wait_for(lambda: (robot_api(client) or {}).get("pose") != pose0 and robot_api(client)["pose"], 10)
        after = {k: v for k, v in up.children().items() if k != "router"}
        print(f"\nFAULT router kill -9: first scan {resumed:.1f} s after the kill, {settle_stalls} lost command(s) "
              f"in the first second, then {steps} steps in 2 s; "
              f"dashboard live pose moved {pose0} -> {pose1}")
        assert steps > 20
        assert pose1, "the dashboard's live view did not follow the robot after the router restart"
        assert after == before, "a service was restarted: it should have reconnected by itself"
        assert up.children()["dashboard"] == dash


def test_sim_killed_comes_back_and_the_robot_drives_again(up_factory):
    up = up_factory("--no-train", "--lockstep-robot", "--scenarios", "scn1b")
    with Bus(connect=[up.ep]) as bus:
        drv = LockstepDriver(bus)
        up.wait_child("sim")
        drv.wait_first(60)
        assert drv.drive(2.0) > 20
        old = up.kill9("sim")
        t0 = time.monotonic()
        new = up.wait_child("sim", other_than=old)
        drv.wait_first(60)
        back = time.monotonic() - t0
        steps = drv.drive(2.0)
        print(f"\nFAULT sim kill -9: restarted as pid {new}, driving again after {back:.1f} s, {steps} steps in 2 s")
        assert steps > 20


def episode_record(run_id: str, i: int) -> bytes:
    rec = m.unpack(fuzz.valid_templates()["episodes"])
    rec.update(run_id=run_id, episode=i, stamp=time.time(), trajectory=[[0.1 * k, k, 0.0, 0.0] for k in range(50)])
    return m.pack(rec)


def stored(client, run_id) -> int:
    try:
        r = client.get(f"/api/runs/{run_id}")
    except httpx.HTTPError:
        return -1
    return r.json()["stored_episodes"] if r.status_code == 200 else 0


def ingesting(bus, client, run: str) -> None:
    """Record 0 until the dashboard has it: its subscription and our publisher are then both in place."""
    assert wait_for(lambda: bus.put("rlnav/trainer/episodes", episode_record(run, 0), reliable=True) or stored(client, run) >= 1,
                    20, step=0.3), "the dashboard ingests nothing"


def integrity(db: Path) -> str:
    with contextlib.closing(sqlite3.connect(f"file:{db}?mode=ro", uri=True)) as c:
        return c.execute("PRAGMA integrity_check").fetchone()[0]


def test_dashboard_killed_restarts_with_every_episode_it_had_recorded(up_factory):
    up = up_factory("--no-train", "--lockstep-robot", "--scenarios", "scn1b")
    up.wait_child("dashboard")
    wait_port(up.http, timeout=30)
    run = "fault-run"
    with Bus(connect=[up.ep]) as bus, httpx.Client(base_url=f"http://127.0.0.1:{up.http}", timeout=5) as client:
        ingesting(bus, client, run)
        i = 1
        while stored(client, run) < 200 and i < 5000:
            for _ in range(20):
                bus.put("rlnav/trainer/episodes", episode_record(run, i), reliable=True)
                i += 1
            time.sleep(0.05)
        # keep records flowing while the dashboard is killed, so it dies mid-write
        had = stored(client, run)
        old = up.kill9("dashboard")
        for _ in range(20):
            bus.put("rlnav/trainer/episodes", episode_record(run, i), reliable=True)
            i += 1
        up.wait_child("dashboard", other_than=old)
        wait_port(up.http, timeout=30)
        after = wait_for(lambda: stored(client, run) >= had and stored(client, run), 20)
        assert integrity(up.data / "dashboard.sqlite") == "ok"
        for _ in range(20):
            bus.put("rlnav/trainer/episodes", episode_record(run, i), reliable=True)
            i += 1
        grew = wait_for(lambda: stored(client, run) > after and stored(client, run), 10)
        print(f"\nFAULT dashboard kill -9: {had} episodes recorded before the kill, {after} after the restart, "
              f"{grew} once new ones came; integrity_check ok")
        assert after >= had
        assert grew > after


# ---------------------------------------------------------------- disks


@contextlib.contextmanager
def tmpfs(path: Path, size: str):
    path.mkdir(parents=True, exist_ok=True)
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)], capture_output=True)
    if r.returncode:
        pytest.skip(f"cannot mount a tmpfs: {r.stderr.decode().strip()}")
    try:
        yield path
    finally:
        subprocess.run(["umount", "-l", str(path)], check=False)


def start_dashboard(procs, router, data: Path, port: int, log: Path):
    return procs.start("dashboard", "--port", str(port), "--data-dir", str(data), "--connect", router,
                       stdout=open(log, "w"))


def health(client):
    return client.get("/api/health").json()


def test_dashboard_on_a_full_disk_keeps_serving_and_keeps_what_it_wrote(router, procs, tmp_path):
    port = free_port()
    log = tmp_path / "dashboard.log"
    with tmpfs(tmp_path / "small", "512k") as data:
        dash = start_dashboard(procs, router, data, port, log)
        wait_port(port, timeout=30)
        run = "disk-full"
        with Bus(connect=[router]) as bus, httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=5) as client:
            ingesting(bus, client, run)
            i = 1
            while health(client)["write_failures"] == 0 and i < 20000:
                for _ in range(50):
                    bus.put("rlnav/trainer/episodes", episode_record(run, i), reliable=True)
                    i += 1
                time.sleep(0.1)
            h = health(client)
            kept = stored(client, run)
            assert dash.poll() is None, "the dashboard died on a full disk"
            dash.send_signal(signal.SIGTERM)
            dash.wait(20)
            text = log.read_text()
            print(f"\nFAULT disk full (tmpfs 512k): {i} records sent, {kept} stored, "
                  f"{h['write_failures']} write failures; log says: "
                  f"{[ln for ln in text.splitlines() if 'write failed' in ln][:1]}")
            assert h["write_failures"] > 0 and kept > 0
            assert "database or disk is full" in text or "No space left" in text
            assert integrity(data / "dashboard.sqlite") == "ok"
            with contextlib.closing(sqlite3.connect(data / "dashboard.sqlite")) as c:
                assert c.execute("SELECT COUNT(*) FROM episodes WHERE run_id=?", (run,)).fetchone()[0] >= kept


def test_dashboard_read_only_disk_clear_error_and_last_good_file_kept(router, procs, tmp_path):
    port = free_port()
    with tmpfs(tmp_path / "ro", "32m") as data:
        dash = start_dashboard(procs, router, data, port, tmp_path / "d1.log")
        wait_port(port, timeout=30)
        run = "read-only"
        with Bus(connect=[router]) as bus, httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=5) as client:
            ingesting(bus, client, run)
            for i in range(1, 50):
                bus.put("rlnav/trainer/episodes", episode_record(run, i), reliable=True)
            assert wait_for(lambda: stored(client, run) == 50, 10), stored(client, run)
        dash.send_signal(signal.SIGTERM)
        dash.wait(20)
        # the kernel refuses to make a folder read-only under a file open for writing, so the disk turns
        # read-only between two runs: the new start must say so clearly and leave the file as it was
        subprocess.run(["mount", "-o", "remount,ro", str(data)], check=True)
        p = procs.start("dashboard", "--port", str(free_port()), "--data-dir", str(data), "--connect", router)
        out = p.communicate(timeout=30)[0]
        print(f"\nFAULT read-only disk: 50 stored before; a new start exits {p.returncode}: "
              f"{out.strip().splitlines()[-1] if out.strip() else ''!r}")
        assert p.returncode != 0
        subprocess.run(["mount", "-o", "remount,rw", str(data)], check=True)
        assert integrity(data / "dashboard.sqlite") == "ok"
        with contextlib.closing(sqlite3.connect(data / "dashboard.sqlite")) as c:
            assert c.execute("SELECT COUNT(*) FROM episodes WHERE run_id=?", (run,)).fetchone()[0] == 50


def test_dashboard_start_on_a_read_only_database_says_so_without_a_traceback(router, procs, tmp_path):
    with tmpfs(tmp_path / "ro", "4m") as data:
        with contextlib.closing(sqlite3.connect(data / "dashboard.sqlite")) as c:
            c.execute("PRAGMA journal_mode=WAL")
            c.execute("CREATE TABLE keep (a)")
        (data / "dashboard.token").write_text("x" * 43)
        (data / "dashboard.token").chmod(0o600)
        subprocess.run(["mount", "-o", "remount,ro", str(data)], check=True)
        p = procs.start("dashboard", "--port", str(free_port()), "--data-dir", str(data), "--connect", router)
        out = p.communicate(timeout=30)[0]
        assert p.returncode == 2 and "Traceback" not in out, out
        assert "read-only" in out.lower() or "readonly" in out.lower() or "unable to open" in out.lower(), out


class Arrivals:
    """Every sample of some keys with the moment it reached this process (Zenoh's callback thread, no queue)."""

    def __init__(self, bus: Bus, *keys: str):
        self.got: list[tuple[float, str, bytes]] = []
        self.lock = threading.Lock()
        for k in keys:
            bus.session.declare_subscriber(k, self._on)

    def _on(self, sample) -> None:
        t = time.monotonic()
        with self.lock:
            self.got.append((t, str(sample.key_expr), sample.payload.to_bytes()))

    def since(self, t0: float) -> list[tuple[float, str, bytes]]:
        with self.lock:
            return [g for g in self.got if g[0] >= t0]


def moving(c: m.Twist) -> bool:
    return abs(c.v) > 1e-3 or abs(c.w) > 1e-3


def stop_after_loss(arr: Arrivals, keys: RobotKeys, t_kill: float, data_keys: tuple[str, ...]) -> dict:
    """From the arrivals around a kill: when the last datum (scan or odom) came, when the first zero
    command after the kill came, whether any moving command came between the first zero and the
    first datum of the restarted source, and when that datum and the next moving command came.
    ``first_zero_after_oldest`` counts from the older of the last scan and the last odom, as the
    planner's deadline does: a source killed between its odom and its scan of one step leaves a last
    odom 0.1 s newer than the last scan, and the zero then comes 0.35 s after that odom."""
    seen = arr.since(t_kill - 2.0)
    data = [t for t, k, _ in seen if k in data_keys]
    cmds = [(t, moving(m.decode_twist(p))) for t, k, p in seen if k == keys.cmd_vel]
    first_zero = next((t for t, mv in cmds if t >= t_kill and not mv), None)
    before = [t for t in data if first_zero is None or t < first_zero]
    last_datum = max(before) if before else None
    last_of = [max((t for t, k, _ in seen if k == key and (first_zero is None or t < first_zero)), default=None)
               for key in data_keys]
    oldest = None if None in last_of else min(last_of)
    back = next((t for t in data if first_zero is not None and t > first_zero), None)   # the new source's first
    moved_while_lost = [round(t - t_kill, 3) for t, mv in cmds
                        if mv and first_zero is not None and t > first_zero and (back is None or t < back)]
    moving_again = next((t for t, mv in cmds if mv and back is not None and t > back), None)
    return {"first_zero_after_kill": None if first_zero is None else first_zero - t_kill,
            "data_again_after_kill": None if back is None else back - t_kill,
            "moving_after_data_again": None if moving_again is None else moving_again - back,
            "first_zero_after_datum": None if first_zero is None or last_datum is None else first_zero - last_datum,
            "first_zero_after_oldest": None if first_zero is None or oldest is None else first_zero - oldest,
            "last_datum_before_kill": None if last_datum is None else t_kill - last_datum,
            "moved_while_lost": moved_while_lost}


def test_planner_stops_the_robot_within_half_a_second_of_losing_the_sim_and_resumes(up_factory):
    """The planner's zero comes at most 0.5 s after the last scan or odom it got, measured
    here from the arrivals of the sim's last datum and of the planner's first zero at this client."""
    pytest.importorskip("services.planner.service")
    up = up_factory("--no-train", "--planner", "dwa", "--scenarios", "scn1b")
    keys = RobotKeys("robot0")
    with Bus(connect=[up.ep]) as bus:
        arr = Arrivals(bus, keys.cmd_vel, keys.scan, keys.odom)
        states = bus.inbox(keys.planner_state, maxsize=8)

        def wait_moving(since, timeout):
            end = time.monotonic() + timeout
            while time.monotonic() < end:
                if any(k == keys.cmd_vel and moving(m.decode_twist(p)) for _, k, p in arr.since(since)):
                    return True
                time.sleep(0.1)
            return False

        assert wait_moving(0.0, 90), "the planner never drove robot0"
        time.sleep(1.0)
        old = up.kill9("sim")
        t_kill = time.monotonic()
        new = up.wait_child("sim", other_than=old)
        resumed = wait_moving(t_kill + 0.6, 60)
        r = stop_after_loss(arr, keys, t_kill, (keys.scan, keys.odom))
        st = trainer_status(states)
        print(f"\nFAULT sim kill -9 under the planner (DWA, 10 Hz): last scan/odom {r['last_datum_before_kill']:.3f} s "
              f"before the kill; first zero cmd_vel {r['first_zero_after_datum']:.3f} s after it, "
              f"{r['first_zero_after_oldest']:.3f} s after the older of the last scan and odom "
              f"({r['first_zero_after_kill']:.3f} s after the kill); moving commands while lost: "
              f"{r['moved_while_lost']}; watchdog stops {st.get('stale_stops')}; the new sim (pid {new}): first "
              f"data {r['data_again_after_kill']:.2f} s after the kill, a moving command "
              f"{r['moving_after_data_again']:.2f} s after it")
        assert r["first_zero_after_kill"] is not None, "the planner did not publish a zero after losing the sim"
        assert r["first_zero_after_datum"] <= 0.5, "the robot was still commanded to move 0.5 s after its last data"
        assert r["first_zero_after_kill"] <= 0.5
        assert not r["moved_while_lost"], "a moving command after the stop while the sim was away"
        assert resumed, "the robot did not drive again when the sim came back"


def test_planner_killed_the_base_stops_and_drives_again_when_it_returns(up_factory):
    pytest.importorskip("services.planner.service")
    up = up_factory("--no-train", "--planner", "dwa", "--scenarios", "scn1b")
    keys = RobotKeys("robot0")
    with Bus(connect=[up.ep]) as bus:
        odoms = bus.inbox(keys.odom, maxsize=4096, keep_latest=False)

        def speed_after(seconds):
            odoms.drain()
            time.sleep(seconds)
            vs = [abs(m.decode_odom(p).v) for _, p in odoms.drain()]
            return max(vs[-3:]) if vs else None

        assert wait_for(lambda: (speed_after(0.5) or 0) > 0.05, 90), "robot0 never drove"
        odoms.drain()
        old = up.kill9("planner")
        t0 = time.monotonic()
        speeds = []   # (seconds after the kill, |v|) until a new planner process exists
        while up.children().get("planner", old) == old and time.monotonic() - t0 < 10:
            it = odoms.get(timeout=0.2)
            if it:
                speeds.append((time.monotonic() - t0, abs(m.decode_odom(it[1]).v)))
        stop_at = next((t for t, v in speeds if v < 0.01), None)
        still = min((v for t, v in speeds if t > 0.5), default=None)
        up.wait_child("planner", other_than=old)
        again = wait_for(lambda: (speed_after(0.5) or 0) > 0.05, 60)
        print(f"\nFAULT planner kill -9: base stopped {stop_at if stop_at is None else round(stop_at, 2)} s after the "
              f"kill (sim watchdog 0.5 s); driving again {time.monotonic() - t0:.1f} s after the kill")
        assert still is not None and still < 0.01, speeds[::5]
        assert again


# ---------------------------------------------------------------- the trainer (its own processes: router, trainer, worker)


# train_stage2's short runs: the disk tests' sizes (a 700 kB tmpfs, 300 kB freed) are set by its records
TRAINER_QUICK = ["--agent", "dqn", "--episodes", "100000", "--threads", "1", "--checkpoint-every", "100",
                 "--set", "learning_starts=200", "--set", "eval_every=100000", "--set", "curriculum.stages=train_stage2"]


def jsonl_whole(path: Path) -> int:
    """Every line of an episode log is a whole JSON record; returns how many."""
    lines = path.read_text().splitlines()
    for ln in lines:
        json.loads(ln)
    return len(lines)


def trainer_status(box, timeout=5.0) -> dict:
    end, got = time.monotonic() + timeout, {}
    while time.monotonic() < end:
        for _, payload in box.drain():
            got = m.unpack(payload)
        if got:
            return got
        time.sleep(0.1)
    return got


def test_trainer_killed_resumes_from_its_last_checkpoint(router, procs, tmp_path):
    pytest.importorskip("services.trainer.service")
    run_dir = tmp_path / "run"
    with Bus(connect=[router]) as bus:
        status = bus.inbox("rlnav/trainer/status", maxsize=8)
        t1 = procs.start("trainer", "--run-dir", str(run_dir), *TRAINER_QUICK, "--connect", router,
                         stdout=open(tmp_path / "t1.log", "w"))
        procs.start("worker", "--robot", "w1", "--connect", router, stdout=subprocess.DEVNULL)
        ckpt = run_dir / "checkpoint.rlnav-ckpt"
        assert wait_for(lambda: ckpt.exists() and trainer_status(status, 1).get("updates", 0) >= 300, 180), \
            (tmp_path / "t1.log").read_text()[-2000:]
        before = trainer_status(status)
        os.kill(t1.pid, signal.SIGKILL)
        t1.wait()
        from services.trainer.run import unpack_checkpoint
        unpack_checkpoint(ckpt.read_bytes())     # whole after the kill: its digest matches
        assert not [p.name for p in run_dir.iterdir() if p.name.endswith(".tmp")]
        procs.start("trainer", "--run-dir", str(run_dir), *TRAINER_QUICK, "--connect", router,
                    stdout=open(tmp_path / "t2.log", "w"))
        line = wait_for(lambda: next((ln for ln in (tmp_path / "t2.log").read_text().splitlines()
                                      if "resumed run" in ln), None), 60)
        assert line and before["run_id"] in line, (tmp_path / "t2.log").read_text()[-2000:]
        status.drain()
        after = wait_for(lambda: (lambda s: s if s.get("episodes", 0) > before["episodes"] else None)(
            trainer_status(status, 1)), 60)
        n = jsonl_whole(run_dir / "episodes.jsonl")
        print(f"\nFAULT trainer kill -9 at {before['episodes']} episodes / {before['updates']} updates: {line.strip()}; "
              f"then {after['episodes'] if after else None} episodes / {after['updates'] if after else None} updates "
              f"with the worker rejoined; {n} whole lines in episodes.jsonl")
        assert after and after["run_id"] == before["run_id"] and after["updates"] > 0


def test_trainer_on_a_full_disk_keeps_its_last_good_checkpoint(router, procs, tmp_path):
    pytest.importorskip("services.trainer.service")
    from services.trainer.run import unpack_checkpoint
    with tmpfs(tmp_path / "small", "700k") as data:
        run_dir = data / "run"
        log = tmp_path / "t.log"
        t = procs.start("trainer", "--run-dir", str(run_dir), *TRAINER_QUICK, "--connect", router,
                        stdout=open(log, "w"))
        procs.start("worker", "--robot", "w1", "--connect", router, stdout=subprocess.DEVNULL)
        ckpt = run_dir / "checkpoint.rlnav-ckpt"
        assert wait_for(lambda: ckpt.exists(), 180), log.read_text()[-2000:]
        good = None
        end = time.monotonic() + 240
        while time.monotonic() < end and "No space left" not in log.read_text():
            with contextlib.suppress(OSError):
                good = ckpt.read_bytes()
            time.sleep(0.5)
        text = log.read_text()
        assert "No space left" in text, "the disk never filled"
        kept = ckpt.read_bytes()
        unpack_checkpoint(kept)            # whole: its digest matches
        assert good is not None and len(kept) > 0
        leftovers = [p.name for p in run_dir.iterdir() if p.name.endswith(".tmp")]
        print(f"\nFAULT trainer disk full (tmpfs 700k): checkpoint of {len(kept)} bytes kept whole, temporaries left "
              f"{leftovers}; trainer {'alive' if t.poll() is None else f'exited {t.returncode}'}; "
              f"log: {[ln for ln in text.splitlines() if 'No space' in ln][-1:]}")
        assert not leftovers


def test_trainer_on_a_full_disk_says_so_without_a_traceback(router, procs, tmp_path):
    """Disk full under the trainer: one clear line (path, reason), no traceback, learning goes on, the
    failures counted in its status, the last good checkpoint whole, no half line in episodes.jsonl;
    once space is freed the next checkpoint and the held-back records are written."""
    pytest.importorskip("services.trainer.service")
    from services.trainer.run import unpack_checkpoint
    with tmpfs(tmp_path / "small", "700k") as data, Bus(connect=[router]) as bus:
        status = bus.inbox("rlnav/trainer/status", maxsize=8)
        filler = data / "filler"
        filler.write_bytes(b"\0" * 300_000)   # freed later: the disk comes back
        run_dir = data / "run"
        log = tmp_path / "t.log"
        t = procs.start("trainer", "--run-dir", str(run_dir), *TRAINER_QUICK, "--connect", router,
                        stdout=open(log, "w"))
        procs.start("worker", "--robot", "w1", "--connect", router, stdout=subprocess.DEVNULL)
        assert wait_for(lambda: "No space left" in log.read_text(), 300), log.read_text()[-2000:]
        failed = trainer_status(status)
        time.sleep(5.0)
        later = wait_for(lambda: (lambda st: st if st.get("episodes", 0) > failed["episodes"] else None)(
            trainer_status(status, 1)), 30)
        text = log.read_text()
        said = [ln for ln in text.splitlines() if "No space left" in ln]
        ckpt = run_dir / "checkpoint.rlnav-ckpt"
        kept = unpack_checkpoint(ckpt.read_bytes()) if ckpt.exists() else None
        assert t.poll() is None, text[-2000:]
        assert "Traceback" not in text, text[-3000:]
        assert said and ("checkpoint.rlnav-ckpt" in said[0] or "episodes.jsonl" in said[0]), said
        assert later, "the trainer stopped learning on a full disk"
        wf = later["write_failures"]
        assert wf["checkpoint"] + wf["episodes_log"] > 0, later
        assert not [p.name for p in run_dir.iterdir() if p.name.endswith(".tmp")]
        lines_full = jsonl_whole(run_dir / "episodes.jsonl")
        # space again: the next checkpoint and the held-back records go through
        filler.unlink()
        back = wait_for(lambda: any("checkpoint.rlnav-ckpt written again" in ln for ln in log.read_text().splitlines()),
                        120)
        again = unpack_checkpoint(ckpt.read_bytes())
        st = trainer_status(status)
        lines = jsonl_whole(run_dir / "episodes.jsonl")
        t.send_signal(signal.SIGTERM)
        rc = t.wait(60)
        text = log.read_text()
        print(f"\nFAULT trainer disk full (tmpfs 700k, 300 kB freed later): said {said[0].strip()!r}; "
              f"{len(said)} such lines; learning went on: {failed['episodes']} -> {later['episodes']} episodes "
              f"after the first failure; write failures {wf}; checkpoint kept at episode "
              f"{kept and kept['episodes']}, {lines_full} whole lines; after freeing space: "
              f"{[ln.strip() for ln in text.splitlines() if 'written again' in ln][:2]}, checkpoint at episode "
              f"{again['episodes']}, {lines} whole lines (trainer at {st.get('episodes')}); "
              f"exit {rc} on SIGTERM")
        assert back, text[-2000:]
        assert kept is None or again["episodes"] > kept["episodes"]
        assert "Traceback" not in text, text[-3000:]
        assert rc in (0, 1)
        assert (rc == 1) == ("not written" in text), text[-1000:]
        if rc == 0:     # everything held back was written at the end: one whole line per episode
            stopped = next(ln for ln in text.splitlines() if "trainer stopped:" in ln)
            assert jsonl_whole(run_dir / "episodes.jsonl") == int(stopped.split("stopped:")[1].split()[0]), stopped


def test_router_restart_under_training_every_service_reconnects(up_factory):
    """The whole system: trainer, a worker, robot0's sim and planner, the dashboard."""
    pytest.importorskip("services.trainer.service")
    pytest.importorskip("services.planner.service")
    up = up_factory("--workers", "1", "--planner", "dwa", "--scenarios", "scn1b")
    keys = RobotKeys("robot0")
    with Bus(connect=[up.ep]) as bus:
        status = bus.inbox("rlnav/trainer/status", maxsize=8)
        cmds = bus.inbox(keys.cmd_vel, maxsize=4096, keep_latest=False)
        assert wait_for(lambda: trainer_status(status, 1).get("episodes", 0) >= 5, 120), "training never started"
        assert wait_for(lambda: cmds.drain(), 30), "the planner publishes nothing"
        before = {k: v for k, v in up.children().items() if k != "router"}
        # the latest status before the kill; the trainer's 1 Hz status pauses while it runs a greedy
        # evaluation (seconds on a loaded machine), so wait longer than one period
        ep0 = trainer_status(status, 30)["episodes"]
        old = up.kill9("router")
        t0 = time.monotonic()
        up.wait_child("router", other_than=old)
        status.drain()
        cmds.drain()
        back = wait_for(lambda: (lambda st: st if st.get("episodes", 0) > ep0 + 3 else None)(trainer_status(status, 1)),
                        60)
        t_back = time.monotonic() - t0
        got = []  # commands since the restart, accumulated over the polls (each poll sees ~2 at 10 Hz)
        planner_back = wait_for(lambda: len(got.extend(cmds.drain()) or got) > 5, 20)
        after = {k: v for k, v in up.children().items() if k != "router"}
        print(f"\nFAULT router kill -9 under training: trainer at {ep0} episodes before, "
              f"{back['episodes'] if back else None} {t_back:.1f} s after the kill; planner commands again: "
              f"{bool(planner_back)}; processes restarted: {[k for k in before if after.get(k) != before[k]]}")
        assert back, "the trainer got no more episodes after the router restart"
        assert planner_back
        assert after == before, "a service was restarted: it should have reconnected by itself"
