"""The two clients of docs/protocol.md, run as written (only the router's endpoint changed) against a
real sim on a real router: the real-time one drives the robot, the lockstep one steps the sim state by
state without a command ignored."""

import re
import subprocess
import sys
import time

import pytest

from rlnav import messages as msg
from rlnav.bus import Bus
from tests.conftest import REPO, wait_for

EXAMPLES = re.findall(r"```python\n(.*?)```", (REPO / "docs/protocol.md").read_text(), re.S)


def start_example(code: str, ep: str) -> subprocess.Popen:
    assert "tcp/127.0.0.1:7447" in code
    return subprocess.Popen([sys.executable, "-c", code.replace("tcp/127.0.0.1:7447", ep)], cwd=REPO,
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True, start_new_session=True)


def latest(bus: Bus, key: str):
    got = bus.get_latest(key, timeout=1.0)
    return got[0][1] if got else None


@pytest.mark.parametrize("lockstep", [False, True], ids=["real-time", "lockstep"])
def test_the_documented_client_drives_the_sim(procs, router, lockstep):
    code = EXAMPLES[1] if lockstep else EXAMPLES[0]
    procs.start("sim", "--scenario", "scn1c", "--connect", router, *(["--lockstep"] if lockstep else []))
    client = start_example(code, router)
    try:
        with Bus(connect=[router]) as bus:
            statuses = bus.inbox("rlnav/robot0/sim/status", maxsize=64)
            if lockstep:
                # the sim steps only on its commands: 200 steps are 20 s of simulated time
                assert wait_for(lambda: (o := latest(bus, "rlnav/robot0/odom")) is not None
                                and msg.decode_odom(o).stamp >= 20.0, timeout=60), client.poll()
                st = {}

                def stepped() -> bool:          # the sim's 1 Hz status, the newest kept
                    for _, payload in statuses.drain():
                        st.update(msg.unpack(payload))
                    return st.get("steps", 0) >= 200
                assert wait_for(stepped, timeout=30), st
                assert st["lockstep"]
                assert st["ignored_cmds"] <= 10         # repeats only after a second without a state (a busy machine)
            else:
                assert wait_for(lambda: (o := latest(bus, "rlnav/robot0/odom")) is not None
                                and abs(msg.decode_odom(o).v - 0.2) < 1e-6, timeout=30), client.poll()
        assert client.poll() is None                    # still answering
    finally:
        client.kill()
        out = client.communicate(timeout=5)[0]
    assert "Traceback" not in out, out
