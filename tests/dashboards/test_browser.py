"""A real browser on the served dashboard: Debian's chromium, headless, driven by playwright.

Every page is opened, left to render, checked for the numbers it must show and for any exception
(Streamlit's exception box or a JavaScript page error), and screenshotted under
``$GHOST_TEST_ARTIFACTS/browser`` (else the test's tmp folder). Then what only a browser shows: the
step cursor on the timeline, the URL following the slider (→ key) and Back returning to the step,
the failure page's oracle pairs opening both episodes side by side. Without chromium the test
skips (``.ci/run`` installs it, and sets GHOST_REQUIRE_BROWSER=1 so that there it fails instead).
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import polars as pl
import pytest

from bench.dashboards_browser import IDLE, chromium
from ghost_logs.catalog.catalog import Catalog
from tests.dashboards.conftest import EXTRA_SPECS, NUM_HUMAN, NUM_TELEOP, ORACLE_SPECS, SPECS
from tests.dashboards.server import dashboard

FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync"]
NUM_ROLLOUTS = len(SPECS) + len(EXTRA_SPECS)
NUM_FILES = NUM_TELEOP + NUM_HUMAN + NUM_ROLLOUTS + 1


def _artifacts(tmp_path) -> Path:
    root = os.environ.get("GHOST_TEST_ARTIFACTS")
    out = (Path(root) / "browser") if root else tmp_path / "screenshots"
    out.mkdir(parents=True, exist_ok=True)
    for old in out.glob("*.png"):
        old.unlink()
    return out


def _browser_or_skip() -> str:
    path = chromium()
    if path is None:
        if os.environ.get("GHOST_REQUIRE_BROWSER"):
            pytest.fail("GHOST_REQUIRE_BROWSER is set but chromium is not installed (apt-get install -y chromium)")
        pytest.skip("no chromium at /usr/bin/chromium (apt-get install -y chromium to run the browser test)")
    return path


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_every_page_renders_in_chromium(template_ws, tmp_path):
    executable = _browser_or_skip()
    from playwright.sync_api import expect, sync_playwright

    with Catalog(template_ws) as cat:
        eps = cat.episodes(columns=["episode_id", "path"])
    ghost = next(s for s in SPECS if s.policy == "ghost")
    rollout = eps.filter(pl.col("path").str.contains(f"rollout-ghost-{ghost.task}-{ghost.seed}"))["episode_id"][0]
    pages = [  # (name, path, texts that must appear)
        ("episodes", "", [f"{NUM_FILES} episodes", "Open episode"]),
        ("episode-view", f"?episode={rollout}&step=5", ["next sub-goal: grasp at step 10 (gripper)",
                                                       f"error {ghost.goal_offset_m:.3f} m", "gripper opening (mm)"]),
        ("splits", "splits", ["matching episodes", str(NUM_FILES), "Existing splits"]),
        ("failures", "failures", ["rollouts", str(NUM_ROLLOUTS), "k-step success", "Goal-prediction error"]),
        ("runs", "runs", ["No training runs in the catalog yet"]),
    ]
    shots = _artifacts(tmp_path)
    with dashboard(template_ws, log=tmp_path / "server.log") as (_, port), sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=executable, args=FLAGS, headless=True)
        try:
            page = browser.new_page(viewport={"width": 1400, "height": 1000})
            js_errors: list[str] = []
            page.on("pageerror", lambda exc: js_errors.append(str(exc)))
            # the fresh server's first visit is a page's URL: it runs through the app's navigation
            # (titled menu, wide layout), not a script Streamlit found in a pages/ folder by itself
            page.goto(f"http://127.0.0.1:{port}/runs", wait_until="domcontentloaded", timeout=60_000)
            page.get_by_text("No training runs in the catalog yet").first.wait_for(timeout=60_000)
            nav = page.locator("[data-testid='stSidebarNav']").inner_text()
            assert "Failure analysis" in nav and "failures" not in nav, nav
            for name, path, expected in pages:
                page.goto(f"http://127.0.0.1:{port}/{path}", wait_until="domcontentloaded", timeout=60_000)
                page.wait_for_selector("[data-testid='stMain']", timeout=60_000)
                for text in expected:
                    page.get_by_text(text, exact=False).first.wait_for(timeout=60_000)
                page.wait_for_function(IDLE, timeout=90_000)
                page.screenshot(path=str(shots / f"{name}.png"), full_page=True)
                body = page.inner_text("body")
                missing = [t for t in expected if t not in body]
                assert not missing, f"{name}: {missing} not on the page"
                exceptions = page.locator("[data-testid='stException']")
                assert exceptions.count() == 0, f"{name}: {exceptions.first.inner_text()}"
            url_cursor_and_back(page, port, rollout, shots)
            oracle_side_by_side(page, port, shots)
            # click-through: the first failing rollout behind the default bar opens at its failing step
            drill = "bad_goal_m=0.1&drill_method=dp&drill_task=mug-in-bin&drill_k=1"  # the view's settings, in its URL
            page.goto(f"http://127.0.0.1:{port}/failures?{drill}", wait_until="domcontentloaded", timeout=60_000)
            row = page.locator("table.ghost-links tr", has=page.locator("td", has_text=re.compile(r"^10$"))).filter(
                has=page.locator("td", has_text=re.compile(r"^missed grasp$")))
            link = row.get_by_role("link").first
            link.wait_for(timeout=60_000)
            link.click()
            page.get_by_text("step 10 · t = 0.67 s · next sub-goal: grasp at step 10 (gripper)").first.wait_for(
                timeout=60_000)
            page.screenshot(path=str(shots / "click-through.png"))
            page.go_back()  # the link loaded the episode anew; Back returns to the same failure view
            page.get_by_text("failed rollouts of dp on mug-in-bin at k = 1").first.wait_for(timeout=60_000)
            page.wait_for_function(IDLE, timeout=90_000)
            assert "bad_goal_m=0.1" in page.url  # a setting that is not the default stays in the URL, and on the page
            expect(page.get_by_label("bad-goal threshold without an oracle (m)")).to_have_value("0.100", timeout=30_000)
            page.go_forward()
            page.get_by_text("step 10 · t = 0.67 s · next sub-goal: grasp at step 10 (gripper)").first.wait_for(
                timeout=60_000)
            page.wait_for_function(IDLE, timeout=90_000)
            # play: the page's player draws the frame route's strips at the recording's rate (10 -> wraps to 0 -> 3)
            page.get_by_text("play", exact=True).click()
            label = page.locator("[data-testid='ghost-player-step']")
            label.get_by_text("step 3 · t = 0.20 s").wait_for(timeout=60_000)
            drawn = page.eval_on_selector_all(".ghost-player canvas", CANVAS_INK)
            assert len(drawn) >= 3 and all(v > 5 for v in drawn), drawn  # every canvas holds a picture
            page.locator(".ghost-player").scroll_into_view_if_needed()
            page.screenshot(path=str(shots / "playing.png"))
            page.get_by_text("play", exact=True).click()  # paused: the step view is back, no player left
            page.wait_for_function("() => !document.querySelector('.ghost-player')", timeout=60_000)
            page.get_by_text(re.compile(r"^step \d+ · t = ")).first.wait_for(timeout=60_000)
            assert page.locator("[data-testid='stException']").count() == 0
            assert not js_errors, js_errors
        finally:
            browser.close()
    assert sorted(p.name for p in shots.iterdir()) == sorted([f"{n}.png" for n, _, _ in pages] + [
        "click-through.png", "step-6.png", "side-by-side.png", "playing.png"])


# mean brightness of each player canvas (0 while nothing was drawn on it)
CANVAS_INK = """els => els.map(c => { const px = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
  let sum = 0; for (let i = 0; i < px.length; i += 4) sum += px[i] + px[i + 1] + px[i + 2]; return sum / (px.length / 4) / 3; })"""


def url_cursor_and_back(page, port: int, rollout: str, shots: Path) -> None:
    """The timeline's legend names the step cursor; → moves the slider and the URL with it; Back returns."""
    page.goto(f"http://127.0.0.1:{port}/?episode={rollout}&step=5", wait_until="domcontentloaded", timeout=60_000)
    page.get_by_text("step 5 · t = 0.33 s").first.wait_for(timeout=60_000)
    page.wait_for_function(IDLE, timeout=90_000)
    assert page.locator("svg text", has_text="current step").count() >= 1  # the cursor's legend entry
    page.locator("body").press("ArrowRight")  # the page's shortcut: → is one step
    page.get_by_text("step 6 · t = 0.40 s").first.wait_for(timeout=60_000)
    page.wait_for_function("() => location.search.includes('step=6')", timeout=30_000)
    page.wait_for_function(IDLE, timeout=90_000)
    page.set_viewport_size({"width": 1400, "height": 2400})  # the page scrolls inside itself: a tall shot
    page.screenshot(path=str(shots / "step-6.png"))
    page.set_viewport_size({"width": 1400, "height": 1000})
    page.go_back()
    page.wait_for_function("() => location.search.includes('step=5')", timeout=30_000)
    page.get_by_text("step 5 · t = 0.33 s").first.wait_for(timeout=60_000)


def oracle_side_by_side(page, port: int, shots: Path) -> None:
    """Each GHOST failure is listed with the same scene's oracle; 'side by side' opens both."""
    page.goto(f"http://127.0.0.1:{port}/failures", wait_until="domcontentloaded", timeout=60_000)
    page.get_by_text(f"{len(ORACLE_SPECS)} with an oracle rollout").first.wait_for(timeout=60_000)
    o = ORACLE_SPECS[0]
    page.get_by_role("link", name=f"oracle rollout-oracle-{o.task}-{o.seed}.mcap").first.wait_for(timeout=60_000)
    page.get_by_role("link", name="side by side").first.click()
    page.get_by_text(f"oracle · rollout-oracle-{o.task}-{o.seed}.mcap · step").first.wait_for(timeout=60_000)
    page.get_by_text(f"ghost · rollout-ghost-{o.task}-{o.seed}.mcap · step").first.wait_for(timeout=60_000)
    page.wait_for_function(IDLE, timeout=90_000)
    page.set_viewport_size({"width": 1400, "height": 2400})
    page.screenshot(path=str(shots / "side-by-side.png"))
    page.set_viewport_size({"width": 1400, "height": 1000})
