"""Suites of generated worlds for ``rlnav eval --suite NAME`` (services/planner/evaluate.py runs them):
every planner on the same worlds, one table.

A suite (scenarios/suites/NAME.yaml) names world families, how many worlds of each, runs per world and
the planners. Its worlds are the first seeds of the split's range for each family (docs/worlds.md),
made by rlnav.worlds into a cache folder keyed by the generator's source, so the same suite and split
are the same files. Each planner drives up to SIM_WORLDS worlds in one sim process (runs in turn), and
every run is judged as ``rlnav eval`` judges it, plus BARN's metric against the footprint's shortest way
on the full map. Out come one evaluation JSON per world and planner (today's format, with its
provenance), ``suite.json``, ``results.md`` (the table and the paired comparison) and pictures of each
planner's worst runs over the walls.
"""

from __future__ import annotations

import hashlib
import os
import subprocess
from dataclasses import dataclass
from pathlib import Path

import yaml

from rlnav import worlds as worlds_pkg
from rlnav.control.plugin import PLUGINS
from rlnav.geometry import path_length
from rlnav.metrics import mean_std, sign_test, wilson
from rlnav.runtime import atomic_write
from rlnav.scenario import SCENARIO_DIR, load_scenario
from rlnav.worlds.families import FAMILIES
from rlnav.worlds.make import SPLITS, TEST_ONLY, footprint_path, make_world

SUITE_DIR = SCENARIO_DIR / "suites"
WORLDS_SRC = Path(worlds_pkg.__file__).parent
WORST = 3              # pictures per planner


class SuiteError(ValueError):
    """Bad input: one line for the user."""


@dataclass(frozen=True)
class Suite:
    name: str
    description: str
    families: tuple[str, ...]
    worlds: int                 # per family
    runs: int                   # per world
    planners: tuple[str, ...]


def load_suite(name: str) -> Suite:
    """A suite by name (scenarios/suites/NAME.yaml) or by file."""
    p = Path(name) if name.endswith(".yaml") else SUITE_DIR / f"{name}.yaml"
    if not p.is_file():
        known = ", ".join(sorted(f.stem for f in SUITE_DIR.glob("*.yaml")))
        raise SuiteError(f"unknown suite {name!r}; known: {known}")
    data = yaml.safe_load(p.read_text())
    keys = {"name", "description", "families", "worlds", "runs", "planners"}
    if not isinstance(data, dict) or set(data) != keys:
        raise SuiteError(f"{p}: a suite has exactly the keys {sorted(keys)}")
    bad = [f for f in data["families"] if f not in FAMILIES] + [q for q in data["planners"] if q not in PLUGINS]
    if bad:
        raise SuiteError(f"{p}: unknown family or planner {bad}")
    if not all(isinstance(data[k], int) and data[k] >= 1 for k in ("worlds", "runs")):
        raise SuiteError(f"{p}: worlds and runs are integers, 1 or more")
    return Suite(data["name"], data["description"], tuple(data["families"]), data["worlds"], data["runs"],
                 tuple(data["planners"]))


def generator_key() -> str:
    """A digest of the world generator's source: a changed generator makes its worlds afresh."""
    h = hashlib.sha256()
    for f in sorted(WORLDS_SRC.glob("*.py")):
        h.update(f.name.encode() + f.read_bytes())
    return h.hexdigest()[:12]


def suite_worlds(suite: Suite, split: str, cache: Path, worlds: int | None = None) -> list[tuple[str, Path]]:
    """(family, scenario file) of every world of the suite on ``split``; families held out of the split
    (pillars outside test) are left out."""
    lo, hi = SPLITS[split]
    n = suite.worlds if worlds is None else worlds
    if not 1 <= n <= hi - lo:
        raise SuiteError(f"--worlds {n}: expected 1 to {hi - lo} per family")
    folder = cache / generator_key() / split
    out = []
    for family in suite.families:
        if family in TEST_ONLY and split != "test":
            continue
        for seed in range(lo, lo + n):
            text, _ = make_world(family, seed, runs=suite.runs)
            path = folder / f"{yaml.safe_load(text)['name']}.yaml"
            if not path.is_file():
                atomic_write(path, text)
            out.append((family, path))
    return out


def _git(*args: str) -> str | None:
    try:
        return subprocess.run(["git", *args], cwd=SCENARIO_DIR.parent, capture_output=True, text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return None


def provenance(model: Path | None, **config) -> dict:
    """What a result needs to be made again: the code's commit (and whether the tree differed from
    it), the model's sha256 and every option that shaped the runs."""
    status = _git("status", "--porcelain", "--untracked-files=no")
    return {"git_commit": _git("rev-parse", "HEAD"), "git_dirty": None if status is None else bool(status),
            "model": str(model) if model else None,
            "model_sha256": hashlib.sha256(model.read_bytes()).hexdigest() if model else None, **config}


def shortest_way(path: Path) -> float:
    """The robot footprint's shortest way through the goals on the full map: walls and every obstacle
    that stands still, mapped or not (BARN's OT is it at 2 m/s)."""
    return float(path_length(footprint_path(load_scenario(path))))


# ---------------------------------------------------------------- the table


def row(planner: str, family: str, results: list[dict]) -> dict:
    runs = [r for res in results for r in res["runs"]]
    reached = [r for r in runs if r["outcome"] == "reached"]
    k, n = len(reached), len(runs)
    return {"planner": planner, "family": family, "worlds": len(results), "runs": n, "successes": k,
            "success_ci95": wilson(k, n), "collisions": sum(r["outcome"] == "collision" for r in runs),
            "time_s": mean_std(r["time_s"] for r in reached),
            "path_length_m": mean_std(r["path_length_m"] for r in reached),
            "barn": mean_std(r["barn_score"] for r in runs)}


def paired(a: str, b: str, by_world: dict[str, dict[str, dict]]) -> dict:
    """Per world, ``a`` against ``b`` on successes and on the mean BARN metric: wins, ties, losses and
    the exact sign test's p over the worlds that differ."""
    out = {"a": a, "b": b}
    for what, value in (("success", lambda res: sum(r["outcome"] == "reached" for r in res["runs"])),
                        ("barn", lambda res: sum(r["barn_score"] for r in res["runs"]) / len(res["runs"]))):
        diffs = [value(w[a]) - value(w[b]) for w in by_world.values() if a in w and b in w]
        wins, losses = sum(d > 1e-12 for d in diffs), sum(d < -1e-12 for d in diffs)
        out[what] = {"wins": wins, "ties": len(diffs) - wins - losses, "losses": losses,
                     "p": sign_test(wins, losses)}
    return out


def _ms(v: dict, nd: int = 2) -> str:
    return "–" if v["mean"] is None else f"{v['mean']:.{nd}f} ± {v['std']:.{nd}f}"


def markdown(rows: list[dict], pairs: list[dict]) -> str:
    head = ["planner", "family", "worlds", "runs", "success (95% CI)", "collisions", "time (s)", "path length (m)",
            "BARN metric"]
    out = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        lo, hi = r["success_ci95"]
        out.append(f"| {r['planner']} | {r['family']} | {r['worlds']} | {r['runs']} | {r['successes']}/{r['runs']} "
                   f"({100 * r['successes'] / r['runs']:.0f}%, {100 * lo:.0f}–{100 * hi:.0f}%) | {r['collisions']} | "
                   f"{_ms(r['time_s'], 1)} | {_ms(r['path_length_m'])} | {_ms(r['barn'], 3)} |")
    if pairs:
        out += ["", "Per world, A against B (wins/ties/losses of A; p: exact two-sided sign test over the worlds "
                "that differ):", "", "| A | B | success: W/T/L | p | BARN metric: W/T/L | p |", "|---|---|---|---|---|---|"]
        for p in pairs:
            s, b = p["success"], p["barn"]
            out.append(f"| {p['a']} | {p['b']} | {s['wins']}/{s['ties']}/{s['losses']} | {s['p']:.3g} | "
                       f"{b['wins']}/{b['ties']}/{b['losses']} | {b['p']:.3g} |")
    return "\n".join(out)


def worst_runs(results: list[dict], n: int = WORST) -> list[tuple[dict, dict]]:
    """A planner's ``n`` worst (result, run): the lowest BARN metric, failures first."""
    runs = [(res, r) for res in results for r in res["runs"]]
    return sorted(runs, key=lambda x: (x[1]["barn_score"], x[1]["outcome"] == "reached", x[0]["scenario"],
                                       x[1]["run"]))[:n]


def default_cache() -> Path:
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "rlnav" / "worlds"
