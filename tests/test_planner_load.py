"""``rlnav eval`` gives the same JSON whether the machine is idle or busy: lockstep decides by causality
(each state answered once, by the plan of its run), never by a timer, so a slow planner only takes
longer. Each test evaluates once as it finds the machine and once beside a CPU load it starts itself,
one busy process per core."""

from __future__ import annotations

import contextlib
import json
import os
import subprocess
import sys

import pytest

from tests.conftest import REPO


@contextlib.contextmanager
def cpu_load():
    hogs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(os.cpu_count() or 2)]
    try:
        yield
    finally:
        for p in hogs:
            p.kill()
            p.wait()


def evaluate(*args) -> None:
    p = subprocess.run([sys.executable, "-m", "rlnav.cli", "eval", "--seed", "0", *args], cwd=REPO,
                       capture_output=True, text=True, timeout=1800)
    assert p.returncode == 0, p.stdout + p.stderr


@pytest.mark.slow     # three evaluations, two of them beside a load: a fault test, minutes long
def test_teb_evaluation_is_the_same_beside_a_cpu_load(tmp_path):
    """TEB, the slowest plugin (tens of milliseconds a decision, several times that when the cores are
    busy), over a run boundary; and DQN's first runs of scn1b as published."""
    scn1b = ("--scenario", "scn1b", "--runs", "2", "--planner")
    evaluate(*scn1b, "teb", "--json", str(tmp_path / "teb.json"))
    with cpu_load():
        evaluate(*scn1b, "teb", "--json", str(tmp_path / "teb_busy.json"))
        evaluate(*scn1b, "dqn", "--json", str(tmp_path / "dqn_busy.json"))
    read = lambda name: json.loads((tmp_path / name).read_text())        # noqa: E731
    assert read("teb_busy.json") == read("teb.json")
    published = json.loads((REPO / "docs/results/json/scn1b_dqn.json").read_text())["runs"][:2]
    assert read("dqn_busy.json")["runs"] == published


@pytest.mark.slow
def test_paper_evaluation_is_as_published_beside_a_cpu_load(tmp_path):
    """All six rows, five runs each, for the learned planners and DWA (TEB: the test above), held to the
    JSON published from an idle machine."""
    with cpu_load():
        evaluate("--paper", "--planners", "dqn,qlearning,dwa", "--out", str(tmp_path))
    files = sorted(f.name for f in (tmp_path / "json").glob("*.json"))
    assert len(files) == 18
    for name in files:
        assert (tmp_path / "json" / name).read_text() == (REPO / "docs/results/json" / name).read_text(), name
