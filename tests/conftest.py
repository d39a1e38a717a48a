"""Shared fixtures: free loopback ports, a Zenoh router in a child process, process cleanup."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from rlnav.procs import free_port, wait_port  # noqa: F401  (tests import them from here)

REPO = Path(__file__).resolve().parent.parent
RLNAV = [sys.executable, "-m", "rlnav.cli"]
# Tests whose Debian packages `make test` installs or demands (.ci/system-packages): there a skip of
# one of them would hide that the suite did not run what README says it runs, so it fails instead.
SYSTEM_MARKERS = ("ros", "browser")
# A TurtleBot3 owner's shell exports it; the planners and bridges the tests start must not take its profile.
os.environ.pop("TURTLEBOT3_MODEL", None)


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    outcome = yield
    rep = outcome.get_result()
    if (rep.skipped and os.environ.get("RLNAV_REQUIRE_SYSTEM") == "1"
            and any(item.get_closest_marker(m) for m in SYSTEM_MARKERS)):
        reason = rep.longrepr[2] if isinstance(rep.longrepr, tuple) else str(rep.longrepr)
        reason = reason.removeprefix("Skipped: ")
        rep.outcome = "failed"
        rep.longrepr = f"skipped where RLNAV_REQUIRE_SYSTEM=1 demands it run: {reason}"


class Procs:
    """Child processes started by a test, each in its own process group, all killed at the end."""

    def __init__(self):
        self.procs: list[subprocess.Popen] = []

    def start(self, *args, env=None, **kw) -> subprocess.Popen:
        e = {**os.environ, "PYTHONUNBUFFERED": "1", **(env or {})}
        p = subprocess.Popen([*RLNAV, *args], cwd=REPO, env=e, start_new_session=True,
                             stdout=kw.pop("stdout", subprocess.PIPE), stderr=subprocess.STDOUT, text=True, **kw)
        self.procs.append(p)
        return p

    def stop_all(self):
        for p in self.procs:
            if p.poll() is None:
                try:
                    os.killpg(p.pid, signal.SIGTERM)
                except ProcessLookupError:
                    pass
        for p in self.procs:
            try:
                p.wait(timeout=5)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()


def wait_for(pred, timeout: float = 10.0, step: float = 0.05) -> bool:
    """Polls ``pred`` until it holds (True) or ``timeout`` seconds have passed (False)."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(step)
    return False


def first_state(bus, inbox, key: str, timeout: float = 30.0):
    """A lockstep sim's first state on ``key``, from ``inbox`` or, when it went out before the router
    knew the inbox's subscriber (a loaded machine), asked of the sim as a late joiner asks."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        item = inbox.get(timeout=0.5) or next(iter(bus.get_latest(key, timeout=0.5)), None)
        if item is not None:
            return item
    return None


@pytest.fixture
def procs():
    ps = Procs()
    try:
        yield ps
    finally:
        ps.stop_all()


@pytest.fixture
def router(procs):
    """A real `rlnav router` process on a free port; yields its endpoint."""
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    procs.start("router", "--listen", ep)
    wait_port(port)
    return ep
