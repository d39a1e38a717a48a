"""What every service process shares at run time: clean shutdown on signals, atomic files, threads."""

from __future__ import annotations

import os
import signal
import tempfile
import threading
from pathlib import Path


_STOP = threading.Event()


def stopping() -> bool:
    """Whether this process has been asked to stop (SIGINT or SIGTERM seen by stop_on_signals)."""
    return _STOP.is_set()


def stop_on_signals() -> threading.Event:
    """An event set by SIGINT or SIGTERM, so a service's loop can end cleanly."""
    stop = threading.Event()

    def handler(signum, frame):
        _STOP.set()
        stop.set()

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, handler)
    return stop


_UMASK = os.umask(0)  # read once at import (os.umask can only be read by setting it)
os.umask(_UMASK)


def atomic_write(path, data: bytes | str, mode: int | None = None) -> None:
    """Write ``path`` so that a reader (or a crash) sees the old file or the new one, never half.

    The bytes go to a temporary file in the same folder, are fsynced, then renamed over the target.
    Errors (disk full, read-only) propagate with the old file intact and the temporary removed.
    ``mode`` defaults to what ``open()`` would give (0666 less the umask); secrets pass 0o600."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if isinstance(data, str):
        data = data.encode()
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    if mode is None:
        mode = 0o666 & ~_UMASK
    try:
        os.fchmod(fd, mode)
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    try:  # make the rename itself durable
        dfd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(dfd)
        finally:
            os.close(dfd)
    except OSError:
        pass


def set_torch_threads(n: int = 1) -> None:
    """Each process sets its torch threads deliberately so services on 2 cores do not fight."""
    try:
        import torch
        torch.set_num_threads(n)
        torch.set_num_interop_threads(1)
    except (ImportError, RuntimeError):
        pass
