"""Training runs and evaluations started from the dashboard: ``rlnav train`` / ``rlnav eval`` children.

Each job is a child of the dashboard's supervisor (its own process group, its output in
``jobs/<job>.log``), connected to the dashboard's router; the trainer and the evaluator publish their
records over the bus themselves. An evaluation's ``--json`` file is imported as well when it ends (if
its result did not already come over the bus under the same id: the child gets ``RLNAV_EVAL_ID`` in
its environment). The dashboard stops its children when it stops.
"""

from __future__ import annotations

import json
import secrets
import signal
import threading
import time
from pathlib import Path
from typing import Callable

from rlnav.procs import Child, Supervisor, rlnav_argv
from services.dashboard import crud
from services.dashboard.db import Reader, Writer
from rlnav.log import log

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
        self.supervisor = Supervisor(log_dir=str(self.dir), cwd=cwd)
        self.connect, self.max_jobs = connect, max_jobs
        self.on_eval_file = on_eval_file
        self.zenoh_config = zenoh_config
        self.running: dict[str, Child] = {}
        self.lock = threading.Lock()
        self._stop = threading.Event()
        writer.call(crud.lose_running_jobs)
        self._thread = threading.Thread(target=self._watch, name="jobs", daemon=True)
        self._thread.start()

    def start(self, kind: str, params: dict) -> str:
        with self.lock:
            running = sum(c.proc.poll() is None for c in self.running.values())
            if running >= self.max_jobs:
                raise JobError(f"{running} jobs are running already (at most {self.max_jobs})")
            job_id = f"{kind}-{time.strftime('%Y%m%d-%H%M%S')}-{secrets.token_hex(3)}"
            out = self.dir / (f"{job_id}.rlnav" if kind == "train" else f"{job_id}.json")
            argv = (train_argv if kind == "train" else eval_argv)(params, self.connect, out)
            env = {"RLNAV_EVAL_ID": job_id, "RLNAV_JOB_ID": job_id}
            if self.zenoh_config:  # the children reach the router the way we do (TLS, access control)
                env["RLNAV_ZENOH_CONFIG"] = self.zenoh_config
            child = self.running[job_id] = self.supervisor.start(job_id, rlnav_argv(*argv), restart=False, env=env)
            self.writer.call(lambda c: crud.add_job(c, job_id, kind, ["rlnav", *argv], params, child.proc.pid,
                                                    self.supervisor.log_path(job_id), str(out)))
            return job_id

    def stop(self, job_id: str) -> None:
        with self.lock:
            child = self.running.get(job_id)
        if child is None or child.proc.poll() is not None:
            raise JobError(f"job {job_id} is not running")
        self.writer.call(lambda c: crud.set_job_state(c, job_id, "stopping"))
        child.signal(signal.SIGTERM)

    def _finish(self, job_id: str, child: Child) -> None:
        row = crud.job_row(self.reader, job_id)
        code = child.proc.returncode
        state = "stopped" if row is not None and row["state"] == "stopping" else ("finished" if code == 0 else "failed")
        if row is not None and row["kind"] == "eval" and row["out_path"]:
            self._import_eval(job_id, Path(row["out_path"]))
        self.writer.call(lambda c: crud.end_job(c, job_id, state, code))

    def _import_eval(self, job_id: str, path: Path) -> None:
        if not path.is_file() or crud.evaluation_exists(self.reader, job_id):
            return  # none written, or it came over the bus already
        try:
            data = json.loads(path.read_text())
            self.on_eval_file(job_id, data)
        except (OSError, ValueError) as e:
            log.warning(f"dashboard: evaluation file {path} not imported: {e}")

    def _watch(self) -> None:
        stopping: dict[str, float] = {}
        while not self._stop.wait(0.5):
            with self.lock:
                items = list(self.running.items())
            for job_id, child in items:
                if child.proc.poll() is not None:
                    with self.lock:
                        self.running.pop(job_id, None)
                    try:
                        self._finish(job_id, child)
                    except Exception as e:  # the watcher must outlive one bad job
                        log.warning(f"dashboard: job {job_id}: {e}")
                    stopping.pop(job_id, None)
                    continue
                row = crud.job_row(self.reader, job_id)
                if row is not None and row["state"] == "stopping":
                    since = stopping.setdefault(job_id, time.monotonic())
                    if time.monotonic() - since > STOP_GRACE_S:
                        child.signal(signal.SIGKILL)

    def close(self) -> None:
        """Stop every child we started: SIGTERM, then SIGKILL after the grace period."""
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.supervisor.stop_all(timeout=STOP_GRACE_S)
        with self.lock:
            items = list(self.running.items())
        for job_id, child in items:
            try:
                self._finish(job_id, child)
            except Exception:
                pass
