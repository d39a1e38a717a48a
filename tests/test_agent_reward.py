"""The reward's terminal cases and its per-step terms; action scaling onto a slower robot."""

import numpy as np
import pytest

from rlnav.agent.actions import ActionSet
from rlnav.agent.encoding import Features
from rlnav.agent.reward import OUTCOME_OF, RewardConfig, agent_end, reward
from rlnav.profile import PROFILES


def feats(angle=0.0, d=0.0, min_range=3.5, progress=1.0):
    return Features(angle=angle, path_distance=d, min_range=min_range, sector_min=np.full(12, min_range),
                    goal_distance=5.0, goal_bearing=0.0, progress=progress, path_length=7.0)


C = RewardConfig()


@pytest.mark.parametrize("f, outcome, r, reason", [
    (feats(), "reached", C.goal_reward, "reached"),
    (feats(), "collision", C.fail_reward, "collision"),
    (feats(), "out_of_bounds", C.fail_reward, "out_of_bounds"),
    (feats(d=3.01), None, C.fail_reward, "off_path"),
    (feats(min_range=0.19), None, C.fail_reward, "too_close"),
    (feats(angle=2.45), None, C.fail_reward, "off_heading"),
    (feats(angle=-2.45), None, C.fail_reward, "off_heading"),
    # the goal wins over a failure seen on the same step
    (feats(min_range=0.1), "reached", C.goal_reward, "reached"),
])
def test_terminal_cases(f, outcome, r, reason):
    got, terminal, why = reward(f, 1.0, outcome, C)
    assert (got, terminal, why) == (r, True, reason)
    assert OUTCOME_OF[why] in ("reached", "collision", "out_of_bounds")


def test_limits_themselves_do_not_end():
    assert agent_end(feats(d=3.0, angle=2.44, min_range=0.2), C) is None


def test_timeout_is_a_truncation_with_the_step_reward():
    r, terminal, why = reward(feats(), 1.0, "timeout", C)
    assert not terminal and why == "timeout" and r == pytest.approx(C.path_weight + C.angle_weight)


def test_step_reward_is_in_inverse_ratio_to_distance_and_angle():
    r0, _, _ = reward(feats(), 1.0, None, C)
    assert r0 == pytest.approx(C.path_weight + C.angle_weight)
    r_far, _, _ = reward(feats(d=C.path_scale), 1.0, None, C)
    assert r_far == pytest.approx(C.path_weight / 2 + C.angle_weight)
    r_turned, _, _ = reward(feats(angle=-C.angle_scale), 1.0, None, C)
    assert r_turned == pytest.approx(C.path_weight + C.angle_weight / 2)


def test_progress_and_step_cost_terms():
    cfg = RewardConfig(progress_weight=2.0, step_cost=0.05)
    r, _, _ = reward(feats(progress=1.1), 1.0, None, cfg)
    assert r == pytest.approx(cfg.path_weight + cfg.angle_weight + 2.0 * 0.1 - 0.05)


def test_actions_scale_onto_the_real_burger_keeping_curvature():
    paper = ActionSet.named("paper")
    assert paper.table == ((1.0, 0.0), (0.3, -0.5), (0.3, 0.5))
    sim = paper.scaled(PROFILES["burger_sim"])
    real = paper.scaled(PROFILES["turtlebot3_burger"])
    assert np.allclose(sim, paper.table)
    assert real[0].tolist() == pytest.approx([0.22, 0.0])
    assert real[1].tolist() == pytest.approx([0.066, -0.11])
    # same arcs: w / v unchanged
    assert real[2, 1] / real[2, 0] == pytest.approx(0.5 / 0.3)
    assert len(ActionSet.named("fine")) == 15
    with pytest.raises(ValueError, match="unknown action set"):
        ActionSet.named("nope")


def test_clearance_cost_is_linear_between_its_range_and_too_close():
    cfg = RewardConfig(clearance_weight=0.1, clearance_range=0.5)
    base = cfg.path_weight + cfg.angle_weight
    assert reward(feats(min_range=0.6), 1.0, None, cfg)[0] == pytest.approx(base)
    assert reward(feats(min_range=0.35), 1.0, None, cfg)[0] == pytest.approx(base - 0.05)
    assert reward(feats(min_range=0.2), 1.0, None, cfg)[0] == pytest.approx(base - 0.1)
    # off in the paper's reward
    assert reward(feats(min_range=0.25), 1.0, None, C)[0] == pytest.approx(base)


def test_area_term_costs_the_strip_swept_this_step():
    cfg = RewardConfig(area_weight=2.0)
    base, _, _ = reward(feats(d=0.5, progress=1.3), 1.0, None, RewardConfig())
    got, terminal, _ = reward(feats(d=0.5, progress=1.3), 1.0, None, cfg)
    assert not terminal and got == pytest.approx(base - 2.0 * 0.5 * 0.3)
    # on the path, or not getting farther along it, sweeps nothing
    assert reward(feats(d=0.0, progress=1.3), 1.0, None, cfg)[0] == pytest.approx(reward(feats(d=0.0, progress=1.3), 1.0, None, RewardConfig())[0])
    assert reward(feats(d=0.5, progress=0.9), 1.0, None, cfg)[0] == pytest.approx(reward(feats(d=0.5, progress=0.9), 1.0, None, RewardConfig())[0])
