"""``rlnav worker``: a simulator worker that feeds the trainer over Zenoh.

    rlnav worker --robot w1 [--scenario FILE] [--connect tcp/127.0.0.1:7447]

It needs no training configuration of its own: it waits for the trainer's status
(``rlnav/trainer/status``), builds its environment from the configuration there (encoding, actions,
reward, randomisation), acts epsilon-greedy with the status's epsilon on the latest weights
(``rlnav/trainer/weights``, numpy only, no torch) and publishes its transitions in batches on
``rlnav/trainer/transitions/<robot>``, with a heartbeat every second. It runs the stage the status
names (the curriculum) unless ``--scenario`` fixes one. A new run id on the status rebuilds it; a
trainer that goes quiet pauses it (it keeps its heartbeat) until the trainer is back.
"""

from __future__ import annotations

import time
import zlib

import numpy as np

from rlnav.agent.config import TrainConfig
from rlnav.agent.model import ModelError, ModelFile
from rlnav.bus import Bus, add_bus_args
from rlnav.messages import DecodeError, pack, unpack
from rlnav.protocol import TrainerKeys
from rlnav.runtime import stop_on_signals
from services.trainer import wire

TRAINER_QUIET_S = 5.0      # no status for this long: pause


class WorkerNode:
    def __init__(self, bus: Bus, robot: str, scenario: str | None = None, seed: int | None = None,
                 batch: int = 64, exit_when_done: bool = False, say=print):
        self.bus, self.robot, self.fixed_scenario, self.batch = bus, robot, scenario, batch
        self.exit_when_done = exit_when_done
        self.seed = (zlib.crc32(robot.encode()) % 10_000) * 1_000_000 if seed is None else seed
        self.say = say
        self.status_box = bus.inbox(TrainerKeys.status, maxsize=4)
        self.weights_box = bus.inbox(TrainerKeys.weights, maxsize=2)
        self.key = TrainerKeys.transitions_of(robot)
        self.actor = None
        self.run_id: str | None = None
        self.status: dict | None = None
        self.status_at = -1e9
        self.episodes = 0
        self.steps = 0
        self._hb_at = 0.0

    # ------------------------------------------------------------ inputs

    def poll(self) -> None:
        for _, payload in self.status_box.drain():
            try:
                st = unpack(payload)
                cfg = TrainConfig.from_dict(st["config"])
                if not isinstance(st.get("run_id"), str):
                    raise DecodeError("status without a run_id")
            except Exception as e:  # a status that is not a trainer's: never let it kill the worker
                self.bus.count_drop(TrainerKeys.status, e)
                continue
            if st.get("run_id") != self.run_id:
                try:
                    self._build(st["run_id"], cfg)
                except Exception as e:   # a configuration this worker cannot build
                    self.bus.count_drop(TrainerKeys.status, e)
                    continue
            self.status, self.status_at = st, time.monotonic()
        for _, payload in self.weights_box.drain():
            if self.actor is None:
                continue
            try:
                m = ModelFile.from_bytes(payload, "weights")
            except ModelError as e:
                self.bus.count_drop(TrainerKeys.weights, e)
                continue
            try:
                self.actor.set_model(m, int(m.metrics.get("version", 0)))
            except (ModelError, ValueError, TypeError, KeyError) as e:   # e.g. weights of another run's shape
                self.bus.count_drop(TrainerKeys.weights, e)
        now = time.monotonic()
        if now - self._hb_at >= 1.0:
            self._hb_at = now
            self.bus.put(TrainerKeys.heartbeat_of(self.robot), pack({
                "robot": self.robot, "episodes": self.episodes, "steps": self.steps, "run_id": self.run_id,
                "model_version": -1 if self.actor is None else self.actor.model_version, "stamp": time.time()}))

    def _build(self, run_id: str, cfg: TrainConfig) -> None:
        from services.trainer.learning import Actor
        if self.actor is not None:
            self.actor.close()
        self.actor = Actor(cfg, robot=self.robot, scenario=self.fixed_scenario or cfg.curriculum[0], seed=self.seed)
        self.run_id = run_id
        self.say(f"[rlnav] worker {self.robot}: joined run {run_id}", flush=True)

    def ready(self) -> bool:
        return (self.actor is not None and self.status is not None and self.status.get("state") == "running"
                and time.monotonic() - self.status_at < TRAINER_QUIET_S)

    # ------------------------------------------------------------ one episode

    def episode(self, stop) -> None:
        st = self.status
        scen = self.fixed_scenario or st.get("stage") or self.actor.cfg.curriculum[0]
        try:
            self.actor.set_scenario(scen)
        except (ValueError, OSError) as e:     # a stage this worker cannot load: stay on the current one
            self.bus.count_drop(TrainerKeys.status, e)
        eps = st.get("epsilon", 1.0)
        eps = min(1.0, max(0.0, float(eps))) if isinstance(eps, (int, float)) and eps == eps else 1.0
        seed = self.seed + self.episodes
        pending = {"obs": [], "action": [], "reward": [], "next_obs": [], "terminated": [], "ended": []}
        first = [0]
        step_i = [0]

        def flush(record=None):
            if not pending["obs"]:
                return
            self.bus.put(self.key, wire.encode_batch(
                self.robot, np.asarray(pending["obs"]), pending["action"], pending["reward"],
                np.asarray(pending["next_obs"]), pending["terminated"], pending["ended"], run_id=self.run_id,
                episode=self.episodes, seed=seed, first_step=first[0], model_version=self.actor.model_version,
                record=record))
            for v in pending.values():
                v.clear()
            first[0] = step_i[0]

        def on_step(o, a, r, n, term, ended):
            for k, v in zip(pending, (o, a, r, n, term, ended)):
                pending[k].append(v)
            step_i[0] += 1
            if len(pending["obs"]) >= self.batch and not ended:
                flush()
                self.poll()     # weights and heartbeat between batches
                while self.status is not None and self.status.get("accepting") is False and not stop.is_set() \
                        and time.monotonic() - self.status_at < TRAINER_QUIET_S:
                    stop.wait(0.01)   # the learner is behind: wait for it (the replay ratio holds)
                    self.poll()

        rec = self.actor.run(seed, eps, on_step)
        flush(rec)
        self.episodes += 1
        self.steps += rec["length"]

    def loop(self, stop, max_episodes: int | None = None) -> None:
        while not stop.is_set():
            self.poll()
            if self.status is not None and self.status.get("state") in ("finished", "stopped") \
                    and self.status.get("run_id") == self.run_id and self.exit_when_done:
                return
            if not self.ready():
                stop.wait(0.1)
                continue
            self.episode(stop)
            if max_episodes is not None and self.episodes >= max_episodes:
                return

    def close(self) -> None:
        if self.actor is not None:
            self.actor.close()


def add_arguments(p) -> None:
    add_bus_args(p)
    p.add_argument("--scenario", default=None,
                   help="scenario to run (default: the stage the trainer's status names)")
    p.add_argument("--seed", type=int, default=None, help="first episode seed (default: from the robot name)")
    p.add_argument("--batch", type=int, default=64, help="transitions per message")
    p.add_argument("--exit-when-done", action="store_true", help="exit when the trainer's run finishes")


def run(args) -> int:
    stop = stop_on_signals()
    with Bus.from_args(args) as bus:
        node = WorkerNode(bus, args.robot, args.scenario, args.seed, args.batch, args.exit_when_done)
        print(f"[rlnav] worker {args.robot} waiting for the trainer's status", flush=True)
        try:
            node.loop(stop)
        finally:
            node.close()
    return 0

