"""``rlnav up``: the whole system on this machine, as separate processes on loopback (``make up``).

A router; lockstep sim workers feeding the trainer; one real-time robot (``robot0``) driving the paper's
scenarios in turn, driven by the planner with the trainer's latest weights; and the dashboard at
http://127.0.0.1:8000. A process that dies is restarted and resumes from what it saved. Ctrl-C stops
them all.
"""

from __future__ import annotations

import importlib.util
import os
import time

from rlnav.procs import Supervisor, rlnav_argv, wait_port
from rlnav.runtime import stop_on_signals
from rlnav.scenario import PAPER_SCENARIOS, SCENARIO_DIR
import logging

log = logging.getLogger("rlnav.up")

SHIPPED_MODEL = SCENARIO_DIR.parent / "models" / "dqn_default.rlnav"


def add_arguments(p) -> None:
    p.add_argument("--listen", default="tcp/127.0.0.1:7447", help="the router's endpoint")
    p.add_argument("--port", type=int, default=8000, help="dashboard port (on 127.0.0.1)")
    p.add_argument("--workers", type=int, default=2, help="lockstep sim workers feeding the trainer")
    p.add_argument("--agent", default="dqn", choices=("dqn", "qlearning"), help="agent to train")
    p.add_argument("--episodes", type=int, default=None, help="training episodes (default: the config's)")
    p.add_argument("--pretrained", action="store_true",
                   help="start from the shipped model (drives well from the first minute)")
    p.add_argument("--no-train", action="store_true", help="no trainer or workers: the planner drives the model")
    p.add_argument("--planner", default=None, help="planner plugin of robot0 (default: the agent)")
    p.add_argument("--scenarios", default=",".join(PAPER_SCENARIOS), help="robot0's scenarios, in turn")
    p.add_argument("--data", default="runs/up", help="folder for checkpoints, logs and the database")
    p.add_argument("--lockstep-robot", action="store_true", help="drive robot0 in lockstep (tests)")


def _have(module: str) -> bool:
    return importlib.util.find_spec(module) is not None


def run(args) -> int:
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
        sim = ["sim", "--scenario", args.scenarios, "--robot", "robot0", *conn]
        if args.lockstep_robot:
            sim.append("--lockstep")
        sup.start("sim", rlnav_argv(*sim))
        if _have("services.planner.service"):
            planner = args.planner or args.agent
            pargs = ["planner", "--planner", planner, "--robot", "robot0", *conn]
            if model and planner == "dqn":        # the shipped model is a DQN's: no other plugin takes it
                pargs += ["--model", model]
            if args.lockstep_robot:
                pargs.append("--lockstep")
            sup.start("planner", rlnav_argv(*pargs))
        names = ", ".join(c.name for c in sup.children)
        log.info(f"running: {names}")
        log.info(f"dashboard: http://127.0.0.1:{args.port}  logs: {logs}  (Ctrl-C stops everything)")
        while not stop.is_set():
            sup.poll()
            stop.wait(0.5)
        log.info("stopping...")
    return 0
