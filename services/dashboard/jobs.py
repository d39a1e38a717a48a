"""Training runs and evaluations started from the dashboard: ``rlnav train`` / ``rlnav eval`` subprocesses.

Each job is a child process in its own process group, connected to the dashboard's router, with its
output in a log file; the trainer and the evaluator publish their records over the bus themselves.
An evaluation's ``--json`` file is imported as well when it ends (if its result did not already come
over the bus under the same id: the child gets ``RLNAV_EVAL_ID`` in its environment). The dashboard
stops its children when it stops.
"""

from __future__ import annotations

import json
import os
import secrets
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Callable

from services.dashboard.db import Reader, Writer, dumps

STOP_GRACE_S = 10.0


class JobError(RuntimeError):
    """A job that cannot be started or stopped now (too many running, already ended)."""


def train_argv(p: dict, connect: list[str], out: Path) -> list[str]:
    argv = ["train", "--agent", p["agent"], "--episodes", str(p["episodes"]), "--out", str(out),
            "--seed", str(p["seed"]), "--run-dir", str(out.with_suffix("")), "--no-progress"]
    if p.get("workers") is not None:
        argv += ["--workers", str(p["workers"])]
    for ep in connect:
        argv += ["--connect", ep]
    return argv


def eval_argv(p: dict, connect: list[str], out: Path) -> list[str]:
    argv = ["eval", "--scenario", p["scenario"], "--planner", p["planner"], "--runs", str(p["runs"]),
            "--seed", str(p["seed"]), "--json", str(out)]
    if p.get("model"):
        argv += ["--model", p["model"]]
    for ep in connect:
        argv += ["--connect", ep]
    return argv


class JobManager:
    def __init__(self, writer: Writer, reader: Reader, data_dir: Path, connect: list[str], max_jobs: int,
                 on_eval_file: Callable[[str, dict], None], cwd: Path | None = None,
                 zenoh_config: str | None = None):
        self.writer, self.reader = writer, reader
        self.dir = Path(data_dir) / "jobs"
        self.connect, self.max_jobs = connect, max_jobs
        self.on_eval_file = on_eval_file
        self.cwd = cwd
        self.zenoh_config = zenoh_config
        self.procs: dict[str, subprocess.Popen] = {}
        self.lock = threading.Lock()
        self._stop = threading.Event()
        # Jobs a previous dashboard left running are not ours to watch any more.
        writer.call(lambda c: c.execute("UPDATE jobs SET state='lost', ended=? WHERE state='running'",
                                        (time.time(),)))
        self._thread = threading.Thread(target=self._watch, name="jobs", daemon=True)
        self._thread.start()

    def start(self, kind: str, params: dict) -> str:
        with self.lock:
            running = sum(p.poll() is None for p in self.procs.values())
            if running >= self.max_jobs:
                raise JobError(f"{running} jobs are running already (at most {self.max_jobs})")
            job_id = f"{kind}-{time.strftime('%Y%m%d-%H%M%S')}-{secrets.token_hex(3)}"
            self.dir.mkdir(parents=True, exist_ok=True)
            out = self.dir / (f"{job_id}.rlnav" if kind == "train" else f"{job_id}.json")
            argv = (train_argv if kind == "train" else eval_argv)(params, self.connect, out)
            log_path = self.dir / f"{job_id}.log"
            env = {**os.environ, "PYTHONUNBUFFERED": "1", "RLNAV_EVAL_ID": job_id, "RLNAV_JOB_ID": job_id}
            if self.zenoh_config:  # the children reach the router the way we do (TLS, access control)
                env["RLNAV_ZENOH_CONFIG"] = self.zenoh_config
            with open(log_path, "wb") as log:
                proc = subprocess.Popen([sys.executable, "-m", "rlnav.cli", *argv], stdout=log,
                                        stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, env=env,
                                        cwd=self.cwd, start_new_session=True)
            self.procs[job_id] = proc
            row = (job_id, kind, dumps(["rlnav", *argv]), dumps(params), proc.pid, "running", None, time.time(),
                   None, str(log_path), str(out))
            self.writer.call(lambda c: c.execute("INSERT INTO jobs VALUES (?,?,?,?,?,?,?,?,?,?,?)", row))
            return job_id

    def stop(self, job_id: str) -> None:
        with self.lock:
            proc = self.procs.get(job_id)
        if proc is None or proc.poll() is not None:
            raise JobError(f"job {job_id} is not running")
        self.writer.call(lambda c: c.execute("UPDATE jobs SET state='stopping' WHERE job_id=?", (job_id,)))
        _signal(proc, signal.SIGTERM)

    def _finish(self, job_id: str, proc: subprocess.Popen) -> None:
        row = self.reader.one("SELECT * FROM jobs WHERE job_id=?", (job_id,))
        state = "stopped" if row is not None and row["state"] == "stopping" else (
            "finished" if proc.returncode == 0 else "failed")
        if row is not None and row["kind"] == "eval" and row["out_path"]:
            self._import_eval(job_id, Path(row["out_path"]))
        self.writer.call(lambda c: c.execute("UPDATE jobs SET state=?, returncode=?, ended=? WHERE job_id=?",
                                             (state, proc.returncode, time.time(), job_id)))

    def _import_eval(self, job_id: str, path: Path) -> None:
        if not path.is_file():
            return
        if self.reader.one("SELECT 1 FROM evaluations WHERE eval_id=?", (job_id,)) is not None:
            return  # it came over the bus already
        try:
            data = json.loads(path.read_text())
            self.on_eval_file(job_id, data)
        except (OSError, ValueError) as e:
            print(f"[rlnav] dashboard: evaluation file {path} not imported: {e}", flush=True)

    def _watch(self) -> None:
        stopping: dict[str, float] = {}
        while not self._stop.wait(0.5):
            with self.lock:
                items = list(self.procs.items())
            for job_id, proc in items:
                if proc.poll() is not None:
                    with self.lock:
                        self.procs.pop(job_id, None)
                    try:
                        self._finish(job_id, proc)
                    except Exception as e:  # the watcher must outlive one bad job
                        print(f"[rlnav] dashboard: job {job_id}: {e}", flush=True)
                    stopping.pop(job_id, None)
                    continue
                row = self.reader.one("SELECT state FROM jobs WHERE job_id=?", (job_id,))
                if row is not None and row["state"] == "stopping":
                    since = stopping.setdefault(job_id, time.monotonic())
                    if time.monotonic() - since > STOP_GRACE_S:
                        _signal(proc, signal.SIGKILL)

    def close(self) -> None:
        """Stop every child we started: SIGTERM, then SIGKILL after the grace period."""
        self._stop.set()
        self._thread.join(timeout=2.0)
        with self.lock:
            items = list(self.procs.items())
        for _, proc in items:
            _signal(proc, signal.SIGTERM)
        end = time.monotonic() + STOP_GRACE_S
        for job_id, proc in items:
            try:
                proc.wait(timeout=max(0.1, end - time.monotonic()))
            except subprocess.TimeoutExpired:
                _signal(proc, signal.SIGKILL)
                proc.wait()
            try:
                self._finish(job_id, proc)
            except Exception:
                pass


def _signal(proc: subprocess.Popen, sig: int) -> None:
    try:
        os.killpg(proc.pid, sig)
    except (ProcessLookupError, PermissionError):
        pass
