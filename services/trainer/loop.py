"""The training loop, read top to bottom (CleanRL's dqn.py is its model), and the actor that feeds it.

:func:`train` is the whole algorithm: act, n-step, add, sample, update, target, episode end,
evaluate, keep the best. ``rlnav train`` runs it with :class:`LocalActors` (one :class:`Actor`
stepping its own environment in this process); the trainer service (services/trainer/service.py)
runs the very same function with the transitions simulator workers send over Zenoh, each worker an
:class:`Actor` of its own. The DQN update is rlnav/agent/dqn.py, the buffer rlnav/agent/replay.py,
the environment rlnav/sim/env.py; the run's state and checkpoints are services/trainer/run.py.
"""

from __future__ import annotations

import math
import sys
import time
from typing import NamedTuple

import numpy as np

from rlnav.agent.config import TrainConfig
from rlnav.agent.model import ModelError, ModelFile, NumpyQNet
from rlnav.agent.qlearning import QTable
from rlnav.agent.replay import NStep, PrioritizedReplay
from rlnav.sim.env import NavCore
from services.trainer.env import env_config, episode_record
from services.trainer.run import Run


class Step(NamedTuple):
    """One one-step transition of an actor; the last of an episode carries the actor's episode record."""
    actor: str
    obs: np.ndarray
    action: int
    reward: float
    next_obs: np.ndarray
    terminated: bool
    ended: bool                      # the episode ended here (terminated or truncated)
    record: dict | None = None


def train(run: Run, actors, stop=None) -> None:
    """Train until ``run`` is done (or ``stop``, an Event, is set). ``actors`` gives the experience:
    ``act(run)`` returns the next steps, ``max_updates`` caps the updates of one pass, and
    ``publish(kind, payload)`` receives each ``"episode"`` record and each ``"model"`` kept."""
    cfg, algo = run.cfg, run.cfg.algorithm
    while not run.done() and not (stop is not None and stop.is_set()):
        # act: epsilon-greedy on the latest weights (Actor.choose), here or in a worker over the bus
        steps = actors.act(run)
        for s in steps:
            if not valid(s, run.obs_dim, run.n_actions):
                run.dropped += 1
                if s.actor in run.nsteps:
                    run.nsteps[s.actor].clear()    # a hole in that actor's stream: no return across it
                continue
            # n-step: the k-step return of each actor's stream, cut at the episode's end
            nstep = run.nsteps.get(s.actor)
            if nstep is None:
                nstep = run.nsteps[s.actor] = NStep(algo.n_step, algo.gamma)
            for t in nstep.push(s.obs, int(s.action), float(s.reward), s.next_obs, bool(s.terminated), bool(s.ended)):
                # add
                run.buffer.add(*t)
                if run.qtable is not None:
                    run.qtable.update_one(*t)        # tabular Q-learning learns from each as it comes
            run.transitions += 1
        # sample, update, target: the updates owed at the replay ratio (Run.owed)
        for _ in range(min(run.owed(), actors.max_updates)):
            if run.qtable is not None:               # Q-learning's optional replay (algorithm.q_replay)
                run.qtable.update(run.buffer.sample(1))
            else:
                if isinstance(run.buffer, PrioritizedReplay):    # beta anneals to 1 over the run
                    frac = min(1.0, run.episodes / max(1, cfg.episodes))
                    run.buffer.beta = cfg.replay.per_beta + frac * (1.0 - cfg.replay.per_beta)
                batch = run.buffer.sample(algo.batch_size)
                loss, td = run.dqn.update(batch)
                run.buffer.update_priorities(batch.index, td)
                run.losses.append(loss)
                run.dqn.update_target()
            run.trained += 1
        # episode end: the record, then the curriculum's check or the evaluation
        for rec in [s.record for s in steps if s.record is not None]:
            if run.done():
                break
            run.episodes += 1
            rec = {"run_id": run.run_id, "episode": run.episodes, **rec, "loss": run.mean_loss(), "stamp": time.time()}
            run.files.log(rec)
            actors.publish("episode", rec)
            cur = cfg.curriculum
            if not run.last_stage:
                # on a stage before the last: the bare greedy policy's success on it moves training on
                if run.episodes % cur.stage_check_every == 0:
                    ev = run.evaluator.evaluate(run.model(), run.stage_name, cur.stage_eval_runs, as_trained=True)
                    if ev["success"] >= cur.stage_success:
                        run.say(f"[rlnav] episode {run.episodes}: greedy success {ev['success']:.0%} on "
                                f"{run.stage_name}; next stage {cur.stages[run.stage + 1]}")
                        run.stage += 1
            elif run.episodes % cfg.evaluation.eval_every == 0 or run.episodes >= cfg.episodes:
                # evaluate the greedy policy through the planner, keep the best model
                evaluate(run, actors.publish)
    if stop is None or not stop.is_set():
        # the end: the final weights are evaluated unless that was just done, so the best model of
        # the whole run is kept (and one exists even when no periodic evaluation ran)
        stale = not run.evals or run.evals[-1]["episode"] != run.episodes
        if (stale and run.last_stage) or not run.files.out.exists():
            evaluate(run, actors.publish)


def valid(s: Step, dim: int, n_actions: int) -> bool:
    """A transition the buffer may take: the state's shape, finite values, an action of the set."""
    try:
        return (np.shape(s.obs) == (dim,) and np.shape(s.next_obs) == (dim,) and 0 <= int(s.action) < n_actions
                and float(s.action) == int(s.action) and math.isfinite(float(s.reward))
                and bool(np.all(np.isfinite(s.obs))) and bool(np.all(np.isfinite(s.next_obs))))
    except (TypeError, ValueError, OverflowError):
        return False


def evaluate(run: Run, publish) -> dict:
    """The screening evaluation on the last stage, then the full one when the screening reaches
    ``target_success``; the model is kept if it is the best so far (:func:`keep_best`)."""
    c = run.cfg.evaluation
    model = run.model()
    scen = c.stage or run.cfg.curriculum.stages[-1]

    def record(rec: dict) -> None:
        # a greedy run: numbered apart under "<run_id>:eval", after_episode says when it ran
        run.eval_runs += 1
        rec = {"run_id": f"{run.run_id}:eval", "episode": run.eval_runs, **rec, "loss": None,
               "stamp": time.time(), "after_episode": run.episodes}
        run.files.log(rec)
        publish("episode", rec)

    ev = run.evaluator.evaluate(model, scen, c.eval_quick, on_episode=record)
    if ev["success"] >= c.target_success and c.eval_episodes > c.eval_quick:
        ev = run.evaluator.evaluate(model, scen, c.eval_episodes, on_episode=record)
    ev.update(episode=run.episodes, updates=run.updates, wall_s=round(run.wall(), 2))
    run.evals.append(ev)
    model.metrics = {"greedy_success": ev["success"], "eval_runs": ev["runs"], "eval_scenario": scen,
                     "eval_seed": c.eval_seed, "episodes": run.episodes, "updates": run.updates,
                     "wall_s": round(run.wall(), 1), "mean_time_s": ev["mean_time_s"],
                     "mean_deviation_m": ev["mean_deviation_m"], "driver": ev["driver"]}
    keep_best(run, {"success": ev["success"], "deviation": ev["mean_deviation_m"], "episode": run.episodes,
                    "runs": ev["runs"], "data": model.to_bytes()}, publish)
    if run.solved is None and ev["runs"] >= c.eval_episodes and ev["success"] >= c.target_success:
        run.solved = {"episode": run.episodes, "wall_s": round(run.wall(), 2), "success": ev["success"],
                      "cpu_s": round(time.process_time() - run.cpu0, 1)}
    return ev


def keep_best(run: Run, cand: dict, publish) -> None:
    """The kept model: the highest greedy success, and among the evaluations within ``select_margin``
    of it the one closest to the path (the lowest mean deviation: Table 3's area per metre of plan).
    The candidates within the margin keep their model bytes, so a later, higher success that pushes
    the kept one out hands over to the closest of those left, not just to itself."""
    def order(x):       # the pick's order: the closest, then the more successful, then the earlier
        return (math.inf if x["deviation"] is None else x["deviation"], -x["success"], x["episode"])
    run.candidates.append(cand)
    top = max(x["success"] for x in run.candidates)
    alive = [x for x in run.candidates if x["success"] >= top - run.cfg.evaluation.select_margin - 1e-9]
    # one that another matches in success and beats in the order can never be picked again
    run.candidates = [x for x in alive if not any(y is not x and y["success"] >= x["success"]
                                                  and order(y) < order(x) for y in alive)]
    pick = min(run.candidates, key=order)
    if run.best.get("episode") == pick["episode"] or not run.files.save_model(pick["data"]):
        return
    run.best = {"episode": pick["episode"], "success": pick["success"], "runs": pick["runs"],
                "deviation_m": pick["deviation"]}
    publish("model", pick["data"])


# ---------------------------------------------------------------- acting


class Actor:
    """Epsilon-greedy episodes on one environment with the numpy network (or the Q-table) of the
    latest weights; no torch. A worker runs one; so does the loop in one process (:class:`LocalActors`)."""

    def __init__(self, cfg: TrainConfig, robot: str = "local", stage: str | None = None, seed: int = 0):
        self.cfg = cfg
        self.robot = robot
        self.env = NavCore(env_config(cfg, stage or cfg.curriculum.stages[0]))
        self.rng = np.random.default_rng(seed)
        self.qnet: NumpyQNet | None = None
        self.qtable: QTable | None = None
        self.model_version = -1
        self.obs: np.ndarray | None = None          # the state of the episode under way (None: none is)
        self.epsilon = 1.0

    def set_model(self, model: ModelFile, version: int = 0) -> None:
        """Act with ``model`` from now on; refuses (ModelError) one that does not fit this environment."""
        if model.encoding != self.env.cfg.encoding or len(model.actions) != self.env.n_actions \
                or model.agent != self.cfg.agent:
            raise ModelError("weights of another encoding, action set or agent than this worker's run")
        if model.agent == "dqn":
            self.qnet = model.qnet()
        else:
            qt = QTable(self.env.encoder, len(model.actions), self.cfg.algorithm.q_alpha)
            qt.load_arrays(model.qkeys, model.qvalues)
            self.qtable = qt
        self.model_version = version

    def choose(self, obs: np.ndarray, epsilon: float) -> int:
        if self.rng.random() < epsilon:
            return int(self.rng.integers(self.env.n_actions))
        if self.qnet is not None:
            return int(np.argmax(self.qnet(obs)))
        if self.qtable is not None:
            return self.qtable.act(obs)
        return int(self.rng.integers(self.env.n_actions))

    def begin(self, seed: int, epsilon: float) -> None:
        """Start an episode of the current stage (``env.set_stage`` switches it)."""
        self.obs, self.epsilon = self.env.reset(seed), epsilon

    def step(self) -> Step:
        """One epsilon-greedy step of the episode under way."""
        obs = self.obs
        a = self.choose(obs, self.epsilon)
        nxt, r, term, trunc, _ = self.env.step(a)
        ended = term or trunc
        self.obs = None if ended else nxt
        return Step(self.robot, obs, a, r, nxt, term, ended,
                    episode_record(self.env, self.robot, self.epsilon) if ended else None)

    def close(self) -> None:
        self.env.close()


class LocalActors:
    """The loop's experience in this process: one :class:`Actor`, one step a pass, on the run's stage,
    seed and epsilon, with the learner's weights copied in every ``weight_sync`` episodes (the
    Q-table is shared as it learns). ``on_record`` sees each episode record (a progress bar)."""

    max_updates = sys.maxsize

    def __init__(self, cfg: TrainConfig, on_record=None):
        self.actor = Actor(cfg, robot="local", seed=cfg.seed)
        self.on_record = on_record

    def act(self, run: Run) -> list[Step]:
        a = self.actor
        if a.obs is None:
            a.env.set_stage(run.stage_name)
            if run.dqn is not None:
                if run.episodes % run.cfg.exploration.weight_sync == 0 or a.qnet is None:
                    a.qnet = NumpyQNet(run.dqn.spec, run.dqn.numpy_params(), a.env.encoder.scale)
            else:
                a.qtable = run.qtable
            a.begin(run.seed_of(run.episodes), run.epsilon())
        return [a.step()]

    def publish(self, kind: str, payload) -> None:
        if kind == "episode" and self.on_record is not None:
            self.on_record(payload)

    def close(self) -> None:
        self.actor.close()
