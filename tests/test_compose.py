"""No Docker engine runs here: check that the compose file parses and every command it names parses
as a real rlnav subcommand with real options."""

from pathlib import Path

import pytest
import yaml

from rlnav.cli import COMMANDS, build_parser

REPO = Path(__file__).resolve().parent.parent
COMPOSE = yaml.safe_load((REPO / "docker-compose.yml").read_text())


def test_compose_shape():
    s = COMPOSE["services"]
    assert s["router"]["command"][:3] == ["router", "--listen", "tcp/0.0.0.0:7447"]
    for name, svc in s.items():
        assert svc["build"].get("dockerfile") == "docker/Dockerfile" or "FROM rlnav:latest" in svc["build"]["dockerfile_inline"]
        if name not in ("router", "bridge-ros1"):
            assert svc["environment"]["RLNAV_CONNECT"] == "tcp/router:7447"
    assert (REPO / "docker" / "Dockerfile").read_text().count("torch==2.13.0") == 1
    assert "bridge" in s["bridge-ros2"]["profiles"]


@pytest.mark.parametrize("name", sorted(COMPOSE["services"]))
def test_every_compose_command_is_a_real_rlnav_command(name):
    cmd = COMPOSE["services"][name]["command"]
    assert cmd[0] in COMMANDS
    args = build_parser(cmd[0]).parse_args(cmd)
    assert callable(args._run)
