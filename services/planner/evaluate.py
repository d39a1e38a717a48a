"""``rlnav eval``: N seeded runs of one planner on one scenario, sim and planner as separate processes.

It starts a private Zenoh router on a free loopback port (unless ``--connect``), then ``rlnav planner
--lockstep`` and ``rlnav sim --lockstep --runs N --seed S``, and collects each run's ``record`` from the
sim's episode ``outcome`` events: the sim is the referee. It writes the evaluation JSON (each run's
record as the outcome event carries it, docs/protocol.md, and a summary) atomically, prints a table in
the form of the paper's Table 3 (successes out of N, time and area mean +- std over the reached runs,
plus path length, minimum clearance and collisions) and publishes the JSON (as a msgpack map with an
``eval_id``) on ``rlnav/eval/results``.

``rlnav eval --paper`` runs the paper's six rows (1a, 1b, 1c, 2, 3, 4; Table 2) for all four planners
and writes a Markdown table and one trajectory picture per row and planner (figs. 6-10 of the paper).

``rlnav eval --suite NAME [--split val]`` runs the suite's planners on its generated worlds
(services/planner/suite.py): one sim process drives up to SIM_WORLDS worlds in turn, and the table adds
the 95% interval of success, BARN's metric and a per-world paired comparison of the planners.
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import signal
import sys
import time
from pathlib import Path

from rlnav import messages as msg
from rlnav.bus import Bus, add_bus_args
from rlnav.log import progress
from rlnav.metrics import barn_score, mean_std
from rlnav.procs import ChildFailed, Supervisor, rlnav_argv, start_router
from rlnav.protocol import EVAL_RESULTS, OUTCOMES, RobotKeys
from rlnav.resources import MODELS_DIR
from rlnav.runtime import atomic_write
from rlnav.scenario import PAPER_SCENARIOS, ScenarioError, load_scenario, scenario_label
from rlnav.control.plugin import PLUGINS
from rlnav.sim import LIDAR_MODELS
from rlnav.worlds.make import SPLITS
from services.planner.suite import (SuiteError, default_cache, load_suite, markdown, paired, provenance, row,
                                    shortest_way, suite_worlds, worst_runs)

SIM_WORLDS = 12        # suite worlds one sim process holds at most (each PyBullet world keeps its memory)
SIM_GONE_S = 5.0       # s an outcome may still be on its way after the sim has exited
LEARNED = ("dqn", "qlearning")
PAPER_ROWS = ["scn1a", "scn1b", "scn1c", "scn2", "scn3", "scn4"]
PAPER_PLANNERS = ["dqn", "qlearning", "dwa", "teb"]
# The paper's Table 3 (DQN; TEB and DWA failed where the box blocks the path, Sect. 5).
PAPER_TABLE3 = {
    "scn1a": {"plan_m": 5.9, "success": 0, "time": None, "area": None},
    "scn1b": {"plan_m": 7.9, "success": 4, "time": (33.59, 3.47), "area": (12.03, 1.12)},
    "scn1c": {"plan_m": 14.9, "success": 5, "time": (57.39, 1.49), "area": (14.18, 1.88)},
    "scn2": {"plan_m": 7.9, "success": 4, "time": (38.88, 11.04), "area": (13.07, 16.86)},
    "scn3": {"plan_m": 13.9, "success": 5, "time": (49.23, 0.96), "area": (22.02, 5.17)},
    "scn4": {"plan_m": 13.9, "success": 5, "time": (49.34, 0.93), "area": (20.58, 3.59)},
}


class EvalError(RuntimeError):
    pass


def _check(kids: Supervisor) -> None:
    try:
        kids.check()
    except ChildFailed as e:
        raise EvalError(str(e)) from None


def summarise(runs: list[dict]) -> dict:
    reached = [r for r in runs if r["outcome"] == "reached"]
    outcomes = {o: sum(r["outcome"] == o for r in runs) for o in OUTCOMES}
    return {
        "runs": len(runs), "successes": len(reached), "outcomes": outcomes, "collisions": outcomes["collision"],
        "time_s": mean_std(r["time_s"] for r in reached),
        "path_area_m2": mean_std(r["path_area_m2"] for r in reached),
        "path_length_m": mean_std(r["path_length_m"] for r in reached),
        "min_clearance_m": min((r["min_clearance_m"] for r in runs), default=None),
        "max_lateral_error_m": mean_std(r["max_lateral_error_m"] for r in runs),
    }


def eval_payload(result: dict) -> bytes:
    """The evaluation JSON as a msgpack map (like every payload, docs/protocol.md), with an ``eval_id``
    and a stamp for the dashboard."""
    eval_id = f"{result['scenario']}-{result['planner']}-s{result['seed']}-{int(time.time() * 1000)}"
    return msg.pack({**result, "eval_id": eval_id, "stamp": time.time()})


def run_line(scenario: str, planner: str, rec: dict) -> str:
    """The line printed as a run ends."""
    t = f"{rec['time_s']:.1f} s" if rec.get("time_s") is not None else "-"
    return (f"  {scenario} {planner} run {rec['run']} seed {rec['seed']}: {rec['outcome']:<13} {t:>8}  "
            f"area {rec['path_area_m2']:.2f} m2  clearance {rec['min_clearance_m']:.3f} m")


def _runs_of(scenario: str, runs: int | None) -> int | None:
    try:
        return runs if runs is not None else load_scenario(scenario).runs
    except ScenarioError:
        return None          # evaluate() says what is wrong with it


def evaluate(scenario: str, planner: str, model: str | None = None, runs: int | None = None, seed: int = 0,
             connect: list[str] | None = None, robot: str = "robot0", replan: bool = False,
             profile: str = "burger_sim", log_dir: Path | None = None, quiet: bool = False,
             router: str | None = None, on_run=None, lidar_model: str = "analytic") -> dict:
    """Run the evaluation; returns the evaluation JSON as a dict."""
    return evaluate_worlds([scenario], planner, model, runs, seed, connect, robot, replan, profile, log_dir, quiet,
                           router, on_run, lidar_model)[0]


def evaluate_worlds(scenarios: list[str], planner: str, model: str | None = None, runs: int | None = None,
                    seed: int = 0, connect: list[str] | None = None, robot: str = "robot0", replan: bool = False,
                    profile: str = "burger_sim", log_dir: Path | None = None, quiet: bool = False,
                    router: str | None = None, on_run=None, lidar_model: str = "analytic") -> list[dict]:
    """``runs`` runs of each scenario with one sim process driving them in turn (``rlnav sim --scenario
    a,b,...``: run i on scenario i mod len(scenarios), seed seed + i) and one planner process, so a suite
    starts two processes, not two per world. Returns one evaluation JSON per scenario, in their order;
    ``on_run(scenario_name, record)`` is called as each run ends."""
    scs = [load_scenario(s) for s in scenarios]
    names = [sc.name for sc in scs]
    if len(set(names)) < len(names):
        raise EvalError(f"two scenarios share a name in {names}: their runs could not be told apart")
    if planner not in PLUGINS:
        raise EvalError(f"unknown planner {planner!r}; known: {', '.join(PLUGINS)}")
    if model and planner not in LEARNED:
        raise EvalError(f"{planner} takes no model (--model is for {', '.join(LEARNED)})")
    if runs is None and len({sc.runs for sc in scs}) > 1:
        raise EvalError("the scenarios ask for different numbers of runs: give --runs")
    n = int(runs if runs is not None else scs[0].runs)
    if n < 1:
        raise EvalError("--runs must be at least 1")
    scen_arg = ",".join(str(sc.path or s) for sc, s in zip(scs, scenarios))
    kids = Supervisor(str(log_dir) if log_dir else None, quiet=True)
    try:
        if connect or router:
            endpoints = list(connect) if connect else [router]
        else:
            endpoints = [start_router(kids)]
        with Bus(connect=endpoints) as bus:
            episodes = bus.inbox(RobotKeys(robot).episode, maxsize=256, keep_latest=False)
            common = ["--connect", endpoints[0], "--robot", robot]
            pargs = ["planner", "--planner", planner, "--lockstep", "--profile", profile, *common]
            if model:
                pargs += ["--model", str(model)]
            # None: as the scenario files say (on unless one turns it off: the paper's keep their global path)
            replan = all(sc.replan for sc in scs) if replan is None else replan
            pargs.append("--replan" if replan else "--no-replan")
            kids.start("planner", rlnav_argv(*pargs), restart=False)
            sim = kids.start("sim", rlnav_argv("sim", "--scenario", scen_arg, "--lockstep", "--runs", str(n * len(scs)),
                                               "--seed", str(seed), "--profile", profile, "--lidar-model", lidar_model,
                                               *common),
                             restart=False)
            steps = max(sc.time_limit for sc in scs) / 0.1
            budget = 30.0 + steps * 0.3          # wall seconds per run at worst (TEB on a busy machine)
            records: dict[str, list[dict]] = {name: [] for name in names}
            done = 0
            deadline = time.monotonic() + budget
            ended_at = None                      # when the sim exited, its runs all made
            while done < n * len(scs):
                if time.monotonic() > deadline:
                    raise EvalError(f"run {done} ({scs[done % len(scs)].name}) with {planner} took over {budget:.0f} s "
                                    f"of wall time")
                _check(kids)
                if ended_at is None and sim.proc.poll() == 0:
                    ended_at = time.monotonic()
                if ended_at is not None and time.monotonic() - ended_at > SIM_GONE_S:
                    raise EvalError(f"the sim made its {n * len(scs)} runs but {n * len(scs) - done} outcomes did not "
                                    f"arrive (dropped: {dict(bus.dropped) or 'none'})")
                item = episodes.get(timeout=0.5)
                if item is None:
                    continue
                try:
                    e = msg.decode_episode(item[1])
                except msg.DecodeError as err:
                    bus.count_drop(item[0], err)
                    continue
                if e.event != "outcome" or "record" not in e.extra or e.scenario not in records:
                    continue
                rec = dict(e.extra["record"])
                rec["run"] = e.run
                records[e.scenario].append(rec)
                done += 1
                deadline = time.monotonic() + budget
                if on_run:
                    on_run(e.scenario, rec)
                if not quiet:
                    print(run_line(e.scenario, planner, rec), flush=True)
            results = []
            for sc in scs:
                recs = records[sc.name]
                result = {"scenario": sc.name, "scenario_file": scenario_label(sc.path), "planner": planner,
                          "model": str(model) if model else (f"models/{planner}_default.rlnav" if planner in LEARNED else None),
                          "seed": seed, "replan": replan, "profile": profile,
                          "runs": sorted(recs, key=lambda r: r["run"]), "summary": summarise(recs)}
                bus.put(EVAL_RESULTS, eval_payload(result), reliable=True)
                results.append(result)
            return results
    finally:
        kids.stop_all()


# ---------------------------------------------------------------- output


def _pm(ms: dict | None, nd: int = 2) -> str:
    if not ms or ms.get("mean") is None:
        return "–"
    return f"{ms['mean']:.{nd}f} ± {ms['std']:.{nd}f}"


def table_rows(results: list[dict]) -> list[list[str]]:
    rows = []
    for r in results:
        s = r["summary"]
        mc = s["min_clearance_m"]
        rows.append([r["scenario"], r["planner"], f"{s['successes']}/{s['runs']}", _pm(s["time_s"]),
                     _pm(s["path_area_m2"]), _pm(s["path_length_m"]),
                     ("–" if mc is None else "none seen" if mc >= 1e8 else f"{mc:.3f}"),   # sim: 1e9 = no obstacle
                     str(s["collisions"])])
    return rows


HEADER = ["scenario", "planner", "successes", "time (s)", "area (m²)", "path length (m)", "min clearance (m)",
          "collisions"]


def format_table(results: list[dict]) -> str:
    rows = [HEADER] + table_rows(results)
    widths = [max(len(r[i]) for r in rows) for i in range(len(HEADER))]
    return "\n".join("  ".join(c.ljust(w) for c, w in zip(r, widths)) for r in rows)


def markdown_table(results: list[dict]) -> str:
    head = HEADER + ["paper DQN (Table 3): successes, time, area"]
    out = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r, row in zip(results, table_rows(results)):
        p = PAPER_TABLE3.get(r["scenario"])
        paper = "–"
        if p and r["planner"] == "dqn":
            t = f"{p['time'][0]} ± {p['time'][1]}" if p["time"] else "–"
            a = f"{p['area'][0]} ± {p['area'][1]}" if p["area"] else "–"
            paper = f"{p['success']}/5, {t} s, {a} m²"
        elif p and r["planner"] in ("dwa", "teb"):
            paper = {"scn2": "TEB 25.9 ± 1.1 s, 1.71 m²; DWA 25.13 ± 5.0 s, 1.41 m², hit by the box"}.get(
                r["scenario"], "0/5 (the box blocks the path)" if r["scenario"] != "scn1a" else "–")
        out.append("| " + " | ".join(row + [paper]) + " |")
    return "\n".join(out)


def plot_result(result: dict, path: Path, walls=()) -> None:
    """Global path, executed paths and the boxes over time (the paper's figs. 6-10) over the scenario's
    ``walls`` (rlnav.scenario.Wall), drawn filled."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle

    fig, ax = plt.subplots(figsize=(8, 4.8))
    runs = result["runs"]
    tmax = max((r["trajectory"][-1][0] for r in runs if r["trajectory"]), default=1.0) or 1.0
    cmap = plt.get_cmap("Reds")
    for w in walls:
        sx, sy = w.size[:2]
        ax.add_patch(Rectangle((w.position[0] - sx / 2, w.position[1] - sy / 2), sx, sy, angle=math.degrees(w.yaw),
                               rotation_point="center", fc="0.35", ec="none"))
    if runs:
        per = max(4, 25 // len(runs))           # box outlines per run: each run draws its own boxes
        for r in runs:
            for ob in r["obstacles"]:
                sx, sy = ob["size"][:2]
                track = ob["track"]
                step = max(1, len(track) // per)
                for t, x, y in track[::step] + [track[-1]]:
                    ax.add_patch(Rectangle((x - sx / 2, y - sy / 2), sx, sy, fill=False, lw=0.7,
                                           ec=cmap(0.25 + 0.75 * t / tmax), alpha=0.6))
        plan = runs[0]["planned_path"]
        ax.plot([p[0] for p in plan], [p[1] for p in plan], "b-", lw=2, label="global path")
        for g in runs[0]["goals"]:
            ax.plot(g[0], g[1], "b*", ms=14)
    colours = {"reached": "green", "collision": "red", "timeout": "orange", "out_of_bounds": "purple"}
    seen = set()
    for r in runs:
        tr = r["trajectory"]
        lab = r["outcome"] if r["outcome"] not in seen else None
        seen.add(r["outcome"])
        ax.plot([p[1] for p in tr], [p[2] for p in tr], "-", color=colours.get(r["outcome"], "k"), lw=1.2,
                alpha=0.8, label=lab)
        ax.plot(tr[-1][1], tr[-1][2], "o", color=colours.get(r["outcome"], "k"), ms=4)
    s = result["summary"]
    ax.set_title(f"{result['scenario']} · {result['planner']} · {s['successes']}/{s['runs']} reached "
                 f"(boxes: light = early, dark = late)", fontsize=10)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    import io
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90)
    plt.close(fig)
    atomic_write(path, buf.getvalue())


# ---------------------------------------------------------------- CLI


def add_arguments(p) -> None:
    add_bus_args(p)
    p.add_argument("--scenario", help="scenario file (or a shipped name such as scn1b)")
    p.add_argument("--planner", choices=list(PLUGINS), help="local planner plugin")
    p.add_argument("--model", default=None, help="model file for dqn/qlearning")
    p.add_argument("--runs", type=int, default=None, help="number of runs (default: the scenario's)")
    p.add_argument("--seed", type=int, default=0, help="base seed: run i uses seed + i")
    p.add_argument("--json", default=None, metavar="OUT", help="write the evaluation JSON here")
    p.add_argument("--profile", default="burger_sim", help="robot profile")
    p.add_argument("--lidar-model", default="analytic", choices=LIDAR_MODELS,
                   help="the sim's lidar: analytic (closed form, within 1 mm of PyBullet's) or pybullet (rayTestBatch)")
    p.add_argument("--replan", action=argparse.BooleanOptionalAction, default=None,
                   help="the planner's global replanning on a costmap of the scan (default: as the scenario "
                        "file says, on unless it has 'replan: false')")
    p.add_argument("--paper", action="store_true", help="all six rows of the paper for all four planners")
    p.add_argument("--suite", default=None, metavar="NAME",
                   help="every planner on a suite of generated worlds (scenarios/suites/NAME.yaml)")
    p.add_argument("--split", default="test", help="with --suite: the worlds' split, test (default) or val")
    p.add_argument("--worlds", type=int, default=None, help="with --suite: worlds per family (default: the suite's)")
    p.add_argument("--cache", default=None, help="with --suite: folder for the generated worlds (~/.cache/rlnav/worlds)")
    p.add_argument("--planners", default=None,
                   help=f"with --paper or --suite: which planners (default: {','.join(PAPER_PLANNERS)}; the suite's)")
    p.add_argument("--rows", default=",".join(PAPER_ROWS), help="with --paper: which scenarios")
    p.add_argument("--out", default=None,
                   help="with --paper or --suite: folder for the table, JSON and pictures "
                        "(default: a new runs/paper-DATE-TIME; out/suites/NAME-SPLIT); --paper adds to the "
                        "rows and planners already in it")
    p.add_argument("--logs", default=None, help="folder for the child processes' logs")


def _interrupt(signum, frame):
    raise KeyboardInterrupt   # so SIGTERM, like Ctrl-C, stops the children in the finally blocks


def run(args) -> int:
    signal.signal(signal.SIGTERM, _interrupt)
    logs = Path(args.logs) if args.logs else None
    if logs:
        logs.mkdir(parents=True, exist_ok=True)
    if args.paper:
        return run_paper(args, logs)
    if args.suite:
        return run_suite(args, logs)
    if not args.scenario or not args.planner:
        print("rlnav eval: --scenario and --planner are needed (or --paper, or --suite NAME)", file=sys.stderr)
        return 2
    bar = progress(_runs_of(args.scenario, args.runs), f"{args.scenario} {args.planner}")

    def on_run(name, rec):
        bar.write(run_line(name, args.planner, rec), file=sys.stdout)
        bar.update()
    try:
        result = evaluate(args.scenario, args.planner, args.model, args.runs, args.seed, args.connect,
                          args.robot, args.replan, args.profile, logs, quiet=True, on_run=on_run,
                          lidar_model=args.lidar_model)
    except (EvalError, ScenarioError, ValueError, OSError) as e:
        bar.close()
        print(f"rlnav eval: {e}", file=sys.stderr)
        return 1
    bar.close()
    if args.json:
        atomic_write(args.json, json.dumps(result, indent=1))
    print(format_table([result]))
    return 0


def run_paper(args, logs) -> int:
    # a folder of its own unless told: the shipped figures in docs/results stay as they are
    out = Path(args.out) if args.out else Path.cwd() / "runs" / time.strftime("paper-%Y%m%d-%H%M%S")
    rows = [r for r in args.rows.split(",") if r]
    planners = [p for p in (args.planners or ",".join(PAPER_PLANNERS)).split(",") if p]
    bad = [r for r in rows if r not in PAPER_SCENARIOS] + [p for p in planners if p not in PLUGINS]
    if bad:
        print(f"rlnav eval --paper: unknown row(s) or planner(s) {bad}", file=sys.stderr)
        return 2
    results, missing = [], []
    print(f"rlnav eval --paper: writing into {out}", flush=True)
    bar = progress(len(planners) * sum(_runs_of(r, args.runs) or 0 for r in rows), "paper")
    kids = Supervisor(str(logs) if logs else None, quiet=True)
    try:
        ep = start_router(kids)
        for planner in planners:
            model = args.model if planner in LEARNED and args.model else None
            if planner in LEARNED and model is None and not (MODELS_DIR / f"{planner}_default.rlnav").exists():
                missing.append(planner)
                print(f"rlnav eval --paper: skipping {planner}: no models/{planner}_default.rlnav", flush=True)
                continue
            for row in rows:
                t0 = time.time()
                try:
                    r = evaluate(row, planner, model, args.runs, args.seed, router=ep, robot=f"eval_{planner}_{row}",
                                 replan=args.replan, profile=args.profile, log_dir=logs,
                                 lidar_model=args.lidar_model, quiet=True, on_run=lambda name, rec, p=planner: (
                                     bar.write(run_line(name, p, rec), file=sys.stdout), bar.update()))
                except EvalError as e:
                    print(f"rlnav eval --paper: {row} {planner}: {e}", file=sys.stderr)
                    continue
                results.append(r)
                atomic_write(out / "json" / f"{row}_{planner}.json", json.dumps(r))
                plot_result(r, out / f"{row}_{planner}.png", load_scenario(row).walls)
                bar.write(f"{row} {planner}: {r['summary']['successes']}/{r['summary']['runs']} "
                          f"({time.time() - t0:.0f} s wall)", file=sys.stdout)
    finally:
        bar.close()
        kids.stop_all()
    # the table covers every row and planner evaluated into this folder (runs may be split up)
    done = {(r["scenario"], r["planner"]) for r in results}
    for row in PAPER_ROWS:
        for planner in PAPER_PLANNERS:
            f = out / "json" / f"{row}_{planner}.json"
            if (row, planner) not in done and f.exists():
                results.append(json.loads(f.read_text()))
    results.sort(key=lambda r: (PAPER_ROWS.index(r["scenario"]) if r["scenario"] in PAPER_ROWS else 99,
                                PAPER_PLANNERS.index(r["planner"])))
    cmd = "rlnav eval --paper" + (f" --runs {args.runs}" if args.runs else "") + f" --seed {args.seed}" + \
          ("" if args.replan is None else " --replan" if args.replan else " --no-replan")
    md = f"Command: `{cmd}`\n\n" + markdown_table(results) + "\n"
    if missing:
        md += f"\nNot run (no model): {', '.join(missing)}\n"
    atomic_write(out / "results.md", md)
    print(format_table(results))
    return 0


def run_suite(args, logs: Path | None) -> int:
    from tqdm import tqdm   # here: only the suite shows a bar

    try:
        if args.split not in SPLITS:
            raise SuiteError(f"unknown split {args.split!r}; known: {', '.join(SPLITS)}")
        suite = load_suite(args.suite)
        planners = tuple(p for p in args.planners.split(",") if p) if args.planners else suite.planners
        bad = [p for p in planners if p not in PLUGINS]
        if bad:
            raise SuiteError(f"unknown planner(s) {bad}; known: {', '.join(PLUGINS)}")
        runs = suite.runs if args.runs is None else args.runs
        if runs < 1:
            raise SuiteError(f"--runs {runs}: expected 1 or more")
        models = {}
        for p in planners:
            if p in LEARNED:
                models[p] = Path(args.model) if args.model and p == "dqn" else MODELS_DIR / f"{p}_default.rlnav"
                if not models[p].is_file():
                    raise SuiteError(f"no model for {p}: {models[p]}")
        worlds = suite_worlds(suite, args.split, Path(args.cache) if args.cache else default_cache(), args.worlds)
    except (SuiteError, ScenarioError) as e:
        print(f"rlnav eval --suite: {e}", file=sys.stderr)
        return 2
    out = Path(args.out) if args.out else Path.cwd() / "out" / "suites" / f"{suite.name}-{args.split}"
    family_of = {path.stem: fam for fam, path in worlds}
    shortest = {path.stem: shortest_way(path) for _, path in worlds}
    walls = {path.stem: load_scenario(path).walls for _, path in worlds}
    families = [f for f in suite.families if any(fam == f for fam, _ in worlds)]
    config = {"suite": suite.name, "split": args.split, "families": families, "runs": runs,
              "seed": args.seed, "profile": args.profile, "replan": args.replan, "planners": list(planners),
              "lidar_model": args.lidar_model}
    # the worlds in sims of at most SIM_WORLDS each, the same for every planner: the same run seeds per world
    chunks = [worlds[i:i + SIM_WORLDS] for i in range(0, len(worlds), SIM_WORLDS)]
    results: dict[str, list[dict]] = {p: [] for p in planners}
    provs = {p: provenance(models.get(p), **config) for p in planners}
    t0 = time.monotonic()
    kids = Supervisor(str(logs) if logs else None, quiet=True)
    bar = tqdm(total=len(planners) * len(worlds) * runs, unit="run", desc=f"{suite.name} ({args.split})")
    try:
        ep = start_router(kids)
        for planner in planners:
            for i, chunk in enumerate(chunks):
                def on_run(name, rec, planner=planner):
                    bar.set_postfix_str(f"{planner} {name} {rec['outcome']}", refresh=False)
                    bar.update()
                try:
                    got = evaluate_worlds([str(p) for _, p in chunk], planner, models.get(planner), runs,
                                          args.seed, router=ep, robot=f"suite_{planner}_{i}", replan=args.replan,
                                          profile=args.profile, log_dir=logs, quiet=True, on_run=on_run,
                                          lidar_model=args.lidar_model)
                except (EvalError, ScenarioError) as e:
                    bar.close()
                    print(f"rlnav eval --suite: {planner} on {chunk[0][1].stem}...: {e}", file=sys.stderr)
                    return 1
                for res in got:
                    name = res["scenario"]
                    for r in res["runs"]:
                        r["barn_score"] = barn_score(r["outcome"] == "reached", r["time_s"], shortest[name])
                    res.update(family=family_of[name], shortest_way_m=shortest[name], provenance=provs[planner])
                    atomic_write(out / "json" / f"{name}_{planner}.json", json.dumps(res))
                    results[planner].append(res)
    finally:
        bar.close()
        kids.stop_all()
    wall = time.monotonic() - t0
    rows = []
    for planner in planners:
        rows.append(row(planner, "all", results[planner]))
        rows += [row(planner, f, [r for r in results[planner] if r["family"] == f]) for f in families]
    by_world: dict[str, dict[str, dict]] = {}
    for planner in planners:
        for res in results[planner]:
            by_world.setdefault(res["scenario"], {})[planner] = res
    pairs = [paired(a, b, by_world) for a, b in itertools.combinations(planners, 2)]
    for planner in planners:
        for res, r in worst_runs(results[planner]):
            plot_result({**res, "runs": [r], "summary": {**res["summary"], "runs": 1,
                                                         "successes": int(r["outcome"] == "reached")}},
                        out / "worst" / f"{planner}_{res['scenario']}_run{r['run']}.png", walls[res["scenario"]])
    cmd = (f"rlnav eval --suite {suite.name} --split {args.split}" + (f" --worlds {args.worlds}" if args.worlds else "")
           + (f" --runs {args.runs}" if args.runs else "") + (f" --planners {args.planners}" if args.planners else "")
           + (f" --model {args.model}" if args.model else "") + f" --seed {args.seed} --profile {args.profile}"
           + ("" if args.replan is None else " --replan" if args.replan else " --no-replan"))
    table = markdown(rows, pairs)
    md = (f"Command: `{cmd}` ({args.split} split, {len(worlds)} worlds: the first {args.worlds or suite.worlds} "
          f"seeds of each family's {args.split} range, {runs} runs each; {wall:.0f} s of wall time)\n\n{table}\n")
    atomic_write(out / "results.md", md)
    atomic_write(out / "suite.json", json.dumps({"command": cmd, "wall_s": wall, "worlds": [p.stem for _, p in worlds],
                                                 "rows": rows, "paired": pairs,
                                                 "provenance": provs}, indent=1))
    print(md)
    print(f"rlnav eval --suite: wrote {out}")
    return 0
