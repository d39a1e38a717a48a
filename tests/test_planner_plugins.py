"""Each plugin drives a free straight path to its goal in the PyBullet world, within 10 Hz."""

import time
from pathlib import Path

import pytest

from rlnav.profile import PROFILES
from rlnav.scenario import parse_scenario
from rlnav.control.core import PlannerCore
from rlnav.control.drive import EnvRobot, WorldRobot, drive
from rlnav.sim.env import NavCore
from rlnav.sim.world import World

REPO = Path(__file__).resolve().parents[1]
FREE = {"name": "free_straight", "world": {"bounds": [[-6, -6], [14, 6]]}, "robot": {"start": [-3.9, 0.0, 0.0]},
        "goals": [[3.0, 0.0]], "obstacles": [{"size": [1.0, 1.0, 1.0], "position": [0.0, 2.5]}],
        "time_limit": 40.0}


def _free_world():
    return World(parse_scenario(FREE), PROFILES["burger_sim"])


@pytest.mark.parametrize("plugin", ["dwa", "teb"])
def test_classical_plugin_drives_a_free_straight_path(plugin):
    world = _free_world()
    core = PlannerCore(plugin, PROFILES["burger_sim"])
    t0 = time.process_time()
    r = drive(core, WorldRobot(world), seed=0)
    per_step = (time.process_time() - t0) / max(len(r.xy) - 1, 1)
    assert r.outcome == "reached", r.statuses
    assert r.t < 6.9 / PROFILES["burger_sim"].max_v * 1.6          # near full speed on 6.9 m
    assert max(abs(y) for _, y in r.xy) < 0.15                     # stays on the straight path
    assert r.min_clearance > 1.0
    assert per_step < 0.1                                  # of CPU: fits a 10 Hz period on a free core


@pytest.mark.parametrize("agent", ["dqn", "qlearning"])
def test_learned_plugin_drives_a_free_straight_path(agent):
    model = REPO / "models" / f"{agent}_default.rlnav"
    if not model.exists():
        pytest.skip(f"no trained model {model} in this checkout")
    core = PlannerCore(agent, PROFILES["burger_sim"], model=str(model))
    r = drive(core, WorldRobot(_free_world()), seed=0)
    assert r.outcome == "reached", r.statuses


WALL = {**FREE, "obstacles": [{"size": [0.5, 8.0, 1.0], "position": [0.0, 0.0]}], "time_limit": 15.0}


def test_dwa_stops_short_of_a_wall_it_cannot_pass():
    # a wide box straight across the path: DWA must not touch it (it waits or recovers)
    core = PlannerCore("dwa", PROFILES["burger_sim"])
    r = drive(core, WorldRobot(World(parse_scenario(WALL), PROFILES["burger_sim"])), seed=0)
    assert r.outcome == "timeout" and r.min_clearance > 0.02


def test_the_training_environment_ends_a_stalled_drive_early():
    # the trainer's evaluation drives the same loop through its environment, which gives up on a run
    # that has made no progress for stall_s seconds, long before the scenario's time limit
    env = NavCore(scenario=parse_scenario(WALL))
    r = drive(PlannerCore("dwa", PROFILES["burger_sim"]), EnvRobot(env, stall_s=4.0), seed=0)
    assert r.outcome == "timeout" and env.reason == "stalled"
    assert r.t < WALL["time_limit"] - 2.0 and len(r.xy) == len(env.trajectory)


def test_teb_passes_a_box_on_the_path_by_another_topology():
    sc = {**FREE, "obstacles": [{"size": [0.6, 1.2, 1.0], "position": [0.0, 0.0]}]}
    core = PlannerCore("teb", PROFILES["burger_sim"])
    r = drive(core, WorldRobot(World(parse_scenario(sc), PROFILES["burger_sim"])), seed=0)
    assert r.outcome == "reached" and r.min_clearance > 0.0
    assert max(abs(y) for _, y in r.xy) > 0.6                      # it went round the box


@pytest.mark.parametrize("plugin", ["dwa", "teb"])
def test_classical_plugin_passes_through_an_intermediate_goal(plugin):
    # a corner: the carrot must not cut it, or the first goal is never reached
    sc = {**FREE, "robot": {"start": [-1.5, 0.0, 0.0]}, "goals": [[1.5, 0.0], [1.5, 1.5]], "obstacles": [],
          "time_limit": 20.0}
    world = World(parse_scenario(sc), PROFILES["burger_sim"])
    r = drive(PlannerCore(plugin, PROFILES["burger_sim"]), WorldRobot(world), seed=0)
    assert r.outcome == "reached" and world.goal_index == 2


@pytest.mark.parametrize("stage", ["rooms:val", "barn_unmapped:val"])
def test_the_walls_model_drives_through_doors_and_unmapped_clutter(stage):
    """models/dqn_walls.rlnav as the trainer's greedy evaluation drives it (the planner core, replanning on
    the lidar's costmap): the first validation world of rooms (three doors) and of BARN-style clutter
    that only the lidar sees, to its goal without touching anything."""
    from rlnav.agent.config import TrainConfig
    from rlnav.agent.model import ModelFile
    from services.trainer.evaluation import Evaluator
    model = ModelFile.load(REPO / "models" / "dqn_walls.rlnav")
    ev = Evaluator(TrainConfig.from_dict(model.training))
    try:
        got = ev.evaluate(model, stage, runs=1)
    finally:
        ev.close()
    assert got["outcomes"] == {"reached": 1}, got
