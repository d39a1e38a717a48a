"""The learning code both training paths share: actor, learner, evaluation, curriculum, checkpoints.

``rlnav train`` (services/trainer/train.py) wires an :class:`Actor` straight into a :class:`Learner`
in one process; ``rlnav trainer`` + ``rlnav worker`` (service.py, worker.py) put the same two classes
in separate processes with Zenoh between them. Nothing here does I/O except :class:`RunFiles`.

- :class:`Actor`: runs episodes of a :class:`~rlnav.sim.env.NavCore`, epsilon-greedy on the numpy
  network (or the Q-table) of the latest model, and returns one-step transitions and the episode record.
- :class:`Learner`: validates and ingests transitions (wrong shapes or non-finite values are dropped and
  counted), n-step per actor, replay buffer, DQN or Q-learning updates, epsilon schedule, the model file,
  checkpoints.
- :class:`Evaluator`: greedy runs of a model on fixed seeds of a scenario, driven through the planner
  core as a deployed robot is (or the bare policy under the training's ends, for the curriculum).
- :class:`TrainingRun`: what follows each episode in both paths: the log, the curriculum's stage
  checks, the periodic evaluation that keeps the best model, checkpoints and resuming.
"""

from __future__ import annotations

import collections
import hashlib
import json
import math
import time
from pathlib import Path

import msgpack
import numpy as np

from rlnav.agent.actions import ActionSet
from rlnav.agent.config import TrainConfig
from rlnav.agent.encoding import Encoder
from rlnav.agent.model import ModelError, ModelFile, NetworkSpec, NumpyQNet, code_version
from rlnav.agent.policy import LearnedPolicy
from rlnav.agent.qlearning import QTable
from rlnav.agent.replay import NStep, PrioritizedReplay, ReplayBuffer
from rlnav.geometry import area_between_paths, path_length
from rlnav.profile import get_profile
from rlnav.runtime import atomic_write
from rlnav.sim.env import EnvConfig, NavCore
from rlnav.sim.world import LidarConfig, Perturbation

TRAIN_SEED_STRIDE = 100_000          # training episode i of seed s draws scenario seed s * stride + i


def env_config(cfg: TrainConfig, scenario: str, train: bool = True) -> EnvConfig:
    """The environment of a training run (``train=False``: without the sim-to-real randomisation)."""
    lidar = LidarConfig(range_max=cfg.encoding.range_max)
    pert = Perturbation()
    if train:
        lidar = LidarConfig(range_max=cfg.encoding.range_max, noise_std=cfg.lidar_noise, dropout=cfg.lidar_dropout)
        pert = Perturbation(odom_drift=cfg.odom_drift, latency_steps=cfg.latency_steps,
                            limit_scale=tuple(cfg.limit_scale))
    return EnvConfig(scenario=scenario, profile=cfg.profile, actions=cfg.actions, encoding=cfg.encoding,
                     reward=cfg.reward, lidar=lidar, perturbation=pert)


def epsilon_at(cfg: TrainConfig, episode: int) -> float:
    frac = min(1.0, episode / max(1, cfg.eps_decay_episodes))
    return cfg.eps_start + frac * (cfg.eps_end - cfg.eps_start)


# ---------------------------------------------------------------- actor


def path_deviation(env: NavCore) -> float:
    """The run's area between the planned and the executed path (Table 3's metric) over the plan's
    length: the mean distance from the path in metres, comparable between runs of different lengths."""
    plan = env.world.plan
    return area_between_paths(plan, [p[1:3] for p in env.trajectory]) / max(path_length(plan), 1e-9)


def episode_record(env: NavCore, robot: str, epsilon: float) -> dict:
    """The worker's part of an episode's record (the trainer adds run_id, episode, loss, stamp)."""
    return {"robot": robot, "scenario": env.scenario.name, "seed": int(env.seed), "reward": float(env.ret),
            "length": int(env.steps), "outcome": env.outcome, "reason": env.reason, "epsilon": float(epsilon),
            "time_s": round(env.world.t, 4), "greedy": epsilon == 0.0,
            "trajectory": [[round(v, 4) for v in p] for p in env.trajectory],
            "rewards": [round(float(v), 5) for v in env.rewards]}


class Actor:
    """Epsilon-greedy episodes on one environment, acting with numpy only."""

    def __init__(self, cfg: TrainConfig, robot: str = "local", scenario: str | None = None, seed: int = 0):
        self.cfg = cfg
        self.robot = robot
        self.env = NavCore(env_config(cfg, scenario or cfg.curriculum[0]))
        self.rng = np.random.default_rng(seed)
        self.qnet: NumpyQNet | None = None
        self.qtable: QTable | None = None
        self.model_version = -1

    def set_scenario(self, name: str) -> None:
        """Run the stage ``name`` from now on (a scenario, or several joined by ``+``)."""
        self.env.set_stage(name)

    def set_model(self, model: ModelFile, version: int = 0) -> None:
        """Act with ``model`` from now on; refuses (ModelError) one that does not fit this environment."""
        if model.encoding != self.env.cfg.encoding or len(model.actions) != self.env.n_actions \
                or model.agent != self.cfg.agent:
            raise ModelError("weights of another encoding, action set or agent than this worker's run")
        if model.agent == "dqn":
            self.qnet = model.qnet()
        else:
            qt = QTable(self.env.encoder, len(model.actions), self.cfg.q_alpha)
            qt.load_arrays(model.qkeys, model.qvalues)
            self.qtable = qt
        self.model_version = version

    def set_numpy(self, params: dict, spec: NetworkSpec) -> None:
        """In-process shortcut: the learner's current weights, without a model file round trip."""
        self.qnet = NumpyQNet(spec, params, self.env.encoder.scale)

    def act(self, obs: np.ndarray, epsilon: float) -> int:
        if self.rng.random() < epsilon:
            return int(self.rng.integers(self.env.n_actions))
        if self.qnet is not None:
            return int(np.argmax(self.qnet(obs)))
        if self.qtable is not None:
            return self.qtable.act(obs)
        return int(self.rng.integers(self.env.n_actions))

    def run(self, seed: int, epsilon: float, on_step=None) -> dict:
        """One episode; ``on_step(obs, a, r, next_obs, terminated, ended)`` after each step (the
        in-process learner trains there, a worker batches). Returns the episode's record."""
        env = self.env
        obs = env.reset(seed)
        while True:
            a = self.act(obs, epsilon)
            nxt, r, term, trunc, _ = env.step(a)
            if on_step is not None:
                on_step(obs, a, r, nxt, term, term or trunc)
            obs = nxt
            if term or trunc:
                return episode_record(env, self.robot, epsilon)

    def close(self) -> None:
        self.env.close()


# ---------------------------------------------------------------- learner


class Learner:
    """Replay, updates, schedule and model of one training run (DQN or Q-learning)."""

    def __init__(self, cfg: TrainConfig, run_id: str = "run"):
        self.cfg = cfg
        self.run_id = run_id
        self.encoder = Encoder(cfg.encoding)
        self.actions = ActionSet.named(cfg.actions)
        self.obs_dim, self.n_actions = cfg.encoding.dim, len(self.actions)
        Buf = PrioritizedReplay if cfg.prioritized and cfg.agent == "dqn" else ReplayBuffer
        kw = {"alpha": cfg.per_alpha, "beta": cfg.per_beta} if Buf is PrioritizedReplay else {}
        self.buffer = Buf(cfg.buffer_size, self.obs_dim, seed=cfg.seed, **kw)
        self.nstep: dict[str, NStep] = {}
        if cfg.agent == "dqn":
            from rlnav.agent.dqn import DQN  # torch: the learner's process only
            self.dqn = DQN(cfg, self.obs_dim, self.n_actions, self.encoder.scale)
            self.qtable = None
        elif cfg.agent == "qlearning":
            self.dqn = None
            self.qtable = QTable(self.encoder, self.n_actions, cfg.q_alpha)
        else:
            raise ValueError(f"unknown agent {cfg.agent!r}; known: dqn, qlearning")
        self.transitions = 0          # accepted one-step transitions
        self.dropped = 0              # refused (wrong shape, non-finite, bad action)
        self.episodes = 0             # training episodes finished
        self.last_loss: float | None = None
        self._losses: collections.deque = collections.deque(maxlen=200)
        self.stage = 0
        self.best: dict = {}
        self.rng = np.random.default_rng(cfg.seed + 1)
        self.started = time.time()
        self._started_at: int | None = None   # transitions count when updates began
        self._done = 0                         # updates done since then

    # ------------------------------------------------------------ schedule

    @property
    def updates(self) -> int:
        return self.dqn.updates if self.dqn is not None else self.qtable.updates

    def epsilon(self) -> float:
        return epsilon_at(self.cfg, self.episodes)

    def mean_loss(self) -> float | None:
        return float(np.mean(self._losses)) if self._losses else None

    # ------------------------------------------------------------ ingest

    def valid(self, obs, action, reward, next_obs) -> bool:
        D = self.obs_dim
        try:
            return (np.shape(obs) == (D,) and np.shape(next_obs) == (D,) and 0 <= int(action) < self.n_actions
                    and float(action) == int(action) and math.isfinite(float(reward))
                    and bool(np.all(np.isfinite(obs))) and bool(np.all(np.isfinite(next_obs))))
        except (TypeError, ValueError, OverflowError):
            return False

    def ingest(self, source: str, obs, action, reward, next_obs, terminated, ended) -> bool:
        """One one-step transition from actor ``source`` (in that actor's order); False if dropped."""
        if not self.valid(obs, action, reward, next_obs):
            self.dropped += 1
            ns = self.nstep.get(source)
            if ns is not None:
                ns.clear()  # a hole in that actor's stream: do not splice n-step returns across it
            return False
        ns = self.nstep.get(source)
        if ns is None:
            ns = self.nstep[source] = NStep(self.cfg.n_step, self.cfg.gamma)
        for o, a, R, n, done, disc in ns.push(obs, int(action), float(reward), next_obs, bool(terminated), bool(ended)):
            self.buffer.add(o, a, R, n, done, disc)
            if self.qtable is not None:
                self.qtable.update_one(o, a, R, n, done, disc)
        self.transitions += 1
        return True

    def forget(self, source: str) -> None:
        """An actor went away: drop its half-built n-step transitions."""
        self.nstep.pop(source, None)

    # ------------------------------------------------------------ updates

    def owed(self) -> int:
        """Updates owed at the replay ratio: DQN one per ``train_freq`` transitions once the buffer holds
        ``learning_starts``; Q-learning ``q_replay`` replayed ones per transition."""
        if self._started_at is None:
            if len(self.buffer) < max(self.cfg.learning_starts, self.cfg.batch_size, 1):
                return 0
            self._started_at = self.transitions
        since = self.transitions - self._started_at
        n = self.cfg.q_replay * since if self.dqn is None else since // self.cfg.train_freq
        return max(0, n - self._done)

    def train(self, max_updates: int | None = None) -> int:
        """Do the owed updates (at most ``max_updates``); returns how many were done."""
        n = self.owed()
        if max_updates is not None:
            n = min(n, max_updates)
        for _ in range(n):
            if self.dqn is None:
                self.qtable.update(self.buffer.sample(1))
                continue
            if isinstance(self.buffer, PrioritizedReplay):
                frac = min(1.0, self.episodes / max(1, self.cfg.episodes))
                self.buffer.beta = self.cfg.per_beta + frac * (1.0 - self.cfg.per_beta)
            b = self.buffer.sample(self.cfg.batch_size)
            loss, td = self.dqn.update(b)
            self.buffer.update_priorities(b["index"], td)
            self._losses.append(loss)
            self.last_loss = loss
        self._done += n
        return n

    # ------------------------------------------------------------ models

    def numpy_params(self) -> dict:
        return self.dqn.numpy_params()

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

    def checkpoint(self, extra: dict | None = None, with_buffer: bool = False) -> bytes:
        """Everything needed to resume: networks, optimiser, counters, schedule and curriculum state."""
        body = {"config": self.cfg.to_dict(), "run_id": self.run_id, "episodes": self.episodes,
                "transitions": self.transitions, "dropped": self.dropped, "stage": self.stage,
                "best": self.best, "extra": extra or {}, "code_version": code_version(), "stamp": time.time(),
                "rng": json.dumps(self.rng.bit_generator.state), "buffer_rng": json.dumps(self.buffer.rng.bit_generator.state)}
        if self.dqn is not None:
            body["dqn"] = self.dqn.state_dict()
        else:
            keys, vals = self.qtable.arrays()
            body["qtable"] = {"keys": keys, "values": vals, "updates": self.qtable.updates}
        if with_buffer:
            body["buffer"] = self.buffer.state_dict()
        return pack_checkpoint(body)

    def restore(self, data: bytes, where: str = "checkpoint") -> dict:
        """Resume from :meth:`checkpoint` bytes; refuses (ModelError) a truncated one or one that does not
        fit this configuration, before changing anything."""
        body = unpack_checkpoint(data, where)
        theirs = body.get("config", {})
        for k in ("agent", "actions", "hidden", "dueling"):
            mine = self.cfg.to_dict()[k]
            if theirs.get(k) != mine:
                raise ModelError(f"{where}: trained with {k}={theirs.get(k)!r}, this run is configured with {mine!r}")
        if theirs.get("encoding") != self.cfg.encoding.to_dict():
            raise ModelError(f"{where}: its state encoding differs from this run's")
        if self.dqn is not None:
            self.dqn.load_state_dict(body["dqn"])   # checks every layer's shape first
        else:
            q = body["qtable"]
            self.qtable.load_arrays(np.asarray(q["keys"]), np.asarray(q["values"]))
            self.qtable.updates = int(q["updates"])
        if "buffer" in body:
            self.buffer.load_state_dict(body["buffer"])
        self.episodes, self.dropped = int(body["episodes"]), int(body["dropped"])
        self.transitions = int(body["transitions"])
        self._started_at, self._done = None, 0   # updates resume once the buffer holds learning_starts
        self.stage, self.best, self.run_id = int(body["stage"]), body.get("best") or {}, body.get("run_id", self.run_id)
        for gen, key in ((self.rng, "rng"), (self.buffer.rng, "buffer_rng")):
            try:
                gen.bit_generator.state = json.loads(body[key])
            except (KeyError, TypeError, ValueError):
                pass
        return body.get("extra", {})


# ---------------------------------------------------------------- checkpoint envelope

CKPT_FORMAT = "rlnav-checkpoint"
CKPT_VERSION = 1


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
    b = msgpack.packb(body, default=_enc, use_bin_type=True, strict_types=False)
    return msgpack.packb({"format": CKPT_FORMAT, "format_version": CKPT_VERSION,
                          "sha256": hashlib.sha256(b).hexdigest(), "body": b}, use_bin_type=True)


def unpack_checkpoint(data: bytes, where: str = "checkpoint") -> dict:
    try:
        env = msgpack.unpackb(data, raw=False)
    except Exception as e:
        raise ModelError(f"{where}: not a checkpoint (truncated or not msgpack: {type(e).__name__})") from None
    if not isinstance(env, dict) or env.get("format") != CKPT_FORMAT:
        raise ModelError(f"{where}: not an rlnav checkpoint")
    if env.get("format_version") != CKPT_VERSION:
        raise ModelError(f"{where}: checkpoint version {env.get('format_version')!r}, this code reads {CKPT_VERSION}")
    body = env.get("body")
    if not isinstance(body, bytes) or hashlib.sha256(body).hexdigest() != env.get("sha256"):
        raise ModelError(f"{where}: the checkpoint's body does not match its digest (truncated or altered)")
    return msgpack.unpackb(body, raw=False, object_hook=_dec, strict_map_key=False)


# ---------------------------------------------------------------- evaluation and curriculum


class Evaluator:
    """Greedy runs of a model on the same seeds each time (``cfg.eval_seed`` + i), driven as the planner
    drives: through :class:`rlnav.control.core.PlannerCore` (the ``dqn``/``qlearning`` plugin, the goal
    checker, the velocity smoother and the safety layer) in this process. Runs end on the world's
    outcomes only (a deployed robot has no agent ends), or after ``STALL_S`` seconds without progress
    along the path (counted as a timeout, to keep evaluations short). ``through_planner=False`` runs the
    bare policy instead (the model's greedy action, no safety layer)."""

    STALL_S = 15.0

    def __init__(self, cfg: TrainConfig, through_planner: bool = True, lidar: LidarConfig | None = None,
                 perturbation: Perturbation | None = None):
        """``lidar`` and ``perturbation``: evaluate on a perturbed world (default: the clean one)."""
        self.cfg = cfg
        self.envs: dict[str, NavCore] = {}
        self.through_planner = through_planner
        self.lidar, self.perturbation = lidar, perturbation

    def env(self, scenario: str) -> NavCore:
        if scenario not in self.envs:
            ec = env_config(self.cfg, scenario, train=False)
            if self.lidar is not None:
                ec.lidar = self.lidar
            if self.perturbation is not None:
                ec.perturbation = self.perturbation
            self.envs[scenario] = NavCore(ec)
        return self.envs[scenario]

    def _driver(self, model: ModelFile, env: NavCore, through_planner: bool):
        """(reset(), command() -> (v, w)) for one model."""
        if through_planner:
            from rlnav.control.core import PlannerCore
            core = PlannerCore(model.agent, env.world.base_profile, model=model,
                               core_params={"control_period": env.cfg.dt, "goal_tolerance": env.scenario.goal_tolerance})

            def reset():
                core.set_plan(env.world.plan, env.world.goals)

            def command():
                v, w, _ = core.compute(env.world.t, env.pose, env.vel, env.scan)
                return v, w
            return reset, command
        policy = LearnedPolicy(model, env.world.base_profile)

        def reset():
            policy.reset(env.world.plan, env.world.goals, env.scenario.goal_tolerance)

        def command():
            return policy.command(env.pose, env.vel, env.scan)
        return reset, command

    def evaluate(self, model: ModelFile, scenario: str, runs: int, on_episode=None, as_trained: bool = False) -> dict:
        """``as_trained``: the bare policy under the training's own ends (the curriculum's check of what
        the agent has learned, without the planner's safety layer to help it)."""
        env = self.env(scenario)
        driver = "planner" if self.through_planner and not as_trained else "policy"
        reset, command = self._driver(model, env, driver == "planner")
        outcomes: collections.Counter = collections.Counter()
        times, deviations = [], []
        for i in range(runs):
            seed = self.cfg.eval_seed + i
            env.reset(seed)
            reset()
            while True:
                v, w = command()
                _, _, term, trunc, _ = env.step_velocity(v, w, world_ends_only=not as_trained, stall_s=self.STALL_S)
                if term or trunc:
                    break
            outcomes[env.outcome] += 1
            if env.outcome == "reached":
                times.append(env.world.t)
                deviations.append(path_deviation(env))
            if on_episode is not None:
                on_episode(episode_record(env, "eval", 0.0))
        return {"scenario": scenario, "runs": runs, "success": outcomes["reached"] / max(1, runs),
                "mean_time_s": round(float(np.mean(times)), 2) if times else None,
                "mean_deviation_m": round(float(np.mean(deviations)), 4) if deviations else None,
                "outcomes": dict(outcomes), "driver": driver}

    def close(self) -> None:
        for e in self.envs.values():
            e.close()


# ---------------------------------------------------------------- files of a run


class RunFiles:
    """A run's folder: the episode log (JSON lines), the checkpoint, the best model."""

    def __init__(self, run_dir, out: str | None = None):
        self.dir = Path(run_dir)
        self.dir.mkdir(parents=True, exist_ok=True)
        self.log_path = self.dir / "episodes.jsonl"
        self.ckpt_path = self.dir / "checkpoint.rlnav-ckpt"
        self.out = Path(out) if out else self.dir / "best.rlnav"
        self._log = None

    def log(self, record: dict) -> None:
        if self._log is None:
            self._log = open(self.log_path, "a", buffering=1)
        self._log.write(json.dumps(record, separators=(",", ":")) + "\n")

    def save_checkpoint(self, data: bytes) -> None:
        atomic_write(self.ckpt_path, data)

    def load_checkpoint(self) -> bytes | None:
        return self.ckpt_path.read_bytes() if self.ckpt_path.is_file() else None

    def close(self) -> None:
        if self._log is not None:
            self._log.close()
            self._log = None


# ---------------------------------------------------------------- a training run


class TrainingRun:
    """What happens after each episode, for both paths: counting, the log, the curriculum, the periodic
    greedy evaluation that picks the best model (written atomically to ``files.out``), checkpoints.

    ``publish(kind, payload)`` receives ``("episode", record)`` and ``("model", model_bytes)`` whenever
    they happen (the service puts them on the bus; ``rlnav train`` passes nothing)."""

    def __init__(self, cfg: TrainConfig, run_id: str, files: RunFiles, publish=None, say=print):
        self.cfg = cfg
        self.run_id = run_id
        self.files = files
        self.publish = publish or (lambda kind, payload: None)
        self.say = say
        self.learner = Learner(cfg, run_id)
        self.evaluator = Evaluator(cfg)
        self.evals: list[dict] = []
        self.candidates: list[dict] = []     # evaluated models that may still be kept (_keep_best)
        self.solved: dict | None = None     # the first full evaluation at or above target_success
        self.eval_runs = 0                   # greedy evaluation runs so far (their own numbering)
        self.t0 = time.perf_counter()
        self.cpu0 = time.process_time()
        self.wall_before = 0.0               # wall seconds of the run before a resume

    @property
    def stage_name(self) -> str:
        return self.cfg.curriculum[min(self.learner.stage, len(self.cfg.curriculum) - 1)]

    @property
    def last_stage(self) -> bool:
        return self.learner.stage >= len(self.cfg.curriculum) - 1

    def wall(self) -> float:
        return self.wall_before + time.perf_counter() - self.t0

    def seed_of(self, episode: int) -> int:
        return self.cfg.seed * TRAIN_SEED_STRIDE + episode

    def done(self) -> bool:
        return self.learner.episodes >= self.cfg.episodes or (self.cfg.stop_at_target and self.solved is not None)

    # ------------------------------------------------------------ per episode

    def episode_done(self, rec: dict) -> dict:
        L = self.learner
        L.episodes += 1
        rec = {"run_id": self.run_id, "episode": L.episodes, **rec, "loss": L.mean_loss(), "stamp": time.time()}
        self.files.log(rec)
        self.publish("episode", rec)
        if not self.last_stage:
            if L.episodes % self.cfg.stage_check_every == 0:
                ev = self.evaluator.evaluate(L.model(), self.stage_name, self.cfg.stage_eval_runs, as_trained=True)
                if ev["success"] >= self.cfg.stage_success:
                    self.say(f"[rlnav] episode {L.episodes}: greedy success {ev['success']:.0%} on "
                             f"{self.stage_name}; next stage {self.cfg.curriculum[L.stage + 1]}")
                    L.stage += 1
        elif L.episodes % self.cfg.eval_every == 0 or L.episodes >= self.cfg.episodes:
            self.evaluate()
        return rec

    def evaluate(self) -> dict:
        """Screening evaluation, then the full one when the screening reaches the target; keeps the best."""
        L, c = self.learner, self.cfg
        model = L.model()
        scen = c.curriculum[-1]
        ev = self.evaluator.evaluate(model, scen, c.eval_quick, on_episode=self._eval_record)
        if ev["success"] >= c.target_success and c.eval_episodes > c.eval_quick:
            ev = self.evaluator.evaluate(model, scen, c.eval_episodes, on_episode=self._eval_record)
        ev.update(episode=L.episodes, updates=L.updates, wall_s=round(self.wall(), 2))
        self.evals.append(ev)
        model.metrics = {"greedy_success": ev["success"], "eval_runs": ev["runs"], "eval_scenario": scen,
                         "eval_seed": c.eval_seed, "episodes": L.episodes, "updates": L.updates,
                         "wall_s": round(self.wall(), 1), "mean_time_s": ev["mean_time_s"],
                         "mean_deviation_m": ev["mean_deviation_m"], "driver": ev["driver"]}
        self._keep_best({"success": ev["success"], "deviation": ev["mean_deviation_m"], "episode": L.episodes,
                         "runs": ev["runs"], "data": model.to_bytes()})
        if self.solved is None and ev["runs"] >= c.eval_episodes and ev["success"] >= c.target_success:
            self.solved = {"episode": L.episodes, "wall_s": round(self.wall(), 2), "success": ev["success"],
                           "cpu_s": round(time.process_time() - self.cpu0, 1)}
        return ev

    def _keep_best(self, cand: dict) -> None:
        """The kept model: the highest greedy success, and among the evaluations within ``select_margin``
        of it the one closest to the path (the lowest mean deviation: Table 3's area per metre of
        plan). The candidates within the margin keep their model bytes, so a later, higher success that
        pushes the kept one out hands over to the closest of those left, not just to itself."""
        def order(x):       # the pick's order: the closest, then the more successful, then the earlier
            return (math.inf if x["deviation"] is None else x["deviation"], -x["success"], x["episode"])
        self.candidates.append(cand)
        top = max(x["success"] for x in self.candidates)
        alive = [x for x in self.candidates if x["success"] >= top - self.cfg.select_margin - 1e-9]
        # one that another matches in success and beats in the order can never be picked again
        self.candidates = [x for x in alive if not any(y is not x and y["success"] >= x["success"]
                                                       and order(y) < order(x) for y in alive)]
        pick = min(self.candidates, key=order)
        if self.learner.best.get("episode") == pick["episode"]:
            return
        atomic_write(self.files.out, pick["data"])
        self.learner.best = {"episode": pick["episode"], "success": pick["success"], "runs": pick["runs"],
                             "deviation_m": pick["deviation"]}
        self.publish("model", pick["data"])

    def _eval_record(self, rec: dict) -> None:
        """A greedy evaluation run: its own numbering under ``<run_id>:eval`` (the training episode it
        followed is ``after_episode``), so it never takes a training episode's (run_id, episode)."""
        self.eval_runs += 1
        rec = {"run_id": f"{self.run_id}:eval", "episode": self.eval_runs, **rec, "loss": None,
               "stamp": time.time(), "after_episode": self.learner.episodes}
        self.files.log(rec)
        self.publish("episode", rec)

    def finish(self) -> None:
        """At the end of training: evaluate the final weights unless that was just done, so ``out`` holds
        the best model of the whole run (and exists even when no periodic evaluation ran)."""
        stale = not self.evals or self.evals[-1]["episode"] != self.learner.episodes
        if (stale and self.last_stage) or not self.files.out.exists():
            self.evaluate()

    # ------------------------------------------------------------ checkpoints

    def checkpoint(self, with_buffer: bool = False) -> None:
        self.files.save_checkpoint(self.learner.checkpoint(
            extra={"wall_s": self.wall(), "evals": self.evals[-50:], "solved": self.solved, "eval_runs": self.eval_runs,
                   "candidates": self.candidates},
            with_buffer=with_buffer))

    def resume(self) -> bool:
        data = self.files.load_checkpoint()
        if data is None:
            return False
        extra = self.learner.restore(data, str(self.files.ckpt_path))
        self.wall_before = float(extra.get("wall_s", 0.0))
        self.t0 = time.perf_counter()
        self.evals = list(extra.get("evals", []))
        self.solved = extra.get("solved")
        self.eval_runs = int(extra.get("eval_runs", 0))
        self.candidates = list(extra.get("candidates", []))
        self.run_id = self.learner.run_id
        return True

    def close(self) -> None:
        self.evaluator.close()
        self.files.close()
