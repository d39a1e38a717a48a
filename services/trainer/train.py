"""``rlnav train``: train an agent and write the best model found by the periodic greedy evaluation.

    rlnav train --agent dqn --out models/dqn_default.rlnav --seed 3 --config default     # the shipped model

One process (no Zenoh hop) by default: the loop of services/trainer/loop.py with its own actor.
``--workers K`` runs the same loop as the trainer service, fed by K simulator worker processes over a
private Zenoh router on a free loopback port (or the router of ``--connect``). Every field of
:class:`~rlnav.agent.config.TrainConfig` can be set: ``--set algorithm.lr=3e-4 --set dueling=true
--set encoding.goal_features=true``, or in a YAML file given as ``--config FILE.yaml``
(``--help-config`` lists them).
"""

from __future__ import annotations

import json
import sys
import time

from rlnav import procs
from rlnav.agent import config
from rlnav.agent.config import TrainConfig
from rlnav.runtime import atomic_write, set_torch_threads, stop_on_signals
from services.trainer.files import GuardedRunFiles, RunFiles
from services.trainer.loop import LocalActors, train
from services.trainer.run import Run, new_run_id


def add_arguments(p) -> None:
    config.add_arguments(p)
    p.add_argument("--out", default=None, help="where the best model is written (default: RUN_DIR/best.rlnav)")
    p.add_argument("--run-dir", default=None, help="folder for the episode log and checkpoints (default runs/<run id>)")
    p.add_argument("--workers", type=int, default=0,
                   help="K > 0: K simulator worker processes over Zenoh (default: one process)")
    p.add_argument("--connect", action="append", default=None, metavar="ENDPOINT",
                   help="with --workers: use this Zenoh router instead of starting a private one")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--json", default=None, help="write a summary of the run (evaluations, timings) here")


def _bar(total: int, progress: bool):
    if not progress:
        return None
    from tqdm import tqdm
    return tqdm(total=total, unit="ep", dynamic_ncols=True, file=sys.stderr)


def train_in_process(cfg: TrainConfig, run_id: str, run_dir: str, out: str | None, progress: bool = True,
                     say=print) -> dict:
    """The loop with its own actor in this process; returns the run's summary."""
    set_torch_threads(1)
    files = RunFiles(run_dir, out)
    run = Run(cfg, run_id, files, say=say)
    bar = _bar(cfg.episodes, progress)
    steps = 0
    t0, cpu0 = time.perf_counter(), time.process_time()

    def on_record(rec: dict) -> None:
        nonlocal steps
        if rec["greedy"]:
            return
        steps += rec["length"]
        if bar is not None:
            last = run.evals[-1] if run.evals else None
            greedy = "-" if last is None else f"{last['success']:.0%}/{last['runs']}"
            bar.set_postfix_str(f"{_short(run.stage_name)} eps={rec['epsilon']:.2f} {steps / (time.perf_counter() - t0):.0f} "
                                f"steps/s upd={run.updates} greedy={greedy}", refresh=False)
            bar.update(1)

    actors = LocalActors(cfg, on_record)
    try:
        train(run, actors)
    finally:
        if bar is not None:
            bar.close()
        actors.close()
        run.close()
    wall, cpu = time.perf_counter() - t0, time.process_time() - cpu0
    summary = {"run_id": run_id, "config": cfg.to_dict(), "episodes": run.episodes, "updates": run.updates,
               "transitions": run.transitions, "steps_per_s": round(steps / wall, 1), "wall_s": round(wall, 1),
               "cpu_s": round(cpu, 1), "solved": run.solved, "evals": run.evals, "best": run.best,
               "out": str(files.out)}
    say(f"[rlnav] {run_id}: {run.episodes} episodes, {steps} steps, {run.updates} updates in {wall:.0f} s "
        f"({steps / wall:.0f} steps/s, {cpu:.0f} s CPU); best greedy success {run.best.get('success', 0):.0%} over "
        f"{run.best.get('runs', 0)} runs at episode {run.best.get('episode')}; "
        + (f"solved at episode {run.solved['episode']} ({run.solved['wall_s']:.0f} s)" if run.solved else "not solved")
        + f"; model -> {files.out}")
    return summary


def train_with_workers(cfg: TrainConfig, run_id: str, run_dir: str, out: str | None, workers: int,
                       connect: list[str] | None, progress: bool = True, say=print) -> dict:
    """The trainer service's loop here, K ``rlnav worker`` processes, and a private router unless
    ``connect`` is given; every process started by one :class:`~rlnav.procs.Supervisor`."""
    from rlnav.bus import Bus
    from services.trainer.service import TrainerNode
    set_torch_threads(1)
    with procs.Supervisor(quiet=True) as sup:
        endpoints = list(connect) if connect else [procs.start_router(sup)]
        for k in range(workers):
            sup.start(f"worker{k}", procs.rlnav_argv("worker", "--robot", f"worker{k}", "--exit-when-done",
                                                     *sum((["--connect", e] for e in endpoints), [])), restart=False)
        stop = stop_on_signals()
        files = GuardedRunFiles(run_dir, out, say=say)
        t0 = time.perf_counter()
        with Bus(connect=endpoints) as bus:
            run = Run(cfg, run_id, files, say=say)
            node = TrainerNode(bus, run, say=say)
            bar = _bar(cfg.episodes, progress)

            def on_record(rec: dict) -> None:
                if bar is not None and not rec["greedy"]:
                    alive = sum(w["alive"] for w in node.workers.values())
                    bar.set_postfix_str(f"{_short(run.stage_name)} {run.transitions / (time.perf_counter() - t0):.0f} "
                                        f"transitions/s upd={run.updates} workers={alive}", refresh=False)
                    bar.update(1)

            node.on_record = on_record
            try:
                node.loop(stop)
            finally:
                if bar is not None:
                    bar.close()
                node.close()
        wall = time.perf_counter() - t0
    summary = {"run_id": run_id, "config": cfg.to_dict(), "episodes": run.episodes, "updates": run.updates,
               "transitions": run.transitions, "dropped": run.dropped,
               "transitions_per_s": round(run.transitions / wall, 1), "updates_per_s": round(run.updates / wall, 1),
               "wall_s": round(wall, 1), "solved": run.solved, "evals": run.evals, "best": run.best,
               "out": str(files.out), "workers": node.status()["workers"]}
    say(f"[rlnav] {run_id}: {run.episodes} episodes from {workers} workers, {run.transitions} transitions "
        f"({run.transitions / wall:.0f}/s), {run.updates} updates ({run.updates / wall:.0f}/s) in {wall:.0f} s; "
        f"best greedy success {run.best.get('success', 0):.0%}; model -> {files.out}")
    return summary


def run(args) -> int:
    cfg = config.from_command_line(args, "rlnav train")
    if isinstance(cfg, int):
        return cfg
    run_id = new_run_id(cfg, args.config)
    run_dir = args.run_dir or f"runs/{run_id}"
    if args.workers > 0:
        summary = train_with_workers(cfg, run_id, run_dir, args.out, args.workers, args.connect,
                                     progress=not args.no_progress)
    else:
        summary = train_in_process(cfg, run_id, run_dir, args.out, progress=not args.no_progress)
    if args.json:
        atomic_write(args.json, json.dumps(summary, indent=1))
    return 0


def _short(stage: str) -> str:
    """A stage as the progress bar shows it: a long comma list by its first item and how many more."""
    items = stage.split(",")
    return stage if len(items) <= 2 else f"{items[0]}+{len(items) - 1} more"
