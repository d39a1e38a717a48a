"""Gymnasium: ``gym.make("rlnav/Navigation-v0", ...)`` after ``import rlnav``, the rgb_array render,
check_env with its render check, SB3 training through gym.make, and RecordVideo."""

import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import rlnav
from rlnav.scenario import ScenarioError
from rlnav.sim import render
from tests.conftest import REPO

MAKE = 'gym.make("rlnav/Navigation-v0", scenario="scn1b", render_mode="rgb_array")'


def straight(env) -> int:
    """The env's fastest straight-ahead action."""
    return int(np.argmax([v - abs(w) for v, w in env.unwrapped.core.action_set.table]))


@pytest.mark.parametrize("imports", ["import rlnav\nimport gymnasium as gym", "import gymnasium as gym\nimport rlnav"])
def test_gym_make_works_as_written_after_import_rlnav(imports, tmp_path):
    code = f"""{imports}
import sys
assert "rlnav.sim.env" not in sys.modules      # registered without loading the env (pybullet)
env = {MAKE}
obs, info = env.reset(seed=0)
frame = env.render()
print(obs.shape, frame.shape, frame.dtype)
"""
    p = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stderr
    assert p.stdout.split("\n")[-2].endswith("(288, 480, 3) uint8")


def test_check_env_passes_with_its_render_check():
    env = eval(MAKE)
    check_env(env.unwrapped)               # skip_render_check=False: every declared mode is made and drawn
    assert env.unwrapped.metadata["render_modes"] == ["rgb_array"] and env.metadata["render_fps"] == 10
    env.close()


def test_the_frame_shows_the_world():
    env = eval(MAKE)
    u = env.unwrapped
    before = u.render()                    # before a reset: the map alone
    assert not (before == render.ROBOT).all(axis=2).any()
    env.reset(seed=0)
    first = env.render()
    view = u._view[1]

    def at(x, y, img=first):
        return tuple(img[int((view.y1 - y) / view.res), int((x - view.x0) / view.res)])

    def behind(w):                        # a pixel of the robot's disc off its (white) heading line
        return w.x - 2 * view.res * np.cos(w.yaw), w.y - 2 * view.res * np.sin(w.yaw)
    w = u.core.world
    assert at(*behind(w)) == render.ROBOT
    (ox, oy), size = w.obstacle_positions()[0], w.setup.obstacles[0].size
    assert at(ox, oy + size[1] / 2 - 2 * view.res) == render.OBSTACLE       # off the path across it
    mid = u.core.encoder.plan[len(u.core.encoder.plan) // 4]
    assert at(*mid) == render.PATH
    for color in (render.SCAN, render.GOAL):
        assert (first == color).all(axis=2).sum() > 5
    for _ in range(15):
        env.step(straight(env))           # the robot moves, and so does its disc
    moved = env.render()
    assert not np.array_equal(moved, first) and at(*behind(w), img=moved) == render.ROBOT
    env.close()


def test_walls_are_drawn():
    env = gym.make("rlnav/Navigation-v0", scenario="office", render_mode="rgb_array")
    env.reset(seed=0)
    assert (env.render() == render.WALL).all(axis=2).sum() > 100
    env.close()


def test_stable_baselines3_trains_it_through_gym_make():
    import torch
    from stable_baselines3 import DQN
    torch.set_num_threads(1)
    env = gym.make("rlnav/Navigation-v0", scenario="scn1b")
    model = DQN("MlpPolicy", env, learning_starts=100, train_freq=1, seed=0, verbose=0)
    before = [p.detach().clone() for p in model.q_net.parameters()]
    model.learn(total_timesteps=300)
    assert model.num_timesteps == 300 and model._n_updates >= 150
    assert any(not torch.equal(a, b) for a, b in zip(before, model.q_net.parameters()))
    obs, _ = env.reset(seed=1)
    action, _ = model.predict(obs, deterministic=True)
    assert env.action_space.contains(int(action))
    env.close()


def test_record_video_writes_a_file(tmp_path):
    import imageio_ffmpeg
    from gymnasium.wrappers import RecordVideo
    env = RecordVideo(gym.make("rlnav/Navigation-v0", scenario="scn1b", render_mode="rgb_array", max_episode_steps=30),
                      str(tmp_path / "videos"), episode_trigger=lambda ep: True, disable_logger=True)
    env.reset(seed=0)
    done = False
    while not done:
        _, _, term, trunc, _ = env.step(straight(env))
        done = term or trunc
    env.close()
    (video,) = (tmp_path / "videos").glob("*.mp4")
    frames, _ = imageio_ffmpeg.count_frames_and_secs(str(video))
    assert frames == 31                   # the reset's frame and one a step


def test_an_unknown_env_id_or_scenario_or_render_mode_is_refused_clearly():
    with pytest.raises(gym.error.NameNotFound, match="Navigaton.*doesn't exist.*Did you mean: `Navigation`"):
        gym.make("rlnav/Navigaton-v0")
    with pytest.raises(gym.error.NamespaceNotFound, match="rlnv"):
        gym.make("rlnv/Navigation-v0")
    with pytest.raises(ScenarioError, match="nope: no such scenario file"):
        gym.make("rlnav/Navigation-v0", scenario="nope")
    with pytest.raises(ValueError, match="renders \\['rgb_array'\\] only"):
        gym.make("rlnav/Navigation-v0", scenario="scn1b", render_mode="ansi")


def test_the_env_module_registers_the_same_id():
    from rlnav.sim.env import ENV_ID, register
    assert ENV_ID == rlnav.GYM_ENV_ID
    register()                            # again: no duplicate registration warning, the same spec
    assert gym.spec(ENV_ID).entry_point == "rlnav.sim.env:NavigationEnv"
