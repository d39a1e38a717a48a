"""``python -m rlnav.health TARGET``: the containers' healthcheck (the image has no curl), exit 0 when up.

TARGET is ``http://HOST:PORT/PATH`` (a GET answered 200: the dashboard's ``/api/health``), ``tcp/HOST:PORT``
(a Zenoh router that opens a client session, so it speaks Zenoh rather than only accepting a TCP
connection) or ``tls/HOST:PORT`` (its port accepts a connection: a TLS session needs a certificate of
the router's CA, which the router's own container does not hold).
"""

from __future__ import annotations

import socket
import sys
import urllib.request

TIMEOUT_S = 3.0


def probe(target: str, timeout_s: float = TIMEOUT_S) -> str | None:
    """None when ``target`` is up, else why not (one line)."""
    try:
        if target.startswith(("http://", "https://")):
            with urllib.request.urlopen(target, timeout=timeout_s) as r:
                return None if r.status == 200 else f"HTTP {r.status}"
        proto, _, addr = target.partition("/")
        if proto == "tls":
            host, _, port = addr.rpartition(":")
            socket.create_connection((host, int(port)), timeout_s).close()
            return None
        if proto == "tcp":
            import zenoh

            from rlnav.bus import make_config
            zenoh.open(make_config(connect=[target], mode="client", wait_s=timeout_s)).close()
            return None
        return f"unknown target {target!r} (http://..., tcp/HOST:PORT or tls/HOST:PORT)"
    except Exception as e:  # any failure is the answer: down
        return f"{type(e).__name__}: {e}"


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 1:
        print("usage: python -m rlnav.health http://HOST:PORT/PATH | tcp/HOST:PORT | tls/HOST:PORT", file=sys.stderr)
        return 2
    why = probe(args[0])
    if why:
        print(f"{args[0]}: down: {why}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
