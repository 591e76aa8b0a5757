"""Recording speed: steps/s of a recorded episode vs the bare loop (same MuJoCo steps and renders,
nothing logged). ``python -m bench.sim [--task T] [--seed S] [--repeats N] [--width W --height H]``.

Both runs execute the identical episode (same seed, so the same commands, physics and renders);
the only difference is the :class:`~ghost_logs.log.writer.EpisodeWriter` (JPEG/PNG encoding, CDR
serialisation, zstd chunks, disk), run on a background thread (the default) or inline. Each
variant runs ``repeats`` times, interleaved, and the best time of each is kept so that one busy
spell of a shared machine does not decide the ratio. ``--profile`` prints where the inline
recording spends its time.

The bare loop is checked against its goal (>= 50 steps/s at 160x120) as wall-clock steps/s and as
steps per CPU second (what a step costs, whatever else the machine runs); the latter also against
the committed baseline in ``bench/baselines/sim.json`` (a drop of more than 20 % is *short*; the
wall-clock figure follows the load and is shown beside its baseline only). The recorded/bare ratio
is checked against its goal (>= 0.95, median of the paired repeats). ``--write-baseline``
stores this run's figures as the new baseline of its setting (task, seed, resolution).
"""

from __future__ import annotations

import argparse
import cProfile
import io
import json
import os
import pstats
import tempfile
import threading
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from bench.cpu_split import cpu_inside
from ghost_logs.atomic import atomic_write_text
from sim.config import EpisodeConfig
from sim.episode import run_episode
from sim.model import SceneConfig

BASELINE_PATH = Path(__file__).resolve().parent / "baselines" / "sim.json"
GOAL_BARE_STEPS_PER_S = 50.0   # at 160x120
GOAL_RECORDED_RATIO = 0.95     # recorded / bare, median of paired repeats
MAX_REGRESSION = 0.20          # below (1 - this) x baseline is short
_BASELINE_KEYS = ("bare_steps_per_s", "cpu_steps_per_s_bare", "cpu_ms_per_step_bare", "paired_ratio",
                  "load_avg_1min", "steps")


def bench(task: str = "mug-in-bin", seed: int = 0, repeats: int = 5, width: int | None = None,
          height: int | None = None, profile: bool = False) -> dict[str, float]:
    """Steps/s of the bare loop, of recording with the background encoder and without it."""
    scene = SceneConfig()
    scene = replace(scene, width=width or scene.width, height=height or scene.height)
    cfg = EpisodeConfig(scene=scene)
    sync = replace(cfg, background_writer=False)
    times: dict[str, list[float]] = {k: [] for k in ("bare", "recorded", "recorded_sync", "cpu_bare",
                                                      "cpu_recorded", "cpu_recorded_sync")}
    prof = cProfile.Profile() if profile else None
    # Time spent inside EpisodeWriter.write_step on the inline runs: a load-independent measure of
    # what logging costs per step (the wall-clock ratio swings +-10 % on a shared 2-core machine).
    from ghost_logs.log.writer import EpisodeWriter

    original = EpisodeWriter.write_step
    write_s = [0.0]

    def timed(self, **kw):  # noqa: ANN001, ANN003, ANN202
        t0 = time.perf_counter()
        try:
            return original(self, **kw)
        finally:
            if threading.current_thread() is threading.main_thread():
                write_s[0] += time.perf_counter() - t0

    EpisodeWriter.write_step = timed  # type: ignore[method-assign]
    try:
        _run_all(task, seed, repeats, cfg, sync, times, prof)
    finally:
        EpisodeWriter.write_step = original  # type: ignore[method-assign]
    split = bare_split(task, seed, cfg)
    steps = int(times.pop("steps")[0])
    # the step loop's own time in the writer with the background encoder (the default recording):
    # handing steps over, waiting for the one in flight, closing — per step, and its share of the step
    loop_writer_s = times.pop("loop_writer_recorded")
    times.pop("loop_writer_recorded_sync")
    out = {f"{k}_steps_per_s": steps / min(v) for k, v in times.items()}
    # CPU seconds of the whole process (all threads, the software rasteriser's included): the work
    # each variant does, which the other jobs on a shared machine do not change.
    out["cpu_ratio"] = float(np.median(times["cpu_bare"]) / np.median(times["cpu_recorded"]))
    out["cpu_ms_per_step_bare"] = 1e3 * float(np.median(times["cpu_bare"])) / steps
    out["cpu_ms_per_step_recorded"] = 1e3 * float(np.median(times["cpu_recorded"])) / steps
    out["cpu_steps_per_s_bare"] = 1e3 / out["cpu_ms_per_step_bare"]
    # each bare run is followed directly by its recorded run: the median of those pairs' ratios
    out["paired_ratio"] = float(np.median(np.array(times["bare"]) / np.array(times["recorded"])))
    inline_step_s = sum(times["recorded_sync"]) / (repeats * steps)
    out.update(steps=float(steps), width=float(scene.width), height=float(scene.height),
               ratio=out["recorded_steps_per_s"] / out["bare_steps_per_s"],
               ratio_sync=out["recorded_sync_steps_per_s"] / out["bare_steps_per_s"],
               write_ms_per_step=1e3 * write_s[0] / (repeats * steps),
               inline_ms_per_step=1e3 * inline_step_s,
               load_avg_1min=os.getloadavg()[0])
    out["writer_share"] = out["write_ms_per_step"] / out["inline_ms_per_step"]
    out["loop_writer_ms_per_step"] = 1e3 * sum(loop_writer_s) / (repeats * steps)
    out["recorded_ms_per_step"] = 1e3 * sum(times["recorded"]) / (repeats * steps)
    out["loop_writer_share"] = out["loop_writer_ms_per_step"] / out["recorded_ms_per_step"]
    out.update({f"split_{k}_ms": v for k, v in split.items()})
    if prof is not None:
        s = io.StringIO()
        pstats.Stats(prof, stream=s).sort_stats("tottime").print_stats(15)
        print(s.getvalue())
    return out


# where a bare step's CPU goes: (key, what is timed); the rest is the expert, the checks, the
# observation's assembly and the episode's setup
_SPLIT = (("physics", "AlohaScene.step_physics and settle (mj_step)"), ("draws", "mujoco.mjr_render"),
          ("readback", "mujoco.mjr_readPixels"), ("render", "AlohaScene.render"))


def bare_split(task: str, seed: int, cfg: EpisodeConfig) -> dict[str, float]:
    """CPU ms per step of one more bare episode, split: physics, the draws (``mjr_render``), the
    read-back (``mjr_readPixels``, which waits for llvmpipe's rasteriser threads: their CPU lands
    there), the rest of rendering (culling, flips, depth to mm) and everything else. Timed apart
    from the measured runs (the timers cost a little)."""
    import mujoco

    from sim.scene import AlohaScene

    targets = [(AlohaScene, "step_physics", "physics"), (AlohaScene, "settle", "physics"),
               (mujoco, "mjr_render", "draws"), (mujoco, "mjr_readPixels", "readback"), (AlohaScene, "render", "render")]
    with cpu_inside(targets) as cpu:
        c0 = time.process_time()
        steps = run_episode(task, seed, "robot", cfg, render_unlogged=True).num_steps
        total = time.process_time() - c0
    ms = {k: 1e3 * v / steps for k, v in cpu.items()}
    ms["render_python"] = ms.pop("render") - ms["draws"] - ms["readback"]
    ms["rest"] = 1e3 * total / steps - sum(ms.values())
    ms["total"] = 1e3 * total / steps
    return ms


def split_note(r: dict[str, float]) -> str:
    """The bare step's CPU split, in words, for the bench table."""
    return (f"CPU ms per step: physics {r['split_physics_ms']:.1f} (mj_step x 30 substeps, settling included), "
            f"draws {r['split_draws_ms']:.1f} (mjr_render, 3 cameras), read-back {r['split_readback_ms']:.1f} "
            f"(mjr_readPixels, the rasteriser threads' work), rendering's Python {r['split_render_python_ms']:.1f} "
            f"(culling, flips, depth to mm), the rest {r['split_rest_ms']:.1f} (expert, checks, observation, "
            f"episode setup); {r['split_total_ms']:.1f} in all, load average {r['load_avg_1min']:.1f}")


def recording_note(r: dict[str, float]) -> str:
    """What recording adds to a step, in CPU, for the bench table."""
    added = r["cpu_ms_per_step_recorded"] - r["cpu_ms_per_step_bare"]
    return (f"recording adds {added:.1f} ms of CPU per step to the bare {r['cpu_ms_per_step_bare']:.1f} "
            f"(CPU ratio {r['cpu_ratio']:.3f}): the encoder thread's JPEG, CDR, zstd and CRCs "
            f"({r['write_ms_per_step']:.1f} ms inline), {r['loop_writer_ms_per_step']:.2f} ms of it on the step "
            "loop; with both cores busy the thread's CPU is taken from the loop")


def _run_all(task: str, seed: int, repeats: int, cfg: EpisodeConfig, sync: EpisodeConfig,
             times: dict[str, list[float]], prof: cProfile.Profile | None) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        # warm-up of both paths: GL context, imports, the ROS typestore (built once per process)
        run_episode(task, seed, "robot", cfg, render_unlogged=True)
        run_episode(task, seed, "robot", cfg, Path(tmp) / "warmup.mcap")
        for i in range(repeats):  # interleaved, so a busy spell of a shared machine hits all three
            t, c0 = time.perf_counter(), time.process_time()
            times["steps"] = [run_episode(task, seed, "robot", cfg, render_unlogged=True).num_steps]
            times["bare"].append(time.perf_counter() - t)
            times["cpu_bare"].append(time.process_time() - c0)
            for key, c in (("recorded", cfg), ("recorded_sync", sync)):
                t, c0 = time.perf_counter(), time.process_time()
                if prof is not None and key == "recorded_sync":
                    prof.enable()
                res = run_episode(task, seed, "robot", c, Path(tmp) / f"{key}{i}.mcap")
                if prof is not None:
                    prof.disable()
                times[key].append(time.perf_counter() - t)
                times[f"cpu_{key}"].append(time.process_time() - c0)
                times.setdefault(f"loop_writer_{key}", []).append(res.writer_s)


def setting(task: str, seed: int, width: int, height: int) -> str:
    """The baseline's key: what makes two runs comparable."""
    return f"{task} seed {seed} {width}x{height}"


def load_baseline(key: str, path: Path = BASELINE_PATH) -> dict[str, float] | None:
    """The committed figures of setting ``key``, or None when there are none."""
    if not path.is_file():
        return None
    return json.loads(path.read_text()).get(key)


def write_baseline(key: str, r: dict[str, float], path: Path = BASELINE_PATH) -> None:
    """Store ``r``'s figures as the baseline of ``key`` (other settings kept)."""
    data = json.loads(path.read_text()) if path.is_file() else {}
    data[key] = {k: round(float(r[k]), 4) for k in _BASELINE_KEYS} | {"cores": os.cpu_count()}
    atomic_write_text(path, json.dumps(data, indent=2, sort_keys=True) + "\n")


def rows(r: dict[str, float], baseline: dict[str, float] | None) -> list[dict[str, object]]:
    """``stage, ours, reference, ratio, goal, status`` of the bare loop and of recording."""
    out: list[dict[str, object]] = []
    goal = GOAL_BARE_STEPS_PER_S if (r["width"], r["height"]) == (160, 120) else None
    # wall-clock steps/s follow the machine's load: only the CPU figure is held to the baseline
    for what, key, held in (("bare loop, steps/s (wall, best)", "bare_steps_per_s", False),
                            ("bare loop, steps per CPU second", "cpu_steps_per_s_bare", True)):
        ref = baseline.get(key) if baseline else None
        ratio = r[key] / ref if ref else None
        ok = (goal is None or r[key] >= goal) and (not held or ratio is None or ratio >= 1 - MAX_REGRESSION)
        target = [f">= {goal:g} steps/s"] if goal else []
        target += [f"ratio >= {1 - MAX_REGRESSION:.2f}"] if held else []
        out.append(dict(stage=what, ours=r[key], reference=ref, ratio=ratio, goal=", ".join(target) or "-",
                        status="pass" if ok else "short", note=split_note(r) if "split_total_ms" in r else ""))
    ok = r["paired_ratio"] >= GOAL_RECORDED_RATIO
    out.append(dict(stage="recorded / bare (paired median)", ours=r["paired_ratio"], reference=1.0,
                    ratio=r["paired_ratio"], goal=f">= {GOAL_RECORDED_RATIO}", status="pass" if ok else "short",
                    note=recording_note(r) if "write_ms_per_step" in r else ""))
    return out


def _print_rows(table: list[dict[str, object]]) -> None:
    def f(v: object) -> str:
        return "-" if v is None else f"{v:.3f}" if isinstance(v, float) else str(v)

    print(f"{'stage':34s} {'ours':>8s} {'baseline':>8s} {'ratio':>6s}  status  goal")
    for row in table:
        print(f"{row['stage']:34s} {f(row['ours']):>8s} {f(row['reference']):>8s} {f(row['ratio']):>6s}  "
              f"{row['status']:6s}  {row['goal']}")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--task", default="mug-in-bin")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--width", type=int)
    p.add_argument("--height", type=int)
    p.add_argument("--profile", action="store_true", help="print a cProfile of the inline recorded runs")
    p.add_argument("--write-baseline", action="store_true", help=f"store this run as the baseline ({BASELINE_PATH.name})")
    a = p.parse_args()
    load0 = os.getloadavg()[0]
    r = bench(a.task, a.seed, a.repeats, a.width, a.height, a.profile)
    key = setting(a.task, a.seed, int(r["width"]), int(r["height"]))
    print(f"{a.task} seed {a.seed}, {int(r['steps'])} steps, 2 workspace RGB-D + wrist RGB at "
          f"{int(r['width'])}x{int(r['height'])}, best of {a.repeats}, load average {r['load_avg_1min']:.1f} "
          f"on {os.cpu_count()} cores (at start {load0:.1f})")
    print(f"bare loop (physics + renders):             {r['bare_steps_per_s']:.1f} steps/s")
    print(f"recorded, encoding on a background thread: {r['recorded_steps_per_s']:.1f} steps/s  "
          f"ratio {r['ratio']:.3f}")
    print(f"recorded, encoding inline:                 {r['recorded_sync_steps_per_s']:.1f} steps/s  "
          f"ratio {r['ratio_sync']:.3f}")
    print(f"median of paired runs, recorded (background) / bare:  ratio {r['paired_ratio']:.3f}")
    print(f"CPU time per episode, bare / recorded (background thread, median): ratio {r['cpu_ratio']:.3f} "
          f"({r['cpu_ms_per_step_bare']:.1f} / {r['cpu_ms_per_step_recorded']:.1f} ms per step)")
    print(f"inside EpisodeWriter.write_step (inline):  {r['write_ms_per_step']:.1f} ms of "
          f"{r['inline_ms_per_step']:.1f} ms per recorded step ({100 * r['writer_share']:.1f} %)")
    print(f"the step loop in the writer (background):  {r['loop_writer_ms_per_step']:.2f} ms of "
          f"{r['recorded_ms_per_step']:.1f} ms per recorded step ({100 * r['loop_writer_share']:.1f} %)")
    print(f"bare step, {split_note(r)}")
    print(recording_note(r))
    baseline = load_baseline(key)
    print(f"\nagainst the baseline of {key!r}" + ("" if baseline else " (none committed)") + ":")
    _print_rows(rows(r, baseline))
    if a.write_baseline:
        write_baseline(key, r)
        print(f"baseline of {key!r} written to bench/baselines/{BASELINE_PATH.name}")


if __name__ == "__main__":
    main()
