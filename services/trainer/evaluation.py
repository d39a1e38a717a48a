"""Greedy runs of a model on fixed seeds, as a deployed robot drives it or as it was trained."""

from __future__ import annotations

import collections

import numpy as np

from rlnav.agent.config import TrainConfig
from rlnav.agent.model import ModelFile
from rlnav.agent.policy import LearnedPolicy
from rlnav.sim.env import NavCore
from rlnav.sim.world import LidarConfig, Perturbation
from services.trainer.env import env_config, episode_record, path_deviation


class Evaluator:
    """Greedy runs of a model on the same seeds each time (``evaluation.eval_seed`` + i), driven as the
    planner drives: through :class:`rlnav.control.core.PlannerCore` (the ``dqn``/``qlearning`` plugin,
    the goal checker, the velocity smoother and the safety layer) in this process. Runs end on the
    world's outcomes only (a deployed robot has no agent ends), or after ``STALL_S`` seconds without
    progress along the path (counted as a timeout, to keep evaluations short). ``as_trained`` runs the
    bare policy under the training's own ends instead (the model's greedy action, no safety layer)."""

    STALL_S = 15.0

    def __init__(self, cfg: TrainConfig, lidar: LidarConfig | None = None, perturbation: Perturbation | None = None):
        """``lidar`` and ``perturbation``: evaluate on a perturbed world (default: the clean one)."""
        self.cfg = cfg
        self.core: NavCore | None = None
        self.lidar, self.perturbation = lidar, perturbation
        # on_hold(True) before an evaluation and on_hold(False) after it: the trainer's loop is held
        # meanwhile, so its workers must wait (services/trainer/service.py)
        self.on_hold = None

    def env(self, scenario: str) -> NavCore:
        """The one environment of every evaluation, switched to ``scenario``: a PyBullet world is tens of
        MiB, so the evaluator holds one, not one per scenario evaluated."""
        if self.core is None:
            ec = env_config(self.cfg, scenario, train=False)
            if self.lidar is not None:
                ec.lidar = self.lidar
            if self.perturbation is not None:
                ec.perturbation = self.perturbation
            self.core = NavCore(ec)
        self.core.set_stage(scenario)
        return self.core

    @staticmethod
    def _driver(model: ModelFile, env: NavCore, as_trained: bool):
        """(reset(), command() -> (v, w)) for one model."""
        if not as_trained:
            from rlnav.control.core import PlannerCore
            core = PlannerCore(model.agent, env.world.base_profile, model=model,
                               core_params={"control_period": env.cfg.dt, "goal_tolerance": env.scenario.goal_tolerance})

            def reset():
                core.set_plan(env.world.plan, env.world.goals)
                core.set_bounds(env.scenario.bounds)

            def command():
                if env.replanned:          # the env replans as the planner's goal handler does
                    core.replace_plan(env.encoder.plan)
                v, w, _ = core.compute(env.world.t, env.pose, env.vel, env.scan)
                return v, w
            return reset, command
        policy = LearnedPolicy(model, env.world.base_profile)

        def reset():
            policy.reset(env.world.plan, env.world.goals, env.scenario.goal_tolerance)

        def command():
            if env.replanned:
                policy.replace_plan(env.encoder.plan)
            return policy.command(env.pose, env.vel, env.scan)
        return reset, command

    def evaluate(self, model: ModelFile, scenario: str, runs: int, on_episode=None, as_trained: bool = False) -> dict:
        """``as_trained``: the curriculum's check of what the agent has learned, without the planner's
        safety layer to help it. ``on_episode(record)`` after each run."""
        hold = self.on_hold or (lambda held: None)
        hold(True)
        try:
            return self._evaluate(model, scenario, runs, on_episode, as_trained)
        finally:
            hold(False)

    def _evaluate(self, model: ModelFile, scenario: str, runs: int, on_episode, as_trained: bool) -> dict:
        env = self.env(scenario)
        reset, command = self._driver(model, env, as_trained)
        outcomes: collections.Counter = collections.Counter()
        times, deviations = [], []
        for i in range(runs):
            env.reset(self.cfg.evaluation.eval_seed + i)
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
                "outcomes": dict(outcomes), "driver": "policy" if as_trained else "planner"}

    def close(self) -> None:
        if self.core is not None:
            self.core.close()
