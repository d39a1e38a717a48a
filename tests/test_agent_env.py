"""The learning environment: Gymnasium's env checker, the analytic lidar against PyBullet's, episodes."""

import math

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import rlnav.sim.env  # noqa: F401  (registers rlnav/Navigation-v0)
from rlnav.sim.env import ENV_ID, EnvConfig, NavCore
from rlnav.sim.world import box_ranges


def test_registered_env_passes_gymnasium_check_env():
    env = gym.make(ENV_ID, scenario="train_stage2")
    check_env(env.unwrapped, skip_render_check=True)
    obs, info = env.reset(seed=3)
    assert env.observation_space.contains(obs) and obs.shape == (14,) and info["seed"] == 3
    obs, r, term, trunc, info = env.step(0)
    assert env.observation_space.contains(obs) and isinstance(r, float)
    env.close()


def test_env_keywords_reach_the_encoding_and_actions():
    env = gym.make(ENV_ID, scenario="scn1b", actions="fine", encoding={"goal_features": True})
    assert env.action_space.n == 15 and env.observation_space.shape == (16,)
    env.close()


def test_same_seed_same_episode():
    core = NavCore(EnvConfig(scenario="train_stage2"))
    runs = []
    for _ in range(2):
        o = core.reset(7)
        seq = [o]
        for a in [0] * 10 + [1] * 5:
            o, *_ = core.step(a)
            seq.append(o)
        runs.append(np.array(seq))
    assert np.array_equal(runs[0], runs[1])
    core.close()


def test_box_ranges_by_hand():
    # a 1 x 3 box centred 2.5 m ahead: the ray straight ahead hits its face at 2.0
    cos_d, sin_d = np.array([1.0, 0.0, -1.0]), np.array([0.0, 1.0, 0.0])
    t, hit = box_ranges(0.0, 0.0, cos_d, sin_d, [(2.5, 0.0, 1.0, 3.0, 0.0)], 0.12, 3.5)
    assert hit.tolist() == [True, False, False] and t[0] == pytest.approx(2.0)
    # rotated 90 degrees it is 3 m deep along x: face at 2.5 - 1.5 = 1.0
    t, _ = box_ranges(0.0, 0.0, cos_d, sin_d, [(2.5, 0.0, 1.0, 3.0, math.pi / 2)], 0.12, 3.5)
    assert t[0] == pytest.approx(1.0)


@pytest.mark.parametrize("scenario", ["train_stage2", "scn2"])
def test_analytic_lidar_agrees_with_pybullet(scenario):
    core = NavCore(EnvConfig(scenario=scenario, lidar_model="analytic"))
    w = core.world
    rng = np.random.default_rng(0)
    beams = close = 0
    for ep in range(4):
        w.reset(ep)
        for _ in range(120):
            w.step(*[(1.0, 0.0), (0.3, -0.5), (0.3, 0.5)][rng.integers(3)])
            if w.outcome:
                break
            if w.clearance < 0.02:      # a ray starting inside a box: PyBullet is not consistent there
                continue
            a, b = w.ranges(), core.lidar.ranges()
            both = np.isfinite(a) & np.isfinite(b)
            diff = np.full(a.shape, np.inf)
            diff[both] = np.abs(a[both] - b[both])
            same = (np.isinf(a) & np.isinf(b)) | (diff < 1e-3)
            beams += len(a)
            close += int(same.sum())
    assert beams > 50_000 and close / beams > 0.999    # the rest graze a box's corner
    core.close()


def test_episode_ends_with_an_outcome_and_records():
    core = NavCore(EnvConfig(scenario="train_stage1"))
    core.reset(0)
    while True:
        obs, r, term, trunc, info = core.step(0)     # straight into the box
        if term or trunc:
            break
    assert term and info["outcome"] == "collision" and info["reason"] in ("too_close", "collision")
    assert r == core.cfg.reward.fail_reward
    assert len(core.trajectory) == core.steps + 1 and len(core.rewards) == core.steps
    core.close()


def test_a_mixed_stage_takes_its_scenarios_in_turn_by_seed():
    core = NavCore(EnvConfig(scenario="train_near,train_cross"))
    names = []
    for seed in (10, 11, 12, 13):
        core.reset(seed)
        names.append(core.scenario.name)
        core.step(0)
    assert names == ["train_near", "train_cross", "train_near", "train_cross"]
    # the same seed draws the same run of the same scenario
    a = core.reset(11)
    core.reset(10)
    assert np.array_equal(core.reset(11), a)
    core.set_stage("train_near,train_cross")          # the current stage: nothing rebuilt
    assert core.stage_name == "train_near,train_cross" and len(core.stage) == 2
    core.set_stage("train_stage2")
    core.reset(11)
    assert core.scenario.name == "train_stage2"
    core.close()
