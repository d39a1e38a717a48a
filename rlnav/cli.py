"""The one command-line entry point, ``rlnav``.

Each subcommand lives in the module that implements it, which exposes ``add_arguments(parser)`` and
``run(args) -> int``; this file only lists them, so importing the CLI costs nothing (torch, pybullet
and FastAPI load only for the command that needs them).
"""

from __future__ import annotations

import argparse
import importlib
import sys

from rlnav import __version__
from rlnav.log import ENV, LEVELS, setup

# name -> (module, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "up": ("rlnav.up", "start router, sim, planner, trainer and dashboard on this machine"),
    "router": ("rlnav.router", "a Zenoh router (zenoh-python session in router mode)"),
    "acl": ("rlnav.acl", "write the robot-facing TLS router's config with access control for N robots"),
    "sim": ("services.sim.service", "the PyBullet simulator on the bus"),
    "planner": ("services.planner.service", "the local planner server on the bus"),
    "trainer": ("services.trainer.service", "the replay-buffer trainer fed by sim workers over Zenoh"),
    "worker": ("services.trainer.worker", "a simulator worker that feeds the trainer"),
    "dashboard": ("services.dashboard.service", "REST API and web page (FastAPI + SQLite)"),
    "bridge": ("services.bridges.cli", "hardware bridges: ros1 | ros2"),
    "train": ("services.trainer.train", "train an agent on this machine and write the best model"),
    "eval": ("services.planner.evaluate", "evaluate a planner on a scenario (sim and planner over Zenoh)"),
    "export": ("rlnav.export", "write a DQN model as an ONNX model (--onnx)"),
    "bench": ("rlnav.bench", "benchmarks, each printing its figures"),
    "worlds": ("rlnav.worlds.cli", "write worlds of a family (clutter, corridors, rooms...) as scenario files"),
}
# What a plain `pip install rlnav` (a robot's) leaves out: the module -> the extra of pyproject.toml
# that brings it, named in the one line a command lacking it prints.
EXTRA_OF = {"pybullet": "sim", "shapely": "sim", "gymnasium": "sim", "tqdm": "sim", "matplotlib": "sim",
            "torch": "train", "fastapi": "dashboard", "uvicorn": "dashboard", "pydantic_settings": "dashboard",
            "onnx": "onnx", "onnxruntime": "onnx", "rosbags": "ros2"}


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="rlnav", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for name, (module, help_) in COMMANDS.items():
        p = sub.add_parser(name, help=help_, description=help_)
        p.add_argument("--log-level", default=None, choices=LEVELS,
                       help=f"what to log: {', '.join(LEVELS)} (default ${ENV}, else info)")
        if only is None or name == only:
            mod = importlib.import_module(module)
            mod.add_arguments(p)
            p.set_defaults(_run=mod.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    only = argv[0] if argv and argv[0] in COMMANDS else None
    if only is None and argv and not argv[0].startswith("-"):
        known = ", ".join(COMMANDS)
        print(f"rlnav: unknown command {argv[0]!r}; known: {known}", file=sys.stderr)
        return 2
    try:
        parser = build_parser(only) if only else _help_parser()
        args = parser.parse_args(argv)
        try:
            setup(args.log_level)
        except ValueError as e:
            print(f"rlnav: ${ENV}: {e}", file=sys.stderr)
            return 2
        return int(args._run(args) or 0)
    except KeyboardInterrupt:
        return 130
    except ModuleNotFoundError as e:
        extra = EXTRA_OF.get((e.name or "").split(".")[0])
        if extra is None:
            raise
        print(f"rlnav {only}: needs {e.name}, which this install lacks: pip install 'rlnav[{extra}]'", file=sys.stderr)
        return 2


def _help_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="rlnav", description="rlnav: RL local planner for mobile robots over Zenoh")
    parser.add_argument("--version", action="version", version=f"rlnav {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for name, (_, help_) in COMMANDS.items():
        sub.add_parser(name, help=help_)
    return parser


if __name__ == "__main__":
    sys.exit(main())
