"""`make test` on a fresh machine: the Debian packages of .ci/system-packages.txt are installed when this
user may, or the run stops with one line saying what is missing and how to get it; a ROS or browser
test that skips under `make test` fails (tests/conftest.py)."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

from conftest import REPO

SCRIPT = REPO / ".ci" / "system-packages"
# what the script runs, linked into a PATH of its own so that sudo (or apt-get) can be left out
TOOLS = ("bash", "dpkg-query", "grep", "tr", "id", "dirname", "apt-get", "env")


@pytest.fixture
def tmp_dir():
    """A temporary folder that another user can read (pytest's own lie in a folder of mode 700)."""
    with tempfile.TemporaryDirectory(prefix="rlnav-syspkg-") as d:
        os.chmod(d, 0o755)
        yield Path(d)


def run_script(tmp_path: Path, packages: list[str], tools=TOOLS) -> subprocess.CompletedProcess:
    """The script, copied beside a list of its own, as an unprivileged user without sudo."""
    ci = tmp_path / "ci"
    ci.mkdir()
    shutil.copy(SCRIPT, ci / SCRIPT.name)
    (ci / "system-packages.txt").write_text("# a comment\n" + "".join(p + "\n" for p in packages))
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    for t in tools:
        if shutil.which(t):
            (bin_dir / t).symlink_to(shutil.which(t))
    cmd = [str(bin_dir / "bash"), str(ci / SCRIPT.name)]
    if os.geteuid() == 0:   # root may install: run it as nobody, who may not
        cmd = [shutil.which("setpriv"), "--reuid=65534", "--regid=65534", "--clear-groups", *cmd]
    return subprocess.run(cmd, env={"PATH": str(bin_dir)}, capture_output=True, text=True, timeout=30)


needs_dpkg = pytest.mark.skipif(shutil.which("dpkg-query") is None, reason="not a Debian machine (no dpkg-query)")


@needs_dpkg
def test_nothing_to_do_when_every_package_is_installed(tmp_dir):
    r = run_script(tmp_dir, ["dpkg"])
    assert (r.returncode, r.stdout, r.stderr) == (0, "", "")


@needs_dpkg
def test_a_missing_package_stops_with_one_line_naming_it_and_how_to_get_it(tmp_dir):
    r = run_script(tmp_dir, ["dpkg", "rlnav-no-such-package"])
    assert r.returncode == 1
    lines = r.stderr.splitlines()
    assert len(lines) == 1, r.stderr
    assert "missing Debian packages: rlnav-no-such-package (" in lines[0]
    assert "sudo apt-get install rlnav-no-such-package;" in lines[0]
    assert "dpkg " not in lines[0].replace("dpkg-", "")


def test_a_command_on_path_stands_for_its_package(tmp_dir):
    r = run_script(tmp_dir, ["rlnav-no-such-package bash"])
    assert (r.returncode, r.stderr) == (0, "")


def test_without_apt_get_it_says_so_in_one_line(tmp_dir):
    r = run_script(tmp_dir, ["rlnav-no-such-package"], tools=[t for t in TOOLS if t != "apt-get"])
    assert r.returncode == 1
    assert len(r.stderr.splitlines()) == 1, r.stderr
    assert "rlnav-no-such-package" in r.stderr and "no apt-get" in r.stderr


def test_make_test_and_ci_check_the_packages_through_the_one_script():
    plan = subprocess.run(["make", "-n", "-B", "test"], cwd=REPO, capture_output=True, text=True, check=True).stdout
    lines = plan.splitlines()
    check = lines.index(".ci/system-packages")
    venv = next(i for i, ln in enumerate(lines) if "-m venv" in ln)
    pytest_line = next(i for i, ln in enumerate(lines) if "-m pytest" in ln)
    assert check < venv < pytest_line           # python3-venv is one of the packages
    assert lines[pytest_line].startswith("RLNAV_REQUIRE_SYSTEM=1 ")
    ci = (REPO / ".ci" / "run").read_text()
    assert ci.index(".ci/system-packages\n") < ci.index("make test\n")
    assert "apt-get" not in ci and "dpkg" not in ci


SKIPPING = '''
import pytest

@pytest.mark.ros
def test_ros():
    pytest.skip("roscore is not installed")

@pytest.mark.browser
@pytest.mark.skipif(True, reason="chromium is not installed")
def test_browser():
    pass

def test_other():
    pytest.skip("not a system test")
'''


@pytest.mark.parametrize("required", [False, True])
def test_a_system_test_that_skips_fails_where_make_test_requires_it(tmp_path, required):
    (tmp_path / "test_skipping.py").write_text(SKIPPING)
    env = {**os.environ, "PYTHONPATH": str(REPO / "tests"), "RLNAV_REQUIRE_SYSTEM": "1" if required else "0"}
    r = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "conftest", "-p", "no:cacheprovider",
                        "--rootdir", str(tmp_path), "-c", os.devnull, str(tmp_path)],
                       cwd=tmp_path, env=env, capture_output=True, text=True, timeout=60)
    summary = r.stdout.strip().splitlines()[-1]
    if required:
        assert r.returncode == 1, r.stdout
        # the skip of a skipif mark comes at setup, so pytest counts that one an error
        assert "1 skipped" in summary and "1 failed" in summary and "1 error" in summary, summary
        assert "demands it run: roscore is not installed" in r.stdout.replace("\n", " ")
        assert "demands it run: chromium is not installed" in r.stdout.replace("\n", " ")
    else:
        assert r.returncode == 0 and "3 skipped" in summary, r.stdout
