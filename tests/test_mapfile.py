import math

import numpy as np
import pytest
import yaml

from rlnav.mapfile import MapError, OccupancyMap, load_map, merge_cells
from rlnav.scenario import SCENARIO_DIR, ScenarioError, load_scenario
from rlnav.sim.world import World


def _write_map(tmp_path, rows, *, plain=False, origin=(-1.0, -0.5, 0.0), **meta):
    """A map as map_saver writes it: 254 free, 0 occupied, 205 unknown; row 0 is the top."""
    rows = np.asarray(rows, dtype=np.uint8)
    h, w = rows.shape
    if plain:
        body = "\n".join(" ".join(map(str, r)) for r in rows)
        (tmp_path / "m.pgm").write_text(f"P2\n# CREATOR: test\n{w} {h}\n255\n{body}\n")
    else:
        (tmp_path / "m.pgm").write_bytes(f"P5\n# CREATOR: test\n{w} {h}\n255\n".encode() + rows.tobytes())
    doc = {"image": "m.pgm", "resolution": 0.1, "origin": list(origin), "negate": 0,
           "occupied_thresh": 0.65, "free_thresh": 0.196, **meta}
    (tmp_path / "m.yaml").write_text(yaml.safe_dump(doc))
    return tmp_path / "m.yaml"


ROOM = [[0, 0, 0, 0, 0, 0],
        [0, 254, 254, 254, 254, 0],
        [0, 254, 205, 254, 254, 0],
        [0, 0, 0, 254, 0, 0]]        # a wall with a door at the bottom, an unknown cell inside


@pytest.mark.parametrize("plain", [False, True], ids=["P5", "P2"])
def test_occupied_cells_become_merged_walls(tmp_path, plain):
    m = load_map(_write_map(tmp_path, ROOM, plain=plain))
    assert m.occupied.shape == (6, 4)
    # Bottom row of the image is j = 0: occupied except its door cell (i = 3); unknown is free.
    assert m.occupied[:, 0].tolist() == [True, True, True, False, True, True]
    assert not m.occupied[2, 1]
    boxes = m.boxes()
    assert len(boxes) < m.occupied.sum()
    # The boxes cover exactly the occupied cells: every occupied cell centre inside one box, no free one.
    xs = -1.0 + (np.arange(6) + 0.5) * 0.1
    ys = -0.5 + (np.arange(4) + 0.5) * 0.1
    for i, x in enumerate(xs):
        for j, y in enumerate(ys):
            inside = sum(abs(x - px) < sx / 2 and abs(y - py) < sy / 2 for (sx, sy, _), (px, py), _ in boxes)
            assert inside == int(m.occupied[i, j]), (i, j)
    assert np.allclose(m.bounds(), [[-1.0, -0.5], [-0.4, -0.1]])


def test_merge_covers_each_cell_once_with_few_rectangles():
    rng = np.random.default_rng(0)
    occ = rng.random((40, 30)) < 0.4
    occ[5:25, 3:20] = True
    rects = merge_cells(occ)
    cover = np.zeros(occ.shape, int)
    for i, j, ni, nj in rects:
        cover[i:i + ni, j:j + nj] += 1
    assert (cover == occ).all()
    assert len(rects) < occ.sum() / 2


def test_negate_and_rotated_origin(tmp_path):
    img = [[255, 0], [0, 0]]                      # negated: 255 is occupied
    m = load_map(_write_map(tmp_path, img, negate=1, origin=(1.0, 2.0, math.pi / 2)))
    assert m.occupied.sum() == 1 and m.occupied[0, 1]
    (size, (x, y), yaw), = m.boxes()
    # Cell (0, 1)'s centre (0.05, 0.15) in the map frame, turned a quarter: (-0.15, 0.05) from the origin.
    assert (x, y) == pytest.approx((0.85, 2.05)) and yaw == pytest.approx(math.pi / 2)


@pytest.mark.parametrize("change, words", [
    (lambda d: d.pop("resolution"), "'resolution' is missing"),
    (lambda d: d.update(resolution=-0.05), "'resolution' must be > 0"),
    (lambda d: d.update(origin=[0, 0]), "'origin' must be [x, y, yaw]"),
    (lambda d: d.update(mode="raw"), "'mode' must be trinary or scale"),
    (lambda d: d.update(free_thresh=0.9), "free_thresh <= occupied_thresh"),
    (lambda d: d.update(image="missing.pgm"), "cannot read the image"),
])
def test_bad_map_yaml_says_what(tmp_path, change, words):
    p = _write_map(tmp_path, ROOM)
    d = yaml.safe_load(p.read_text())
    change(d)
    p.write_text(yaml.safe_dump(d))
    with pytest.raises(MapError, match=words.replace("[", r"\[").replace("]", r"\]")):
        load_map(p)


def test_bad_pgm_says_what(tmp_path):
    p = _write_map(tmp_path, ROOM)
    (tmp_path / "m.pgm").write_bytes(b"\x89PNG\r\n")
    with pytest.raises(MapError, match="not a PGM image"):
        load_map(p)
    (tmp_path / "m.pgm").write_bytes(b"P5\n6 4\n255\n" + bytes(10))
    with pytest.raises(MapError, match="needs 24"):
        load_map(p)


def _scenario(tmp_path, world):
    sc = {"name": "from_map", "world": world, "robot": {"start": [-0.5, 0.0, 0.0]},
          "goals": [[1.5, 0.5]], "runs": 1}
    (tmp_path / "sc.yaml").write_text(yaml.safe_dump(sc))
    return tmp_path / "sc.yaml"


def _two_rooms():
    """A 3 x 2 m building at 0.1 m, origin (-1, -1): outer walls, a middle wall at x = 0.5 with a door."""
    rows = np.full((20, 30), 254, np.uint8)
    rows[[0, -1], :] = 0
    rows[:, 0] = rows[:, -1] = 0
    rows[:, 15] = 0
    rows[4:10, 15] = 254
    return rows


def test_scenario_takes_its_walls_from_a_map(tmp_path):
    _write_map(tmp_path, _two_rooms(), origin=(-1.0, -1.0, 0.0))
    extra = {"size": [0.1, 0.1, 1.0], "position": [-0.8, 0.8]}
    sc = load_scenario(_scenario(tmp_path, {"map": "m.yaml", "walls": [extra]}))
    assert np.allclose(sc.bounds, [[-1.0, -1.0], [2.0, 1.0]])
    boxes = load_map(tmp_path / "m.yaml").boxes()
    assert len(sc.walls) == len(boxes) + 1 == 7
    world = World(sc)
    try:
        world.reset(0)
        # The planned path goes through the door (rows 4-9 of the image: y from 0.0 to 0.6).
        crossing = world.plan[np.argmin(np.abs(world.plan[:, 0] - 0.55))]
        assert 0.0 < crossing[1] < 0.6
        assert world.outcome is None and world.clearance > 0.25
    finally:
        world.close()


def test_scenario_with_a_bad_map_names_the_field(tmp_path):
    with pytest.raises(ScenarioError, match="'world.map'.*cannot read the map"):
        load_scenario(_scenario(tmp_path, {"map": "nowhere.yaml"}))


def test_shipped_example_map_loads():
    sc = load_scenario(SCENARIO_DIR / "office.yaml")
    assert sc.walls and sc.name == "office"
