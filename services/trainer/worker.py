"""``rlnav worker``: a simulator worker that feeds the trainer over Zenoh.

    rlnav worker --robot w1 [--scenario FILE] [--connect tcp/127.0.0.1:7447]

It needs no training configuration of its own: it waits for the trainer's status
(``rlnav/trainer/status``), builds its environment from the configuration there (encoding, actions,
reward, randomisation), acts epsilon-greedy with the status's epsilon on the latest weights
(``rlnav/trainer/weights``, numpy only, no torch) and publishes its transitions in batches on
``rlnav/trainer/transitions/<robot>``. It holds a Zenoh liveliness token on
``rlnav/trainer/workers/<robot>`` for as long as it runs, so the trainer sees it come and go. It runs
the stage the status names (the curriculum) unless ``--scenario`` fixes one. A new run id on the status
rebuilds it; a trainer that goes quiet pauses it until the trainer is back.
"""

from __future__ import annotations

import time
import zlib

import numpy as np

from rlnav.agent.config import TrainConfig
from rlnav.agent.model import ModelError, ModelFile
from rlnav.bus import Bus, add_bus_args
from rlnav.messages import DecodeError, unpack
from rlnav.protocol import TrainerKeys
from rlnav.runtime import stop_on_signals
from services.trainer import wire
from services.trainer.loop import Actor, Step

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
        bus.declare_token(TrainerKeys.worker_of(robot))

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

    def _build(self, run_id: str, cfg: TrainConfig) -> None:
        if self.actor is not None:
            self.actor.close()
        self.actor = Actor(cfg, robot=self.robot, stage=self.fixed_scenario, seed=self.seed)
        self.run_id = run_id
        self.say(f"[rlnav] worker {self.robot}: joined run {run_id}", flush=True)

    def ready(self) -> bool:
        """An episode may start: a run is on and its learner takes transitions (an episode shorter
        than one batch never reaches the wait between batches)."""
        return (self.actor is not None and self.status is not None and self.status.get("state") == "running"
                and self.status.get("accepting") is not False and time.monotonic() - self.status_at < TRAINER_QUIET_S)

    # ------------------------------------------------------------ one episode

    def episode(self, stop) -> None:
        st = self.status
        scen = self.fixed_scenario or st.get("stage") or self.actor.cfg.curriculum.stages[0]
        try:
            self.actor.env.set_stage(scen)
        except (ValueError, OSError) as e:     # a stage this worker cannot load: stay on the current one
            self.bus.count_drop(TrainerKeys.status, e)
        eps = st.get("epsilon", 1.0)
        eps = min(1.0, max(0.0, float(eps))) if isinstance(eps, (int, float)) and eps == eps else 1.0
        seed = self.seed + self.episodes
        actor = self.actor
        actor.begin(seed, eps)
        batch: list[Step] = []
        first = 0
        while True:
            s = actor.step()
            batch.append(s)
            if s.ended or len(batch) >= self.batch:
                self._send(batch, seed, first)
                first += len(batch)
                batch = []
            if s.ended:
                break
            if not batch:
                self.poll()     # weights between batches
                while self.status is not None and self.status.get("accepting") is False and not stop.is_set() \
                        and time.monotonic() - self.status_at < TRAINER_QUIET_S:
                    stop.wait(0.01)   # the learner is behind: wait for it (the replay ratio holds)
                    self.poll()
                if self.actor is not actor:
                    return            # a new run: the rest of this episode belongs to none
        self.episodes += 1

    def _send(self, steps: list[Step], seed: int, first_step: int) -> None:
        """One batch of this episode's steps (the last one's record with it, if it ends the episode)."""
        self.bus.put(self.key, wire.encode_batch(
            self.robot, np.asarray([s.obs for s in steps]), [s.action for s in steps], [s.reward for s in steps],
            np.asarray([s.next_obs for s in steps]), [s.terminated for s in steps], [s.ended for s in steps],
            run_id=self.run_id, episode=self.episodes, seed=seed, first_step=first_step,
            model_version=self.actor.model_version, record=steps[-1].record))

    def loop(self, stop) -> None:
        while not stop.is_set():
            self.poll()
            if self.status is not None and self.status.get("state") in ("finished", "stopped") \
                    and self.status.get("run_id") == self.run_id and self.exit_when_done:
                return
            if not self.ready():
                stop.wait(0.1)
                continue
            self.episode(stop)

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

