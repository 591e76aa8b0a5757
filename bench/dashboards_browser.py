"""Dashboard speed in a real browser: ``python -m bench.dashboards_browser [--episodes 10000]``.

The workspace of :mod:`bench.dashboards` (``--episodes`` catalog rows, 4 real files at
``--image-size`` with 3 cameras), served by ``ghost dashboard`` and driven by Debian's headless
``chromium`` through playwright. Measured, from the browser's side:

1. each page: navigation to an idle page (Streamlit's status widget gone, no element still a
   skeleton, the page's own text shown) — the first visit (cold caches) and ``--repeats`` later
   visits in fresh tabs, against 2 s;
2. a slider step in the episode view of a real file: → pressed to the next step's caption shown
   and the page idle, against 200 ms;
3. playback: steps shown per second over ``--play-s`` seconds with *play* on, against 15 steps/s.

Prints p50 / p90 and the machine's load; never asserts on them.
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import tempfile
import time
from pathlib import Path

from bench.dashboards import build
from ghost_logs.workspace import Workspace

CHROMIUM = "/usr/bin/chromium"
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--no-first-run", "--disable-background-networking"]
IDLE = ("() => !document.querySelector(\"[data-testid='stStatusWidget']\")"
        " && !document.querySelector(\"[data-testid='stSkeleton']\")")
LIMITS = {"page": 2.0, "step": 0.2}


def _pcts(xs: list[float]) -> str:
    xs = sorted(xs)
    p90 = xs[min(len(xs) - 1, round(0.9 * (len(xs) - 1)))]
    return f"p50 {1000 * statistics.median(xs):7.0f} ms, p90 {1000 * p90:7.0f} ms (n={len(xs)})"


def _visit(browser, url: str, text: str) -> float:  # noqa: ANN001 - playwright Browser
    page = browser.new_page(viewport={"width": 1400, "height": 1000})
    try:
        t = time.perf_counter()
        page.goto(url, wait_until="domcontentloaded", timeout=120_000)
        page.get_by_text(text, exact=False).first.wait_for(timeout=120_000)
        page.wait_for_function(IDLE, timeout=120_000, polling=20)
        return time.perf_counter() - t
    finally:
        page.close()


def bench_pages(browser, base: str, rollout: str, repeats: int) -> None:  # noqa: ANN001
    pages = [("episodes", "", "Open episode"), ("episode view", f"?episode={rollout}&step=1", "step 1 · t ="),
             ("splits", "splits", "Existing splits"), ("failure analysis", "failures", "k-step success"),
             ("runs", "runs", "training runs")]
    print("== navigation to an idle page (first visit, then later visits in fresh tabs)")
    for name, path, text in pages:
        first = _visit(browser, f"{base}/{path}", text)
        later = [_visit(browser, f"{base}/{path}", text) for _ in range(repeats)]
        verdict = "ok" if statistics.median(later) <= LIMITS["page"] else "OVER the 2 s goal"
        print(f"  {name:17s} first {1000 * first:7.0f} ms · later {_pcts(later)}  {verdict}")


def bench_steps(browser, base: str, rollout: str, repeats: int, play_s: float) -> None:  # noqa: ANN001
    page = browser.new_page(viewport={"width": 1400, "height": 1000})
    page.goto(f"{base}/?episode={rollout}&step=1", wait_until="domcontentloaded", timeout=120_000)
    page.get_by_text("step 1 · t =").first.wait_for(timeout=120_000)
    page.wait_for_function(IDLE, timeout=120_000)
    times = []
    for k in range(2, 2 + repeats):
        t = time.perf_counter()
        page.locator("body").press("ArrowRight")
        page.get_by_text(f"step {k} · t =").first.wait_for(timeout=60_000)
        page.wait_for_function(IDLE, timeout=60_000, polling=10)
        times.append(time.perf_counter() - t)
    verdict = "ok" if statistics.median(times) <= LIMITS["step"] else "OVER the 200 ms goal"
    print(f"== slider step (→ to the next step shown, idle)  {_pcts(times)}  {verdict}")
    page.get_by_text("play", exact=True).click()
    seen, t0 = set(), time.perf_counter()
    while time.perf_counter() - t0 < play_s:
        # the step label of the page's player (or of a step caption while the server steps it)
        seen.add(page.evaluate("() => [...document.querySelectorAll('[data-testid=ghost-player-step],"
                               " [data-testid=stCaptionContainer]')]"
                               ".map(e => e.innerText).find(s => /^step \\d+ · t =/.test(s)) || ''"))
        time.sleep(0.01)
    page.get_by_text("play", exact=True).click()
    rate = len(seen - {""}) / play_s
    print(f"== playback: {rate:.1f} distinct steps shown per second over {play_s:.0f} s "
          f"({'ok' if rate >= 15 else 'UNDER the 15 steps/s goal'})")
    page.close()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--episodes", type=int, default=10_000)
    ap.add_argument("--image-size", default="320x240", help="WxH of the real files' 3 cameras")
    ap.add_argument("--steps", type=int, default=120)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--play-s", type=float, default=5.0)
    ap.add_argument("--keep", help="build the workspace here (reused when it exists) instead of a temp folder")
    args = ap.parse_args(argv)
    if not os.access(CHROMIUM, os.X_OK):
        raise SystemExit(f"no chromium at {CHROMIUM}: apt-get install -y chromium")
    from playwright.sync_api import sync_playwright

    from ghost_logs.catalog.catalog import Catalog
    from tests.dashboards.server import dashboard

    root = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="ghost-bench-browser-"))
    try:
        ws = root / "ws"
        if not Workspace(ws).catalog_path.exists():
            build(ws, args.episodes, tuple(int(v) for v in args.image_size.split("x")), args.steps)
        with Catalog(ws) as cat:
            eps = cat.episodes(columns=["episode_id", "path"])
        rollout = eps.filter(eps["path"].str.ends_with("rollout0.mcap"))["episode_id"][0]
        print(f"{eps.height} catalog rows; load average before: {' '.join(f'{x:.1f}' for x in os.getloadavg())} "
              f"on {os.cpu_count()} CPUs")
        with dashboard(ws, log=root / "server.log") as (_, port), sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=CHROMIUM, args=FLAGS, headless=True)
            try:
                bench_pages(browser, f"http://127.0.0.1:{port}", rollout, args.repeats)
                bench_steps(browser, f"http://127.0.0.1:{port}", rollout, args.repeats, args.play_s)
            finally:
                browser.close()
        print(f"load average after:  {' '.join(f'{x:.1f}' for x in os.getloadavg())}")
    finally:
        if not args.keep:
            shutil.rmtree(root, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
