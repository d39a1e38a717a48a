"""Helpers of the dashboard tests: start `rlnav dashboard`, read its token, find Debian's chromium."""

from __future__ import annotations

import os
from pathlib import Path

from conftest import free_port, wait_port


def start_dashboard(procs, router: str, data_dir: Path, port: int | None = None, env=None):
    """A real `rlnav dashboard` process; returns (base_url, process, port)."""
    port = port or free_port()
    p = procs.start("dashboard", "--port", str(port), "--data-dir", str(data_dir), "--connect", router,
                    env=env)
    wait_port(port, timeout=30)
    return f"http://127.0.0.1:{port}", p, port


def read_token(data_dir: Path) -> str:
    return (Path(data_dir) / "dashboard.token").read_text().strip()


def browser_path() -> str | None:
    for p in ("/usr/bin/chromium", "/usr/bin/chromium-browser"):
        if os.path.exists(p):
            return p
    return None
