"""``rlnav router``: a Zenoh router in this process (zenoh-python session in router mode)."""

from __future__ import annotations

from rlnav.bus import DEFAULT_ENDPOINT, run_router
from rlnav.runtime import stop_on_signals


def add_arguments(p) -> None:
    p.add_argument("--listen", action="append", default=None, metavar="ENDPOINT",
                   help=f"endpoint to listen on (repeatable; default {DEFAULT_ENDPOINT})")
    # not $RLNAV_CONNECT: that names the router the services use, often this one
    p.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                   help="another router to link to, whose clients then reach this one's (repeatable)")


def run(args) -> int:
    run_router(args.listen or [DEFAULT_ENDPOINT], stop_on_signals(), connect=args.connect)
    return 0
