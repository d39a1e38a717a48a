"""``rlnav trainer``: the replay-buffer learner fed by simulator workers over Zenoh.

    rlnav router &
    rlnav trainer --agent dqn --config default --episodes 1200 --run-dir runs/trainer &
    rlnav worker --robot w1 & rlnav worker --robot w2 &

The trainer runs the training loop of ``rlnav train`` (services/trainer/loop.py) on the workers'
transitions (``rlnav/trainer/transitions/*``; a malformed batch, a transition of the wrong shape or
with a non-finite value is dropped and counted), publishes the model file's bytes on
``rlnav/trainer/weights`` (every ``--weights-every`` seconds), one record per episode on
``rlnav/trainer/episodes`` (also appended to RUN_DIR/episodes.jsonl) and its status every second on
``rlnav/trainer/status``. Every ``--checkpoint-every`` updates it writes RUN_DIR/checkpoint.rlnav-ckpt
atomically (networks, optimiser, counters, schedule, curriculum); started again on the same RUN_DIR
(after a crash or ``kill -9``) it resumes from there. Each worker holds a Zenoh liveliness token
(``rlnav/trainer/workers/<robot>``): when it goes away (the worker stopped, died or lost its link) the
worker is reported lost and its half-built n-step transitions forgotten; training goes on with the
others, and a worker that comes back rejoins. Workers on other hosts need nothing but a reachable
router: the endpoints are configuration (``--connect``).

A write that fails (disk full, read-only) does not stop training (:class:`GuardedRunFiles`): one line
says which file and why, the status counts it (``write_failures``), the last good checkpoint and best
model stay whole, no line of episodes.jsonl is left half, and the next checkpoint (and episode) tries
again. A trainer that stops with its final checkpoint or episode records unwritten exits with status 1.
"""

from __future__ import annotations

import queue
import sys
import time

from rlnav.agent import config
from rlnav.agent.model import ModelError, ModelFile
from rlnav.bus import Bus, add_bus_args
from rlnav.messages import DecodeError
from rlnav.protocol import TrainerKeys
from rlnav.runtime import set_torch_threads, stop_on_signals
from services.trainer import wire
from services.trainer.files import GuardedRunFiles
from services.trainer.loop import Step, train
from services.trainer.run import Run, new_run_id

TRANSITIONS_INBOX = 8192
BATCHES_PER_PASS = 64      # batches taken from the inbox in one pass of the loop
UPDATES_PER_PASS = 32      # at most: the inbox, the status and the weights are looked at in between
MAX_WORKERS = 128          # entries in the workers table (lost ones are forgotten first)


class TrainerNode:
    """The training loop's actors on the bus: the workers whose transitions arrive over Zenoh. Each
    pass also publishes the weights, the status and a checkpoint when they are due."""

    max_updates = UPDATES_PER_PASS

    def __init__(self, bus: Bus, run: Run, checkpoint_every: int = 1000, weights_every_s: float = 1.0,
                 max_lag: int = 1000, say=print):
        self.bus, self.run, self.say = bus, run, say
        self.checkpoint_every = checkpoint_every
        self.weights_every_s = weights_every_s
        self.max_lag = max_lag
        self.transitions = bus.inbox(TrainerKeys.transitions, maxsize=TRANSITIONS_INBOX, keep_latest=False)
        self.tokens = bus.liveliness(TrainerKeys.workers)
        self.workers: dict[str, dict] = {}
        self.state = "running"
        self.dropped_batches = 0
        self.on_record = None               # sees each episode record (a progress bar)
        self._status_at = self._weights_at = 0.0
        self._ckpt_at_updates = run.updates
        self._accepting = True
        self._evaluating = False
        run.evaluator.on_hold = self._hold

    # ------------------------------------------------------------ the loop's side

    def act(self, run: Run) -> list[Step]:
        """The transitions the workers sent since the last pass, in each worker's order (waits 2 ms
        for one when there are none)."""
        self._due(run)
        steps: list[Step] = []
        for i in range(BATCHES_PER_PASS):
            item = self.transitions.get(timeout=0.002 if i == 0 else 0)
            if item is None:
                break
            steps += self._steps(*item)
        return steps

    def publish(self, kind: str, payload) -> None:
        if kind == "episode":
            self.bus.put(TrainerKeys.episodes, wire.encode_episode(payload), reliable=True)
            if self.on_record is not None:
                self.on_record(payload)
        if time.monotonic() - self._status_at >= 1.0:
            self.publish_status()   # also between the runs of a greedy evaluation, which holds the loop

    def _steps(self, key: str, payload: bytes) -> list[Step]:
        try:
            b = wire.decode_batch(payload)
            if b["robot"] != key.rsplit("/", 1)[-1]:
                raise DecodeError(f"transitions of robot {b['robot']!r} on another robot's key")
        except DecodeError as e:
            self.dropped_batches += 1
            self.bus.count_drop(key, e)
            return []
        if b["run_id"] not in (None, self.run.run_id):
            return []          # a worker still on a previous run: not counted, it rebuilds on our status
        robot = b["robot"]
        w = self._entry(robot)
        if w is None:
            self.dropped_batches += 1
            return []
        w["transitions"] += b["n"]
        record = b["record"]
        if record is not None:
            w["episodes"] += 1
            record = {**record, "robot": robot}
        return [Step(robot, b["obs"][i], int(b["action"][i]), float(b["reward"][i]), b["next_obs"][i],
                     bool(b["terminated"][i]), bool(b["ended"][i]), record if i == b["n"] - 1 else None)
                for i in range(b["n"])]

    def _due(self, run: Run) -> None:
        """Liveliness news, then the weights, the status and a checkpoint if they are due."""
        self._liveliness()
        now = time.monotonic()
        if (now - self._weights_at >= self.weights_every_s and run.updates > 0) or self._weights_at == 0.0:
            self.publish_weights()
        accepting = self.accepting()
        if now - self._status_at >= 1.0 or accepting != self._accepting:
            self._accepting = accepting
            self.publish_status()
        if run.updates - self._ckpt_at_updates >= self.checkpoint_every:
            run.save_checkpoint()
            self._ckpt_at_updates = run.updates

    def accepting(self) -> bool:
        """False while the learner is more than ``max_lag`` updates behind: workers then wait, so the
        replay ratio (and with it the sample efficiency) is the same as in one process. False too while
        a greedy evaluation holds the loop (minutes for a full one on a busy machine): what the workers
        sent meanwhile would wait in the inbox, and the memory it took stays with the process."""
        return not self._evaluating and self.run.owed() <= self.max_lag

    def _hold(self, evaluating: bool) -> None:
        """The evaluator's start and end: the workers hear at once whether to wait."""
        self._evaluating = evaluating
        self._accepting = self.accepting()
        self.publish_status()

    # ------------------------------------------------------------ workers

    def _entry(self, robot: str) -> dict | None:
        """The worker's entry, made on its first token or batch (alive once its token is seen); None
        when the table is full of live workers."""
        w = self.workers.get(robot)
        if w is None:
            if len(self.workers) >= MAX_WORKERS:
                lost = [r for r, x in self.workers.items() if not x["alive"]]
                if not lost:
                    return None
                del self.workers[min(lost, key=lambda r: self.workers[r]["seen"])]
            w = self.workers[robot] = {"transitions": 0, "episodes": 0, "alive": False, "joins": 0}
        w["seen"] = time.monotonic()
        return w

    def _liveliness(self) -> None:
        while True:
            try:
                key, alive = self.tokens.get_nowait()
            except queue.Empty:
                return
            robot = key.rsplit("/", 1)[-1]
            w = self._entry(robot) if alive else self.workers.get(robot)
            if w is None or w["alive"] == alive:
                continue
            w["alive"] = alive
            if alive:
                w["joins"] += 1
                self.say(f"[rlnav] trainer: worker {robot} {'joined' if w['joins'] == 1 else 'rejoined'}", flush=True)
            else:
                self.run.nsteps.pop(robot, None)      # its half-built n-step transitions
                self.say(f"[rlnav] trainer: worker {robot} lost (its liveliness token went away); training goes "
                         f"on with the others", flush=True)

    # ------------------------------------------------------------ outputs

    def publish_weights(self) -> None:
        r = self.run
        m = r.model({"version": r.updates, "episodes": r.episodes, "updates": r.updates})
        self.bus.put(TrainerKeys.weights, m.to_bytes(), reliable=True)
        self._weights_at = time.monotonic()

    def status(self) -> dict:
        r = self.run
        now = time.monotonic()
        return {"run_id": r.run_id, "agent": r.cfg.agent, "config": r.cfg.to_dict(), "state": self.state,
                "episodes": r.episodes, "updates": r.updates, "transitions": r.transitions,
                "dropped": r.dropped + self.dropped_batches + self.transitions.overflow,
                "epsilon": r.epsilon(), "stage": r.stage_name, "weights_version": r.updates,
                "accepting": self._accepting, "owed_updates": r.owed(), "best": r.best, "solved": r.solved,
                "write_failures": dict(getattr(r.files, "failures", {})),
                "last_write_error": getattr(r.files, "last_error", None),
                "workers": {name: {"transitions": w["transitions"], "episodes": w["episodes"], "alive": w["alive"],
                                   "seen_s_ago": round(now - w["seen"], 1)} for name, w in self.workers.items()}}

    def publish_status(self) -> None:
        self.bus.put(TrainerKeys.status, wire.encode_status(self.status()), reliable=True)
        self._status_at = time.monotonic()

    # ------------------------------------------------------------ a run

    def loop(self, stop, stay: bool = False) -> None:
        """Train until the run is done (or ``stop``); ``stay``: then keep publishing the final status and
        weights until ``stop`` (a service stays up until it is told to stop)."""
        self.publish_status()
        train(self.run, self, stop)
        self.state = "stopped" if stop.is_set() else "finished"
        self.run.save_checkpoint()
        self.publish_weights()
        for _ in range(3):
            self.publish_status()
            time.sleep(0.05)
        while stay and not stop.is_set():
            self.transitions.drain()      # the run is over: nothing more is learned or counted
            self._liveliness()
            self.publish_status()
            if time.monotonic() - self._weights_at >= 10.0:
                self.publish_weights()
            stop.wait(1.0)

    def close(self) -> None:
        self.run.close()


# ---------------------------------------------------------------- CLI


def add_arguments(p) -> None:
    add_bus_args(p, robot=False)
    config.add_arguments(p)
    p.add_argument("--run-dir", "--checkpoint-dir", dest="run_dir", default="runs/trainer",
                   help="episode log, checkpoint and best model (resumed from)")
    p.add_argument("--init-model", default=None,
                   help="start a fresh run from this model file's weights (same encoding, actions and network), "
                        "exploring at eps_end from the start")
    p.add_argument("--out", default=None, help="best model (default RUN_DIR/best.rlnav)")
    p.add_argument("--fresh", action="store_true", help="ignore a checkpoint in RUN_DIR")
    p.add_argument("--checkpoint-every", type=int, default=1000, help="updates between two checkpoints")
    p.add_argument("--weights-every", type=float, default=1.0, help="seconds between two weight publications")
    p.add_argument("--threads", type=int, default=1, help="torch threads")
    p.add_argument("--max-lag", type=int, default=1000,
                   help="updates the learner may fall behind the replay ratio before workers are asked to wait")


def run(args) -> int:
    cfg = config.from_command_line(args, "rlnav trainer")
    if isinstance(cfg, int):
        return cfg
    set_torch_threads(args.threads)
    stop = stop_on_signals()
    try:
        files = GuardedRunFiles(args.run_dir, args.out)
    except OSError as e:
        print(f"rlnav trainer: cannot use the run dir {args.run_dir}: {e.strerror or e}", file=sys.stderr)
        return 2
    if args.init_model:       # fine-tuning a trained model: explore as at the end of a run, not from scratch
        cfg = cfg.replace(**{"exploration.eps_start": cfg.exploration.eps_end})
    run = Run(cfg, new_run_id(cfg, args.config), files)
    try:
        if not args.fresh and run.resume():
            print(f"[rlnav] trainer: resumed run {run.run_id} from {files.ckpt_path} at episode {run.episodes}, "
                  f"{run.updates} updates", flush=True)
        elif args.init_model:
            run.init_from(ModelFile.load(args.init_model))
            print(f"[rlnav] trainer: starting from the weights of {args.init_model}", flush=True)
    except ModelError as e:
        print(f"rlnav trainer: refused {e}", file=sys.stderr)
        return 2
    with Bus.from_args(args) as bus:
        node = TrainerNode(bus, run, args.checkpoint_every, args.weights_every, max_lag=args.max_lag)
        print(f"[rlnav] trainer {run.run_id}: {cfg.agent} ({args.config}), {cfg.episodes} episodes, "
              f"run dir {files.dir}", flush=True)
        try:
            node.loop(stop, stay=True)
        finally:
            node.close()
        print(f"[rlnav] trainer {node.state}: {run.episodes} episodes, {run.updates} updates, {run.transitions} "
              f"transitions, {run.dropped + node.dropped_batches} dropped; best {run.best}", flush=True)
    lost = files.unwritten()
    if lost:
        print(f"rlnav trainer: not written: {'; '.join(lost)}", file=sys.stderr, flush=True)
        return 1
    return 0
