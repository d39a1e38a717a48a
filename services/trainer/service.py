"""``rlnav trainer``: the replay-buffer learner fed by simulator workers over Zenoh.

    rlnav router &
    rlnav trainer --agent dqn --config default --episodes 1200 --run-dir runs/trainer &
    rlnav worker --robot w1 & rlnav worker --robot w2 &

The trainer ingests the workers' transitions (``rlnav/trainer/transitions/*``; a malformed batch, a
transition of the wrong shape or with a non-finite value is dropped and counted), learns with the very
code of ``rlnav train`` (services/trainer/learning.py), publishes the model file's bytes on
``rlnav/trainer/weights`` (every ``--weights-every`` seconds), one record per episode on
``rlnav/trainer/episodes`` (also appended to RUN_DIR/episodes.jsonl) and its status every second on
``rlnav/trainer/status``. Every ``--checkpoint-every`` updates it writes RUN_DIR/checkpoint.rlnav-ckpt
atomically (networks, optimiser, counters, schedule, curriculum); started again on the same RUN_DIR
(after a crash or ``kill -9``) it resumes from there. A worker silent for ``--worker-timeout`` seconds
is reported lost and its half-built n-step transitions forgotten; training goes on with the others, and
a worker that comes back rejoins. Workers on other hosts need nothing but a reachable router: the
endpoints are configuration (``--connect``).

A write that fails (disk full, read-only) does not stop training (:class:`GuardedRunFiles`): one line
says which file and why, the status counts it (``write_failures``), the last good checkpoint and best
model stay whole, no line of episodes.jsonl is left half, and the next checkpoint (and episode) tries
again. A trainer that stops with its final checkpoint or episode records unwritten exits with status 1.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time

from rlnav.agent.config import TrainConfig
from rlnav.agent.model import ModelError, ModelFile
from rlnav.bus import Bus, add_bus_args
from rlnav.messages import DecodeError, unpack
from rlnav.procs import free_port, rlnav_argv, wait_port
from rlnav.protocol import TrainerKeys
from rlnav.runtime import LineLog, set_torch_threads, stop_on_signals
from services.trainer import wire
from services.trainer.learning import RunFiles, TrainingRun

TRANSITIONS_INBOX = 8192
MAX_WORKERS = 128          # entries in the workers table (lost ones are forgotten first)


class GuardedRunFiles(RunFiles):
    """A run's files for a trainer that must outlive its disk: a write that fails is said in one line
    (which file, the system's reason: ``No space left on device``), counted in ``failures`` and tried
    again, while learning goes on in memory.

    - episodes.jsonl: whole lines only (:class:`rlnav.runtime.LineLog`); records that could not be
      written are kept (8 MB at most, the oldest dropped and counted) and written first with the next one;
    - the checkpoint: written atomically, so the last good one stays whole; tried again at the next one.
      It has first claim on space that comes back: while it fails, records are only kept, and they
      are written once it goes through (else the log's backlog can take the space it needs);
    - the best model (the greedy evaluation writes it): the previous one stays (``TrainerNode``)."""

    KINDS = {"checkpoint": "checkpoint", "episodes_log": "episode log", "best_model": "best model"}

    def __init__(self, run_dir, out: str | None = None, say=print):
        super().__init__(run_dir, out)
        self.say = say
        self.lines = LineLog(self.log_path)
        self.failures = {k: 0 for k in self.KINDS}
        self.failing: dict[str, str] = {}      # kind -> reason, while its last write failed
        self.last_error: str | None = None

    def failed(self, kind: str, path, err: OSError, then: str) -> None:
        self.failures[kind] += 1
        n = self.failures[kind]
        reason = err.strerror or str(err)
        self.failing[kind] = reason
        self.last_error = f"{path}: {reason}"
        if n & (n - 1) == 0:    # the 1st, 2nd, 4th... failure: a full disk cannot flood the log
            self.say(f"[rlnav] trainer: could not write {path}: {reason} (failed write {n} of the "
                     f"{self.KINDS[kind]}); {then}", flush=True)

    def recovered(self, kind: str, path) -> None:
        if self.failing.pop(kind, None) is not None:
            self.say(f"[rlnav] trainer: {path} written again ({self.failures[kind]} failed writes so far)", flush=True)

    def log(self, record: dict) -> None:
        self.lines.append(json.dumps(record, separators=(",", ":")), write=False)
        if "checkpoint" not in self.failing:    # while it fails, the checkpoint gets the space first
            self._write_log("records kept in memory, written with the next episode")

    def _write_log(self, then: str) -> None:
        try:
            self.lines.flush()
        except OSError as e:
            self.failed("episodes_log", self.log_path, e, f"{len(self.lines.pending)} {then}")
        else:
            self.recovered("episodes_log", self.log_path)

    def save_checkpoint(self, data: bytes) -> None:
        try:
            super().save_checkpoint(data)
        except OSError as e:
            self.failed("checkpoint", self.ckpt_path, e,
                        "the last good checkpoint is kept; training goes on in memory, the next checkpoint tries again")
        else:
            if "checkpoint" in self.failing:    # the records held back for it go now
                self.recovered("checkpoint", self.ckpt_path)
                self._write_log("records kept in memory, written with the next episode")

    def unwritten(self) -> list[str]:
        """What a trainer stopping now would lose, in words (empty when every write went through)."""
        out = []
        if "checkpoint" in self.failing:
            out.append(f"the final checkpoint ({self.ckpt_path}: {self.failing['checkpoint']}; the last good one stays)")
        if self.lines.pending or self.lines.lost:
            out.append(f"{len(self.lines.pending) + self.lines.lost} episode records of {self.log_path}")
        return out

    def close(self) -> None:
        self._write_log("records are lost")
        self.lines.close()
        super().close()


class TrainerNode:
    """The trainer's loop on the bus around one :class:`TrainingRun` (made, and resumed, by the caller)."""

    def __init__(self, bus: Bus, run: TrainingRun, checkpoint_every: int = 1000, weights_every_s: float = 1.0,
                 worker_timeout_s: float = 5.0, max_lag: int = 1000, say=print):
        self.bus, self.say = bus, say
        self.run = run
        self.cfg = run.cfg
        self.checkpoint_every = checkpoint_every
        self.weights_every_s = weights_every_s
        self.worker_timeout_s = worker_timeout_s
        self.transitions = bus.inbox(TrainerKeys.transitions, maxsize=TRANSITIONS_INBOX, keep_latest=False)
        self.heartbeats = bus.inbox(TrainerKeys.heartbeats, maxsize=256, keep_latest=False)
        self.workers: dict[str, dict] = {}
        self.state = "running"
        self._status_at = self._weights_at = 0.0
        self._ckpt_at_updates = self.run.learner.updates
        self.dropped_batches = 0
        self.max_lag = max_lag
        self._accepting = True
        run.publish = self._publish

    # ------------------------------------------------------------ outputs

    def _publish(self, kind: str, payload) -> None:
        if kind == "episode":
            self.bus.put(TrainerKeys.episodes, wire.encode_episode(payload), reliable=True)
        if time.monotonic() - self._status_at >= 1.0:
            self.publish_status()   # also between the runs of a greedy evaluation, which holds the loop

    def publish_weights(self) -> None:
        L = self.run.learner
        m = L.model({"version": L.updates, "episodes": L.episodes, "updates": L.updates})
        self.bus.put(TrainerKeys.weights, m.to_bytes(), reliable=True)
        self._weights_at = time.monotonic()

    def status(self) -> dict:
        L = self.run.learner
        now = time.monotonic()
        return {"run_id": self.run.run_id, "agent": self.cfg.agent, "config": self.cfg.to_dict(), "state": self.state,
                "episodes": L.episodes, "updates": L.updates, "transitions": L.transitions,
                "dropped": L.dropped + self.dropped_batches + self.transitions.overflow,
                "epsilon": L.epsilon(), "stage": self.run.stage_name, "weights_version": L.updates,
                "accepting": self._accepting, "owed_updates": L.owed(),
                "best": L.best, "solved": self.run.solved,
                "write_failures": dict(getattr(self.run.files, "failures", {})),
                "last_write_error": getattr(self.run.files, "last_error", None),
                "workers": {r: {"transitions": w["transitions"], "episodes": w["episodes"],
                                "alive": w["alive"], "seen_s_ago": round(now - w["seen"], 1)}
                            for r, w in self.workers.items()}}

    def publish_status(self) -> None:
        self.bus.put(TrainerKeys.status, wire.encode_status(self.status()), reliable=True)
        self._status_at = time.monotonic()

    # ------------------------------------------------------------ inputs

    def _seen(self, robot: str) -> dict | None:
        """The worker's entry, made on its first message; None when the table is full of live workers."""
        w = self.workers.get(robot)
        if w is None:
            if len(self.workers) >= MAX_WORKERS:
                lost = [r for r, x in self.workers.items() if not x["alive"]]
                if not lost:
                    return None
                del self.workers[min(lost, key=lambda r: self.workers[r]["seen"])]
            w = self.workers[robot] = {"transitions": 0, "episodes": 0, "alive": True, "seen": time.monotonic()}
            self.say(f"[rlnav] trainer: worker {robot} joined", flush=True)
        elif not w["alive"]:
            w["alive"] = True
            self.say(f"[rlnav] trainer: worker {robot} rejoined", flush=True)
        w["seen"] = time.monotonic()
        return w

    def ingest(self, max_batches: int = 64) -> int:
        L = self.run.learner
        n = 0
        for _ in range(max_batches):
            item = self.transitions.get(timeout=0)
            if item is None:
                break
            key, payload = item
            try:
                b = wire.decode_batch(payload)
                if b["robot"] != key.rsplit("/", 1)[-1]:
                    raise DecodeError(f"transitions of robot {b['robot']!r} on another robot's key")
            except DecodeError as e:
                self.dropped_batches += 1
                self.bus.count_drop(key, e)
                continue
            if b["run_id"] not in (None, self.run.run_id):
                continue   # a worker still on a previous run: not counted, it rebuilds on our status
            robot = b["robot"]
            w = self._seen(robot)
            if w is None:
                self.dropped_batches += 1
                continue
            for i in range(b["n"]):
                if L.ingest(robot, b["obs"][i], int(b["action"][i]), float(b["reward"][i]), b["next_obs"][i],
                            bool(b["terminated"][i]), bool(b["ended"][i])):
                    w["transitions"] += 1
            n += b["n"]
            if b["record"] is not None and self.state == "running" and not self.run.done():
                w["episodes"] += 1
                self._writing(self.run.episode_done, {**b["record"], "robot": robot})
        for key, payload in self.heartbeats.drain():
            try:
                hb = unpack(payload)
            except DecodeError:
                continue
            if hb.get("run_id") in (None, self.run.run_id) and hb.get("robot") == key.rsplit("/", 1)[-1]:
                self._seen(hb["robot"])
        return n

    def _writing(self, fn, *args) -> None:
        """``fn`` may write the best model (a greedy evaluation): with GuardedRunFiles a failed write is
        reported and training goes on, the previous best model kept."""
        try:
            fn(*args)
        except OSError as e:
            files = self.run.files
            if not isinstance(files, GuardedRunFiles):
                raise
            files.failed("best_model", e.filename or files.out, e, f"the previous best model {files.out} is kept; "
                         "the next evaluation tries again")

    def check_workers(self) -> None:
        now = time.monotonic()
        for robot, w in self.workers.items():
            if w["alive"] and now - w["seen"] > self.worker_timeout_s:
                w["alive"] = False
                self.run.learner.forget(robot)
                self.say(f"[rlnav] trainer: worker {robot} lost (silent {now - w['seen']:.0f} s); "
                         f"training goes on with the others", flush=True)

    # ------------------------------------------------------------ loop

    def accepting(self) -> bool:
        """False while the learner is more than ``max_lag`` updates behind: workers then wait, so the
        replay ratio (and with it the sample efficiency) is the same as in one process."""
        return self.run.learner.owed() <= self.max_lag

    def step(self) -> None:
        got = self.ingest()
        L = self.run.learner
        did = 0
        end = time.perf_counter() + 0.05          # train up to 50 ms between two looks at the inbox
        while time.perf_counter() < end:
            n = L.train(max_updates=16)
            did += n
            if n == 0:
                break
        now = time.monotonic()
        accepting = self.accepting()
        if (now - self._weights_at >= self.weights_every_s and L.updates > 0) or self._weights_at == 0.0:
            self.publish_weights()
        if now - self._status_at >= 1.0 or accepting != self._accepting:
            self._accepting = accepting
            self.check_workers()
            self.publish_status()
        if L.updates - self._ckpt_at_updates >= self.checkpoint_every:
            self.run.checkpoint()
            self._ckpt_at_updates = L.updates
        if not got and not did:
            time.sleep(0.002)

    def loop(self, stop, stay: bool = False) -> None:
        """Train until the run is done (or ``stop``); ``stay``: then keep publishing the final status and
        weights until ``stop`` (a service stays up until it is told to stop)."""
        self.publish_status()
        while not stop.is_set() and not self.run.done():
            self.step()
        self.finish("stopped" if stop.is_set() else "finished")
        while stay and not stop.is_set():
            self.transitions.drain()      # the run is over: nothing more is learned or counted
            self.heartbeats.drain()
            self.publish_status()
            if time.monotonic() - self._weights_at >= 10.0:
                self.publish_weights()
            stop.wait(1.0)

    def finish(self, state: str) -> None:
        if self.state != "running":
            return
        self.state = state
        if state == "finished":          # stopped by a signal: save and go, no evaluation to wait for
            self._writing(self.run.finish)
        self.run.checkpoint()
        self.publish_weights()
        for _ in range(3):
            self.publish_status()
            time.sleep(0.05)

    def close(self) -> None:
        self.run.close()


# ---------------------------------------------------------------- CLI


def add_arguments(p) -> None:
    add_bus_args(p, robot=False)
    p.add_argument("--agent", choices=("dqn", "qlearning"), default="dqn")
    p.add_argument("--config", default="default", choices=("default", "paper"), help="named configuration")
    p.add_argument("--episodes", type=int, default=None, help="training episodes (default: the config's)")
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="FIELD=VALUE",
                   help="override a configuration field (see rlnav train --help-config)")
    p.add_argument("--stop-at-target", action="store_true")
    p.add_argument("--run-dir", "--checkpoint-dir", dest="run_dir", default="runs/trainer",
                   help="episode log, checkpoint and best model (resumed from)")
    p.add_argument("--init-model", default=None,
                   help="start a fresh run from this model file's weights (same encoding, actions and network), "
                        "exploring at eps_end from the start")
    p.add_argument("--out", default=None, help="best model (default RUN_DIR/best.rlnav)")
    p.add_argument("--fresh", action="store_true", help="ignore a checkpoint in RUN_DIR")
    p.add_argument("--checkpoint-every", type=int, default=1000, help="updates between two checkpoints")
    p.add_argument("--weights-every", type=float, default=1.0, help="seconds between two weight publications")
    p.add_argument("--worker-timeout", type=float, default=5.0, help="seconds of silence before a worker is lost")
    p.add_argument("--threads", type=int, default=1, help="torch threads")
    p.add_argument("--max-lag", type=int, default=1000,
                   help="updates the learner may fall behind the replay ratio before workers are asked to wait")


def run(args) -> int:
    from services.trainer.train import build_config, new_run_id
    args.workers, args.help_config = 0, False
    try:
        cfg = build_config(args)
    except ValueError as e:
        print(f"rlnav trainer: {e}", file=sys.stderr)
        return 2
    set_torch_threads(args.threads)
    stop = stop_on_signals()
    try:
        files = GuardedRunFiles(args.run_dir, args.out)
    except OSError as e:
        print(f"rlnav trainer: cannot use the run dir {args.run_dir}: {e.strerror or e}", file=sys.stderr)
        return 2
    if args.init_model:       # fine-tuning a trained model: explore as at the end of a run, not from scratch
        cfg = cfg.replace(eps_start=cfg.eps_end)
    run = TrainingRun(cfg, new_run_id(cfg, args.config), files)
    try:
        if not args.fresh and run.resume():
            L = run.learner
            print(f"[rlnav] trainer: resumed run {run.run_id} from {files.ckpt_path} at episode {L.episodes}, "
                  f"{L.updates} updates", flush=True)
        elif args.init_model:
            run.learner.init_from(ModelFile.load(args.init_model))
            print(f"[rlnav] trainer: starting from the weights of {args.init_model}", flush=True)
    except ModelError as e:
        print(f"rlnav trainer: refused {e}", file=sys.stderr)
        return 2
    with Bus.from_args(args) as bus:
        node = TrainerNode(bus, run, args.checkpoint_every, args.weights_every, args.worker_timeout,
                           max_lag=args.max_lag)
        print(f"[rlnav] trainer {node.run.run_id}: {cfg.agent} ({args.config}), {cfg.episodes} episodes, "
              f"run dir {files.dir}", flush=True)
        try:
            node.loop(stop, stay=True)
        finally:
            node.close()
        L = node.run.learner
        print(f"[rlnav] trainer {node.state}: {L.episodes} episodes, {L.updates} updates, {L.transitions} "
              f"transitions, {L.dropped + node.dropped_batches} dropped; best {L.best}", flush=True)
    lost = files.unwritten()
    if lost:
        print(f"rlnav trainer: not written: {'; '.join(lost)}", file=sys.stderr, flush=True)
        return 1
    return 0


# ---------------------------------------------------------------- rlnav train --workers K


def train_with_workers(cfg: TrainConfig, run_id: str, run_dir: str, out: str | None, workers: int,
                       connect: list[str] | None, progress: bool = True, say=print) -> dict:
    """The learner here, K ``rlnav worker`` processes, and a private router unless ``connect`` is given."""
    set_torch_threads(1)
    procs: list[subprocess.Popen] = []
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    try:
        if connect:
            endpoints = list(connect)
        else:
            port = free_port()
            endpoints = [f"tcp/127.0.0.1:{port}"]
            procs.append(subprocess.Popen(rlnav_argv("router", "--listen", endpoints[0]), env=env,
                                          stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
            wait_port(port)
        for k in range(workers):
            procs.append(subprocess.Popen(rlnav_argv("worker", "--robot", f"worker{k}", "--exit-when-done",
                                                     *sum((["--connect", e] for e in endpoints), [])), env=env,
                                          stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        stop = stop_on_signals()
        files = GuardedRunFiles(run_dir, out, say=say)
        t0 = time.perf_counter()
        with Bus(connect=endpoints) as bus:
            node = TrainerNode(bus, TrainingRun(cfg, run_id, files, say=say), say=say)
            bar = None
            if progress:
                from tqdm import tqdm
                bar = tqdm(total=cfg.episodes, unit="ep", dynamic_ncols=True, file=sys.stderr)
            L = node.run.learner
            node.publish_status()
            last_ep = 0
            try:
                while not stop.is_set() and not node.run.done():
                    node.step()
                    if bar is not None and L.episodes != last_ep:
                        el = time.perf_counter() - t0
                        bar.update(L.episodes - last_ep)
                        last_ep = L.episodes
                        bar.set_postfix_str(f"{node.run.stage_name} {L.transitions / el:.0f} transitions/s "
                                            f"upd={L.updates} workers={sum(w['alive'] for w in node.workers.values())}",
                                            refresh=False)
                node.finish("stopped" if stop.is_set() else "finished")
            finally:
                if bar is not None:
                    bar.close()
                node.close()
        wall = time.perf_counter() - t0
        summary = {"run_id": run_id, "config": cfg.to_dict(), "episodes": L.episodes, "updates": L.updates,
                   "transitions": L.transitions, "dropped": L.dropped, "transitions_per_s": round(L.transitions / wall, 1),
                   "updates_per_s": round(L.updates / wall, 1), "wall_s": round(wall, 1), "solved": node.run.solved,
                   "evals": node.run.evals, "best": L.best, "out": str(files.out), "workers": node.status()["workers"]}
        say(f"[rlnav] {run_id}: {L.episodes} episodes from {workers} workers, {L.transitions} transitions "
            f"({L.transitions / wall:.0f}/s), {L.updates} updates ({L.updates / wall:.0f}/s) in {wall:.0f} s; "
            f"best greedy success {L.best.get('success', 0):.0%}; model -> {files.out}")
        return summary
    finally:
        for p in procs[::-1]:
            if p.poll() is None:
                p.terminate()
        for p in procs[::-1]:
            try:
                p.wait(timeout=5)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
