"""The environment of a training configuration, and what an episode on it is recorded as."""

from __future__ import annotations

from rlnav.agent.config import TrainConfig
from rlnav.geometry import area_between_paths, path_length
from rlnav.sim.env import EnvConfig, NavCore
from rlnav.sim.world import LidarConfig, Perturbation


def env_config(cfg: TrainConfig, stage: str, train: bool = True) -> EnvConfig:
    """The environment of a training run on ``stage`` (``train=False``: without the sim-to-real
    randomisation, as the evaluation drives)."""
    r = cfg.randomisation
    lidar = LidarConfig(range_max=cfg.encoding.range_max)
    pert = Perturbation()
    if train:
        lidar = LidarConfig(range_max=cfg.encoding.range_max, noise_std=r.lidar_noise, dropout=r.lidar_dropout)
        pert = Perturbation(odom_drift=r.odom_drift, latency_steps=r.latency_steps, limit_scale=tuple(r.limit_scale))
    return EnvConfig(scenario=stage, profile=cfg.profile, actions=cfg.actions, encoding=cfg.encoding,
                     reward=cfg.reward, lidar=lidar, perturbation=pert, replan=cfg.replan)


def path_deviation(env: NavCore) -> float:
    """The run's area between the planned and the executed path (Table 3's metric) over the plan's
    length: the mean distance from the path in metres, comparable between runs of different lengths."""
    plan = env.world.plan
    return area_between_paths(plan, [p[1:3] for p in env.trajectory]) / max(path_length(plan), 1e-9)


def episode_record(env: NavCore, robot: str, epsilon: float) -> dict:
    """An actor's part of an episode's record (the loop adds run_id, episode, loss, stamp)."""
    return {"robot": robot, "scenario": env.scenario.name, "seed": int(env.seed), "reward": float(env.ret),
            "length": int(env.steps), "outcome": env.outcome, "reason": env.reason, "epsilon": float(epsilon),
            "time_s": round(env.world.t, 4), "greedy": epsilon == 0.0,
            "trajectory": [[round(v, 4) for v in p] for p in env.trajectory],
            "rewards": [round(float(v), 5) for v in env.rewards]}
