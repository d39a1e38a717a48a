"""``rlnav bench NAME``: the benchmarks, each printing its figures.

Each benchmark lives beside what it measures (``services/<x>/bench.py``) and exposes
``add_arguments(parser)`` and ``run(args)``; this module only dispatches.
"""

from __future__ import annotations

import importlib
import sys

BENCHES: dict[str, tuple[str, str]] = {
    "sim": ("services.sim.bench", "simulator steps per second in one process, with a profile"),
    "loop": ("services.sim.bench", "lockstep loop over Zenoh (peer to peer, through the router) and real-time latency"),
    "train": ("services.trainer.bench", "sample efficiency, SB3 comparison, trainer throughput"),
    "planner": ("services.planner.bench", "decision time per plugin and scan-to-cmd_vel latency"),
    "dashboard": ("services.dashboard.bench", "dashboard ingest rate and read latency"),
    "soak": ("rlnav.soak", "rlnav up with sim workers for M minutes: memory, episode rate, drops"),
    "fleet": ("rlnav.fleet", "rlnav up --robots N for N = 1, 4, 8, 16: each robot's control rate, latency, drops"),
}


def add_arguments(p) -> None:
    sub = p.add_subparsers(dest="bench", metavar="BENCH")
    sub.required = True
    for name, (module, help_) in BENCHES.items():
        bp = sub.add_parser(name, help=help_, description=help_)
        bp.set_defaults(_bench_module=module)
        try:
            mod = importlib.import_module(module)
        except ImportError as e:
            bp.set_defaults(_bench_missing=str(e))
            continue
        getattr(mod, f"add_{name}_arguments", mod.add_arguments)(bp)


def _between_bars(out):
    """``out`` for print() while a bench's bar (rlnav.log.progress, on stderr) may show: each line is
    written with the bar cleared and drawn again after it, not across it on a terminal."""
    from tqdm.contrib import DummyTqdmFile

    class Lines(DummyTqdmFile):
        # tqdm clears the bars on stderr for a write to stdout only when both are sys.stdout/sys.stderr
        def __eq__(self, other):
            return self._wrapped == getattr(other, "_wrapped", other)
        __hash__ = object.__hash__

    return Lines(out)


def run(args) -> int:
    if getattr(args, "_bench_missing", None):
        print(f"rlnav bench {args.bench}: not available ({args._bench_missing})")
        return 2
    mod = importlib.import_module(args._bench_module)
    out = sys.stdout
    try:
        sys.stdout = _between_bars(out)
    except ImportError:         # no tqdm, no bar
        pass
    try:
        return int(getattr(mod, f"run_{args.bench}", mod.run)(args) or 0)
    finally:
        sys.stdout = out
