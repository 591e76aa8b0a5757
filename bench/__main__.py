"""Every stage against its reference, in one run: ``python -m bench [--quick] [--only STAGE...] [--out DIR]``.

Each stage is measured beside its reference in this process (the reference runs interleaved with
it, repeat by repeat, so a busy spell of a shared machine falls on both), and the table is written
to ``DIR/performance.md`` and ``DIR/performance.json`` (``docs/`` for a full run): stage, ours, reference, ratio, goal,
pass/short, with the machine (cores, load average at start and end) and the command. A stage that
cannot run here says why instead of a number. ``--quick`` runs every stage at tiny sizes (a smoke
run: its figures are not the goals' sizes).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shlex
import shutil
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

from bench.inference import QUICK as QUICK_INFERENCE
from bench.inference import InferenceSizes
from ghost_logs.atomic import atomic_write_text

DOCS = Path(__file__).resolve().parent.parent / "docs"


@dataclass
class Row:
    stage: str
    ours: float | None
    reference: float | None
    ratio: float | None
    goal: str
    status: str          # "pass", "short", "info" (no goal) or "not measured"
    unit: str = ""
    reference_is: str = ""
    note: str = ""


@dataclass(frozen=True)
class Sizes:
    """How big each stage runs: the full run or ``--quick``."""

    sim_repeats: int
    sim_sizes: tuple[tuple[int, int], tuple[int, int]]  # the small (baseline) and the large resolution
    read_repeats: int
    index_episodes: int
    index_repeats: int
    split_rows: int
    split_repeats: int
    train_episodes: int
    train_steps: int
    loader_batches: int
    dash: DashSizes = field(default_factory=lambda: DashSizes())
    inference: InferenceSizes = field(default_factory=InferenceSizes)  # the latency rollouts


@dataclass(frozen=True)
class DashSizes:
    """The browser stage: catalog rows, the real files' image size and steps, pages timed, later
    visits per page, slider steps and seconds of playback."""

    episodes: int = 10_000
    image: tuple[int, int] = (320, 240)
    file_steps: int = 120
    pages: tuple[str, ...] = ("episodes", "episode view", "splits", "failure analysis", "runs")
    repeats: int = 5
    slider_steps: int = 10
    play_s: float = 6.0


FULL = Sizes(3, ((160, 120), (640, 480)), 3, 1000, 5, 1_000_000, 3, 6, 10, 10)
QUICK = Sizes(1, ((160, 120), (160, 120)), 1, 12, 2, 2_000, 1, 2, 1, 1,
              DashSizes(200, (64, 48), 20, (), 1, 2, 2.0), QUICK_INFERENCE)


def _status(ok: bool) -> str:
    return "pass" if ok else "short"


def stage_sim(z: Sizes) -> list[Row]:
    from bench import sim

    out: list[Row] = []
    (w0, h0), (w1, h1) = z.sim_sizes
    for w, h in dict.fromkeys(z.sim_sizes):
        r = sim.bench("mug-in-bin", 0, z.sim_repeats, w, h)
        base = sim.load_baseline(sim.setting("mug-in-bin", 0, w, h))
        for row in sim.rows(r, base):
            if (w, h) != (w0, h0) and row["stage"].startswith("bare loop"):
                continue  # the baseline and the 50 steps/s goal are the small resolution's
            ref_is = "committed baseline" if row["stage"].startswith("bare loop") else "bare step + render loop"
            out.append(Row(f"sim {w}x{h}: {row['stage']}", row["ours"], row["reference"], row["ratio"], row["goal"],
                           row["status"], reference_is=ref_is, note=row["note"]))
        if (w, h) == (w1, h1):
            share = r["loop_writer_share"]
            out.append(Row(f"sim {w}x{h}: writer's share of a recorded step (on the step loop, background encoder)",
                           r["loop_writer_ms_per_step"], r["recorded_ms_per_step"], share, "<= 0.05",
                           _status(share <= 0.05), "ms/step", "the recorded step",
                           "handing steps over, waiting for the one being encoded, closing; the cores the "
                           "encoder thread takes show in recorded / bare"))
            out.append(Row(f"sim {w}x{h}: writer's work per recorded step (inline encoding)", r["write_ms_per_step"],
                           r["inline_ms_per_step"], r["writer_share"], "-", "info", "ms/step", "the recorded step",
                           "JPEG + CDR + zstd chunks + CRCs, the work the background thread takes off the loop"))
    return out


def stage_read(z: Sizes, tmp: Path) -> list[Row]:
    from bench import read

    w, h = z.sim_sizes[1]
    r = read.bench(read.record_episode(tmp, w, h), z.read_repeats)
    return [Row(f"read {w}x{h}: {row['stage']}", row["ours"], row["reference"], row["ratio"], row["goal"],
                row["status"], "CPU ms/step", "decoding the same images from memory", row["note"])
            for row in read.rows(r)]


def stage_index(z: Sizes, tmp: Path) -> list[Row]:
    from bench.catalog import index_vs_stat

    r = index_vs_stat(tmp / "index", z.index_episodes, z.index_repeats)
    n = z.index_episodes
    return [
        Row(f"ghost index, fresh, per episode ({n} episodes)", r["fresh_ms"], r["stat_ms"], r["fresh_ms"] / r["stat_ms"],
            "-", "info", "ms per episode", "os.stat of the same files"),
        Row(f"ghost index, nothing changed ({n} episodes)", r["again_ms"], r["stat_ms"] * n,
            r["again_ms"] / (r["stat_ms"] * n), "<= 2x os.stat", _status(r["again_ms"] <= 2 * r["stat_ms"] * n),
            "ms in all", "os.stat of the same files",
            f"the walk of episodes/ (one scandir per folder, one stat per file) {r['walk_ms']:.1f} ms, the check "
            f"against the catalog's state file (split and run files listed) {r['check_ms']:.1f} ms, the rest the lock; no DuckDB (the full path's "
            f"catalog read, which the state file saves: {r['duckdb_ms']:.0f} ms)"),
    ]


def stage_split(z: Sizes, tmp: Path) -> list[Row]:
    from bench.catalog import split_vs_predicate

    r = split_vs_predicate(tmp / "split", z.split_rows, z.split_repeats)
    return [Row(f"split create of {z.split_rows} synthetic episodes, end to end", r["create_ms"], r["predicate_ms"],
                r["create_ms"] / r["predicate_ms"], "<= 500 ms in all", _status(r["create_ms"] <= 500), "ms",
                "the predicate alone in DuckDB",
                f"{int(r['selected'])} episodes; header + Parquet body {r['manifest_mb']:.1f} MB; of the "
                f"{r['create_ms'] - r['predicate_ms']:.0f} ms beyond the predicate, {r['write_ms']:.0f} ms is the "
                "write (Parquet zstd encode, sha256, two fsynced atomic writes), the rest assignment and counts")]


def stage_training(z: Sizes, tmp: Path) -> list[Row]:
    from bench import training

    ws, split = training.synthetic_workspace(tmp / "train", z.train_episodes)
    out = []
    for name, v in training.bench_paired(ws, split, z.train_steps, z.loader_batches).items():
        ours, need = v["loader_samples_per_s"], v["model_samples_per_s"]
        out.append(Row(f"training loader {name} (frame cache)", ours, need, ours / need,
                       ">= 3x the model", _status(ours / need >= 3), "samples/s",
                       "the model's own training step on the same batches, alternated with it",
                       f"{1e3 / ours:.2f} ms/sample, of it (cProfile): {training.split_note(v['split'])}; "
                       f"model {v['model_ms_per_step']:.0f} ms/step"))
    return out


def stage_lerobot(z: Sizes, tmp: Path) -> list[Row]:
    from bench import lerobot_loader as lr

    r = lr.bench(lr.QUICK if z == QUICK else lr.FULL, tmp)
    out = []
    for name, v in r.items():
        stage = f"loader {name} vs LeRobotDataset"
        if v["theirs"] is None:
            out.append(Row(stage, None, None, None, ">= 2x", "not measured",
                           note=f"{v['note']}; ours alone {v['ours']:.0f} samples/s"))
            continue
        ratio = v["ours"] / v["theirs"]
        out.append(Row(stage, v["ours"], v["theirs"], ratio, ">= 2x", _status(ratio >= 2), "samples/s",
                       "LeRobotDataset on our h264 export of the same episodes, same batch and workers",
                       f"{v['note']}; `python -m bench.lerobot_loader`"))
    return out


def _load() -> str:
    return ", ".join(f"{v:.2f}" for v in os.getloadavg())


def stage_dashboard(z: Sizes, tmp: Path) -> list[Row]:
    from bench import dashboards_browser as db
    from bench.dashboards import bench_workspace, p50_p90

    d = z.dash
    why = db.missing()
    if why:
        return [Row(f"dashboard pages / slider step at {d.episodes} episodes (browser)", None, None, None,
                    "<= 2 s / <= 200 ms", "not measured", note=why)]
    with bench_workspace(str(tmp), d.episodes, d.image, d.file_steps, "") as (ws, rollout):
        load0 = _load()
        r = db.measure(ws, rollout, repeats=d.repeats, steps=d.slider_steps, pages=d.pages, play_s=d.play_s,
                       log=tmp / "server.log")
    where = f"load average {load0} before, {_load()} after; `python -m bench.dashboards_browser`"
    out = []
    for name, first in r.first.items():
        later = r.later.get(name)
        if later:  # later visits in fresh tabs; the first (cold caches) beside them
            p50, p90 = p50_p90(later)
            what, note = "p50", f"p90 {1e3 * p90:.0f} ms, first visit {1e3 * first:.0f} ms, n={len(later)}"
            if p50 > 2.0 and r.profile.get(name):  # short: where the time goes
                note += f"; {db.profile_note(r.profile[name])}"
        else:  # the slider's page only (--quick): its one, first visit
            p50, what, note = first, "first visit", "n=1"
        out.append(Row(f"dashboard {name}: navigation to idle page, {what} ({d.episodes} episodes, browser)", 1e3 * p50,
                       2000.0, p50 / 2.0, "<= 2 s", _status(p50 <= 2.0), "ms", "the goal", f"{note}; {where}"))
    p50, p90 = p50_p90(r.steps)
    out.append(Row(f"dashboard slider step, → to idle page, p50 ({d.episodes} episodes, browser)", 1e3 * p50, 200.0,
                   p50 / 0.2, "<= 200 ms", _status(p50 <= 0.2), "ms", "the goal",
                   f"p90 {1e3 * p90:.0f} ms, n={len(r.steps)}; the step's caption shown at p50 "
                   f"{1e3 * p50_p90(r.step_shown)[0]:.0f} ms (fragment rerun + delivery), the rest is the browser "
                   f"drawing images and charts; {where}"))
    if r.play_steps_per_s is not None:
        rate = r.play_steps_per_s
        out.append(Row(f"dashboard playback, steps shown per second ({d.image[0]}x{d.image[1]} x 3 cameras "
                       "+ 2 depth, browser)", rate, 15.0, rate / 15.0, ">= 15 steps/s", _status(rate >= 15.0 * 0.98),
                       "steps/s", "the goal (the recording's 15 Hz)",
                       f"{d.play_s:.0f} s of play, from the player's first frame to its last (it never runs "
                       "faster than the recording, so 2% under counts as the goal: the page timer's jitter); "
                       f"{1e3 * (r.play_start_s or 0):.0f} ms from the click to the first frame; {where}"))
    return out


def stage_inference(z: Sizes, tmp: Path) -> list[Row]:
    from bench import inference

    sizes = z.inference
    load0 = _load()
    lat = inference.bench(tmp, sizes)
    return [Row("GHOST vs DP inference per executed step", lat.measured_ms, lat.baseline_ms, lat.ratio, "<= 1.5",
                _status(lat.ratio <= 1.5), "ms/step", "DP, the same rollouts alternated",
                f"π_hi {lat.measured_hi_ms:.1f} + π_lo {lat.measured_lo_ms:.1f} ms/step; CPU presets, seeded initial "
                f"weights; {lat.rollouts} rollouts each of {sizes.max_steps} steps at {sizes.width}x{sizes.height}; "
                f"load average {load0} before, {_load()} after; `python -m bench.inference`")]


def run(z: Sizes, only: set[str] | None = None) -> list[Row]:
    """Every stage (or those in ``only``), in order; a stage that fails says so in its row."""
    stages: dict[str, Callable[[Path], list[Row]]] = {
        "sim": lambda tmp: stage_sim(z), "read": lambda tmp: stage_read(z, tmp),
        "index": lambda tmp: stage_index(z, tmp), "split": lambda tmp: stage_split(z, tmp),
        "training": lambda tmp: stage_training(z, tmp), "lerobot": lambda tmp: stage_lerobot(z, tmp),
        "dashboard": lambda tmp: stage_dashboard(z, tmp), "inference": lambda tmp: stage_inference(z, tmp),
    }
    rows: list[Row] = []
    for name, fn in stages.items():
        if only and name not in only:
            continue
        tmp = Path(tempfile.mkdtemp(prefix=f"ghost-bench-{name}-"))
        t = time.perf_counter()
        try:
            rows += fn(tmp)
        except Exception as exc:  # one broken stage must not hide the others' figures
            rows.append(Row(name, None, None, None, "-", "not measured", note=f"failed: {type(exc).__name__}: {exc}"))
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
        print(f"[bench] {name}: {time.perf_counter() - t:.0f} s", file=sys.stderr, flush=True)
    return rows


def _fmt(v: float | None) -> str:
    if v is None:
        return "—"
    return f"{v:.3g}" if abs(v) < 100 else f"{v:.0f}"


def markdown(rows: list[Row], machine: dict[str, object]) -> str:
    lines = [
        "# Performance",
        "",
        "Written by `python -m bench` (`make bench`); do not edit by hand: rerun it. Every row's",
        "reference was measured in the same run, interleaved with it. Ratio = ours / reference.",
        "Status: *pass* / *short* against the goal, *info* where the stage has no goal, *not measured*",
        "with the reason. Where a row is short and why: the read path in `docs/log-format.md` (Read",
        "path), the sim in `docs/sim.md` (Speed); each stage reruns alone with `python -m bench --only NAME`",
        "or its own module (`python -m bench.sim`, `bench.read`, `bench.catalog`, `bench.training`, `bench.lerobot_loader`,",
        "`bench.dashboards_browser`, `bench.inference`). Rows whose reference is *the goal* are absolute.",
        "",
        f"Command: `{machine['command']}` ({machine['mode']}) on {machine['cores']} cores "
        f"({machine['platform']}), Python {machine['python']}; load average {machine['load_start']} at start, "
        f"{machine['load_end']} at end; {machine['seconds']:.0f} s in all; {machine['date']}.",
        "",
        "| stage | ours | reference | ratio | goal | status | unit | reference is | note |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(f"| {r.stage} | {_fmt(r.ours)} | {_fmt(r.reference)} | {_fmt(r.ratio)} | {r.goal} | {r.status} | "
                     f"{r.unit} | {r.reference_is} | {r.note} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="every stage at tiny sizes (a smoke run)")
    ap.add_argument("--out", type=Path, default=None,
                    help="folder of performance.md / .json (default: docs/ for a full run of every stage; "
                         "--quick and --only runs write nothing unless given --out, so they never replace the docs)")
    ap.add_argument("--only", nargs="*", help="run only these stages (sim read index split training lerobot dashboard inference)")
    args = ap.parse_args(argv)
    load0, t0 = os.getloadavg(), time.perf_counter()
    rows = run(QUICK if args.quick else FULL, set(args.only) if args.only else None)
    machine = {
        "command": " ".join(["python -m bench", shlex.join(argv if argv is not None else sys.argv[1:])]).strip(),
        "mode": "quick: tiny sizes" if args.quick else "full", "cores": os.cpu_count(), "platform": platform.machine(),
        "python": platform.python_version(), "load_start": ", ".join(f"{v:.2f}" for v in load0),
        "load_end": ", ".join(f"{v:.2f}" for v in os.getloadavg()), "seconds": time.perf_counter() - t0,
        "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
    }
    out = args.out or (None if args.quick or args.only else DOCS)
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        atomic_write_text(out / "performance.md", markdown(rows, machine))
        atomic_write_text(out / "performance.json",
                          json.dumps({"machine": machine, "rows": [asdict(r) for r in rows]}, indent=2) + "\n")
    print(markdown(rows, machine))
    short = [r.stage for r in rows if r.status == "short"]
    print(f"{len(rows)} rows, {len(short)} short" + (f": {'; '.join(short)}" if short else ""), file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
