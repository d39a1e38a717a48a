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
            a, b = w.pybullet_ranges(), w.analytic_ranges()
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


def test_a_family_stage_drives_one_generated_world_per_run_of_it():
    core = NavCore(EnvConfig(scenario="corridor:val,train_near"))
    core.reset(0)
    assert core.scenario.name == "corridor-10000"
    core.reset(1)
    assert core.scenario.name == "train_near"
    core.reset(4)                                   # the family's third run: its third world
    assert core.scenario.name == "corridor-10002"
    core.close()


@pytest.mark.parametrize("stage, why", [("kitchen:train", "unknown family"), ("rooms:dev", "unknown split"),
                                        ("pillars:train", "test split only")])
def test_a_bad_family_stage_says_why(stage, why):
    with pytest.raises(ValueError, match=why):
        NavCore(EnvConfig(scenario=stage))


def test_the_env_replans_around_clutter_that_is_not_in_the_map():
    # BARN's setting: the cells are seen by the lidar only, the world's plan runs straight through them
    core = NavCore(EnvConfig(scenario="barn_unmapped:val", replan=True))
    core.reset(0)
    straight = core.world.plan.copy()
    replans = 0
    for _ in range(60):                              # towards the field, until the cells are near
        core.step_velocity(0.3, 0.0)
        replans += core.replanned
    assert replans >= 1 and not np.array_equal(core.encoder.plan, straight)
    # progress is measured along the plan followed
    f = core.encoder.features(core.pose, core.scan)
    assert core._progress == pytest.approx(f.progress, abs=1e-9)
    core.close()
