"""The dashboard's SQLite database: schema migrations, one writer thread, reads from any thread.

WAL journal: readers (the HTTP handlers, each thread its own connection) never block the writer and
never see half a transaction. Every record that arrives over the bus is written by the one writer
thread in a transaction of its own, so a crash leaves it whole or absent. ``PRAGMA user_version``
holds the schema version; :data:`MIGRATIONS` brings any older file up to date at start.
"""

from __future__ import annotations

import concurrent.futures
import json
import queue
import sqlite3
import threading
import time
from pathlib import Path
from typing import Callable
from rlnav.log import log

# Each entry takes the schema from version i to i + 1. Append only: never edit a released step.
MIGRATIONS: list[str] = [
    # 1: training runs, their episodes, evaluations and their runs, robots, spawned jobs
    """
    CREATE TABLE runs (
        run_id TEXT PRIMARY KEY,
        source TEXT NOT NULL DEFAULT 'trainer',       -- trainer | sim (a live robot's runs)
        agent TEXT, config TEXT NOT NULL DEFAULT '{}',
        state TEXT NOT NULL DEFAULT 'running',
        episodes INTEGER NOT NULL DEFAULT 0, updates INTEGER NOT NULL DEFAULT 0,
        transitions INTEGER NOT NULL DEFAULT 0, dropped INTEGER NOT NULL DEFAULT 0,
        created REAL NOT NULL, stamp REAL NOT NULL
    );
    CREATE TABLE episodes (
        id INTEGER PRIMARY KEY AUTOINCREMENT,
        run_id TEXT NOT NULL REFERENCES runs(run_id),
        episode INTEGER NOT NULL, robot TEXT NOT NULL, scenario TEXT NOT NULL, seed INTEGER NOT NULL,
        reward REAL, length INTEGER NOT NULL, outcome TEXT NOT NULL, epsilon REAL, loss REAL,
        time_s REAL NOT NULL, stamp REAL NOT NULL, greedy INTEGER NOT NULL DEFAULT 0,
        trajectory TEXT NOT NULL, rewards TEXT NOT NULL, extra TEXT NOT NULL DEFAULT '{}',
        UNIQUE (run_id, episode)
    );
    CREATE INDEX episodes_run ON episodes (run_id, episode);
    CREATE TABLE evaluations (
        eval_id TEXT PRIMARY KEY,
        scenario TEXT NOT NULL, planner TEXT NOT NULL, model TEXT,
        summary TEXT NOT NULL, n_runs INTEGER NOT NULL, reached INTEGER NOT NULL, stamp REAL NOT NULL
    );
    CREATE TABLE eval_runs (
        eval_id TEXT NOT NULL REFERENCES evaluations(eval_id) ON DELETE CASCADE,
        idx INTEGER NOT NULL, seed INTEGER NOT NULL, outcome TEXT NOT NULL,
        time_s REAL, path_area_m2 REAL, path_length_m REAL, min_clearance_m REAL, max_lateral_error_m REAL,
        record TEXT NOT NULL,
        PRIMARY KEY (eval_id, idx)
    );
    CREATE TABLE robots (
        name TEXT PRIMARY KEY, first_seen REAL NOT NULL, last_seen REAL NOT NULL,
        scenario TEXT, pose TEXT
    );
    CREATE TABLE jobs (
        job_id TEXT PRIMARY KEY, kind TEXT NOT NULL, argv TEXT NOT NULL, params TEXT NOT NULL,
        pid INTEGER, state TEXT NOT NULL, returncode INTEGER,
        started REAL NOT NULL, ended REAL, log_path TEXT NOT NULL, out_path TEXT
    );
    """,
]

SCHEMA_VERSION = len(MIGRATIONS)


def connect(path: Path | str) -> sqlite3.Connection:
    conn = sqlite3.connect(str(path), timeout=10.0, isolation_level=None, check_same_thread=False)
    conn.row_factory = sqlite3.Row
    conn.execute("PRAGMA journal_mode=WAL")
    conn.execute("PRAGMA synchronous=NORMAL")   # WAL + NORMAL: durable at each checkpoint, never corrupt
    conn.execute("PRAGMA foreign_keys=ON")
    conn.execute("PRAGMA busy_timeout=10000")
    return conn


def migrate(conn: sqlite3.Connection) -> int:
    """Apply the missing migrations, each in one transaction; returns the schema version."""
    version = conn.execute("PRAGMA user_version").fetchone()[0]
    if version > SCHEMA_VERSION:
        raise RuntimeError(f"database schema {version} is newer than this dashboard ({SCHEMA_VERSION})")
    for i in range(version, SCHEMA_VERSION):
        conn.execute("BEGIN IMMEDIATE")
        try:
            for stmt in MIGRATIONS[i].split(";"):
                if stmt.strip():
                    conn.execute(stmt)
            conn.execute(f"PRAGMA user_version={i + 1}")
            conn.execute("COMMIT")
        except BaseException:
            conn.execute("ROLLBACK")
            raise
    return SCHEMA_VERSION


def dumps(obj) -> str:
    return json.dumps(obj, separators=(",", ":"), allow_nan=False)


class Writer:
    """The one thread that writes: operations are queued and each runs in its own transaction."""

    def __init__(self, path: Path, maxsize: int = 10_000):
        self.conn = connect(path)
        migrate(self.conn)
        self.q: queue.Queue = queue.Queue(maxsize)
        self.overflow = 0
        self.failed = 0
        self.written = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="sqlite-writer", daemon=True)
        self._thread.start()

    def submit(self, op: Callable[[sqlite3.Connection], object]) -> concurrent.futures.Future:
        """Queue ``op(conn)``; never blocks (a full queue refuses and counts, so the bus never stalls)."""
        fut: concurrent.futures.Future = concurrent.futures.Future()
        try:
            self.q.put_nowait((op, fut))
        except queue.Full:
            self.overflow += 1
            fut.set_exception(RuntimeError("database writer queue is full"))
        return fut

    def call(self, op: Callable[[sqlite3.Connection], object], timeout: float = 10.0):
        """Run ``op`` on the writer thread and wait for its result (for the HTTP actions)."""
        return self.submit(op).result(timeout)

    def _loop(self) -> None:
        while not (self._stop.is_set() and self.q.empty()):
            try:
                op, fut = self.q.get(timeout=0.2)
            except queue.Empty:
                continue
            try:
                self.conn.execute("BEGIN IMMEDIATE")
                result = op(self.conn)
                self.conn.execute("COMMIT")
                self.written += 1
                fut.set_result(result)
            except BaseException as e:  # one bad record must not stop the writer
                try:
                    self.conn.execute("ROLLBACK")
                except sqlite3.Error:
                    pass
                self.failed += 1
                if self.failed & (self.failed - 1) == 0:
                    log.warning(f"dashboard: write failed (#{self.failed}): {type(e).__name__}: {e}")
                fut.set_exception(e)

    def flush(self, timeout: float = 10.0) -> None:
        self.call(lambda conn: None, timeout)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=10.0)
        self.conn.close()


class Reader:
    """Read-only queries, one connection per thread (sqlite3 connections are not shared safely)."""

    def __init__(self, path: Path):
        self.path = path
        self._local = threading.local()

    @property
    def conn(self) -> sqlite3.Connection:
        c = getattr(self._local, "conn", None)
        if c is None:
            c = self._local.conn = connect(self.path)
            c.execute("PRAGMA query_only=ON")
        return c

    def all(self, sql: str, args=()) -> list[sqlite3.Row]:
        return self.conn.execute(sql, args).fetchall()

    def one(self, sql: str, args=()) -> sqlite3.Row | None:
        return self.conn.execute(sql, args).fetchone()


def now() -> float:
    return time.time()
