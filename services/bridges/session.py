"""The bridges' Zenoh session: opened from explicit endpoints, waiting for a router that is not up yet."""

from __future__ import annotations

import threading
from typing import Callable

from rlnav.bus import Bus


def open_bus(make: Callable[[], Bus], stop: threading.Event, what: str, log=print) -> Bus | None:
    """``make()`` (a :class:`rlnav.bus.Bus`), retried with backoff until it opens or ``stop`` is set
    (then None). Once open, a client session reconnects by itself when its router restarts."""
    delay = 0.5
    while not stop.is_set():
        try:
            return make()
        except Exception as e:  # zenoh.ZError: nothing to connect to yet
            log(f"[rlnav] {what}: Zenoh not reachable ({e}); retrying in {delay:.1f}s")
            stop.wait(delay)
            delay = min(delay * 2, 5.0)
    return None
