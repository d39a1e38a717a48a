"""The web page in Debian's headless Chromium (driven by Playwright, never a downloaded browser) while
`rlnav up` runs: the robot moves in the live view, the reward curve grows, a screenshot is saved (to
docs/dashboard.png as well when RLNAV_SAVE_SCREENSHOT=1).

Only `rlnav up` drives and trains: the robot must be moved by its planner and the curve fed by its
trainer within generous windows, so a planner that does not drive or a trainer that publishes no
episodes fails the test."""

from __future__ import annotations

import os
import shutil
import time

import httpx
import pytest

from conftest import REPO, free_port, wait_for, wait_port
from dashboard_support import browser_path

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


def wait_until(page, js: str, timeout_s: float, what: str) -> None:
    """``js`` true in the page within ``timeout_s``, else the test fails saying ``what`` was not seen."""
    from playwright.sync_api import TimeoutError as PlaywrightTimeout
    t0 = time.monotonic()
    try:
        page.wait_for_function(js, timeout=timeout_s * 1000)
    except PlaywrightTimeout:
        pytest.fail(f"not seen within {timeout_s:.0f} s: {what}")
    print(f"{what}: after {time.monotonic() - t0:.1f} s")


def test_page_shows_the_robot_moving_and_the_reward_curve_growing(procs, tmp_path):
    sync_playwright = _playwright()
    router, port = f"tcp/127.0.0.1:{free_port()}", free_port()
    procs.start("up", "--listen", router, "--port", str(port), "--data", str(tmp_path / "up"),
                "--scenarios", "scn1b", "--workers", "1")
    wait_port(port, timeout=60)
    base = f"http://127.0.0.1:{port}"

    def trainer_episodes() -> int:
        try:
            runs = httpx.get(f"{base}/api/runs", timeout=5).json()
        except httpx.HTTPError:
            return 0
        return sum(r["stored_episodes"] for r in runs if r["source"] == "trainer")
    # the page picks the trainer's run if it is there when it loads (else the robot's live run, for good)
    t0 = time.monotonic()
    if not wait_for(lambda: trainer_episodes() > 0, 180, step=1.0):
        pytest.fail("not seen within 180 s: an episode of rlnav up's trainer in the dashboard")
    print(f"rlnav up's trainer published its first episode: after {time.monotonic() - t0:.1f} s")
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=browser_path(), headless=True, args=LAUNCH_FLAGS)
        try:
            page = browser.new_page(viewport={"width": 1500, "height": 1100})
            errors = []
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.goto(base + "/")
            # live view: the robot's pose as the page has it, twice, some seconds apart
            wait_until(page, "(window.rlnav.robots.find(r => r.name === 'robot0') || {}).pose", 60,
                       "the page shows robot0's pose")
            x0, y0 = page.evaluate("window.rlnav.robots.find(r => r.name === 'robot0').pose.slice(0, 2)")
            episodes0 = int(page.locator("[data-testid=kpi-episodes]").inner_text() or 0)
            # the planner of `rlnav up` has moved it (generous: it drives on the trainer's first weights)
            wait_until(page, f"""(() => {{ const p = window.rlnav.robots.find(r => r.name === 'robot0').pose;
                return Math.hypot(p[0] - ({x0}), p[1] - ({y0})) > 0.3; }})()""", 120,
                       "rlnav up's planner moved robot0 0.3 m")
            hud = page.locator("[data-testid=hud-pose]").inner_text()
            assert hud != "–"
            # reward curve: the trainer's episodes, more of them than at first, and the moving average drawn
            wait_until(page, f"window.rlnav.curve && window.rlnav.curve.episode.length >= {episodes0} + 3", 120,
                       "rlnav up's trainer put 3 more episodes on the reward curve")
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
            print(f"robot ({x0:.2f}, {y0:.2f}) -> moved; curve {episodes0} -> {n_curve} episodes; "
                  f"screenshot {shot}")
        finally:
            browser.close()
