"""Recording speed: steps/s of a recorded episode vs the bare loop (same MuJoCo steps and renders,
nothing logged). ``python -m sim.bench [--task T] [--seed S] [--repeats N] [--width W --height H]``.

Both runs execute the identical episode (same seed, so the same commands, physics and renders);
the only difference is the :class:`~ghost_logs.writer.EpisodeWriter` (JPEG/PNG encoding, CDR
serialisation, zstd chunks, disk). Each variant runs ``repeats`` times, alternating, and the best
time of each is kept so that one slow hiccup of a shared machine does not decide the ratio.
"""

from __future__ import annotations

import argparse
import cProfile
import io
import pstats
import tempfile
import time
from dataclasses import replace
from pathlib import Path

from sim.episode import EpisodeConfig, run_episode
from sim.scene import SceneConfig


def bench(task: str = "mug-in-bin", seed: int = 0, repeats: int = 2, width: int | None = None,
          height: int | None = None, profile: bool = False) -> dict[str, float]:
    scene = SceneConfig()
    scene = replace(scene, width=width or scene.width, height=height or scene.height)
    cfg = EpisodeConfig(scene=scene)
    bare_s, rec_s = [], []
    steps = 0
    prof = cProfile.Profile() if profile else None
    with tempfile.TemporaryDirectory() as tmp:
        run_episode(task, seed, "robot", cfg, render_unlogged=True)  # warm-up: GL context, caches
        for i in range(repeats):
            t = time.perf_counter()
            r = run_episode(task, seed, "robot", cfg, render_unlogged=True)
            bare_s.append(time.perf_counter() - t)
            steps = r.num_steps
            t = time.perf_counter()
            if prof is not None:
                prof.enable()
            run_episode(task, seed, "robot", cfg, Path(tmp) / f"e{i}.mcap")
            if prof is not None:
                prof.disable()
            rec_s.append(time.perf_counter() - t)
    bare, rec = steps / min(bare_s), steps / min(rec_s)
    out = {"steps": float(steps), "bare_steps_per_s": bare, "recorded_steps_per_s": rec, "ratio": rec / bare,
           "width": float(scene.width), "height": float(scene.height)}
    if prof is not None:
        s = io.StringIO()
        pstats.Stats(prof, stream=s).sort_stats("cumulative").print_stats(25)
        print(s.getvalue())
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--task", default="mug-in-bin")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--repeats", type=int, default=2)
    p.add_argument("--width", type=int)
    p.add_argument("--height", type=int)
    p.add_argument("--profile", action="store_true", help="print a cProfile of the recorded runs")
    a = p.parse_args()
    r = bench(a.task, a.seed, a.repeats, a.width, a.height, a.profile)
    print(f"{a.task} seed {a.seed}, {int(r['steps'])} steps, 2 workspace RGB-D + wrist RGB at "
          f"{int(r['width'])}x{int(r['height'])}")
    print(f"bare loop (physics + renders):  {r['bare_steps_per_s']:.1f} steps/s")
    print(f"recorded (same + EpisodeWriter): {r['recorded_steps_per_s']:.1f} steps/s")
    print(f"ratio recorded / bare:           {r['ratio']:.3f}")


if __name__ == "__main__":
    main()
