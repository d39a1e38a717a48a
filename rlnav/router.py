"""``rlnav router``: a Zenoh router in this process (zenoh-python session in router mode)."""

from __future__ import annotations

from rlnav.bus import DEFAULT_ENDPOINT, run_router
from rlnav.runtime import stop_on_signals


def add_arguments(p) -> None:
    p.add_argument("--listen", action="append", default=None, metavar="ENDPOINT",
                   help=f"endpoint to listen on (repeatable; default {DEFAULT_ENDPOINT})")


def run(args) -> int:
    run_router(args.listen or [DEFAULT_ENDPOINT], stop_on_signals())
    return 0
