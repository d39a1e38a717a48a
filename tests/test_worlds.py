import numpy as np
import pybullet as pb
import pytest
import yaml

from rlnav.cli import main
from rlnav.scenario import load_scenario, parse_scenario
from rlnav.sim.world import World
from rlnav.worlds.families import FAMILIES, WALKER_SPEED
from rlnav.worlds.make import SPLITS, TEST_ONLY, check_walkers, Rejected, footprint_path, make_world, split_of


@pytest.mark.parametrize("family", FAMILIES)
def test_each_family_writes_a_world_the_sim_takes(tmp_path, family):
    text, _ = make_world(family, 3)
    path = tmp_path / "w.yaml"
    path.write_text(text)
    sc = load_scenario(path)
    assert sc.name == f"{family}-3" and f"{family} world 3" in sc.description
    world = World(sc)
    try:
        assert pb.getNumBodies(physicsClientId=world.client) == len(sc.walls) + 1
        for seed in range(sc.runs):
            world.reset(seed)
            assert world.outcome is None and world.clearance > 0.0
            assert pb.getNumBodies(physicsClientId=world.client) == len(sc.walls) + len(sc.obstacles) + 1
    finally:
        world.close()


def test_barn_cells_are_merged_and_mapped_or_not():
    mapped = parse_scenario(yaml.safe_load(make_world("barn_mapped", 5)[0]))
    unmapped = parse_scenario(yaml.safe_load(make_world("barn_unmapped", 5)[0]))
    area = lambda boxes: sum(b.size[0] * b.size[1] for b in boxes)
    # The same cells, once in the map and once for the lidar only (two side walls stay in the map).
    assert len(unmapped.walls) == 2 and all(o.motion is None for o in unmapped.obstacles)
    assert area(mapped.walls) == pytest.approx(area(unmapped.walls) + area(unmapped.obstacles))
    cells = area(mapped.walls) / 0.15 ** 2
    assert len(mapped.walls) < cells / 3


def _corridor(gap: float, walker=None) -> dict:
    """A 4 x 2 m box of a world split by a wall at x = 2 with a gap of ``gap`` m in it."""
    h = (2.0 - gap) / 2
    walls = [{"size": [0.1, h, 1.0], "position": [2.0, -1.0 + h / 2]},
             {"size": [0.1, h, 1.0], "position": [2.0, 1.0 - h / 2]}]
    return {"name": "gap", "world": {"bounds": [[0.0, -1.0], [4.0, 1.0]], "walls": walls},
            "robot": {"start": [0.5, 0.6, 0.0]}, "goals": [[3.5, -0.6]], "obstacles": [walker] if walker else []}


def test_the_footprint_passes_a_gap_it_fits_and_not_one_it_does_not():
    path = footprint_path(parse_scenario(_corridor(0.30)))
    assert abs(path[np.argmin(np.abs(path[:, 0] - 2.0)), 1]) < 0.15
    with pytest.raises(Rejected, match="no way for the robot's footprint"):
        footprint_path(parse_scenario(_corridor(0.20)))          # narrower than the Burger (0.21 m)
    d = _corridor(0.30)
    d["obstacles"] = [{"size": [0.3, 0.3, 1.0], "position": [3.5, -0.6]}]
    with pytest.raises(Rejected, match="start or goal on an obstacle"):
        footprint_path(parse_scenario(d))
    # A walker moves, so it never closes the gap for good; standing still, the same box does.
    box = {"size": [0.4, 0.4, 1.0], "position": [2.0, 0.0]}
    footprint_path(parse_scenario(_corridor(0.30, {**box, "motion": {"axis": "x", "range": [1.5, 2.5], "speed": 0.5}})))
    with pytest.raises(Rejected):
        footprint_path(parse_scenario(_corridor(0.30, box)))


def test_a_walker_never_sweeps_over_the_start():
    walker = {"size": [0.4, 0.4, 1.0], "position": [[0.5, 3.5], 0.3], "motion": {"axis": "x", "range": [0.5, 3.5], "speed": 0.8}}
    with pytest.raises(Rejected, match="walker"):
        check_walkers(parse_scenario(_corridor(0.3, walker)))
    walker["position"][1] = -0.3
    check_walkers(parse_scenario(_corridor(0.3, walker)))


def _hall(width: float) -> dict:
    """A 6 m hall ``width`` m wide with a walker pacing 2 m of it lengthwise, down its middle."""
    walls = [{"size": [6.0, 0.1, 1.0], "position": [3.0, sign * (width / 2 + 0.05)]} for sign in (-1, 1)]
    walker = {"size": [0.4, 0.4, 1.0], "position": [[2.0, 4.0], 0.0], "motion": {"axis": "x", "range": [2.0, 4.0], "speed": 0.8}}
    return {"name": "hall", "world": {"bounds": [[0.0, -1.0], [6.0, 1.0]], "walls": walls},
            "robot": {"start": [0.5, 0.0, 0.0]}, "goals": [[5.5, 0.0]], "obstacles": [walker]}


def test_a_walker_that_leaves_no_way_past_it_is_rejected():
    with pytest.raises(Rejected, match="no way past it"):
        check_walkers(parse_scenario(_hall(0.8)))        # 0.2 m beside it: the Burger needs 0.21
    check_walkers(parse_scenario(_hall(1.1)))             # 0.35 m beside it


def test_rejected_draws_are_counted_and_the_kept_world_passes():
    text, rejected = make_world("barn_mapped", 10)
    assert rejected == {"no way for the robot's footprint": 2}
    footprint_path(parse_scenario(yaml.safe_load(text)))


def test_walkers_cross_at_a_persons_speed():
    sc = parse_scenario(yaml.safe_load(make_world("corridor", 1, walkers=2, boxes=0)[0]))
    walkers = [o for o in sc.obstacles if o.motion is not None]
    assert sc.name == "corridor-boxes0-walkers2-1" and len(walkers) == 2 == len(sc.obstacles)
    for w in walkers:
        assert WALKER_SPEED[0] <= w.motion.speed <= WALKER_SPEED[1]
        assert w.motion.range[1] - w.motion.range[0] >= 1.0


def test_splits_are_disjoint_and_hold_the_test_only_families_out():
    ranges = sorted(SPLITS.values())
    assert all(a[1] <= b[0] for a, b in zip(ranges, ranges[1:]))
    assert split_of("rooms", 5) == "train" and split_of("rooms", 10_500) == "val" and split_of("rooms", 20_000) == "test"
    for family in TEST_ONLY:
        assert split_of(family, 5) is None and split_of(family, 20_000) == "test"


def test_cli_writes_the_same_files_twice(tmp_path, capsys):
    args = ["worlds", "--family", "pillars", "--seeds", "20000:20003", "--split", "test"]
    assert main(args + ["--out", str(tmp_path / "a")]) == 0
    out = capsys.readouterr().out
    assert "wrote 3 pillars worlds" in out and "rejected draws:" in out
    assert main(args + ["--out", str(tmp_path / "b")]) == 0
    a, b = sorted((tmp_path / "a").iterdir()), sorted((tmp_path / "b").iterdir())
    assert [p.name for p in a] == ["pillars-20000.yaml", "pillars-20001.yaml", "pillars-20002.yaml"]
    assert [p.read_bytes() for p in a] == [p.read_bytes() for p in b]        # same seed: same bytes
    assert len({yaml.safe_load(p.read_text())["robot"]["start"][0] for p in a}) == 3


@pytest.mark.parametrize("args, words", [
    (["--family", "mall", "--seeds", "0"], "unknown family 'mall'"),
    (["--family", "rooms", "--seeds", "a:3"], "seeds are integers"),
    (["--family", "rooms", "--seeds", "2.5"], "seeds are integers"),
    (["--family", "corridor", "--seeds", "0", "--size", "0.5"], "too small for the robot"),
    (["--family", "rooms", "--seeds", "0", "--size", "500"], "larger than the 30 m"),
    (["--family", "pillars", "--seeds", "0:2", "--split", "train"], "held out for the test split"),
    (["--family", "rooms", "--seeds", "9990:10010", "--split", "train"], "not all in the train split"),
])
def test_cli_bad_input_one_line_exit_2_nothing_written(tmp_path, capsys, args, words):
    out = tmp_path / "out"
    assert main(["worlds", *args, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert words in err and err.count("\n") == 1
    assert not out.exists()
