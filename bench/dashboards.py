"""Dashboard speed at scale: ``python -m bench.dashboards [--episodes 10000] [--image-size 640x480]``.

Builds a workspace of ``--episodes`` catalog rows: a few real episode files (rollouts with a wrist
camera and teleop demos at ``--image-size``, indexed) and synthetic rows for the rest
(``ghost_logs.testing.catalog.append_synthetic_episodes``: 40% rollouts of three policies with
outcomes and goal predictions). Then, with Streamlit's AppTest in one warm process (imports
loaded, every Streamlit cache cleared before each measurement, as for a new catalog):

1. each page's first render (the script run that produces the page), against 2 s;
2. a slider step in the episode view of a real file (heatmaps on), against 200 ms: the library's
   work (decode the one step, compose the overlays), the step fragment's rerun (what the browser
   reruns when the slider moves), and as an upper bound a rerun of the whole page;
3. a split preview (checked predicate, counts, preview rows), against 500 ms: the library call and
   the page's rerun after typing the predicate.

Prints timings and the limits; never asserts on them.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import os
import shutil
import statistics
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

from ghost_logs.workspace import Workspace

LIMITS_MS = {"render": 2000, "slider": 200, "preview": 500}
PREDICATES = ["kind = 'teleop' AND success", "task = 'mug-in-bin' AND num_steps > 200",
              "episode_id IN (SELECT episode_id FROM outcomes WHERE NOT success AND subgoal_index = 0)"]


def build(root: Path, episodes: int, size: tuple[int, int], steps: int) -> tuple[Path, int]:
    from ghost_logs.catalog.indexer import index_workspace
    from ghost_logs.testing.catalog import append_synthetic_episodes
    from ghost_logs.testing.episodes import default_cameras, write_synthetic_episode
    from ghost_logs.testing.rollouts import RolloutSpec, write_synthetic_rollout

    ep = Workspace(root).episodes_dir
    ep.mkdir(parents=True)
    w, h = size
    for i in range(2):
        write_synthetic_rollout(ep / f"rollout{i}.mcap", RolloutSpec(seed=i, num_steps=steps, predict_every=8,
                                                                     width=w, height=h, wrist_camera=True,
                                                                     steps_completed=2 - i, color_format="jpeg"))
        cams = default_cameras(w, h)
        for c in cams:
            c.color_format = "jpeg"  # as the sim records and real cameras deliver
        write_synthetic_episode(ep / f"teleop{i}.mcap", num_steps=steps, seed=i, cameras=cams)
    index_workspace(root)
    rollouts = append_synthetic_episodes(root, episodes - 4, seed=0)
    return root, rollouts


def p50_p90(xs: list[float]) -> tuple[float, float]:
    """Median and 90th percentile of ``xs`` (linear interpolation, numpy's default)."""
    import numpy as np

    p50, p90 = np.percentile(np.asarray(xs, dtype=np.float64), [50, 90])
    return float(p50), float(p90)


def _ms(xs: list[float]) -> str:
    p50, p90 = p50_p90(xs)
    return f"p50 {1e3 * p50:7.1f} ms, p90 {1e3 * p90:7.1f} ms (n={len(xs)})"


def load_text() -> str:
    return f"{' '.join(f'{x:.1f}' for x in os.getloadavg())} on {os.cpu_count()} CPUs"


@contextlib.contextmanager
def bench_workspace(keep: str | None, episodes: int, size: tuple[int, int], steps: int,
                    prefix: str) -> Iterator[tuple[Path, str]]:
    """The benchmark workspace (built under ``keep`` when it is not there yet, reused when it is;
    else in a temp folder removed afterwards) and the episode id of its first real rollout."""
    from ghost_logs.catalog.catalog import Catalog

    root = Path(keep) if keep else Path(tempfile.mkdtemp(prefix=prefix))
    try:
        ws = root / "ws"
        if not Workspace(ws).catalog_path.exists():
            t = time.perf_counter()
            _, rollouts = build(ws, episodes, size, steps)
            print(f"built {episodes} catalog rows ({rollouts + 2} rollouts; 4 real files {size[0]}x{size[1]}) "
                  f"in {time.perf_counter() - t:.1f} s")
        with Catalog(ws) as cat:
            eps = cat.episodes(columns=["episode_id", "path"])
        yield ws, eps.filter(eps["path"] == "episodes/rollout0.mcap")["episode_id"][0]
    finally:
        if not keep:
            shutil.rmtree(root, ignore_errors=True)


def _verdict(seconds: float, limit: str) -> str:
    return "ok" if 1e3 * seconds <= LIMITS_MS[limit] else f"OVER the {LIMITS_MS[limit]} ms limit"


def _fresh_app(app: str, **query: str):  # noqa: ANN202 - AppTest
    import streamlit as st
    from streamlit.testing.v1 import AppTest

    st.cache_data.clear()
    st.cache_resource.clear()
    for name in list(logging.root.manager.loggerDict):  # AppTest runs without a server: no "no runtime" noise
        if name.startswith("streamlit"):
            logging.getLogger(name).setLevel(logging.ERROR)
    at = AppTest.from_file(app, default_timeout=120)
    for k, v in query.items():
        at.query_params[k] = v
    return at


def bench_pages(ws: Path, rollout: str, repeats: int, steps: int) -> None:
    import numpy as np

    import dashboards
    from ghost_logs.analysis.episode_view import EpisodeView, Overlays
    from ghost_logs.catalog.catalog import Catalog

    app = str(Path(dashboards.__file__).with_name("app.py"))
    os.environ["GHOST_WORKSPACE"] = str(ws)
    _fresh_app(app).run()  # warm the process: imports, DuckDB, Altair
    print("== first render of each page (caches cleared before each run)")
    cases = [("episodes", None, {}), ("episode view", None, {"episode": rollout, "step": "0"}),
             ("splits", "page_scripts/splits.py", {}), ("failure analysis", "page_scripts/failures.py", {}),
             ("runs", "page_scripts/runs.py", {})]
    for name, page, query in cases:
        times = []
        for _ in range(repeats):
            at = _fresh_app(app, **query)
            if page:
                at.switch_page(page)
            t = time.perf_counter()
            at.run()
            times.append(time.perf_counter() - t)
            assert not at.exception and not at.error, [e.value for e in [*at.exception, *at.error]]
        print(f"  {name:17s} {_ms(times)}  {_verdict(statistics.median(times), 'render')}")

    print(f"== slider step in the episode view (real file, {steps} steps, 3 cameras incl. wrist)")
    rng = np.random.default_rng(0)
    with Catalog(ws) as cat:
        view = EpisodeView(cat, rollout)
        picks = [int(k) for k in rng.integers(0, view.num_steps, 3 * repeats)]
        view.frames(0)
        times = []
        for k in picks:
            t = time.perf_counter()
            view.frames(k, Overlays(heatmap=True))
            view.timeline()
            times.append(time.perf_counter() - t)
        view.close()
    print(f"  decode + overlays (heatmaps on)  {_ms(times)}  {_verdict(statistics.median(times), 'slider')}")
    from streamlit.testing.v1 import AppTest

    # What the browser reruns on a slider move: the step fragment alone (AppTest reruns whole scripts,
    # so this script is the fragment's call on the cached episode view).
    fragment = AppTest.from_string(
        "from dashboards.context import catalog_version, workspace\n"
        "from dashboards.episode_step import step_view\n"
        "from dashboards.episodes import _view\n"
        f"ws = workspace()\nstep_view(ws, _view(str(ws.root), catalog_version(ws), {rollout!r}), None, lambda: None)\n",
        default_timeout=120)
    whole = _fresh_app(app, episode=rollout, step="0")
    for name, at in (("step fragment rerun", fragment), ("whole page rerun (upper bound)", whole)):
        at.run()
        at.toggle(key="ov_hm").set_value(True).run()
        times = []
        for k in picks[:repeats]:
            at.slider(key="step").set_value(k)
            t = time.perf_counter()
            at.run()
            times.append(time.perf_counter() - t)
            assert not at.exception, [e.value for e in at.exception]
        print(f"  {name:31s}  {_ms(times)}  {_verdict(statistics.median(times), 'slider')}")


def bench_preview(ws: Path, repeats: int) -> None:
    import dashboards
    from ghost_logs.analysis import browse
    from ghost_logs.catalog.catalog import Catalog

    print("== split preview")
    with Catalog(ws) as cat:
        browse.preview_split(cat, PREDICATES[0])
        for where in PREDICATES:
            times = []
            for _ in range(repeats):
                t = time.perf_counter()
                prev = browse.preview_split(cat, where)
                times.append(time.perf_counter() - t)
            print(f"  library {where[:48]:48s} {prev.matched:6d} matched  {_ms(times)}  "
                  f"{_verdict(statistics.median(times), 'preview')}")
    app = str(Path(dashboards.__file__).with_name("app.py"))
    at = _fresh_app(app)
    at.switch_page("page_scripts/splits.py")
    at.run()
    times = []
    for i in range(repeats):
        at.text_area(key="where").set_value(PREDICATES[i % len(PREDICATES)])
        t = time.perf_counter()
        at.run()
        times.append(time.perf_counter() - t)
    print(f"  page rerun after typing a predicate  {_ms(times)}  {_verdict(statistics.median(times), 'preview')}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--episodes", type=int, default=10_000, help="catalog rows (4 of them real files)")
    ap.add_argument("--image-size", default="640x480", help="WxH of the real files' cameras")
    ap.add_argument("--steps", type=int, default=120, help="steps of each real file")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--keep", help="build the workspace here (reused when it exists) instead of a temp folder")
    args = ap.parse_args(argv)
    os.environ.setdefault("RERUN_ANALYTICS", "false")
    size = tuple(int(v) for v in args.image_size.split("x"))
    with bench_workspace(args.keep, args.episodes, size, args.steps, "ghost-bench-dash-") as (ws, rollout):
        print(f"load average before: {load_text()}")
        bench_pages(ws, rollout, args.repeats, args.steps)
        bench_preview(ws, args.repeats)
        print(f"load average after:  {load_text()}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
