"""The Python environment of the ROS 1 bridge: Debian's rospy plus the bridge's own dependencies.

Debian's rospy lives in the system Python (``/usr/bin/python3``), which lacks zenoh; the project's
``.venv`` lacks rospy. ``.venv-ros`` (``/usr/bin/python3 -m venv --system-site-packages``) sees both:
rospy and the message packages from the system, zenoh, msgpack, numpy, pyyaml and pybullet (for the
stand-in robot of the tests) from PyPI at the versions installed beside this command (make test's:
requirements.lock's), and this project
on the path through a ``.pth`` file (what an editable install does, without building the project
with the system's older setuptools). ``ensure()`` makes it on demand, once, under a file lock.
"""

from __future__ import annotations

import fcntl
import hashlib
import importlib.metadata
import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
SYSTEM_PYTHON = os.environ.get("RLNAV_ROS_PYTHON", "/usr/bin/python3")
# What the bridge (and the rospy stand-in robot, which runs the PyBullet world) import; the protocol
# module's records need pydantic, the metrics shapely.
PACKAGES = ("eclipse-zenoh", "msgpack", "numpy", "pyyaml", "pybullet", "pydantic", "shapely")
# The parsed options of `rlnav bridge ros1`, as JSON, for the node re-executed under .venv-ros.
ARGS_ENV = "RLNAV_BRIDGE_ARGS"


def venv_dir() -> Path:
    return Path(os.environ.get("RLNAV_ROS_VENV", REPO / ".venv-ros"))


def venv_python() -> Path:
    return venv_dir() / "bin" / "python"


def requirements() -> list[str]:
    """PACKAGES at the versions this Python has, so both sides of the bridge run the same ones; one not
    installed here (pybullet without the sim extra) is left out."""
    pins = []
    for p in PACKAGES:
        try:
            pins.append(f"{p}=={importlib.metadata.version(p)}")
        except importlib.metadata.PackageNotFoundError:
            pass
    return pins


def has_rospy(python: str | Path = sys.executable) -> bool:
    r = subprocess.run([str(python), "-c", "import rospy, sensor_msgs.msg, nav_msgs.msg, geometry_msgs.msg"],
                       capture_output=True)
    return r.returncode == 0


def _stamp(reqs: list[str]) -> str:
    return hashlib.sha256("\n".join([*reqs, SYSTEM_PYTHON, str(REPO)]).encode()).hexdigest()


def ensure(log=sys.stderr) -> Path:
    """Create or update ``.venv-ros`` when needed; return its Python. Raises RuntimeError with the
    reason (no system rospy, pip failing) so the command can print it."""
    if not Path(SYSTEM_PYTHON).exists() or not has_rospy(SYSTEM_PYTHON):
        raise RuntimeError(f"{SYSTEM_PYTHON} cannot import rospy: install Debian's python3-rospy and the "
                           "message packages (see .ci/system-packages.txt)")
    d = venv_dir()
    reqs = requirements()
    stamp_file = d / ".rlnav-installed"
    want = _stamp(reqs)
    d.parent.mkdir(parents=True, exist_ok=True)
    with open(d.parent / f".{d.name}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # one creator at a time; the others wait and reuse it
        if stamp_file.exists() and stamp_file.read_text() == want and venv_python().exists():
            return venv_python()
        print(f"[rlnav] preparing {d} (rospy from {SYSTEM_PYTHON} + {' '.join(reqs)})", file=log, flush=True)
        steps = [[SYSTEM_PYTHON, "-m", "venv", "--system-site-packages", str(d)],
                 [str(venv_python()), "-m", "pip", "install", "-q", "--disable-pip-version-check", *reqs],
                 ]
        for cmd in steps:
            r = subprocess.run(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
            if r.returncode != 0:
                raise RuntimeError(f"{' '.join(cmd[:4])} ... failed:\n{r.stdout[-2000:]}")
        site = subprocess.run([str(venv_python()), "-c", "import sysconfig; print(sysconfig.get_path('purelib'))"],
                              capture_output=True, text=True, check=True).stdout.strip()
        (Path(site) / "rlnav-repo.pth").write_text(f"{REPO}\n")
        stamp_file.write_text(want)
    return venv_python()


if __name__ == "__main__":
    print(ensure())
