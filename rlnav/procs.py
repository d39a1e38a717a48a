"""Starting and supervising rlnav's processes: ``rlnav up``, private routers for eval and training.

Each child runs in its own process group (so a Ctrl-C reaches only us, and we stop the children in
order); a child that dies is restarted with a back-off when asked for, and it resumes from what it
saved (the trainer's checkpoint, the dashboard's database).
"""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass, field
import logging

log = logging.getLogger("rlnav.up")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_port(port: int, host: str = "127.0.0.1", timeout: float = 15.0, alive=lambda: True) -> None:
    """Wait until something listens on ``port``; ``alive()`` turning false (the server died) ends it early."""
    end = time.time() + timeout
    while time.time() < end:
        if not alive():
            raise ChildFailed(f"the process meant to listen on {host}:{port} exited")
        with socket.socket() as s:
            if s.connect_ex((host, port)) == 0:
                return
        time.sleep(0.05)
    raise TimeoutError(f"nothing listens on {host}:{port} after {timeout:.0f} s")


def rlnav_argv(*args: str) -> list[str]:
    """The command line of an rlnav subcommand under this interpreter."""
    return [sys.executable, "-m", "rlnav.cli", *args]


@dataclass
class Child:
    name: str
    argv: list[str]
    restart: bool = True
    env: dict = field(default_factory=dict)
    proc: subprocess.Popen | None = None
    restarts: int = 0
    next_start: float = 0.0

    def signal(self, sig: int) -> None:
        """Send ``sig`` to the child's process group (itself and whatever it started)."""
        if self.proc is not None:
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(self.proc.pid, sig)


class ChildFailed(RuntimeError):
    pass


class Supervisor:
    """Children with their output in ``log_dir/<name>.log`` (else discarded when ``quiet``), run in ``cwd``."""

    def __init__(self, log_dir: str | None = None, quiet: bool = False, cwd: str | None = None):
        self.children: list[Child] = []
        self.log_dir = log_dir
        self.quiet = quiet
        self.cwd = cwd

    def start(self, name: str, argv: list[str], restart: bool = True, env: dict | None = None) -> Child:
        c = Child(name, argv, restart, env or {})
        self.children.append(c)
        self._spawn(c)
        return c

    def log_path(self, name: str) -> str | None:
        return os.path.join(self.log_dir, f"{name}.log") if self.log_dir else None

    def _spawn(self, c: Child) -> None:
        log = None
        if self.log_dir:
            os.makedirs(self.log_dir, exist_ok=True)
            log = open(self.log_path(c.name), "ab")
        out = log or (subprocess.DEVNULL if self.quiet else None)
        env = {**os.environ, "PYTHONUNBUFFERED": "1", **c.env}
        try:
            # children are daemons: none reads the terminal, and none takes its input from ours
            c.proc = subprocess.Popen(c.argv, env=env, cwd=self.cwd, start_new_session=True, stdin=subprocess.DEVNULL,
                                      stdout=out, stderr=subprocess.STDOUT if out is not None else None)
        finally:
            if log:
                log.close()   # the child writes to its own copy

    def poll(self) -> list[str]:
        """Restart children that died (back-off 1, 2, 4 ... 30 s); returns the names of the dead ones."""
        dead = []
        now = time.monotonic()
        for c in self.children:
            if c.proc is None or c.proc.poll() is None:
                continue
            dead.append(c.name)
            if not c.restart:
                continue
            if c.next_start == 0.0:
                delay = min(30.0, 2.0 ** min(c.restarts, 5))
                c.next_start = now + delay
                log.warning(f"{c.name} exited with {c.proc.returncode}; restarting in {delay:.0f} s")
            elif now >= c.next_start:
                c.restarts += 1
                c.next_start = 0.0
                self._spawn(c)
        return dead

    def check(self) -> None:
        """Raise :class:`ChildFailed` when a child that is not restarted has exited with an error."""
        for c in self.children:
            code = c.proc.poll() if c.proc else None
            if not c.restart and code not in (None, 0):
                where = f" (log: {self.log_path(c.name)})" if self.log_dir else ""
                raise ChildFailed(f"{c.name} exited with code {code}{where}")

    def stop_all(self, timeout: float = 8.0) -> None:
        """SIGTERM every child (last started first), then SIGKILL what is left after ``timeout``."""
        for c in reversed(self.children):
            if c.proc and c.proc.poll() is None:
                c.signal(signal.SIGTERM)
        end = time.monotonic() + timeout
        for c in reversed(self.children):
            if c.proc is None:
                continue
            try:
                c.proc.wait(max(0.1, end - time.monotonic()))
            except subprocess.TimeoutExpired:
                c.signal(signal.SIGKILL)
                c.proc.wait()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.stop_all()


def start_router(sup: Supervisor) -> str:
    """A router on a free loopback port for one command's own processes; returns its endpoint."""
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    router = sup.start("router", rlnav_argv("router", "--listen", ep), restart=False)
    wait_port(port, alive=lambda: router.proc.poll() is None)
    return ep
