"""Log lines through `logging` with levels (--log-level, RLNAV_LOG_LEVEL), `rlnav --version`, the
progress bars of `rlnav eval` and `rlnav bench`, and `rlnav eval --paper` writing into a run folder of its own."""

import logging
import os
import subprocess
import sys

import pytest

from rlnav import __version__
from rlnav.log import ENV, log, progress, setup
from tests.conftest import REPO, RLNAV, free_port, wait_port
from tests.test_planner_eval import SHORT


@pytest.fixture
def level():
    before, env = log.level, os.environ.get(ENV)
    yield
    log.setLevel(before)
    os.environ.pop(ENV, None) if env is None else os.environ.__setitem__(ENV, env)


def test_levels_and_the_line_format(capsys, level):
    setup("warning")
    log.info("hidden")
    log.warning("shown")
    logging.getLogger("rlnav.up").warning("child exited")
    assert capsys.readouterr().out == "[rlnav] shown\n[rlnav up] child exited\n"
    assert os.environ[ENV] == "warning"          # for the processes a command starts
    setup("debug")
    log.debug("now shown")
    assert capsys.readouterr().out == "[rlnav] now shown\n"
    with pytest.raises(ValueError, match="loud.*known: debug, info, warning, error"):
        setup("loud")


def _router_output(*args, env=None):
    port = free_port()
    p = subprocess.Popen([*RLNAV, "router", "--listen", f"tcp/127.0.0.1:{port}", *args], cwd=REPO, text=True,
                         stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env={**os.environ, **(env or {})})
    try:
        wait_port(port, alive=lambda: p.poll() is None)
    finally:
        p.terminate()
        out = p.communicate(timeout=10)[0]
    return out


def test_log_level_from_the_flag_and_the_environment():
    env = {k: v for k, v in os.environ.items() if k != ENV}
    assert "[rlnav] router listening on tcp/127.0.0.1:" in _router_output(env=env)
    assert "router listening" not in _router_output("--log-level", "warning")
    assert "router listening" not in _router_output(env={ENV: "error"})


def test_a_bad_level_is_refused_in_one_line():
    p = subprocess.run([*RLNAV, "router"], cwd=REPO, capture_output=True, text=True, timeout=30,
                       env={**os.environ, ENV: "loud"})
    assert p.returncode == 2 and p.stderr.count("\n") == 1 and ENV in p.stderr and "loud" in p.stderr
    p = subprocess.run([*RLNAV, "router", "--log-level", "loud"], cwd=REPO, capture_output=True, text=True, timeout=30)
    assert p.returncode == 2 and "invalid choice: 'loud'" in p.stderr


def test_version():
    p = subprocess.run([*RLNAV, "--version"], cwd=REPO, capture_output=True, text=True, timeout=30)
    assert p.returncode == 0 and p.stdout == f"rlnav {__version__}\n"


def test_eval_shows_a_bar_with_an_eta(tmp_path):
    scn = tmp_path / "short.yaml"
    scn.write_text(SHORT)
    p = subprocess.run([*RLNAV, "eval", "--scenario", str(scn), "--planner", "dwa", "--runs", "2"], cwd=REPO,
                       capture_output=True, text=True, timeout=150)
    assert p.returncode == 0, p.stdout + p.stderr
    assert "2/2 [" in p.stderr and "<" in p.stderr          # n/N [elapsed<eta, rate]
    assert "short_test dwa run 1 seed 1: reached" in p.stdout and "2/2" in p.stdout


def test_a_bar_shown_by_a_line_written_above_it_ends_on_its_last_count(capsys):
    # runs faster than the bar's one-second delay: tqdm's close alone would leave "1/2" on screen
    bar = progress(2, "fast")
    for i in (1, 2):
        bar.write(f"run {i}", file=sys.stdout)
        bar.update()
    bar.close()
    quiet = progress(2, "quiet")
    quiet.update(2)
    quiet.close()
    out, err = capsys.readouterr()
    assert out == "run 1\nrun 2\n"
    assert "fast: 100%" in err.rstrip().split("\r")[-1]          # the last thing drawn: the final count
    assert "quiet" not in err                      # never shown, so nothing to end


def test_bench_shows_a_bar_of_its_measurements_with_an_eta(tmp_path):
    p = subprocess.run([*RLNAV, "bench", "sim", "--steps", "1000", "--clutter", "0"], cwd=REPO,
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stdout + p.stderr
    assert "bench sim: 100%" in p.stderr and "4/4 [" in p.stderr and "<" in p.stderr   # n/N [elapsed<eta, rate]
    assert "bench sim: 1000 steps" in p.stdout and "4/4" not in p.stdout


@pytest.mark.slow
def test_eval_paper_writes_into_a_run_folder_unless_told(tmp_path):
    shipped = {f: f.stat().st_mtime_ns for f in (REPO / "docs" / "results").rglob("*") if f.is_file()}
    runs_before = set((REPO / "runs").glob("paper-*"))
    p = subprocess.run([*RLNAV, "eval", "--paper", "--rows", "scn1b", "--planners", "dwa", "--runs", "1"], cwd=REPO,
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stdout + p.stderr
    (made,) = set((REPO / "runs").glob("paper-*")) - runs_before
    try:
        assert (made / "results.md").is_file() and (made / "json" / "scn1b_dwa.json").is_file()
        assert f"writing into {made}" in p.stdout
        assert {f: f.stat().st_mtime_ns for f in (REPO / "docs" / "results").rglob("*") if f.is_file()} == shipped
    finally:
        import shutil
        shutil.rmtree(made)
    out = tmp_path / "mine"
    p = subprocess.run([*RLNAV, "eval", "--paper", "--rows", "scn1b", "--planners", "dwa", "--runs", "1", "--out",
                        str(out)], cwd=REPO, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0 and (out / "results.md").is_file()
