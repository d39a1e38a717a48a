import pytest
import yaml

from rlnav.scenario import PAPER_SCENARIOS, SCENARIO_DIR, ScenarioError, load_scenario, parse_scenario


@pytest.mark.parametrize("path", sorted(SCENARIO_DIR.glob("*.yaml")), ids=lambda p: p.stem)
def test_every_shipped_scenario_loads_and_draws(path):
    sc = load_scenario(path)
    setup = sc.draw(0)
    assert len(setup.goals) == len(sc.goals) and len(setup.obstacles) == len(sc.obstacles)
    (x0, y0), (x1, y1) = sc.bounds
    for gx, gy in setup.goals:
        assert x0 <= gx <= x1 and y0 <= gy <= y1


def test_paper_scenarios_match_table2():
    assert {load_scenario(n).goals[0][0] for n in ("scn1a", "scn1b", "scn1c")} == {2.0, 4.0, 11.0}
    for n in PAPER_SCENARIOS:
        sc = load_scenario(n)
        assert sc.start[:2] == [-3.9, 0.0] and sc.obstacles[0].size == (1.0, 3.0, 1.0)


def test_draws_are_seeded_and_within_ranges():
    sc = load_scenario("train_stage2")
    a, b = sc.draw(3), sc.draw(3)
    assert a.goals == b.goals and a.obstacles[0].start == b.obstacles[0].start
    xs = [sc.draw(s).obstacles[0].start for s in range(200)]
    assert all(-0.5 <= x <= 0.5 and -2 <= y <= 2 for x, y in xs)
    assert len({x for x, _ in xs}) > 100


def _base():
    return yaml.safe_load((SCENARIO_DIR / "scn2.yaml").read_text())


@pytest.mark.parametrize("mutate, field", [
    (lambda d: d.pop("goals"), "goals"),
    (lambda d: d["robot"].pop("start"), "robot.start"),
    (lambda d: d.update(global_planner="rrt"), "global_planner"),
    (lambda d: d["obstacles"][0].update(size=[1, -3, 1]), "obstacles[0].size[1]"),
    (lambda d: d["obstacles"][0]["motion"].update(axis="z"), "obstacles[0].motion.axis"),
    (lambda d: d["obstacles"][0]["motion"].update(first="sideways"), "obstacles[0].motion.first"),
    (lambda d: d["world"].update(bounds=[[0, 0], [-1, 5]]), "world.bounds"),
    (lambda d: d.update(runs=0), "runs"),
    (lambda d: d.update(time_limit="long"), "time_limit"),
    (lambda d: d.update(colour="red"), "colour"),
    (lambda d: d.update(goals=[[1.0, float("nan")]]), "goals[0][1]"),
])
def test_malformed_scenario_names_file_and_field(mutate, field):
    d = _base()
    mutate(d)
    with pytest.raises(ScenarioError) as e:
        parse_scenario(d, "bad.yaml")
    assert "bad.yaml" in str(e.value) and f"'{field}'" in str(e.value)


def test_sim_refuses_bad_scenario_file(tmp_path, procs):
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: x\nworld: {bounds: [[0, 0], [1, 1]]}\nrobot: {start: [0, 0]}\ngoals: [[1, 1]]\n")
    p = procs.start("sim", "--scenario", str(bad), "--connect", "tcp/127.0.0.1:1")
    out, _ = p.communicate(timeout=60)
    assert p.returncode != 0 and "bad.yaml" in out and "robot.start" in out
