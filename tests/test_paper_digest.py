"""The paper's evaluation gives the same JSON, bit for bit, as the one published in docs/results/json.

The digests below are of ``rlnav eval --paper --seed 0`` for dqn and dwa. A change that moves them on
purpose (a new model, a new metric) updates them in its own commit and says why."""

from __future__ import annotations

import hashlib
import json
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
ROWS = ("scn1a", "scn1b", "scn1c", "scn2", "scn3", "scn4")
DIGESTS = {
    "dqn": "0c354cc111b93a872b39900f412e4e26314195d058d29ef07290494852bd27a9",
    "dwa": "845b4ba26f0347003115efa5b86ae8fcd984da1bdf371ec92cb1c71d7e15e241",
}


def digest(folder: Path, planner: str) -> str:
    """sha256 over the six rows' result files, each as canonical JSON."""
    h = hashlib.sha256()
    for row in ROWS:
        result = json.loads((folder / f"{row}_{planner}.json").read_text())
        h.update(json.dumps(result, sort_keys=True).encode())
    return h.hexdigest()


def test_published_results_hold_the_digests():
    """The committed JSON is the reference the evaluation below is held to."""
    for planner, want in DIGESTS.items():
        assert digest(REPO / "docs/results/json", planner) == want, planner


def test_first_two_runs_of_a_row_as_published(tmp_path):
    """A short look at the same property: runs 0 and 1 of scn1b (the second run starts after a run
    boundary, where the lockstep handshake matters) equal the published runs."""
    out = tmp_path / "scn1b.json"
    subprocess.run([sys.executable, "-m", "rlnav.cli", "eval", "--scenario", "scn1b", "--planner", "dqn",
                    "--runs", "2", "--seed", "0", "--json", str(out)], cwd=REPO, check=True, timeout=300,
                   capture_output=True)
    got = json.loads(out.read_text())["runs"]
    published = json.loads((REPO / "docs/results/json/scn1b_dqn.json").read_text())["runs"][:2]
    assert got == published


@pytest.mark.slow
def test_paper_evaluation_is_bit_for_bit(tmp_path):
    subprocess.run([sys.executable, "-m", "rlnav.cli", "eval", "--paper", "--seed", "0", "--planners", "dqn,dwa",
                    "--out", str(tmp_path)], cwd=REPO, check=True, timeout=1800, capture_output=True)
    for planner, want in DIGESTS.items():
        assert digest(tmp_path / "json", planner) == want, planner
