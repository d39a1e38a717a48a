"""Packaging: pyproject.toml's ranges against requirements.lock's pins; a robot's plain install (no
extra) runs the planner, the router and the bridges' Zenoh side; a built wheel, installed into a fresh
venv, finds the shipped scenarios and models from any folder."""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import sysconfig
import threading
import time
import tomllib
import zipfile
from importlib.metadata import packages_distributions

import pytest
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name

from rlnav.cli import EXTRA_OF
from tests.conftest import REPO, free_port

PYPROJECT = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]


def lock_pins() -> dict[str, str]:
    lines = (REPO / "requirements.lock").read_text().splitlines()
    return {canonicalize_name(n): v for n, v in (ln.split("==") for ln in lines if ln and not ln.startswith("#"))}


def requirements(extra: str | None = None) -> list[Requirement]:
    """The base requirements (None) or an extra's, without its references to other extras of rlnav."""
    reqs = PYPROJECT["dependencies"] if extra is None else PYPROJECT["optional-dependencies"][extra]
    return [r for r in map(Requirement, reqs) if r.name != "rlnav"]


def test_the_lock_pins_every_requirement_within_its_range():
    pins = lock_pins()
    extras = [None, *PYPROJECT["optional-dependencies"]]
    for req in (r for e in extras for r in requirements(e)):
        name = canonicalize_name(req.name)
        assert name in pins, f"requirements.lock pins no {name}"
        assert req.specifier.contains(pins[name], prereleases=True), f"{name}=={pins[name]} is not in {req}"
    assert all("==" not in str(r.specifier) for e in extras for r in requirements(e)), "pins belong in the lock"
    # torch: the CPU wheel, the same pin in the Makefile
    assert re.search(r"^TORCH := torch==(\S+)$", (REPO / "Makefile").read_text(), re.M)[1] == pins["torch"]
    assert pins["torch"].endswith("+cpu")


def test_each_module_a_robot_lacks_names_the_extra_that_brings_it():
    dists = packages_distributions()
    for module, extra in EXTRA_OF.items():
        names = {canonicalize_name(d) for d in dists[module]}
        assert names & {canonicalize_name(r.name) for r in requirements(extra)}, (module, extra)
        assert not names & {canonicalize_name(r.name) for r in requirements()}, f"{module} is a base dependency"


# Runs a robot's commands as if no extra were installed: importing any module of EXTRA_OF fails.
WITHOUT_EXTRAS = f"""
import sys
class Absent:
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in {sorted(EXTRA_OF)!r}:
            raise ModuleNotFoundError(f"No module named {{name!r}}", name=name)
sys.meta_path.insert(0, Absent())
from rlnav.cli import main
"""


def test_a_robots_commands_need_no_extra():
    code = WITHOUT_EXTRAS + """
import services.bridges.bridge, services.bridges.navigate, rlnav.router
from rlnav.control.core import PlannerCore
from rlnav.profile import get_profile
for planner in ("dqn", "qlearning", "dwa", "teb"):      # the learned ones on the shipped models
    PlannerCore(planner, get_profile("burger_sim"))
for command in ("planner", "router", "bridge"):
    try:
        main([command, "--help"])
    except SystemExit as e:
        assert e.code == 0, command
print("ok")
"""
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert p.returncode == 0 and p.stdout.endswith("ok\n"), p.stdout + p.stderr


@pytest.mark.parametrize("argv, extra", [(["sim", "--scenario", "scn1b"], "sim"), (["dashboard"], "dashboard"),
                                         (["bridge", "ros2"], "ros2"), (["export", "--onnx", "--out", "x.onnx"], "onnx")])
def test_a_command_without_its_extra_says_which_in_one_line(argv, extra, tmp_path):
    code = WITHOUT_EXTRAS + "sys.exit(main(sys.argv[1:]))"
    p = subprocess.run([sys.executable, "-c", code, *argv], capture_output=True, text=True, timeout=60, cwd=tmp_path)
    assert p.returncode == 2 and p.stdout == "", p.stdout + p.stderr
    assert p.stderr.count("\n") == 1 and f"pip install 'rlnav[{extra}]'" in p.stderr, p.stderr
    assert not list(tmp_path.iterdir())


# ---------------------------------------------------------------- the wheel, installed


def build_wheel(out):
    """The wheel of this working tree (its files git knows or would add), built from a copy so that no
    stale build/ of the checkout gets into it."""
    if shutil.which("git") is None or not (REPO / ".git").exists():
        pytest.skip("needs a git checkout")
    src = out / "src"
    names = subprocess.run(["git", "ls-files", "-co", "--exclude-standard", "-z"], cwd=REPO, check=True,
                           capture_output=True).stdout.decode().split("\0")
    for name in filter(None, names):
        f, dst = REPO / name, src / name
        if not f.is_symlink() and not f.is_file():
            continue                                     # deleted in the working tree
        dst.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(f, dst, follow_symlinks=False)      # rlnav/_shipped's links stay links
    subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "--no-build-isolation", "-w",
                    str(out / "dist"), str(src)], check=True, capture_output=True)
    (wheel,) = (out / "dist").glob("rlnav-*.whl")
    return wheel


def fresh_venv(path, wheel, *pip_args: str):
    """A venv with only the wheel installed (pip_args: what else, e.g. its dependencies)."""
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(path)], check=True)
    subprocess.run([sys.executable, "-m", "pip", "--python", str(path / "bin" / "python"), "install", "-q",
                    *pip_args, str(wheel)], check=True, capture_output=True)
    return path / "bin"


def clean_env() -> dict:
    return {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}


@pytest.fixture(scope="module")
def wheel(tmp_path_factory):
    t0 = time.monotonic()
    w = build_wheel(tmp_path_factory.mktemp("wheel"))
    print(f"built {w.name} ({w.stat().st_size / 1e3:.0f} kB) in {time.monotonic() - t0:.1f} s")
    return w


@pytest.fixture(scope="module")
def installed(wheel, tmp_path_factory):
    """A fresh venv holding the wheel alone, its dependencies those of this venv (a .pth), so nothing
    is downloaded; and a folder away from the checkout to run it in."""
    venv = tmp_path_factory.mktemp("installed") / "venv"
    bin_ = fresh_venv(venv, wheel, "--no-deps", "--no-index")
    site = subprocess.run([bin_ / "python", "-c", "import sysconfig; print(sysconfig.get_path('purelib'))"],
                          check=True, capture_output=True, text=True).stdout.strip()
    (venv / site / "deps.pth").write_text(sysconfig.get_path("purelib") + "\n")
    away = venv.parent / "elsewhere"
    away.mkdir()
    return venv, bin_, away


# in the default suite: about 5 s with the wheel's build; the whole evaluation is slow, below
def test_the_installed_wheel_finds_the_shipped_scenarios_and_models_from_another_folder(wheel, installed):
    venv, bin_, away = installed
    code = """
import rlnav.resources as r
from rlnav.control.core import PlannerCore
from rlnav.profile import get_profile
from rlnav.scenario import load_scenario
assert load_scenario("scn1b").obstacles and load_scenario("office").walls   # office's from maps/office.yaml
PlannerCore("dqn", get_profile("burger_sim"))  # the shipped model
print(r.SCENARIO_DIR, r.MODELS_DIR)
"""
    p = subprocess.run([bin_ / "python", "-c", code], cwd=away, capture_output=True, text=True, env=clean_env(),
                       timeout=60)
    assert p.returncode == 0, p.stdout + p.stderr
    site = venv.resolve()
    assert all(d.startswith(f"{site}/") and "/site-packages/rlnav/_shipped/" in d for d in p.stdout.split()), p.stdout
    # every shipped file is in the wheel, not only those
    shipped = {f"rlnav/_shipped/{f}" for f in subprocess.run(["git", "ls-files", "scenarios", "models"], cwd=REPO,
                                                              capture_output=True, text=True).stdout.split()}
    assert shipped <= set(zipfile.ZipFile(wheel).namelist())


@pytest.mark.slow          # about 6 s more (router, sim and planner processes), up to 25 s under load
def test_the_installed_wheel_evaluates_a_shipped_scenario_from_another_folder(installed):
    venv, bin_, away = installed
    p = subprocess.run([bin_ / "rlnav", "eval", "--scenario", "scn1b", "--planner", "dqn", "--runs", "1",
                        "--json", "out.json"], cwd=away, capture_output=True, text=True, env=clean_env(), timeout=120)
    assert p.returncode == 0, p.stdout + p.stderr
    result = json.loads((away / "out.json").read_text())
    assert result["scenario"] == "scn1b" and result["summary"]["successes"] == 1


@pytest.mark.slow          # about 14 s: pip installs the base dependencies into the venv
def test_a_robots_plain_install_runs_the_planner_on_the_shipped_model(wheel, tmp_path):
    # the base dependencies only, at the lock's pins: no sim, torch or dashboard to import
    bin_ = fresh_venv(tmp_path / "robot", wheel, "-c", str(REPO / "requirements.lock"))
    for m in ("pybullet", "torch", "fastapi", "matplotlib", "shapely"):
        assert subprocess.run([bin_ / "python", "-c", f"import {m}"], capture_output=True).returncode == 1, m
    ep = f"tcp/127.0.0.1:{free_port()}"
    procs = [subprocess.Popen([bin_ / "rlnav", *argv], cwd=tmp_path, env=clean_env(), stdout=subprocess.PIPE,
                              stderr=subprocess.STDOUT, text=True, start_new_session=True)
             for argv in (["router", "--listen", ep], ["planner", "--planner", "dqn", "--connect", ep])]
    watchdog = threading.Timer(60, lambda: [os.killpg(p.pid, signal.SIGKILL) for p in procs])
    watchdog.start()
    try:
        lines = []
        while not (lines and lines[-1].startswith("[rlnav] planner dqn")):    # it runs, the model loaded
            lines.append(procs[1].stdout.readline())
            assert lines[-1], "".join(lines)
    finally:
        watchdog.cancel()
        for proc in procs:
            os.killpg(proc.pid, signal.SIGINT)
        for proc in procs:
            assert proc.wait(timeout=20) == 0
