"""``rlnav up``: the whole system on this machine, as separate processes on loopback (``make up``).

A router; lockstep sim workers feeding the trainer; one real-time robot (``robot0``) driving the paper's
scenarios in turn, driven by the planner with the trainer's latest weights; and the dashboard at
http://127.0.0.1:8000. A process that dies is restarted and resumes from what it saved. Ctrl-C stops
them all.

``--robots N`` runs robot0 .. robot<N-1>, each with its own sim and planner process, on the one router
(the dashboard finds them on the bus). robot0 is started exactly as with one robot; robot<i> starts
``--scenarios`` at its i-th, so the robots are not all in the same world at once.

``--world FILE`` puts them all in one world instead: one sim process hosts robot0 .. robot<N-1> in
that scenario (its ``robots`` section gives each its start and goals; docs/scenarios.md), each an
obstacle in the others' lidar; each robot keeps its own planner process.
"""

from __future__ import annotations

import importlib.util
import os
import sys

from rlnav.procs import Supervisor, rlnav_argv, wait_port
from rlnav.runtime import stop_on_signals
from rlnav.resources import MODELS_DIR
from rlnav.scenario import PAPER_SCENARIOS, load_scenario
import logging

log = logging.getLogger("rlnav.up")

SHIPPED_MODEL = MODELS_DIR / "dqn_default.rlnav"


def add_arguments(p) -> None:
    p.add_argument("--listen", default="tcp/127.0.0.1:7447", help="the router's endpoint")
    p.add_argument("--port", type=int, default=8000, help="dashboard port (on 127.0.0.1)")
    p.add_argument("--workers", type=int, default=2, help="lockstep sim workers feeding the trainer")
    p.add_argument("--agent", default="dqn", choices=("dqn", "qlearning"), help="agent to train")
    p.add_argument("--episodes", type=int, default=None, help="training episodes (default: the config's)")
    p.add_argument("--pretrained", action="store_true",
                   help="start from the shipped model (drives well from the first minute)")
    p.add_argument("--no-train", action="store_true", help="no trainer or workers: the planner drives the model")
    p.add_argument("--planner", default=None, help="planner plugin of the robots (default: the agent)")
    p.add_argument("--scenarios", default=",".join(PAPER_SCENARIOS), help="the robots' scenarios, in turn")
    p.add_argument("--data", default="runs/up", help="folder for checkpoints, logs and the database")
    p.add_argument("--lockstep-robot", action="store_true", help="drive the robots in lockstep (tests)")
    # a string, checked in run(): bad input gets one line, not argparse's usage
    p.add_argument("--robots", default="1", metavar="N", help="simulated robots robot0..robot<N-1> (default 1)")
    p.add_argument("--world", default=None, metavar="SCENARIO",
                   help="all the robots in this one world (a scenario with a 'robots' section, such as "
                        "scenarios/warehouse.yaml), in one sim; in place of --scenarios")


def robot_count(text: str) -> int:
    """``--robots``: an integer of at least 1, else ValueError with the one line to print."""
    try:
        n = int(text)
    except ValueError:
        n = 0
    if n < 1:
        raise ValueError(f"--robots must be an integer of 1 or more, not {text!r}")
    return n


def robot_names(n: int) -> list[str]:
    return [f"robot{i}" for i in range(n)]


def child_name(command: str, robot: str) -> str:
    """The supervisor's name of a robot's process (its log file): robot0's keep the one-robot names."""
    return command if robot == "robot0" else f"{command}-{robot}"


def robot_children(args, conn: list[str], model: str | None, n: int) -> list[tuple[str, list[str]]]:
    """(name, rlnav argv) of each robot's sim and planner; with ``--world``, the one sim of them all first."""
    scenarios = args.scenarios.split(",")
    planner = args.planner or args.agent
    out = []
    if args.world:
        sim = ["sim", "--scenario", args.world, "--robots", ",".join(robot_names(n)), *conn]
        out.append(("sim", sim + ["--lockstep"] if args.lockstep_robot else sim))
    for i, robot in enumerate(robot_names(n)):
        if not args.world:
            k = i % len(scenarios)
            sim = ["sim", "--scenario", ",".join(scenarios[k:] + scenarios[:k]), "--robot", robot, *conn]
            if args.lockstep_robot:
                sim.append("--lockstep")
            out.append((child_name("sim", robot), sim))
        if _have("services.planner.service"):
            # the sim's own profile: a TURTLEBOT3_MODEL in the shell is for a real robot, not this sim
            pargs = ["planner", "--planner", planner, "--robot", robot, "--profile", "burger_sim", *conn]
            if model and planner == "dqn":        # the shipped model is a DQN's: no other plugin takes it
                pargs += ["--model", model]
            if args.lockstep_robot:
                pargs.append("--lockstep")
            out.append((child_name("planner", robot), pargs))
    return out


def check_world(path: str, n: int) -> None:
    """``--world``: ValueError with the one line to print unless the file holds ``n`` robots (checked
    here, so that a bad file is one line, not a sim restarted over and over)."""
    load_scenario(path).check_places(n)


def _have(module: str) -> bool:
    return importlib.util.find_spec(module) is not None


def run(args) -> int:
    try:
        n = robot_count(args.robots)
        if args.world:
            check_world(args.world, n)
    except ValueError as e:
        print(f"rlnav up: {e}", file=sys.stderr)
        return 2
    stop = stop_on_signals()
    ep = args.listen
    os.makedirs(args.data, exist_ok=True)
    logs = os.path.join(args.data, "logs")
    conn = ["--connect", ep]
    model = str(SHIPPED_MODEL) if (args.pretrained or args.no_train) and SHIPPED_MODEL.exists() else None
    with Supervisor(log_dir=logs) as sup:
        sup.start("router", rlnav_argv("router", "--listen", ep))
        wait_port(int(ep.rsplit(":", 1)[1]))
        if _have("services.dashboard.service"):
            sup.start("dashboard", rlnav_argv("dashboard", "--port", str(args.port),
                                              "--db", os.path.join(args.data, "dashboard.sqlite"), *conn))
        if not args.no_train and _have("services.trainer.service"):
            targs = ["trainer", "--agent", args.agent, "--run-dir", os.path.join(args.data, "trainer"), *conn]
            if model:
                targs += ["--init-model", model]
            if args.episodes is not None:
                targs += ["--episodes", str(args.episodes)]
            sup.start("trainer", rlnav_argv(*targs))
            for i in range(args.workers):
                sup.start(f"worker{i}", rlnav_argv("worker", "--robot", f"worker{i}", "--seed", str(1000 * (i + 1)),
                                                    *conn))
        for name, argv in robot_children(args, conn, model, n):
            sup.start(name, rlnav_argv(*argv))
        names = ", ".join(c.name for c in sup.children)
        log.info(f"running: {names}")
        log.info(f"dashboard: http://127.0.0.1:{args.port}  logs: {logs}  (Ctrl-C stops everything)")
        while not stop.is_set():
            sup.poll()
            stop.wait(0.5)
        log.info("stopping...")
    return 0
