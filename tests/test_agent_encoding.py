"""The state encoding against hand-computed cases: Table 1's band edges, sector boundaries, angle wrap."""

import math

import numpy as np
import pytest

from rlnav.agent.encoding import (TABLE1, EncodingConfig, Encoder, quantise_angle, quantise_range, range_bin,
                                  range_levels, sector_of)
from rlnav.messages import Scan


def scan(ranges, angle_min=-math.pi, range_max=3.5):
    r = np.asarray(ranges, dtype=np.float32)
    return Scan(stamp=0.0, angle_min=angle_min, angle_increment=2 * math.pi / len(r), range_min=0.12,
                range_max=range_max, ranges=r)


@pytest.mark.parametrize("r, q", [
    # band 0.0-0.2 at 0.05
    (0.0, 0.0), (0.049, 0.0), (0.05, 0.05), (0.1999, 0.15),
    # band 0.2-1.0 at 0.1 (a band's lower edge belongs to it; 0.3 is not 0.2 by float error)
    (0.2, 0.2), (0.3, 0.3), (0.37, 0.3), (0.7, 0.7), (0.9999, 0.9),
    # band 1.0-5.0 at 0.5
    (1.0, 1.0), (1.2, 1.0), (1.5, 1.5), (4.99, 4.5),
    # band 5-15 at 1.0 and 15-max at 5.0 (a long-range lidar)
    (5.0, 5.0), (14.99, 14.0), (15.0, 15.0), (19.99, 15.0), (20.0, 20.0), (29.0, 25.0),
])
def test_table1_band_edges(r, q):
    assert quantise_range(r, TABLE1, range_max=30.0) == pytest.approx(q, abs=1e-9)


def test_ranges_at_or_past_range_max_and_no_returns_read_range_max():
    q = quantise_range([3.49, 3.5, 3.7, np.inf, np.nan], TABLE1, range_max=3.5)
    assert q.tolist() == pytest.approx([3.0, 3.5, 3.5, 3.5, 3.5])


def test_range_levels_and_bins_of_the_burger_lidar():
    lv = range_levels(TABLE1, 3.5)
    # 4 levels at 0.05, 8 at 0.1, 5 at 0.5 (1.0 ... 3.0), then range_max
    assert len(lv) == 4 + 8 + 5 + 1
    assert lv[[0, 3, 4, 11, 12, 16, 17]].tolist() == pytest.approx([0.0, 0.15, 0.2, 0.9, 1.0, 3.0, 3.5])
    assert range_bin(quantise_range(lv)).tolist() == list(range(len(lv)))


def test_sector_boundaries_centred_ahead_counter_clockwise():
    w = math.radians(30)
    assert sector_of([0.0, w / 2 - 1e-6, -w / 2]).tolist() == [0, 0, 0]
    assert sector_of([w / 2, w, 1.5 * w - 1e-6]).tolist() == [1, 1, 1]       # 15 deg starts sector 1
    assert sector_of([math.pi / 2, math.pi, -math.pi, -math.pi / 2, -w / 2 - 1e-6]).tolist() == [3, 6, 6, 9, 11]


def test_sector_minimum_of_a_scan():
    enc = Encoder()
    enc.reset(np.array([[0.0, 0.0], [10.0, 0.0]]))
    r = np.full(360, np.inf)
    ang = -math.pi + 2 * math.pi / 360 * np.arange(360)
    r[np.argmin(np.abs(ang - 0.0))] = 2.0                       # ahead -> sector 0
    r[np.argmin(np.abs(ang - math.radians(15)))] = 0.37          # exactly on the 15 deg edge -> sector 1
    r[np.argmin(np.abs(ang - math.radians(14)))] = 1.2           # just before it -> sector 0
    r[np.argmin(np.abs(ang + math.pi / 2))] = 0.16               # right -> sector 9
    s = enc.encode((0.0, 0.0, 0.0), (0.0, 0.0), scan(r))
    assert s[2:].tolist() == pytest.approx([1.0, 0.3, 3.5, 3.5, 3.5, 3.5, 3.5, 3.5, 3.5, 0.15, 3.5, 3.5])


def test_angle_and_path_distance_by_hand():
    enc = Encoder(EncodingConfig(lookahead=1.0))
    enc.reset(np.array([[0.0, 0.0], [10.0, 0.0]]))
    empty = scan(np.full(360, np.inf))
    # 0.5 m left of the path at x=2: closest point (2, 0), lookahead (3, 0): angle atan2(-0.5, 1) - 0
    s = enc.encode((2.0, 0.5, 0.0), None, empty)
    assert s[0] == pytest.approx(0.35 * round(math.atan2(-0.5, 1.0) / 0.35))   # -0.4636 -> -0.35
    assert s[1] == pytest.approx(0.4)                                            # 0.5 m -> 0.4
    # heading +0.9 rad: angle -0.4636 - 0.9 = -1.3636 -> bin -4 (-1.4)
    assert enc.encode((2.0, 0.5, 0.9), None, empty)[0] == pytest.approx(-1.4)
    # beyond 3 m the distance reads 3 m (the episode ends there)
    assert enc.encode((2.0, 3.7, 0.0), None, empty)[1] == pytest.approx(3.0)


def test_angle_wraps_around():
    enc = Encoder()
    enc.reset(np.array([[0.0, 0.0], [-10.0, 0.0]]))            # the path goes towards -x
    empty = scan(np.full(360, np.inf))
    # heading 3.0 rad, lookahead bearing pi: difference pi - 3.0 = 0.1416 (not -6.14) -> bin 0
    assert enc.encode((0.0, 0.0, 3.0), None, empty)[0] == pytest.approx(0.0)
    # heading -3.0 rad: difference pi + 3.0 wraps to -0.1416 -> bin 0
    assert enc.encode((0.0, 0.0, -3.0), None, empty)[0] == pytest.approx(0.0)
    # heading -2.7: bearing pi - (-2.7) = 5.84 wraps to -0.44 -> bin -1
    assert enc.encode((0.0, 0.0, -2.7), None, empty)[0] == pytest.approx(-0.35)
    assert quantise_angle(math.pi - 1e-9, 0.35) == pytest.approx(0.35 * 9)
    assert quantise_angle(-math.pi, 0.35) == pytest.approx(-0.35 * 9)


def test_lookahead_clamps_at_the_path_end_and_goal_features():
    enc = Encoder(EncodingConfig(goal_features=True))
    enc.reset(np.array([[0.0, 0.0], [2.0, 0.0]]), goals=[(2.0, 0.0)])
    empty = scan(np.full(360, np.inf))
    s = enc.encode((1.5, -0.5, 0.0), None, empty)
    # lookahead is the path's end (2, 0): atan2(0.5, 0.5) = 0.785 -> 0.7
    assert s[0] == pytest.approx(0.7)
    assert s[14] == pytest.approx(0.6)          # goal distance 0.707 -> 0.6
    assert s[15] == pytest.approx(0.7)          # bearing 0.785 -> 0.7
    assert len(s) == enc.cfg.dim == 16 and enc.scale.shape == (16,)


def test_motion_feature_sees_an_approaching_obstacle_not_our_own_motion():
    enc = Encoder(EncodingConfig(motion_features=True), dt=0.1)
    enc.reset(np.array([[0.0, 0.0], [10.0, 0.0]]))
    ang = -math.pi + 2 * math.pi / 360 * np.arange(360)
    ahead = np.argmin(np.abs(ang))

    def at(d):
        r = np.full(360, np.inf)
        r[ahead] = d
        return scan(r)
    enc.encode((0.0, 0.0, 0.0), (0.5, 0.0), at(2.0))
    # we drive at 0.5 m/s towards a static box: the range falls 0.05 per step, explained by our motion
    s = enc.encode((0.05, 0.0, 0.0), (0.5, 0.0), at(1.95))
    assert s[14] == pytest.approx(0.0, abs=1e-6)
    # the box comes at us at 0.3 m/s as well: -0.3 m/s
    s = enc.encode((0.1, 0.0, 0.0), (0.5, 0.0), at(1.87))
    assert s[14] == pytest.approx(-0.3, abs=1e-6)


@pytest.mark.parametrize("pose, offset, heading", [
    ((2.0, 0.5, 0.0), 0.5, 0.0),                   # left of an eastward path, parallel to it
    ((2.0, -0.7, 0.3), -0.7, 0.3),                 # right of it, turned toward it
    ((2.0, 0.4, math.pi - 0.1), 0.4, math.pi - 0.1),  # left, driving back against it
])
def test_path_features_say_the_side_and_the_heading_along_the_path(pose, offset, heading):
    enc = Encoder(EncodingConfig(path_features=True, quantise=False))
    enc.reset(np.array([[0.0, 0.0], [10.0, 0.0]]))
    s = enc.encode(pose, None, scan(np.full(360, np.inf)))
    assert len(s) == enc.cfg.dim == 16 and enc.cfg.names()[-2:] == ["path_offset", "path_heading"]
    assert s[1] == pytest.approx(abs(offset), abs=1e-6)        # the paper's distance stays unsigned
    assert s[14] == pytest.approx(offset, abs=1e-6) and s[15] == pytest.approx(heading, abs=1e-6)


def test_path_features_follow_the_segment_of_the_closest_point():
    # an L-shaped path: east to (2, 0), then north; the robot is right of the northward leg, heading north
    enc = Encoder(EncodingConfig(path_features=True))
    enc.reset(np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 4.0]]))
    s = enc.encode((2.45, 2.0, math.pi / 2 + 0.2), None, scan(np.full(360, np.inf)))
    assert s[14] == pytest.approx(-0.4) and s[15] == pytest.approx(0.35)   # quantised like the 14 values
    idx = np.frombuffer(enc.key(s), dtype=np.int16)
    assert idx[-2:].tolist() == [-2, 1]


def test_q_table_key_is_the_bin_indices():
    enc = Encoder()
    enc.reset(np.array([[0.0, 0.0], [10.0, 0.0]]))
    s = enc.encode((2.0, 0.5, 0.0), None, scan(np.full(360, 0.37)))
    idx = np.frombuffer(enc.key(s), dtype=np.int16)
    assert idx.tolist() == [-1, 2] + [5] * 12           # 0.3 m is level 5 (0, .05, .1, .15, .2, .3)


def test_encoding_config_round_trip():
    c = EncodingConfig(goal_features=True, lookahead=0.8)
    assert EncodingConfig.from_dict(c.to_dict()) == c
    with pytest.raises(ValueError, match="unknown"):
        EncodingConfig.from_dict({"nope": 1})


def test_path_points_are_the_path_ahead_in_the_robot_frame():
    # an L: east to (1, 0), then north; the robot at (0.2, 0) faces north (yaw pi/2)
    enc = Encoder(EncodingConfig(path_points=4, path_spacing=0.5, quantise=False))
    enc.reset(np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]]))
    s = enc.encode((0.2, 0.0, math.pi / 2), None, scan(np.full(360, np.inf)))
    assert enc.cfg.dim == 22 and enc.cfg.names()[-2:] == ["path_x_3", "path_y_3"] and enc.scale.shape == (22,)
    pts = s[14:].reshape(4, 2)
    # along the path from s = 0.2: (0.7, 0), (1, 0.2), (1, 0.7), then the end (1, 1) repeats; the robot's
    # frame has x north and y west, so a point east of the robot is on its right (y < 0)
    world = np.array([[0.7, 0.0], [1.0, 0.2], [1.0, 0.7], [1.0, 1.0]])
    want = np.stack([world[:, 1] - 0.0, -(world[:, 0] - 0.2)], axis=1)
    assert pts == pytest.approx(want, abs=1e-6)


def test_a_replan_keeps_the_goals_reached_and_the_motion_memory():
    enc = Encoder(EncodingConfig(motion_features=True), dt=0.1)
    enc.reset(np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]]), goals=[(1.0, 0.0), (2.0, 0.0)])
    enc.encode((1.0, 0.0, 0.0), (0.0, 0.0), scan(np.full(360, 2.0)))
    assert enc.goal_index == 1
    enc.replace_plan(np.array([[1.0, 0.0], [1.5, 0.5], [2.0, 0.0]]))
    s = enc.encode((1.0, 0.0, 0.0), (0.0, 0.0), scan(np.full(360, 1.9)))
    assert enc.goal_index == 1 and s[14] == pytest.approx(-1.0)      # 0.1 m in 0.1 s: closing at 1 m/s
