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


class LineLog:
    """An append-only file of lines where every line is whole: a write that fails (disk full, read-only,
    I/O error) is cut back to where the file ended before it, so a reader never sees half a line, and
    the lines are kept (up to ``max_pending_bytes``, the oldest dropped and counted in ``lost``) to be
    written first by the next :meth:`append` or :meth:`flush`. Raises the ``OSError`` of a failed write
    after cutting back; the caller reports it and goes on."""

    def __init__(self, path, max_pending_bytes: int = 8 << 20, mode: int | None = None):
        self.path = Path(path)
        self.max_pending_bytes = max_pending_bytes
        self.mode = 0o666 & ~_UMASK if mode is None else mode
        self.pending: list[bytes] = []
        self.pending_bytes = 0
        self.lost = 0
        self._fd: int | None = None

    def append(self, line: str | bytes, write: bool = True) -> None:
        """Add a line and write every pending one; ``write=False`` only keeps it for a later write."""
        b = line.encode() if isinstance(line, str) else line
        if not b.endswith(b"\n"):
            b += b"\n"
        self.pending.append(b)
        self.pending_bytes += len(b)
        while self.pending_bytes > self.max_pending_bytes and len(self.pending) > 1:
            self.pending_bytes -= len(self.pending.pop(0))
            self.lost += 1
        if write:
            self.flush()

    def flush(self) -> None:
        """Write the lines not yet written, all of them or none."""
        if not self.pending:
            return
        if self._fd is None:
            self._fd = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, self.mode)
        data = memoryview(b"".join(self.pending))
        end = os.fstat(self._fd).st_size
        try:
            while data:
                n = os.write(self._fd, data)
                data = data[n:]
        except OSError:
            try:
                os.ftruncate(self._fd, end)
            except OSError:
                pass
            raise
        self.pending.clear()
        self.pending_bytes = 0

    def close(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None
