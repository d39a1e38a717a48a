"""`rlnav eval --suite`: BARN's metric, the Wilson interval and the sign test against hand-computed
values, the suite's worlds, bad input, and the smoke suite end to end."""

import json
import subprocess
import sys

import numpy as np
import pytest

from rlnav.metrics import barn_score, sign_test, wilson
from rlnav.worlds.families import FAMILIES
from services.planner.suite import SuiteError, load_suite, paired, shortest_way, suite_worlds, worst_runs
from tests.conftest import REPO


def test_barn_metric_by_hand():
    # a 6 m way: OT = 3 s; AT is clipped to [6 s, 24 s]
    assert barn_score(True, 10.0, 6.0) == pytest.approx(0.3)
    assert barn_score(True, 6.0, 6.0) == pytest.approx(0.5)        # 1 m/s: the best
    assert barn_score(True, 3.0, 6.0) == pytest.approx(0.5)        # faster than 1 m/s scores no more
    assert barn_score(True, 100.0, 6.0) == pytest.approx(0.125)    # slower than 8 OT scores no less
    assert barn_score(False, 10.0, 6.0) == 0.0
    assert barn_score(False, None, 6.0) == 0.0


def test_wilson_interval_by_hand():
    # 0 of 10: the upper end is z^2 / (n + z^2)
    lo, hi = wilson(0, 10)
    assert lo == 0.0 and hi == pytest.approx(1.959964 ** 2 / (10 + 1.959964 ** 2), abs=1e-6)
    assert wilson(5, 10) == pytest.approx((0.2366, 0.7634), abs=1e-4)
    assert wilson(8, 10) == pytest.approx((0.4902, 0.9433), abs=1e-4)
    assert wilson(45, 50) == pytest.approx((0.7864, 0.9565), abs=1e-4)
    lo, hi = wilson(10, 10)
    assert hi == pytest.approx(1.0) and lo == pytest.approx(0.7225, abs=1e-4)


def test_sign_test_by_hand():
    assert sign_test(6, 0) == pytest.approx(2 / 64)
    assert sign_test(1, 5) == pytest.approx(2 * 7 / 64)
    assert sign_test(10, 2) == pytest.approx(2 * (1 + 12 + 66) / 4096)
    assert sign_test(3, 3) == 1.0 and sign_test(0, 0) == 1.0


def _res(name, outcomes, scores):
    return {"scenario": name, "runs": [{"outcome": o, "barn_score": s, "run": i}
                                       for i, (o, s) in enumerate(zip(outcomes, scores))]}


def test_paired_comparison_counts_worlds():
    by_world = {
        "w1": {"a": _res("w1", ["reached"] * 2, [0.4, 0.4]), "b": _res("w1", ["reached", "timeout"], [0.2, 0.0])},
        "w2": {"a": _res("w2", ["reached"] * 2, [0.3, 0.3]), "b": _res("w2", ["reached"] * 2, [0.3, 0.3])},
        "w3": {"a": _res("w3", ["collision"] * 2, [0.0, 0.0]), "b": _res("w3", ["reached"] * 2, [0.2, 0.2])},
        "w4": {"a": _res("w4", ["reached"] * 2, [0.4, 0.4]), "b": _res("w4", ["reached"] * 2, [0.2, 0.2])},
    }
    p = paired("a", "b", by_world)
    assert (p["success"]["wins"], p["success"]["ties"], p["success"]["losses"]) == (1, 2, 1)
    assert (p["barn"]["wins"], p["barn"]["ties"], p["barn"]["losses"]) == (2, 1, 1)
    assert p["success"]["p"] == 1.0 and p["barn"]["p"] == pytest.approx(2 * 4 / 8)


def test_worst_runs_are_failures_first():
    a = _res("w1", ["reached", "collision"], [0.1, 0.0])
    b = _res("w2", ["reached", "reached"], [0.05, 0.4])
    got = [(res["scenario"], r["run"]) for res, r in worst_runs([a, b], 3)]
    assert got == [("w1", 1), ("w2", 0), ("w1", 0)]


def test_suite_worlds_same_bytes_and_split(tmp_path):
    suite = load_suite("smoke")
    one = suite_worlds(suite, "val", tmp_path / "a")
    two = suite_worlds(suite, "val", tmp_path / "b")
    assert [f for f, _ in one] == list(suite.families)
    assert [p.name for _, p in one] == [f"{f}-10000.yaml" for f in suite.families]
    assert [p.read_bytes() for _, p in one] == [p.read_bytes() for _, p in two]
    held = tmp_path / "held.yaml"
    held.write_text("name: held\ndescription: d\nfamilies: [open_field, pillars]\nworlds: 1\nruns: 1\n"
                    "planners: [dwa]\n")
    assert [p.stem for _, p in suite_worlds(load_suite(str(held)), "val", tmp_path / "a")] == ["open_field-10000"]
    assert [p.stem for _, p in suite_worlds(load_suite(str(held)), "test", tmp_path / "a")] == \
        ["open_field-20000", "pillars-20000"]                           # pillars: held out for test
    assert set(load_suite("mixed").families) == set(FAMILIES)
    # the shortest way for the footprint is at least the straight line from start to goal
    from rlnav.scenario import load_scenario
    sc = load_scenario(one[0][1])
    assert shortest_way(one[0][1]) >= np.hypot(*(np.array(sc.goals[0]) - sc.start[:2])) - 1e-9
    with pytest.raises(SuiteError, match="unknown suite"):
        load_suite("nope")
    with pytest.raises(SuiteError, match="--worlds"):
        suite_worlds(suite, "val", tmp_path / "a", worlds=0)


@pytest.mark.parametrize("argv, says", [(["--suite", "nope"], "unknown suite 'nope'"),
                                        (["--suite", "smoke", "--split", "dev"], "unknown split 'dev'"),
                                        (["--suite", "smoke", "--planners", "mppi"], "unknown planner")])
def test_bad_input_one_line_exit_2(tmp_path, argv, says):
    p = subprocess.run([sys.executable, "-m", "rlnav.cli", "eval", *argv, "--cache", str(tmp_path / "c"),
                        "--out", str(tmp_path / "o")], cwd=REPO, capture_output=True, text=True, timeout=60)
    assert p.returncode == 2 and says in p.stderr and len(p.stderr.strip().splitlines()) == 1, p.stderr
    assert not (tmp_path / "o").exists()


def test_smoke_suite_end_to_end(tmp_path):
    """Two worlds driven in turn by one sim: a result file per world with its provenance, every control
    step and a track per obstacle; the table; a picture of the worst runs."""
    out = tmp_path / "out"
    p = subprocess.run([sys.executable, "-m", "rlnav.cli", "eval", "--suite", "smoke", "--split", "val",
                        "--planners", "dwa", "--cache", str(tmp_path / "c"), "--out", str(out)],
                       cwd=REPO, capture_output=True, text=True, timeout=240)
    assert p.returncode == 0, p.stdout + p.stderr
    files = sorted((out / "json").glob("*.json"))
    assert [f.name for f in files] == ["barn_mapped-10000_dwa.json", "open_field-10000_dwa.json"]
    for f in files:
        res = json.loads(f.read_text())
        prov = res["provenance"]
        assert prov["suite"] == "smoke" and prov["split"] == "val" and prov["seed"] == 0
        assert len(prov["git_commit"]) == 40 and prov["model_sha256"] is None
        run = res["runs"][0]
        t = np.array(run["trajectory"])
        assert t.shape[1] == 4 and np.all(np.diff(t[:, 0]) <= 0.1 + 1e-6)
        # every period for a box that moves, one place for one that stands still
        assert all(len(o["track"]) in (1, len(t)) for o in run["obstacles"])
        assert run["barn_score"] == pytest.approx(barn_score(run["outcome"] == "reached", run["time_s"],
                                                             res["shortest_way_m"]))
    # the two worlds' runs came from one sim: run 0 on the first world, run 1 on the second
    assert json.loads((out / "json/open_field-10000_dwa.json").read_text())["runs"][0]["run"] == 0
    assert json.loads((out / "json/barn_mapped-10000_dwa.json").read_text())["runs"][0]["run"] == 1
    md = (out / "results.md").read_text()
    assert "| dwa | all | 2 | 2 |" in md and "val split" in md and "BARN metric" in md
    assert len(list((out / "worst").glob("dwa_*.png"))) == 2
