"""The shipped Zenoh security configs (deploy/zenoh/) on real processes: TLS with mutual authentication and
access control. Certificates are made by the test with deploy/zenoh/make-certs.sh (openssl)."""

from __future__ import annotations

import re
import shutil
import subprocess
import time

import pytest
import zenoh

from conftest import REPO, free_port, wait_port
from rlnav import messages as m
from rlnav.bus import Bus
from rlnav.protocol import RobotKeys

DEPLOY = REPO / "deploy" / "zenoh"
pytestmark = pytest.mark.skipif(shutil.which("openssl") is None, reason="needs openssl")


def with_cert_dir(config_text: str, cert_dir) -> str:
    """A shipped config with its relative certificate paths (``"tls/x.pem"``) made absolute."""
    return re.sub(r'"tls/([\w-]+\.pem)"', lambda g: f'"{cert_dir}/{g[1]}"', config_text)


@pytest.fixture
def tls(tmp_path):
    """Certificates for the router and four identities, and a config file per identity."""
    subprocess.run(["sh", str(DEPLOY / "make-certs.sh"), str(tmp_path / "tls"), "127.0.0.1",
                    "router", "planner", "sim", "viewer", "worker"], check=True, capture_output=True)
    cfg = {}
    # the shipped files with their relative certificate paths made absolute for this test
    def absolute(text):
        return with_cert_dir(text, tmp_path / "tls")

    router = absolute((DEPLOY / "router.json5").read_text())
    (tmp_path / "router.json5").write_text(router)
    cfg["router"] = str(tmp_path / "router.json5")
    client = absolute((DEPLOY / "client.json5").read_text())
    for name in ("planner", "sim", "viewer", "worker"):
        (tmp_path / f"{name}.json5").write_text(client.replace("/planner", f"/{name}"))
        cfg[name] = str(tmp_path / f"{name}.json5")
    (tmp_path / "nocert.json5").write_text(
        '{transport: {link: {tls: {root_ca_certificate: "%s/tls/ca.pem"}}}}' % tmp_path)
    cfg["nocert"] = str(tmp_path / "nocert.json5")
    return cfg


@pytest.fixture
def tls_router(procs, tls):
    port = free_port()
    procs.start("router", "--listen", f"tls/127.0.0.1:{port}", env={"RLNAV_ZENOH_CONFIG": tls["router"]})
    wait_port(port)
    return port


def test_shipped_configs_are_accepted_by_zenoh():
    for name in ("router.json5", "client.json5"):
        conf = zenoh.Config.from_file(str(DEPLOY / name))
        assert conf.get_json("transport/link/tls/enable_mtls") == "true"
    assert zenoh.Config.from_file(str(DEPLOY / "router.json5")).get_json("access_control/enabled") == "true"


def test_tls_router_refuses_plain_tcp_and_clients_without_a_certificate(tls, tls_router):
    with pytest.raises(zenoh.ZError):
        Bus(connect=[f"tcp/127.0.0.1:{tls_router}"], wait_s=2)
    with pytest.raises(zenoh.ZError):
        Bus(connect=[f"tls/127.0.0.1:{tls_router}"], config_file=tls["nocert"], wait_s=2)


def test_access_control_denies_puts_of_viewers_and_workers_on_cmd_vel(tls, tls_router):
    ep = f"tls/127.0.0.1:{tls_router}"
    keys = RobotKeys("robot0")
    with Bus(connect=[ep], config_file=tls["planner"]) as planner, \
            Bus(connect=[ep], config_file=tls["viewer"]) as viewer, \
            Bus(connect=[ep], config_file=tls["worker"]) as worker, \
            Bus(connect=[ep], config_file=tls["sim"]) as sim:
        cmds = sim.inbox(keys.cmd_vel, maxsize=64, keep_latest=False)
        scans = viewer.inbox(keys.scan, maxsize=64, keep_latest=False)
        time.sleep(0.5)
        for i in range(5):        # reliable: the counts below are of every payload, on a loaded machine too
            planner.put(keys.cmd_vel, b"planner%d" % i, reliable=True)
            viewer.put(keys.cmd_vel, b"viewer%d" % i, reliable=True)
            worker.put(keys.cmd_vel, b"worker%d" % i, reliable=True)
            sim.put(keys.scan, b"scan%d" % i, reliable=True)
        time.sleep(1.0)
        assert [p for _, p in cmds.drain()] == [b"planner%d" % i for i in range(5)]
        assert [p for _, p in scans.drain()] == [b"scan%d" % i for i in range(5)]   # a viewer still reads


def test_sim_service_runs_over_tls_from_the_environment_and_obeys_only_allowed_drivers(tls, tls_router, procs):
    ep = f"tls/127.0.0.1:{tls_router}"
    keys = RobotKeys("robot0")
    procs.start("sim", "--scenario", "scn1b", "--lockstep", "--connect", ep, env={"RLNAV_ZENOH_CONFIG": tls["sim"]})
    with Bus(connect=[ep], config_file=tls["planner"]) as planner, \
            Bus(connect=[ep], config_file=tls["viewer"]) as viewer:
        scans = planner.inbox(keys.scan, maxsize=256, keep_latest=False)
        assert scans.get(timeout=30) is not None
        cmd = m.encode_twist(m.Twist(0.3, 0.0))

        def stamps_after(bus, n=20):
            scans.drain()
            got = set()
            for _ in range(n):
                bus.put(keys.cmd_vel, cmd)
                it = scans.get(timeout=0.3)
                if it:
                    got.add(m.decode_scan(it[1]).stamp)
            return got

        denied = stamps_after(viewer)
        allowed = stamps_after(planner)
        assert len(denied) <= 1          # only the repeat of the last scan, same stamp
        assert len(allowed) >= 15        # each allowed cmd_vel is a step
