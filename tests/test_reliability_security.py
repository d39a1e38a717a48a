"""The shipped Zenoh security configs (deploy/zenoh/) on real processes: TLS with mutual authentication and
access control. Certificates are made by the test with deploy/zenoh/make-certs.sh (openssl)."""

from __future__ import annotations

import re
import shutil
import subprocess
import time

import pytest
import zenoh

from conftest import REPO, RLNAV, first_state, free_port, wait_port
from rlnav import acl
from rlnav import messages as m
from rlnav.bus import Bus
from rlnav.protocol import RobotKeys

DEPLOY = REPO / "deploy" / "zenoh"
pytestmark = pytest.mark.skipif(shutil.which("openssl") is None, reason="needs openssl")


def with_cert_dir(config_text: str, cert_dir) -> str:
    """A shipped config with its relative certificate paths (``"tls/x.pem"``) made absolute."""
    return re.sub(r'"tls/([\w-]+\.pem)"', lambda g: f'"{cert_dir}/{g[1]}"', config_text)


ROBOTS = 3
# robot0..robot2 from --robots; "stranger": a certificate of our CA whose name the router's config does not list
IDENTITIES = ("planner", "sim", "viewer", "worker", "trainer", "stranger", *(f"robot{k}" for k in range(ROBOTS)))


@pytest.fixture(scope="module")
def cert_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("certs") / "tls"
    subprocess.run(["sh", str(DEPLOY / "make-certs.sh"), "--robots", str(ROBOTS), str(d), "127.0.0.1", "router",
                    *(n for n in IDENTITIES if not n.startswith("robot"))], check=True, capture_output=True)
    return d


@pytest.fixture
def tls(tmp_path, cert_dir):
    """A config file per identity (certificates of the module's CA), the shipped router's config and
    the one `rlnav acl --robots 3` writes (acl.render)."""
    cfg = {}
    router = with_cert_dir((DEPLOY / "router.json5").read_text(), cert_dir)
    (tmp_path / "router.json5").write_text(router)
    cfg["router"] = str(tmp_path / "router.json5")
    (tmp_path / "router3.json5").write_text(with_cert_dir(acl.render(ROBOTS), cert_dir))
    cfg["router3"] = str(tmp_path / "router3.json5")
    client = with_cert_dir((DEPLOY / "client.json5").read_text(), cert_dir)
    for name in IDENTITIES:
        (tmp_path / f"{name}.json5").write_text(client.replace("/planner", f"/{name}"))
        cfg[name] = str(tmp_path / f"{name}.json5")
    (tmp_path / "nocert.json5").write_text(
        '{transport: {link: {tls: {root_ca_certificate: "%s/ca.pem"}}}}' % cert_dir)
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
        assert first_state(planner, scans, keys.scan) is not None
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


def test_shipped_router_config_is_what_rlnav_acl_writes_for_two_robots(tmp_path):
    # the shipped file and the command cannot drift apart: the file is the command's output
    r = subprocess.run([*RLNAV, "acl", "--robots", "2", "--out", str(tmp_path / "r.json5")], cwd=REPO,
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "r.json5").read_text() == (DEPLOY / "router.json5").read_text()
    for n in (1, 3, 50):
        conf = zenoh.Config.from_json5(acl.render(n))
        assert conf.get_json("access_control/default_permission") == '"deny"'
        assert f'"robot{n - 1}"' in conf.get_json("access_control/subjects")


@pytest.mark.parametrize("argv", [["--robots", "0"], ["--robots", "x"], ["--robots", "2.5"], ["--robots", "-1"],
                                  ["--robots", "2", "--services", "sim,robot1"]])
def test_a_bad_robot_count_or_name_is_one_line_and_exit_2(argv, tmp_path):
    out = tmp_path / "router.json5"
    r = subprocess.run([*RLNAV, "acl", *argv, "--out", str(out)], cwd=REPO, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and r.stdout == ""
    lines = r.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("rlnav acl: "), r.stderr
    assert ("robot1" in lines[0]) if "--services" in argv else ("--robots must be an integer of 1 or more" in lines[0])
    assert not out.exists()
    if "--services" not in argv:   # the certificate script says the same
        r = subprocess.run(["sh", str(DEPLOY / "make-certs.sh"), *argv, str(tmp_path / "tls"), "127.0.0.1", "router"],
                           capture_output=True, text=True, timeout=60)
        assert r.returncode == 2 and len(r.stderr.splitlines()) == 1 and "--robots must be an integer" in r.stderr
        assert not (tmp_path / "tls").exists()


def test_on_the_robots_endpoint_each_of_three_robots_publishes_its_own_keys_only(tls, procs):
    """`rlnav acl --robots 3` over a real TLS router: robot<k>'s identity puts on robot<k>'s keys and on no
    other robot's, nor on the trainer's weights; a plain local router started beside it stays open."""
    tls_port, plain = free_port(), free_port()
    procs.start("router", "--listen", f"tls/127.0.0.1:{tls_port}", env={"RLNAV_ZENOH_CONFIG": tls["router3"]})
    procs.start("router", "--listen", f"tcp/127.0.0.1:{plain}")
    wait_port(tls_port)
    wait_port(plain)
    robots = [f"robot{k}" for k in range(ROBOTS)]
    keys = [RobotKeys(r).cmd_vel for r in robots] + [RobotKeys("robot2").scan, "rlnav/trainer/weights"]

    def delivered(ep, config) -> dict[str, list[bytes]]:
        """What the sim receives on each key when every robot's identity, and a stranger's, puts on each."""
        senders = [*robots, "stranger"]
        with Bus(connect=[ep], config_file=config("sim")) as sim:
            boxes = {k: sim.inbox(k, maxsize=64, keep_latest=False) for k in keys}
            buses = [Bus(connect=[ep], config_file=config(name)) for name in senders]
            try:
                time.sleep(0.5)
                for bus, name in zip(buses, senders):
                    for k in keys:    # reliable: every payload is counted, on a loaded machine too
                        bus.put(k, name.encode(), reliable=True)
                time.sleep(1.0)
            finally:
                for bus in buses:
                    bus.close()
            return {k: sorted(p for _, p in boxes[k].drain()) for k in keys}

    got = delivered(f"tls/127.0.0.1:{tls_port}", lambda name: tls[name])
    assert got == {"rlnav/robot0/cmd_vel": [b"robot0"], "rlnav/robot1/cmd_vel": [b"robot1"],
                   "rlnav/robot2/cmd_vel": [b"robot2"], "rlnav/robot2/scan": [b"robot2"], "rlnav/trainer/weights": []}
    everyone = sorted(n.encode() for n in [*robots, "stranger"])
    assert delivered(f"tcp/127.0.0.1:{plain}", lambda name: None) == {k: everyone for k in keys}


def test_under_the_deny_default_services_and_robots_keep_queries_and_liveliness(tls, procs):
    """What the services do besides put and subscribe, over the `rlnav acl --robots 3` router: a robot
    asks a sim for its latest state and answers a planner's query on its own keys (not on another
    robot's), a worker's liveliness token reaches the trainer; a viewer's query gets no answer."""
    port = free_port()
    procs.start("router", "--listen", f"tls/127.0.0.1:{port}", env={"RLNAV_ZENOH_CONFIG": tls["router3"]})
    wait_port(port)
    ep = [f"tls/127.0.0.1:{port}"]
    with Bus(connect=ep, config_file=tls["sim"]) as sim, Bus(connect=ep, config_file=tls["robot2"]) as robot, \
            Bus(connect=ep, config_file=tls["planner"]) as planner, Bus(connect=ep, config_file=tls["viewer"]) as viewer, \
            Bus(connect=ep, config_file=tls["trainer"]) as trainer, Bus(connect=ep, config_file=tls["worker"]) as worker:
        sim.serve_latest("rlnav/robot2/odom", lambda: b"odom")
        robot.serve_latest("rlnav/robot2/scan", lambda: b"scan")
        robot.serve_latest("rlnav/robot0/scan", lambda: b"not mine")
        tokens = trainer.liveliness("rlnav/trainer/workers/*")
        worker.declare_token("rlnav/trainer/workers/w0")
        time.sleep(0.5)
        assert robot.get_latest("rlnav/robot2/odom", timeout=3) == [("rlnav/robot2/odom", b"odom")]
        assert planner.get_latest("rlnav/robot2/scan", timeout=3) == [("rlnav/robot2/scan", b"scan")]
        assert planner.get_latest("rlnav/robot0/scan", timeout=1) == []
        assert viewer.get_latest("rlnav/robot2/odom", timeout=1) == []
        assert tokens.get(timeout=5) == ("rlnav/trainer/workers/w0", True)
