"""A training run's state: what the loop (services/trainer/loop.py) reads and changes, the model file
it makes, and the checkpoint that resumes it. No I/O but through :class:`~services.trainer.files.RunFiles`."""

from __future__ import annotations

import collections
import json
import time
import uuid
from pathlib import Path

import msgpack
import numpy as np

from rlnav.agent.actions import ActionSet
from rlnav.agent.config import TrainConfig
from rlnav.agent.encoding import Encoder
from rlnav.agent.model import ModelError, ModelFile, code_version, seal, unseal
from rlnav.agent.qlearning import QTable
from rlnav.agent.replay import NStep, PrioritizedReplay, ReplayBuffer
from rlnav.profile import get_profile
from services.trainer.evaluation import Evaluator
from services.trainer.files import RunFiles

TRAIN_SEED_STRIDE = 100_000          # training episode i of seed s draws scenario seed s * stride + i
CKPT_FORMAT = "rlnav-checkpoint"
CKPT_VERSION = 2


def new_run_id(cfg: TrainConfig, config_name: str) -> str:
    """``<agent>-<config>-s<seed>-<time>`` (CleanRL's run name: env, experiment, seed)."""
    name = Path(config_name).stem if config_name.endswith((".yaml", ".yml")) else config_name
    return f"{cfg.agent}-{name}-s{cfg.seed}-{time.strftime('%Y%m%d-%H%M%S')}-{uuid.uuid4().hex[:4]}"


class Run:
    """One training run: the replay buffer, each actor's n-step returns, the DQN (or Q-table), the
    counters, the curriculum's stage, the evaluations and the models kept so far."""

    def __init__(self, cfg: TrainConfig, run_id: str, files: RunFiles, say=print):
        self.cfg, self.run_id, self.files, self.say = cfg, run_id, files, say
        self.encoder = Encoder(cfg.encoding)
        self.actions = ActionSet.named(cfg.actions)
        self.obs_dim, self.n_actions = cfg.encoding.dim, len(self.actions)
        r = cfg.replay
        if r.prioritized and cfg.agent == "dqn":
            self.buffer = PrioritizedReplay(r.buffer_size, self.obs_dim, seed=cfg.seed, alpha=r.per_alpha, beta=r.per_beta)
        else:
            self.buffer = ReplayBuffer(r.buffer_size, self.obs_dim, seed=cfg.seed)
        self.nsteps: dict[str, NStep] = {}          # per actor: its stream's n-step returns in the making
        self.dqn, self.qtable = None, None
        if cfg.agent == "dqn":
            from rlnav.agent.dqn import DQN  # torch: the learner's process only
            self.dqn = DQN(cfg.algorithm, self.obs_dim, self.n_actions, self.encoder.scale, cfg.seed)
        else:
            self.qtable = QTable(self.encoder, self.n_actions, cfg.algorithm.q_alpha)
        self.transitions = 0                        # accepted one-step transitions
        self.dropped = 0                            # refused ones (wrong shape, non-finite, bad action)
        self.episodes = 0                           # training episodes finished
        self.losses: collections.deque = collections.deque(maxlen=200)
        self.updates_from: int | None = None        # transitions counted when updates began
        self.trained = 0                            # updates done since then
        self.stage = 0
        self.evaluator = Evaluator(cfg)
        self.evals: list[dict] = []
        self.candidates: list[dict] = []            # evaluated models that may still be kept (loop.keep_best)
        self.best: dict = {}
        self.solved: dict | None = None             # the first full evaluation at or above target_success
        self.eval_runs = 0                          # greedy evaluation runs so far (their own numbering)
        self.t0, self.cpu0 = time.perf_counter(), time.process_time()
        self.wall_before = 0.0                      # wall seconds of the run before a resume

    # ------------------------------------------------------------ schedule

    @property
    def updates(self) -> int:
        return self.dqn.updates if self.dqn is not None else self.qtable.updates

    def epsilon(self) -> float:
        x = self.cfg.exploration
        frac = min(1.0, self.episodes / max(1, x.eps_decay_episodes))
        return x.eps_start + frac * (x.eps_end - x.eps_start)

    def owed(self) -> int:
        """Updates owed at the replay ratio: DQN one per ``train_freq`` transitions once the buffer holds
        ``learning_starts``; Q-learning ``q_replay`` replayed ones per transition."""
        a = self.cfg.algorithm
        if self.updates_from is None:
            if len(self.buffer) < max(a.learning_starts, a.batch_size, 1):
                return 0
            self.updates_from = self.transitions
        since = self.transitions - self.updates_from
        n = a.q_replay * since if self.dqn is None else since // a.train_freq
        return max(0, n - self.trained)

    def mean_loss(self) -> float | None:
        return float(np.mean(self.losses)) if self.losses else None

    @property
    def stage_name(self) -> str:
        stages = self.cfg.curriculum.stages
        return stages[min(self.stage, len(stages) - 1)]

    @property
    def last_stage(self) -> bool:
        return self.stage >= len(self.cfg.curriculum.stages) - 1

    def seed_of(self, episode: int) -> int:
        return self.cfg.seed * TRAIN_SEED_STRIDE + episode

    def wall(self) -> float:
        return self.wall_before + time.perf_counter() - self.t0

    def done(self) -> bool:
        return self.episodes >= self.cfg.episodes or (self.cfg.stop_at_target and self.solved is not None)

    # ------------------------------------------------------------ models

    def model(self, metrics: dict | None = None) -> ModelFile:
        c = self.cfg
        m = ModelFile(agent=c.agent, encoding=c.encoding, actions=self.actions, profile=get_profile(c.profile),
                      reward=c.reward, training=c.to_dict(), seed=c.seed, code_version=code_version(),
                      created=time.time(), metrics=metrics or {"episodes": self.episodes, "updates": self.updates})
        if self.dqn is not None:
            m.network, m.params = self.dqn.spec, self.dqn.numpy_params()
        else:
            m.qkeys, m.qvalues = self.qtable.arrays()
        return m

    def init_from(self, model: ModelFile) -> None:
        """Warm start from a model file (same agent, encoding, actions and network), else ModelError."""
        if model.agent != self.cfg.agent or model.encoding != self.cfg.encoding or \
                model.actions.table != self.actions.table:
            raise ModelError(f"model: a {model.agent} model of another encoding or action set than this run's")
        if self.dqn is not None:
            if model.network.to_dict() != self.dqn.spec.to_dict():
                raise ModelError(f"model: network {model.network.to_dict()} is not this run's {self.dqn.spec.to_dict()}")
            self.dqn.q.load_numpy(model.params)
            self.dqn.target.load_numpy(model.params)
        else:
            self.qtable.load_arrays(model.qkeys, model.qvalues)

    # ------------------------------------------------------------ checkpoints

    def checkpoint(self, with_buffer: bool = False) -> bytes:
        """Everything needed to resume: networks, optimiser, counters, schedule, curriculum, evaluations."""
        body = {"config": self.cfg.to_dict(), "run_id": self.run_id, "episodes": self.episodes,
                "transitions": self.transitions, "dropped": self.dropped, "stage": self.stage, "best": self.best,
                "code_version": code_version(), "stamp": time.time(), "wall_s": self.wall(),
                "evals": self.evals[-50:], "solved": self.solved, "eval_runs": self.eval_runs,
                "candidates": self.candidates, "buffer_rng": json.dumps(self.buffer.rng.bit_generator.state)}
        if self.dqn is not None:
            body["dqn"] = self.dqn.state_dict()
        else:
            keys, vals = self.qtable.arrays()
            body["qtable"] = {"keys": keys, "values": vals, "updates": self.qtable.updates}
        if with_buffer:
            body["buffer"] = self.buffer.state_dict()
        return pack_checkpoint(body)

    def restore(self, data: bytes, where: str = "checkpoint") -> None:
        """Resume from :meth:`checkpoint` bytes; refuses (ModelError) a truncated one or one that does not
        fit this configuration, before changing anything."""
        body = unpack_checkpoint(data, where)
        theirs, mine = body.get("config", {}), self.cfg.to_dict()
        for key in ("agent", "actions", "algorithm.hidden", "algorithm.dueling", "encoding"):
            a, b = _at(theirs, key), _at(mine, key)
            if a != b:
                what = "its state encoding differs from this run's" if key == "encoding" else \
                    f"trained with {key}={a!r}, this run is configured with {b!r}"
                raise ModelError(f"{where}: {what}")
        if self.dqn is not None:
            self.dqn.load_state_dict(body["dqn"])   # checks every layer's shape first
        else:
            q = body["qtable"]
            self.qtable.load_arrays(np.asarray(q["keys"]), np.asarray(q["values"]))
            self.qtable.updates = int(q["updates"])
        if "buffer" in body:
            self.buffer.load_state_dict(body["buffer"])
        self.buffer.rng.bit_generator.state = json.loads(body["buffer_rng"])
        self.episodes, self.dropped = int(body["episodes"]), int(body["dropped"])
        self.transitions = int(body["transitions"])
        self.updates_from, self.trained = None, 0   # updates resume once the buffer holds learning_starts
        self.stage, self.best, self.run_id = int(body["stage"]), body["best"] or {}, body["run_id"]
        self.wall_before, self.t0 = float(body["wall_s"]), time.perf_counter()
        self.evals, self.solved = list(body["evals"]), body["solved"]
        self.eval_runs, self.candidates = int(body["eval_runs"]), list(body["candidates"])

    def save_checkpoint(self) -> None:
        self.files.save_checkpoint(self.checkpoint())

    def resume(self) -> bool:
        """Resume from the run folder's checkpoint if there is one (ModelError if it cannot be used)."""
        data = self.files.load_checkpoint()
        if data is None:
            return False
        self.restore(data, str(self.files.ckpt_path))
        return True

    def close(self) -> None:
        self.evaluator.close()
        self.files.close()


def _at(d: dict, dotted: str):
    for part in dotted.split("."):
        d = d.get(part) if isinstance(d, dict) else None
    return d


# ---------------------------------------------------------------- the checkpoint's body


def _enc(o):
    if isinstance(o, np.ndarray):
        return {"__nd__": True, "dtype": o.dtype.str, "shape": list(o.shape), "data": np.ascontiguousarray(o).tobytes()}
    try:
        import torch
        if isinstance(o, torch.Tensor):
            return {"__pt__": True, **_enc(o.detach().cpu().numpy())}
    except ImportError:
        pass
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, tuple):
        return list(o)
    raise TypeError(f"cannot pack {type(o).__name__}")


def _dec(d):
    if "__nd__" in d:
        a = np.frombuffer(d["data"], dtype=np.dtype(d["dtype"])).reshape(d["shape"]).copy()
        if d.get("__pt__"):
            import torch
            return torch.from_numpy(a)
        return a
    return d


def pack_checkpoint(body: dict) -> bytes:
    """A checkpoint's body (arrays and the optimiser's tensors included) in the model file's envelope."""
    return seal(CKPT_FORMAT, CKPT_VERSION, msgpack.packb(body, default=_enc, use_bin_type=True, strict_types=False))


def unpack_checkpoint(data: bytes, where: str = "checkpoint") -> dict:
    try:
        body = unseal(data, CKPT_FORMAT, CKPT_VERSION, "checkpoint")
    except ModelError as e:
        raise ModelError(f"{where}: {e}") from None
    return msgpack.unpackb(body, raw=False, object_hook=_dec, strict_map_key=False)
