"""The web page in Debian's headless Chromium (driven by Playwright, never a downloaded browser) while
`rlnav up` runs: the robot moves in the live view, the reward curve grows, a screenshot is saved (to
docs/dashboard.png as well when RLNAV_SAVE_SCREENSHOT=1).

Where `rlnav up` cannot drive or train yet (no planner or trainer service installed), or with
RLNAV_DASHBOARD_TEST_FEED=1, the test drives robot0 itself over Zenoh (a pure-pursuit follower with
lidar avoidance) and publishes real PyBullet training episodes on the trainer's keys."""

from __future__ import annotations

import os
import shutil
import time
from pathlib import Path

import pytest

import contextlib

import httpx

from conftest import REPO, free_port, wait_port
from dashboard_support import Follower, TrainingFeed, browser_path

pytestmark = pytest.mark.browser

LAUNCH_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                "--disable-background-networking", "--disable-component-update", "--disable-sync"]


def _playwright():
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        pytest.skip("playwright is not installed (pip install -e .[test])")
    if browser_path() is None:
        pytest.skip("Debian's chromium is not installed (.ci/system-packages.txt)")
    return sync_playwright


def _probe_up(base: str, forced: bool, window_s: float = 15.0) -> tuple[bool, bool]:
    """(drive it ourselves, feed episodes ourselves): what `rlnav up` does not do by itself in the window."""
    if forced:
        return True, True
    start, moved, episodes = None, False, False
    end = time.time() + window_s
    while time.time() < end and not (moved and episodes):
        try:
            robots = {r["name"]: r for r in httpx.get(f"{base}/api/robots", timeout=5).json()}
            runs = httpx.get(f"{base}/api/runs", timeout=5).json()
        except httpx.HTTPError:
            time.sleep(0.5)
            continue
        pose = (robots.get("robot0") or {}).get("pose")
        if pose is not None:
            start = start or pose
            moved = moved or abs(pose[0] - start[0]) + abs(pose[1] - start[1]) > 0.3
        episodes = episodes or any(r["source"] == "trainer" and r["stored_episodes"] > 0 for r in runs)
        time.sleep(0.5)
    return not moved, not episodes


def test_page_shows_the_robot_moving_and_the_reward_curve_growing(procs, tmp_path):
    sync_playwright = _playwright()
    router, port = f"tcp/127.0.0.1:{free_port()}", free_port()
    procs.start("up", "--listen", router, "--port", str(port), "--data", str(tmp_path / "up"),
                "--scenarios", "scn1b", "--workers", "1")
    wait_port(port, timeout=60)
    base = f"http://127.0.0.1:{port}"
    forced = os.environ.get("RLNAV_DASHBOARD_TEST_FEED") == "1"
    drive, feed_on = _probe_up(base, forced)
    print(f"rlnav up drives robot0: {not drive}; its trainer publishes episodes: {not feed_on}")
    with contextlib.ExitStack() as stack:
        if drive:
            stack.enter_context(Follower(router))
        feed = stack.enter_context(TrainingFeed(router, episodes=60, period_s=0.25)) if feed_on else None
        pw = stack.enter_context(sync_playwright())
        browser = pw.chromium.launch(executable_path=browser_path(), headless=True, args=LAUNCH_FLAGS)
        try:
            page = browser.new_page(viewport={"width": 1500, "height": 1100})
            errors = []
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.goto(base + "/")
            # live view: the robot's pose as the page has it, twice, some seconds apart
            page.wait_for_function("(window.rlnav.robots.find(r => r.name === 'robot0') || {}).pose", timeout=60000)
            x0 = page.evaluate("window.rlnav.robots.find(r => r.name === 'robot0').pose[0]")
            episodes0 = int(page.locator("[data-testid=kpi-episodes]").inner_text() or 0)
            if drive:  # our follower: past the box at x = 0, it has driven around it (the trail shows the detour)
                page.wait_for_function("window.rlnav.robots.find(r => r.name === 'robot0').pose[0] > 1.0",
                                       timeout=60000)
            else:      # the planner of `rlnav up`: it has moved
                page.wait_for_function(f"""(() => {{ const p = window.rlnav.robots.find(r => r.name === 'robot0').pose;
                    return Math.hypot(p[0] - ({x0}), p[1]) > 0.3; }})()""", timeout=90000)
            hud = page.locator("[data-testid=hud-pose]").inner_text()
            assert hud != "–"
            # reward curve: more episodes on it than at first, and the moving average drawn
            grow = 8 if feed_on else 3   # the real trainer's first episodes take longer than the feed's
            page.wait_for_function(f"window.rlnav.curve && window.rlnav.curve.episode.length >= {episodes0} + {grow}",
                                   timeout=120000)
            n_curve = page.evaluate("window.rlnav.curve.episode.length")
            assert page.evaluate("window.rlnav.curve.moving_average.filter(v => v !== null).length") == n_curve
            trail = page.evaluate("window.rlnav.robots.find(r => r.name === 'robot0').trail.length")
            assert trail > 5
            # lidar hits: an empty scan is right while nothing is within range, so wait for the box in view
            page.wait_for_function("(window.rlnav.robots.find(r => r.name === 'robot0').scan || []).length > 0",
                                   timeout=120000)
            # the canvases have been drawn on (not blank)
            for sel in ("#live-canvas", "#curve-canvas", "#episode-canvas"):
                inked = page.evaluate(f"""(() => {{ const c = document.querySelector('{sel}');
                    const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
                    let n = 0; for (let i = 0; i < d.length; i += 4) if (d[i] + d[i+1] + d[i+2] > 150) n++;
                    return n; }})()""")
                assert inked > 200, (sel, inked)
            rows = page.locator("#episodes-table tbody tr").count()
            assert rows > 0
            assert page.locator("#eval-table tbody tr").count() == 6
            time.sleep(1.0)
            shot = tmp_path / "dashboard.png"
            page.screenshot(path=str(shot), full_page=True)
            assert shot.stat().st_size > 20_000
            if os.environ.get("RLNAV_SAVE_SCREENSHOT") == "1":
                shutil.copy(shot, REPO / "docs" / "dashboard.png")
            assert not errors, errors
            print(f"robot x {x0:.2f} -> moved; curve {episodes0} -> {n_curve} episodes; feed sent {feed.sent if feed else 'none (trainer)'}; "
                  f"screenshot {shot}")
        finally:
            browser.close()
