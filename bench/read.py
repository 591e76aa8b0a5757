"""Read path: random ``step(k)`` and sequential ``iter_steps`` against the decode floor.
``python -m bench.read [FILE.mcap] [--repeats N] [--profile]``.

The floor is decoding the same images from bytes already in memory: ``cv2.imdecode`` to RGB
of every colour JPEG and one copy of every depth image into its own (H, W) uint16
array, which is what a step hands its caller. Everything the reader does beyond that (chunk
reads, CRCs, decompression, CDR decoding, the small topics, the format checks) is its overhead.
Times are CPU seconds of this process (``time.process_time``), so that other jobs on a shared
machine change them little; each variant runs ``repeats`` times, interleaved, best kept.
Without FILE, a 640x480 mug-in-bin episode (seed 0) is recorded into a temporary folder.
"""

from __future__ import annotations

import argparse
import cProfile
import io
import os
import pstats
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from bench.cpu_split import cpu_inside
from ghost_logs.log.reader import EpisodeReader

GOAL_RANDOM = 1.5      # random step(k) / floor
GOAL_SEQUENTIAL = 1.25  # iter_steps per step / floor


@dataclass(frozen=True)
class StepImages:
    """One step's encoded images, in memory: colour JPEG bytes and depth (raw bytes, H, W)."""

    color: list[bytes]
    depth: list[tuple[bytes, int, int]]


def load_images(path: Path) -> list[StepImages]:
    """Every step's encoded images, read once (not timed)."""
    with EpisodeReader(path) as r:
        index = {int(t): i for i, t in enumerate(r.step_times_ns)}
        steps = [StepImages([], []) for _ in range(r.num_steps)]
        topics = [t for t in r.topics if t.startswith("/cameras/") and t.endswith("/image")]
        for topic, t, msg in r.messages(topics):
            k = index[t]
            if topic.endswith("/color/image"):
                steps[k].color.append(bytes(msg.data))
            else:
                steps[k].depth.append((bytes(msg.data), int(msg.height), int(msg.width)))
    return steps


def decode_floor(images: StepImages) -> None:
    """What a step's images cost to decode from memory: the reader's output, no more."""
    for data in images.color:
        cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR_RGB)
    for data, h, w in images.depth:
        np.frombuffer(data, "<u2").reshape(h, w).copy()


def load_chunks(path: Path) -> list[object]:
    """Every chunk record of the file, parsed but still compressed, in memory (not timed)."""
    from ghost_logs.log import integrity

    with EpisodeReader(path) as r:
        return [integrity.parse_chunk(integrity._read_record(r._stream, i.chunk_start_offset, integrity.OP_CHUNK,
                                                             i.chunk_length, r._size, r.path, "a chunk"), "bench")
                for i in r._summary.chunk_indexes]


def chunk_floor(chunks: list[object]) -> None:
    """What the format costs before any message is decoded: decompress and CRC every chunk once."""
    import zlib

    from ghost_logs.log import integrity

    for c in chunks:
        zlib.crc32(integrity._decompress(c, "bench"))


# what the reader's CPU is spent on, beyond the whole: (key, module, function name)
_SPLIT = (("colour", "decode", "decode_color"), ("depth", "decode", "decode_depth"),
          ("decompress", "integrity", "_decompress"), ("crc", "zlib", "crc32"))


def split(fn: Callable[[], object]) -> dict[str, float]:
    """CPU seconds of one more pass of ``fn``, split: colour decode (the floor's work in the
    reader), depth copies, chunk decompression, CRCs, CDR decoding of every message, and the rest
    (chunk reads and parsing, index lookups, the per-message plumbing). Timed apart from the
    measured passes (the timers cost a little)."""
    import zlib

    from ghost_logs.log import decode, integrity

    owners = {"decode": decode, "integrity": integrity, "zlib": zlib}
    targets = [(owners[o], name, key) for key, o, name in _SPLIT] + [(EpisodeReader, "_decode", "cdr")]
    with cpu_inside(targets) as cpu:
        total = _cpu(fn)
    cpu["rest"] = total - sum(cpu.values())
    return cpu


def record_episode(folder: Path, width: int = 640, height: int = 480) -> Path:
    """A mug-in-bin episode (seed 0) at ``width`` x ``height``; sim is imported only here."""
    from dataclasses import replace

    from sim.config import EpisodeConfig
    from sim.episode import run_episode
    from sim.model import SceneConfig

    path = folder / f"read-{width}x{height}.mcap"
    run_episode("mug-in-bin", 0, "robot", EpisodeConfig(scene=replace(SceneConfig(), width=width, height=height)), path)
    return path


def _cpu(fn: Callable[[], object]) -> float:
    t = time.process_time()
    fn()
    return time.process_time() - t


def bench(path: Path, repeats: int = 3, random_steps: int | None = None, seed: int = 0,
          profile: bool = False) -> dict[str, float]:
    """CPU ms per step of random ``step(k)``, sequential ``iter_steps`` and the floor (best of
    ``repeats``, interleaved). Random reads open the file once and visit ``random_steps`` steps
    (all, by default) in a shuffled order."""
    images = load_images(path)
    n = len(images)
    order = np.random.default_rng(seed).permutation(n)[: random_steps or n]

    def floor_random() -> None:
        for k in order:
            decode_floor(images[k])

    def floor_all() -> None:
        for im in images:
            decode_floor(im)

    def random_reads() -> None:
        with EpisodeReader(path) as r:
            for k in order:
                r.step(int(k))

    def sequential() -> None:
        with EpisodeReader(path) as r:
            for _ in r.iter_steps():
                pass

    chunks = load_chunks(path)
    runs = {"floor_random": floor_random, "random": random_reads, "floor": floor_all, "sequential": sequential,
            "chunks": lambda: chunk_floor(chunks)}
    best = {k: float("inf") for k in runs}
    random_reads()  # warm-up: typestore, cv2, page cache
    for _ in range(repeats):
        for k, fn in runs.items():
            best[k] = min(best[k], _cpu(fn))
    for name in ("random", "sequential"):
        out_split = split(runs[name])
        best.update({f"split_{name}_{k}": v for k, v in out_split.items()})
    if profile:
        for name in ("random", "sequential"):
            prof = cProfile.Profile()
            prof.runcall(runs[name])
            s = io.StringIO()
            pstats.Stats(prof, stream=s).sort_stats("tottime").print_stats(14)
            print(f"--- {name}\n{s.getvalue()}")
    per = {"random": len(order), "floor_random": len(order), "sequential": n, "floor": n, "chunks": n}
    out = {f"{k}_ms_per_step": 1e3 * best[k] / per[k] for k in runs}
    out.update({k: 1e3 * v / per[k.split("_")[1]] for k, v in best.items() if k.startswith("split_")})
    out["random_ratio"] = out["random_ms_per_step"] / out["floor_random_ms_per_step"]
    out["sequential_ratio"] = out["sequential_ms_per_step"] / out["floor_ms_per_step"]
    out["steps"] = float(n)
    out["uncompressed_mb"] = sum(c.uncompressed_size for c in chunks) / 1e6
    out["colour_per_step"] = float(len(images[0].color))
    out["depth_per_step"] = float(len(images[0].depth))
    return out


def rows(r: dict[str, float]) -> list[dict[str, object]]:
    """``stage, ours, reference, ratio, goal, status`` of random and sequential reads (CPU ms/step)."""
    out = []
    for stage, key, floor, goal in (("random step(k), CPU ms/step", "random", "floor_random", GOAL_RANDOM),
                                    ("sequential iter_steps, CPU ms/step", "sequential", "floor", GOAL_SEQUENTIAL)):
        ratio = r[f"{key}_ratio"]
        # the part of the rest no reader can skip: every chunk's zstd frame and CRC (the depth images
        # are raw uint16 inside them), once per step's share of the file
        fmt = (r[f"{floor}_ms_per_step"] + r["chunks_ms_per_step"]) / r[f"{floor}_ms_per_step"]
        note = (f"decompress + CRC of the chunks alone: {r['chunks_ms_per_step']:.2f} ms/step "
                f"({r['uncompressed_mb']:.0f} MB uncompressed); floor + that = {fmt:.2f}x; {split_note(r, key)}")
        out.append(dict(stage=stage, ours=r[f"{key}_ms_per_step"], reference=r[f"{floor}_ms_per_step"], ratio=ratio,
                        goal=f"<= {goal}x decode floor", status="pass" if ratio <= goal else "short", note=note))
    return out


def split_note(r: dict[str, float], key: str) -> str:
    """Where one pass's CPU went (``split``), in words, for the bench table."""
    g = {k: r[f"split_{key}_{k}"] for k in ("colour", "depth", "decompress", "crc", "cdr", "rest")}
    return (f"in the reader, CPU ms/step: colour decode {g['colour']:.2f} + depth copies {g['depth']:.2f} "
            f"(the floor's work), decompress {g['decompress']:.2f}, CRC {g['crc']:.2f}, CDR decoding "
            f"{g['cdr']:.2f}, the rest {g['rest']:.2f} (chunk reads and parsing, index lookups, per-message "
            f"plumbing; {sum(g.values()):.2f} in all, an extra pass with timers)")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("file", nargs="?", type=Path)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--profile", action="store_true", help="print a cProfile of one random and one sequential pass")
    a = p.parse_args()
    load0 = os.getloadavg()[0]
    with tempfile.TemporaryDirectory() as tmp:
        path = a.file or record_episode(Path(tmp))
        r = bench(path, a.repeats, profile=a.profile)
    print(f"{path.name}: {int(r['steps'])} steps, {int(r['colour_per_step'])} colour + {int(r['depth_per_step'])} "
          f"depth per step; CPU ms per step, best of {a.repeats}; load average {load0:.1f} -> "
          f"{os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    for row in rows(r):
        print(f"{row['stage']:36s} {row['ours']:7.2f}  floor {row['reference']:6.2f}  {row['ratio']:5.2f}x  "
              f"{row['status']}  (goal {row['goal']})\n    {row['note']}")


if __name__ == "__main__":
    main()
