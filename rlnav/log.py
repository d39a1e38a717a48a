"""The log lines of every rlnav process, through :mod:`logging`: ``[rlnav] message`` on standard
output (logger ``rlnav``; ``rlnav.up`` writes ``[rlnav up] message``), at the level of ``--log-level``
or the environment's ``RLNAV_LOG_LEVEL`` (debug, info, warning, error; info unless told). A level given
on the command line is exported, so the processes a command starts log at it too."""

from __future__ import annotations

import logging
import os
import sys

ENV = "RLNAV_LOG_LEVEL"
LEVELS = ("debug", "info", "warning", "error")


class _Format(logging.Formatter):
    def format(self, record: logging.LogRecord) -> str:
        return f"[{record.name.replace('.', ' ')}] {record.getMessage()}"


class _Stdout(logging.StreamHandler):
    """Writes to the ``sys.stdout`` of the moment (a test's capture, a redirect), flushed each line."""

    def __init__(self):
        super().__init__(sys.stdout)
        self.setFormatter(_Format())

    @property
    def stream(self):
        return sys.stdout

    @stream.setter
    def stream(self, _):
        pass


def level_of(name: str | None) -> int:
    """The logging level of a name of :data:`LEVELS` (None: the environment's, else info); ValueError
    naming the known ones."""
    name = (name or os.environ.get(ENV) or "info").strip().lower()
    if name not in LEVELS:
        raise ValueError(f"log level {name!r}; known: {', '.join(LEVELS)}")
    return getattr(logging, name.upper())


def setup(name: str | None = None) -> None:
    """Set the level (``name``, else ``RLNAV_LOG_LEVEL``, else info); ``name`` goes on to child processes."""
    log.setLevel(level_of(name))
    if name:
        os.environ[ENV] = name.strip().lower()


def progress(total: int | None, desc: str, unit: str = "run"):
    """A bar of ``unit`` with its ETA on stderr (rlnav eval's runs, rlnav bench's measurements); the
    lines and tables stay on stdout."""
    from tqdm import tqdm

    class Bar(tqdm):
        """A line written above the bar (``bar.write``) shows it before its delay is up, unseen by
        tqdm's close, which would leave it on an old count: a bar that was shown ends on its last."""
        shown = False

        def display(self, *args, **kwargs):
            self.shown = True
            return super().display(*args, **kwargs)

        def close(self):
            if self.shown and not self.disable:
                self.last_print_t = max(self.last_print_t, self.start_t + self.delay)   # as if after it
            super().close()

    # shown after a second, so a refusal stays the one line it is
    return Bar(total=total, unit=unit, desc=desc, dynamic_ncols=True, file=sys.stderr, delay=1.0)


log = logging.getLogger("rlnav")
log.addHandler(_Stdout())
log.propagate = False
try:
    log.setLevel(level_of(None))
except ValueError:
    log.setLevel(logging.INFO)          # the CLI says what is wrong with it; a library keeps going
