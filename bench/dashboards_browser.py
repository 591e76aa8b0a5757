"""Dashboard speed in a real browser: ``python -m bench.dashboards_browser [--episodes 10000]``.

The workspace of :mod:`bench.dashboards` (``--episodes`` catalog rows, 4 real files at
``--image-size`` with 3 cameras), served by ``ghost dashboard`` and driven by Debian's headless
``chromium`` through playwright. Measured, from the browser's side:

1. each page: navigation to an idle page (Streamlit's status widget gone, no element still a
   skeleton, the page's own text shown) — the first visit (a new browser profile, cold server
   caches) and ``--repeats`` later visits in new tabs of one profile, against 2 s;
2. a slider step in the episode view of a real file: → pressed to the next step's caption shown
   and the page idle, against 200 ms;
3. playback: steps the page's player shows per second (recorded in the page as they are
   shown), from its first frame over the rest of ``--play-s`` seconds, against 15 steps/s; and
   the time from the click on *play* to that first frame.

Prints p50 / p90 and the machine's load; never asserts on them. :func:`measure` returns the same
figures (``python -m bench``'s dashboard stage).
"""

from __future__ import annotations

import argparse
import os
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path

from bench.dashboards import bench_workspace, load_text, p50_p90

CHROMIUM = "/usr/bin/chromium"
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--no-first-run", "--disable-background-networking"]
IDLE = ("() => !document.querySelector(\"[data-testid='stStatusWidget']\")"  # Streamlit done running,
        " && !document.querySelector(\"[data-testid='stSkeleton']\")")     # and every element drawn
LIMITS = {"page": 2.0, "step": 0.2}
# (name, URL path after the server, text the page must show); the episode view's path is filled in
PAGES = (("episodes", "", "Open episode"), ("episode view", "?episode={rollout}&step=1", "step 1 · t ="),
         ("splits", "splits", "Existing splits"), ("failure analysis", "failures", "k-step success"),
         ("runs", "runs", "training runs"))


@dataclass
class BrowserTimes:
    """Seconds, from the browser: per page its first visit and later visits; slider steps; playback."""

    first: dict[str, float] = field(default_factory=dict)
    later: dict[str, list[float]] = field(default_factory=dict)
    profile: dict[str, list[dict]] = field(default_factory=dict)  # per later visit, see _visit
    steps: list[float] = field(default_factory=list)
    step_shown: list[float] = field(default_factory=list)  # per slider step: to its caption (before idle)
    play_steps_per_s: float | None = None  # steps shown per second from the first frame on
    play_start_s: float | None = None      # from the click on *play* to the player's first frame


def chromium() -> str | None:
    """Debian's chromium, else one on PATH, else None."""
    return CHROMIUM if os.access(CHROMIUM, os.X_OK) else shutil.which("chromium")


def missing() -> str:
    """Why the browser benchmark cannot run here, or "" when it can."""
    if chromium() is None:
        return "chromium not found (apt-get install -y chromium)"
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        return "playwright not installed (pip install -e '.[dev]')"
    return ""


VIEWPORT = {"width": 1400, "height": 1000}


# What a page holds once idle: Vega-Lite charts, data grids, images (the browser's drawing work).
COUNTS = ("() => ({charts: document.querySelectorAll('.vega-embed').length,"
          " tables: document.querySelectorAll('[data-testid=stDataFrame]').length,"
          " images: document.querySelectorAll('[data-testid=stMain] img').length})")


def _visit(context, url: str, text: str, profile: list[dict] | None = None) -> float:  # noqa: ANN001 - BrowserContext
    """Seconds from navigation to the idle page; with ``profile``, appends where they went: ``shell``
    (the app's HTML and scripts: DOMContentLoaded), ``text`` (the page's text shown: the script run
    and its delivery), ``idle``, the charts / tables / images on the page and the kB it received
    over the websocket."""
    page = context.new_page()
    received = [0]
    page.on("websocket", lambda ws: ws.on("framereceived", lambda b: received.__setitem__(0, received[0] + len(b))))
    try:
        t = time.perf_counter()
        page.goto(url, wait_until="domcontentloaded", timeout=120_000)
        shell = time.perf_counter() - t
        page.get_by_text(text, exact=False).first.wait_for(timeout=120_000)
        shown = time.perf_counter() - t
        page.wait_for_function(IDLE, timeout=120_000, polling=20)
        idle = time.perf_counter() - t
        if profile is not None:
            profile.append({"shell": shell, "text": shown, "idle": idle, **page.evaluate(COUNTS),
                            "ws_kB": received[0] / 1e3})
        return idle
    finally:
        page.close()


def profile_note(visits: list[dict]) -> str:
    """The median visit's phases and contents, in words (the note of a page's row)."""
    import numpy as np

    med = {k: float(np.median([v[k] for v in visits])) for k in visits[0]}
    return (f"median visit: app shell {1e3 * med['shell']:.0f} ms, page text at {1e3 * med['text']:.0f} ms "
            f"(script run + delivery), drawn and idle at {1e3 * med['idle']:.0f} ms; {med['charts']:.0f} Vega charts, "
            f"{med['tables']:.0f} tables, {med['images']:.0f} images, {med['ws_kB']:.0f} kB over the websocket")


def bench_pages(browser, bases: dict[str, str], rollout: str, repeats: int, pages: tuple[str, ...],  # noqa: ANN001
                out: dict[str, BrowserTimes]) -> None:
    """First visit: a new browser profile (nothing cached, the server's caches cold too). Later
    visits: new tabs of one profile, as a researcher's browser opens them (Streamlit's scripts in
    its HTTP cache; a new session on the server each). With several servers (``bases``), their
    visits alternate, so a load that drifts meanwhile weighs on each alike."""
    tabs = {}
    for key, base in bases.items():
        tabs[key] = browser.new_context(viewport=VIEWPORT)
        prime = tabs[key].new_page()  # the profile holds the app's scripts before any visit is timed
        prime.goto(f"{base}/runs", wait_until="load", timeout=120_000)
        prime.close()
    for name, path, text in PAGES:
        if name not in pages:
            continue
        for key, base in bases.items():
            cold = browser.new_context(viewport=VIEWPORT)
            out[key].first[name] = _visit(cold, f"{base}/{path.format(rollout=rollout)}", text)
            cold.close()
            out[key].later[name], out[key].profile[name] = [], []
        for _ in range(repeats):
            for key, base in bases.items():
                out[key].later[name].append(_visit(tabs[key], f"{base}/{path.format(rollout=rollout)}", text,
                                                   out[key].profile[name]))
    for t in tabs.values():
        t.close()


def bench_steps(browser, base: str, rollout: str, steps: int, play_s: float, out: BrowserTimes) -> None:  # noqa: ANN001
    page = browser.new_page(viewport=VIEWPORT)
    t = time.perf_counter()
    page.goto(f"{base}/?episode={rollout}&step=1", wait_until="domcontentloaded", timeout=120_000)
    page.get_by_text("step 1 · t =").first.wait_for(timeout=120_000)
    page.wait_for_function(IDLE, timeout=120_000)
    out.first.setdefault("episode view", time.perf_counter() - t)  # its first visit, unless timed before
    for k in range(2, 2 + steps):
        t = time.perf_counter()
        page.locator("body").press("ArrowRight")
        page.get_by_text(f"step {k} · t =").first.wait_for(timeout=60_000)
        out.step_shown.append(time.perf_counter() - t)
        page.wait_for_function(IDLE, timeout=60_000, polling=10)
        out.steps.append(time.perf_counter() - t)
    if play_s > 0:
        out.play_start_s, out.play_steps_per_s = _play(page, play_s)


# Records every step label the page's player shows, with its time, from inside the page (no polling
# from here can miss one or slow the page down): window.__ghostSeen = [[ms, "step k · t = …"], ...].
WATCH = """() => { window.__ghostSeen = [];
  const note = () => { for (const e of document.querySelectorAll('[data-testid=ghost-player-step]')) {
    const s = e.textContent; const seen = window.__ghostSeen;
    if (/^.*step \\d+ · t =/.test(s) && (!seen.length || seen[seen.length - 1][1] !== s)) seen.push([performance.now(), s]); } };
  new MutationObserver(note).observe(document.body, {subtree: true, childList: true, characterData: true}); }"""


def _play(page, play_s: float) -> tuple[float, float]:  # noqa: ANN001 - playwright Page
    """*play* on for ``play_s`` seconds: (seconds from the click to the player's first frame,
    steps shown per second from that frame on)."""
    page.evaluate(WATCH)
    t0 = page.evaluate("() => performance.now()")
    page.get_by_text("play", exact=True).click()
    time.sleep(play_s)
    seen = page.evaluate("() => window.__ghostSeen")
    page.get_by_text("play", exact=True).click()
    page.close()
    if len(seen) < 2:
        return float("nan"), 0.0
    # frames shown after the first over the time from the first to the last (N frames span N - 1
    # intervals); the watcher notes changes only, so an episode that wraps while playing counts on
    return (seen[0][0] - t0) / 1e3, (len(seen) - 1) / max((seen[-1][0] - seen[0][0]) / 1e3, 1e-9)


def measure(ws: Path, rollout: str, *, repeats: int, steps: int, play_s: float = 0.0,
            pages: tuple[str, ...] = tuple(p[0] for p in PAGES), log: Path | None = None) -> BrowserTimes:
    """Serve ``ws`` and time ``pages`` (first visit + ``repeats``), ``steps`` slider steps in the
    episode view of ``rollout`` and, with ``play_s`` > 0, playback. Needs :func:`missing` to be ""."""
    from bench.serve import REPO

    return measure_checkouts(ws, rollout, {"": REPO}, repeats=repeats, steps=steps, play_s=play_s, pages=pages,
                             log=log)[""]


def measure_checkouts(ws: Path, rollout: str, checkouts: dict[str, Path], *, repeats: int, steps: int,
                      play_s: float = 0.0, pages: tuple[str, ...] = tuple(p[0] for p in PAGES),
                      log: Path | None = None) -> dict[str, BrowserTimes]:
    """:func:`measure` of each checkout's dashboard (name: folder holding the packages), all served
    at once on ``ws``, their page visits alternated."""
    import contextlib

    from playwright.sync_api import sync_playwright

    from bench.serve import dashboard

    out = {key: BrowserTimes() for key in checkouts}
    with contextlib.ExitStack() as stack:
        bases = {}
        for key, repo in checkouts.items():
            where = log.with_name(f"{log.stem}{'-' + key if key else ''}{log.suffix}") if log else None
            bases[key] = f"http://127.0.0.1:{stack.enter_context(dashboard(ws, log=where, repo=repo))[1]}"
        pw = stack.enter_context(sync_playwright())
        browser = pw.chromium.launch(executable_path=chromium(), args=FLAGS, headless=True)
        stack.callback(browser.close)
        bench_pages(browser, bases, rollout, repeats, pages, out)
        for key, base in bases.items():
            bench_steps(browser, base, rollout, steps, play_s, out[key])
    return out


def _pcts(xs: list[float]) -> str:
    p50, p90 = p50_p90(xs)
    return f"p50 {1000 * p50:7.0f} ms, p90 {1000 * p90:7.0f} ms (n={len(xs)})"


def report(r: BrowserTimes) -> None:
    print("== navigation to an idle page (first visit in a new profile, then later visits in new tabs of one)")
    for name, later in r.later.items():
        verdict = "ok" if p50_p90(later)[0] <= LIMITS["page"] else "OVER the 2 s goal"
        print(f"  {name:17s} first {1000 * r.first[name]:7.0f} ms · later {_pcts(later)}  {verdict}")
        if r.profile.get(name):
            print(f"  {'':17s} {profile_note(r.profile[name])}")
    verdict = "ok" if p50_p90(r.steps)[0] <= LIMITS["step"] else "OVER the 200 ms goal"
    print(f"== slider step (→ to the next step shown, idle)  {_pcts(r.steps)}  {verdict}; its caption shown "
          f"at p50 {1e3 * p50_p90(r.step_shown)[0]:.0f} ms")
    if r.play_steps_per_s is not None:
        rate = r.play_steps_per_s
        print(f"== playback: {rate:.1f} steps shown per second after the first frame, "
              f"{1000 * (r.play_start_s or 0):.0f} ms from the click to it "
              f"({'ok' if rate >= 15 * 0.98 else 'UNDER the 15 steps/s goal'}: it never plays faster than the recording, 2% is the page timer's jitter)")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--episodes", type=int, default=10_000)
    ap.add_argument("--image-size", default="320x240", help="WxH of the real files' 3 cameras")
    ap.add_argument("--steps", type=int, default=120)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--play-s", type=float, default=5.0)
    ap.add_argument("--keep", help="build the workspace here (reused when it exists) instead of a temp folder")
    ap.add_argument("--baseline", metavar="CHECKOUT", help="another version's checkout (e.g. from `git worktree add`): "
                    "its dashboard is served beside this one on the same workspace, visits alternated, both reported")
    args = ap.parse_args(argv)
    why = missing()
    if why:
        raise SystemExit(f"cannot run the browser benchmark: {why}")
    size = tuple(int(v) for v in args.image_size.split("x"))
    with bench_workspace(args.keep, args.episodes, size, args.steps, "ghost-bench-browser-") as (ws, rollout):
        from bench.serve import REPO

        checkouts = {"this checkout": REPO, **({"baseline": Path(args.baseline).resolve()} if args.baseline else {})}
        print(f"load average before: {load_text()}")
        got = measure_checkouts(ws, rollout, checkouts, repeats=args.repeats, steps=args.repeats, play_s=args.play_s,
                                log=ws.parent / "server.log")
        for key, times in got.items():
            if len(got) > 1:
                print(f"######## {key}")
            report(times)
        print(f"load average after:  {load_text()}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
