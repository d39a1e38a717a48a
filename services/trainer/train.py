"""``rlnav train``: train an agent and write the best model found by the periodic greedy evaluation.

    rlnav train --agent dqn --out models/dqn_default.rlnav --seed 3 --config default     # the shipped model

One process (no Zenoh hop) by default: an :class:`~services.trainer.learning.Actor` feeds a
:class:`~services.trainer.learning.Learner` step by step. ``--workers K`` runs the same learner as the
trainer service with K simulator workers in their own processes over a private Zenoh router on a free
loopback port (or the router of ``--connect``). Any field of
:class:`~rlnav.agent.config.TrainConfig` can be overridden: ``--set lr=3e-4 --set dueling=true
--set encoding.goal_features=true --set reward.goal_reward=20`` (``--help-config`` lists them).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
import uuid

from rlnav.agent.config import TrainConfig, field_docs, preset
from rlnav.agent.encoding import EncodingConfig
from rlnav.agent.reward import RewardConfig


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--agent", choices=("dqn", "qlearning"), default="dqn", help="the agent to train")
    p.add_argument("--episodes", type=int, default=None, help="training episodes (default: the config's)")
    p.add_argument("--out", default=None, help="where the best model is written (default: RUN_DIR/best.rlnav)")
    p.add_argument("--workers", type=int, default=0,
                   help="K > 0: K simulator worker processes over Zenoh (default: one process)")
    p.add_argument("--connect", action="append", default=None, metavar="ENDPOINT",
                   help="with --workers: use this Zenoh router instead of starting a private one")
    p.add_argument("--seed", type=int, default=None, help="seed (default: the config's, 0)")
    p.add_argument("--config", default="default", choices=("default", "paper"),
                   help="named configuration (rlnav/agent/config.py; default: default)")
    p.add_argument("--run-dir", default=None, help="folder for the episode log and checkpoints (default runs/<run id>)")
    p.add_argument("--stop-at-target", action="store_true",
                   help="stop once the full greedy evaluation reaches target_success")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--json", default=None, help="write a summary of the run (evaluations, timings) here")
    p.add_argument("--help-config", action="store_true", help="list the configuration fields and exit")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="FIELD=VALUE",
                   help="override a configuration field, e.g. --set lr=3e-4 --set encoding.goal_features=true "
                        "(repeatable; --help-config lists the fields)")


def apply_overrides(cfg: TrainConfig, items: list[str]) -> TrainConfig:
    """``FIELD=VALUE`` items (``encoding.goal_features=true``) onto a configuration."""
    top = {f.name: f for f in dataclasses.fields(TrainConfig)}
    changes: dict = {}
    sub: dict = {"encoding": {}, "reward": {}}
    for item in items:
        if "=" not in item:
            raise ValueError(f"expected FIELD=VALUE, got {item!r}")
        k, v = item.split("=", 1)
        name = k.strip().lstrip("-").replace("-", "_")
        if "." in name:
            part, fld = name.split(".", 1)
            if part not in sub:
                raise ValueError(f"unknown field {name!r}")
            cls = EncodingConfig if part == "encoding" else RewardConfig
            f = {x.name: x for x in dataclasses.fields(cls)}.get(fld)
            if f is None:
                raise ValueError(f"unknown field {name!r}")
            sub[part][fld] = _parse(v, getattr(getattr(cfg, part), fld))
        elif name in top:
            changes[name] = _parse(v, getattr(cfg, name))
        else:
            raise ValueError(f"unknown configuration field {name!r} (see --help-config)")
    for part, kv in sub.items():
        if kv:
            changes[part] = dataclasses.replace(getattr(cfg, part), **kv)
    return dataclasses.replace(cfg, **changes)


def _parse(text: str, current):
    if isinstance(current, bool):
        if text.lower() in ("1", "true", "yes", "on"):
            return True
        if text.lower() in ("0", "false", "no", "off"):
            return False
        raise ValueError(f"expected true or false, got {text!r}")
    if isinstance(current, int):
        return int(text)
    if isinstance(current, float):
        return float(text)
    if isinstance(current, tuple):
        items = [x for x in text.replace(",", " ").split() if x]
        kind = type(current[0]) if current else str
        return tuple(kind(x) for x in items)
    return text


def build_config(args) -> TrainConfig:
    cfg = preset(args.config, args.agent)
    cfg = apply_overrides(cfg, args.overrides)
    if args.episodes is not None:
        cfg = cfg.replace(episodes=args.episodes)
    if args.seed is not None:
        cfg = cfg.replace(seed=args.seed)
    if args.stop_at_target:
        cfg = cfg.replace(stop_at_target=True)
    return cfg


def new_run_id(cfg: TrainConfig, name: str) -> str:
    """``<agent>-<config>-s<seed>-<time>`` (CleanRL's run name: env, experiment, seed)."""
    return f"{cfg.agent}-{name}-s{cfg.seed}-{time.strftime('%Y%m%d-%H%M%S')}-{uuid.uuid4().hex[:4]}"


def train_in_process(cfg: TrainConfig, run_id: str, run_dir: str, out: str | None, progress: bool = True,
                     say=print) -> dict:
    """Actor and learner in this process; returns the run's summary."""
    from rlnav.runtime import set_torch_threads
    from services.trainer.learning import Actor, RunFiles, TrainingRun

    set_torch_threads(1)
    files = RunFiles(run_dir, out)
    run = TrainingRun(cfg, run_id, files, say=say)
    L = run.learner
    actor = Actor(cfg, robot="local", seed=cfg.seed)
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=cfg.episodes, unit="ep", dynamic_ncols=True, file=sys.stderr)
    steps = 0

    def on_step(o, a, r, n, term, ended):
        L.ingest("local", o, a, r, n, term, ended)
        L.train()

    t0, cpu0 = time.perf_counter(), time.process_time()
    try:
        while not run.done():
            actor.set_scenario(run.stage_name)
            if L.dqn is not None:
                if L.episodes % cfg.weight_sync == 0 or actor.qnet is None:
                    actor.set_numpy(L.numpy_params(), L.dqn.spec)
            else:
                actor.qtable = L.qtable
            rec = run.episode_done(actor.run(run.seed_of(L.episodes), L.epsilon(), on_step))
            steps += rec["length"]
            if bar is not None:
                el = time.perf_counter() - t0
                last = run.evals[-1] if run.evals else None
                greedy = "-" if last is None else f"{last['success']:.0%}/{last['runs']}"
                bar.set_postfix_str(f"{run.stage_name} eps={rec['epsilon']:.2f} {steps / el:.0f} steps/s "
                                    f"upd={L.updates} greedy={greedy}", refresh=False)
                bar.update(1)
        run.finish()
    finally:
        if bar is not None:
            bar.close()
        actor.close()
        run.close()
    wall, cpu = time.perf_counter() - t0, time.process_time() - cpu0
    summary = {"run_id": run_id, "config": cfg.to_dict(), "episodes": L.episodes, "updates": L.updates,
               "transitions": L.transitions, "steps_per_s": round(steps / wall, 1), "wall_s": round(wall, 1),
               "cpu_s": round(cpu, 1),
               "solved": run.solved, "evals": run.evals, "best": L.best, "out": str(files.out)}
    say(f"[rlnav] {run_id}: {L.episodes} episodes, {steps} steps, {L.updates} updates in {wall:.0f} s "
        f"({steps / wall:.0f} steps/s, {cpu:.0f} s CPU); best greedy success {L.best.get('success', 0):.0%} over "
        f"{L.best.get('runs', 0)} runs at episode {L.best.get('episode')}; "
        + (f"solved at episode {run.solved['episode']} ({run.solved['wall_s']:.0f} s)" if run.solved else "not solved")
        + f"; model -> {files.out}")
    return summary


def run(args) -> int:
    if args.help_config:
        base = preset(args.config, args.agent)
        for name, doc in field_docs().items():
            value = getattr(base, name)
            shown = "" if name in ("encoding", "reward") else f" [{args.config}: {value!r}]"
            print(f"{name:22s} {doc}{shown}")
        for part in ("encoding", "reward"):
            for f in dataclasses.fields(getattr(base, part)):
                print(f"{part + '.' + f.name:22s} [{args.config}: {getattr(getattr(base, part), f.name)!r}]")
        return 0
    try:
        cfg = build_config(args)
    except ValueError as e:
        print(f"rlnav train: {e}", file=sys.stderr)
        return 2
    run_id = new_run_id(cfg, args.config)
    run_dir = args.run_dir or f"runs/{run_id}"
    if args.workers > 0:
        from services.trainer.service import train_with_workers
        summary = train_with_workers(cfg, run_id, run_dir, args.out, args.workers, args.connect,
                                     progress=not args.no_progress)
    else:
        summary = train_in_process(cfg, run_id, run_dir, args.out, progress=not args.no_progress)
    if args.json:
        from rlnav.runtime import atomic_write
        atomic_write(args.json, json.dumps(summary, indent=1))
    return 0
