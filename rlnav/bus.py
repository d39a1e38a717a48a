"""The shared Zenoh bus: sessions from explicit endpoints, publishers, and non-blocking inboxes.

Every service opens its session here (the keys are in :mod:`rlnav.protocol`). Multicast scouting is off
everywhere: endpoints are explicit (``--connect``, ``--listen``, or ``RLNAV_CONNECT``). Zenoh runs
subscriber callbacks on its own threads, which they share, so our callbacks only copy the payload into
a bounded queue; the service's own thread decodes and acts on it (see :class:`Inbox`).
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import queue
import threading
import time
from typing import Callable

import zenoh

from rlnav import messages as msg
from rlnav.protocol import TrainerKeys
from rlnav.runtime import stopping
from rlnav.log import log

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"


# ---------------------------------------------------------------- sessions


def make_config(connect=(), listen=(), mode: str = "client", config_file: str | None = None,
                wait_s: float | None = None) -> zenoh.Config:
    """Services default to client mode: everything goes through the router they connect to, and a
    client reconnects by itself when the router restarts. Peer mode (with ``--listen``) is for direct
    peer-to-peer links, as in ``rlnav bench loop``.

    A Zenoh config file (``--zenoh-config``, else $RLNAV_ZENOH_CONFIG) is the base when given: TLS,
    access control, authentication, a router's links to other routers (examples in ``deploy/zenoh/``);
    the mode and the endpoints given here replace its own (endpoints only when some are given)."""
    path = config_file or os.environ.get("RLNAV_ZENOH_CONFIG")
    conf = zenoh.Config.from_file(path) if path else zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    if connect or not path:
        conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
    if listen or not path:
        conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
    conf.insert_json5("scouting/multicast/enabled", "false")
    if mode == "client":
        # Wait for a router that is not up yet (compose starts containers in any order) instead of
        # failing at once (``wait_s`` bounds the wait); once connected, a client reconnects by itself
        # when the router restarts.
        conf.insert_json5("connect/timeout_ms", "-1" if wait_s is None else str(int(wait_s * 1000)))
    return conf


def open_session(make_conf, endpoints, wait_s: float | None = None) -> zenoh.Session:
    """Open a session from ``make_conf(wait_s)``. A client with no bound waits for its router in
    2-second tries, saying so every few tries, and gives up when the process is asked to stop
    (SIGINT/SIGTERM), so a service that waits still stops cleanly."""
    if wait_s is not None:
        return zenoh.open(make_conf(wait_s))
    tries = 0
    while True:
        try:
            return zenoh.open(make_conf(2.0))
        except zenoh.ZError:
            tries += 1
            if stopping():
                raise SystemExit("[rlnav] stopped while waiting for a Zenoh router") from None
            if tries % 3 == 1:
                log.info(f"waiting for a Zenoh router at {', '.join(endpoints) or '(none)'}")


def add_bus_args(p: argparse.ArgumentParser, robot: bool = True) -> None:
    """The connection options every service takes (one shared parser, like zenoh's examples)."""
    p.add_argument("--connect", action="append", default=None, metavar="ENDPOINT",
                   help=f"Zenoh endpoint to connect to (repeatable; default $RLNAV_CONNECT or {DEFAULT_ENDPOINT})")
    p.add_argument("--listen", action="append", default=[], metavar="ENDPOINT",
                   help="Zenoh endpoint to listen on as well (repeatable)")
    p.add_argument("--mode", choices=("peer", "client"), default="client",
                   help="Zenoh session mode (client: through the router; peer: direct links, needs --listen)")
    p.add_argument("--zenoh-config", default=None, metavar="FILE",
                   help="Zenoh config file for TLS, access control, auth (default $RLNAV_ZENOH_CONFIG; deploy/zenoh/)")
    if robot:
        p.add_argument("--robot", default="robot0", help="robot name, the <robot> of rlnav/<robot>/...")


def connect_endpoints(args_connect) -> list[str]:
    if args_connect:
        return list(args_connect)
    env = os.environ.get("RLNAV_CONNECT")
    return [e.strip() for e in env.split(",") if e.strip()] if env else [DEFAULT_ENDPOINT]


def max_payload_bytes(key: str) -> int:
    """The largest payload a subscriber of ``key`` copies out of Zenoh: what its decoder accepts."""
    return msg.MAX_MODEL_BYTES if key == TrainerKeys.weights else msg.MAX_PAYLOAD_BYTES


class Inbox:
    """A bounded queue of samples filled by a Zenoh callback that never blocks.

    ``keep_latest`` drops the oldest sample when full (state topics); otherwise the newest is dropped
    and counted (queues whose consumer must see the backlog, like transitions). A payload above
    ``max_bytes`` is refused before it is copied (a flood of huge garbage costs no copy and no decode).
    With ``decode``, items come out decoded, on the consumer's thread; a payload it refuses (any
    ``ValueError``) is skipped. Refused payloads are reported to ``on_drop(key, error)``. Items are
    ``(key, payload)``; ``stamped`` adds the ``time.monotonic()`` of the sample's arrival (a consumer
    that ages data by arrival, not by when it got round to reading it)."""

    def __init__(self, maxsize: int = 64, keep_latest: bool = True, max_bytes: int = msg.MAX_PAYLOAD_BYTES,
                 on_drop: Callable[[str, Exception], None] | None = None, stamped: bool = False,
                 decode: Callable[[bytes], object] | None = None):
        self.q: queue.Queue = queue.Queue(maxsize)
        self.keep_latest = keep_latest
        self.stamped = stamped
        self.max_bytes, self.on_drop, self.decode = max_bytes, on_drop, decode
        self.overflow = self.oversized = 0

    def _put(self, sample: zenoh.Sample) -> None:
        size = len(sample.payload)
        if size > self.max_bytes:
            self.oversized += 1
            self._dropped(str(sample.key_expr), ValueError(f"payload of {size} bytes exceeds {self.max_bytes}"))
            return
        item = (str(sample.key_expr), sample.payload.to_bytes())
        if self.stamped:
            item += (time.monotonic(),)
        while True:
            try:
                self.q.put_nowait(item)
                return
            except queue.Full:
                self.overflow += 1
                if not self.keep_latest:
                    return
                try:
                    self.q.get_nowait()
                except queue.Empty:
                    pass

    def _dropped(self, key: str, err: Exception) -> None:
        if self.on_drop is not None:
            self.on_drop(key, err)

    def _decoded(self, item: tuple) -> tuple | None:
        if self.decode is None:
            return item
        key, payload, *rest = item
        try:
            return (key, self.decode(payload), *rest)
        except ValueError as e:
            self._dropped(key, e)
            return None

    def get(self, timeout: float | None = None):
        """The next item, or None after ``timeout`` seconds."""
        end = None if timeout is None else time.monotonic() + timeout
        while True:
            try:
                item = self.q.get(timeout=None if end is None else max(0.0, end - time.monotonic()))
            except queue.Empty:
                return None
            item = self._decoded(item)
            if item is not None:
                return item

    def _take(self) -> list:
        out = []
        while True:
            try:
                out.append(self.q.get_nowait())
            except queue.Empty:
                return out

    def drain(self) -> list:
        """Every item queued, oldest first."""
        return [d for d in map(self._decoded, self._take()) if d is not None]

    def latest(self) -> list:
        """The newest item of each key that decodes, for state topics: older ones are superseded and
        not decoded at all (a flood of scans costs one decode per key)."""
        by_key: dict[str, list] = {}
        for item in self._take():
            by_key.setdefault(item[0], []).append(item)
        out = []
        for items in by_key.values():
            item = next((d for d in map(self._decoded, reversed(items)) if d is not None), None)
            if item is not None:
                out.append(item)
        return out


class Bus:
    """One Zenoh session with publishers, inboxes and counters of dropped (malformed) messages."""

    def __init__(self, connect=(), listen=(), mode: str = "client", config_file: str | None = None,
                 wait_s: float | None = None):
        """``wait_s``: how long a client waits for its router (None: until it answers)."""
        conf = lambda w: make_config(connect, listen, mode, config_file, w)  # noqa: E731
        self.session = open_session(conf, connect, wait_s if mode == "client" else 0)
        self._pubs: dict[tuple[str, bool, bool], zenoh.Publisher] = {}
        self._pubs_lock = threading.Lock()
        self._subs: list = []
        self._inboxes: list[tuple[str, Inbox]] = []
        self._threads: list[threading.Thread] = []
        self.dropped: collections.Counter = collections.Counter()
        self.closed = threading.Event()

    @classmethod
    def from_args(cls, args) -> "Bus":
        return cls(connect=connect_endpoints(args.connect), listen=args.listen, mode=args.mode,
                   config_file=getattr(args, "zenoh_config", None))

    def put(self, key: str, payload: bytes, reliable: bool = False, urgent: bool = False) -> None:
        """Publish on ``key``. Streams (scan, odom, cmd_vel) drop a sample rather than queue behind a
        slow link (``CongestionControl.DROP``, express); ``reliable`` records that must not be lost
        (episode events and records, status, evaluation results, weights) block instead; ``urgent``
        commands from people (an e-stop, a goal) block too, unbatched, at Zenoh's real-time priority."""
        self._publisher(key, reliable, urgent).put(payload)

    def listened(self, key: str) -> bool:
        """Whether any subscriber matches ``key``'s stream now (Zenoh's matching status), so that a
        sample no one would receive is neither made nor sent."""
        return self._publisher(key, False, False).matching_status.matching

    def _publisher(self, key: str, reliable: bool, urgent: bool) -> zenoh.Publisher:
        kind = (key, reliable or urgent, urgent)
        pub = self._pubs.get(kind)
        if pub is None:
            with self._pubs_lock:   # services publish from several threads
                pub = self._pubs.get(kind)
                if pub is None:
                    cc = zenoh.CongestionControl.BLOCK if reliable or urgent else zenoh.CongestionControl.DROP
                    prio = zenoh.Priority.REAL_TIME if urgent else zenoh.Priority.DATA
                    pub = self._pubs[kind] = self.session.declare_publisher(
                        key, express=urgent or not reliable, congestion_control=cc, priority=prio)
        return pub

    def inbox(self, key: str, maxsize: int = 64, keep_latest: bool = True, remote_only: bool = False,
              stamped: bool = False, decode: Callable[[bytes], object] | None = None) -> Inbox:
        """Samples of ``key`` queued for our own thread (:class:`Inbox`); ``remote_only`` ignores this
        session's own puts. A payload refused (too big, or by ``decode``) is counted in ``dropped``."""
        box = Inbox(maxsize, keep_latest, max_payload_bytes(key), self.count_drop, stamped=stamped, decode=decode)
        origin = zenoh.Locality.REMOTE if remote_only else zenoh.Locality.ANY
        self._subs.append(self.session.declare_subscriber(key, box._put, allowed_origin=origin))
        self._inboxes.append((key, box))
        return box

    def overflowed(self) -> dict[str, int]:
        """Samples discarded unread because an inbox was full (a flood, a slow consumer), by key."""
        out: collections.Counter = collections.Counter()
        for key, box in self._inboxes:
            out[key] += box.overflow
        return {k: n for k, n in out.items() if n}

    def on(self, key: str, decode: Callable[[bytes], object], handle: Callable[[str, object], None],
           maxsize: int = 64, keep_latest: bool = True) -> None:
        """``handle(key, message)`` for each sample of ``key`` that ``decode`` accepts, on a thread of
        our own: an inbox read for us."""
        box = self.inbox(key, maxsize, keep_latest, decode=decode)

        def loop():
            while not self.closed.is_set():
                item = box.get(timeout=0.2)
                if item is not None:
                    handle(*item)

        t = threading.Thread(target=loop, name=f"bus:{key}", daemon=True)
        t.start()
        self._threads.append(t)

    def serve_latest(self, key: str, latest: Callable[[], bytes | None]) -> None:
        """Answer a ``get`` on ``key`` with ``latest()``, the payload last published there (nothing while
        it is None), so that a late joiner asks for the state instead of waiting for it to be sent again."""
        def reply(query: zenoh.Query) -> None:
            payload = latest()
            if payload is not None:
                query.reply(key, payload)

        self._subs.append(self.session.declare_queryable(key, reply))

    def get_latest(self, key: str, timeout: float = 1.0) -> list[tuple[str, bytes]]:
        """``(key, payload)`` of each answer to a ``get`` on ``key`` within ``timeout`` seconds (``[]``
        when none answers); a payload too big for ``key`` is counted as dropped, like a sample's."""
        out, limit = [], max_payload_bytes(key)
        for reply in self.session.get(key, timeout=timeout):
            if reply.ok is None:
                continue
            k = str(reply.ok.key_expr)
            if len(reply.ok.payload) > limit:
                self.count_drop(k, ValueError(f"payload of {len(reply.ok.payload)} bytes exceeds {limit}"))
            else:
                out.append((k, reply.ok.payload.to_bytes()))
        return out

    def count_drop(self, key: str, err: Exception) -> None:
        self.dropped[key] += 1
        n = self.dropped[key]
        if n & (n - 1) == 0:  # log the 1st, 2nd, 4th, 8th... so a flood cannot flood the log
            log.warning(f"dropped malformed message on {key} (#{n}): {err}")

    def close(self) -> None:
        self.closed.set()
        for t in self._threads:
            t.join(timeout=1.0)
        try:
            self.session.close()
        except Exception:
            pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def declare_token(self, key: str) -> None:
        """A Zenoh liveliness token on ``key``: subscribers of it (:meth:`liveliness`) see this session
        alive until it closes or its process dies, and again after a router restart."""
        self._subs.append(self.session.liveliness().declare_token(key))

    def liveliness(self, key_expr: str, maxsize: int = 1024) -> queue.Queue:
        """The liveliness tokens of ``key_expr`` as ``(key, alive)`` items for our own thread: those
        alive now first, then each that appears (True) or goes away (False)."""
        events: queue.Queue = queue.Queue(maxsize)

        def put(sample: zenoh.Sample) -> None:
            try:
                events.put_nowait((str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT))
            except queue.Full:
                self.count_drop(key_expr, ValueError("liveliness events queue full"))

        self._subs.append(self.session.liveliness().declare_subscriber(key_expr, put, history=True))
        return events


def run_router(listen=(DEFAULT_ENDPOINT,), stop: threading.Event | None = None, connect=()) -> None:
    """A Zenoh router in this process (a zenoh-python session in router mode) until ``stop`` is set,
    linked to the routers of ``connect``."""
    session = zenoh.open(make_config(connect=connect, listen=listen, mode="router"))
    log.info(f"router listening on {', '.join(listen)}" + (f", linked to {', '.join(connect)}" if connect else ""))
    try:
        while not (stop and stop.is_set()):
            time.sleep(0.2)
    finally:
        session.close()
