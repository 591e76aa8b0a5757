"""Permanent fuzz test: damaged copies of small episodes are read correctly or refused, never
silently wrong, never another exception type, never a hang.

A seeded mutator makes each mutant from one of five kinds of damage (bit flips, truncations,
corrupted chunk payloads, flipped or zeroed CRC / length fields, duplicated byte ranges). For
every mutant:

* the reader either returns content byte-identical to the original's decoded content (a mutation
  in bytes no reader uses), or raises a ``GhostError``;
* ``check_file`` (the full check: every CRC) never raises, and reports a problem for every mutant
  whose bytes differ from the original (so ``ghost logs check`` and ``ghost index`` never call a
  damaged file ok).

The independent truth is the original file's decoded content and its bytes; the counts are
printed so a run shows what it covered.
"""

from __future__ import annotations

import hashlib
import json
import struct
import time
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from ghost_logs.errors import GhostError
from ghost_logs.log.check import check_file
from ghost_logs.log.reader import EpisodeReader
from ghost_logs.testing.episodes import default_cameras, write_synthetic_episode

MUTANTS_PER_EPISODE = 300
SEED = 20261214
MAX_SECONDS_PER_MUTANT = 10.0


def decoded_content(path: Path) -> str:
    """sha256 over everything the reader returns: record, clock, calibration, topics, every step
    with its images, and the small topics."""
    h = hashlib.sha256()

    def put(x: object) -> None:
        if isinstance(x, np.ndarray):
            h.update(str((x.dtype, x.shape)).encode())
            h.update(np.ascontiguousarray(x).tobytes())
        else:
            h.update(repr(x).encode())

    with EpisodeReader(path) as r:
        put(json.dumps(r.record.as_dict(), sort_keys=True, default=str))
        put(r.step_times_ns)
        put(sorted((t.topic, t.type, t.count) for t in r.topics.values()))
        for name, cam in sorted(r.cameras.items()):
            put((name, cam.width, cam.height, cam.parent_frame, cam.has_depth))
            put(cam.K), put(cam.D), put(cam.T_parent_optical)
        for step in r.iter_steps():
            put((step.index, step.log_time_ns, step.keypoint_source, step.gripper_opening_m, step.gripper_closed))
            for arr in (step.keypoints, step.keypoint_confidence, step.action, step.ee_pose):
                put(arr)
            for cam in sorted(step.color):
                put(step.color[cam])
            for cam in sorted(step.depth_mm):
                put(step.depth_mm[cam])
            if step.joints is not None:
                put(step.joints.names), put(step.joints.position)
        traj = r.trajectory()
        for key in sorted(traj):
            put(traj[key])
        for sg in r.subgoals():
            put((sg.index, sg.step, sg.label, sg.source, sg.log_time_ns)), put(sg.keypoints)
        for o in r.outcomes():
            put((o.subgoal_index, o.label, o.step, o.success, o.failure_reason, o.log_time_ns))
        put(r.language())
    return h.hexdigest()


def _chunk_offsets(path: Path) -> list[tuple[int, int]]:
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    return [(c.chunk_start_offset, c.chunk_length) for c in summary.chunk_indexes]


def mutate(data: bytes, chunks: list[tuple[int, int]], rng: np.random.Generator) -> tuple[str, bytes]:
    """One damaged copy of ``data`` and the name of the damage."""
    b = bytearray(data)
    kind = ["bitflip", "truncate", "chunk_payload", "crc_or_length", "duplicate_range"][int(rng.integers(5))]
    if kind == "bitflip":
        for _ in range(int(rng.integers(1, 4))):
            i = int(rng.integers(len(b)))
            b[i] ^= 1 << int(rng.integers(8))
    elif kind == "truncate":
        b = b[: int(rng.integers(0, len(b)))]
    elif kind == "chunk_payload":
        off, length = chunks[int(rng.integers(len(chunks)))]
        payload_start = off + 9 + 8 + 8 + 8 + 4 + 4 + 4 + 8  # times, size, crc, "zstd", records length
        n = int(rng.integers(1, 16))
        at = int(rng.integers(payload_start, off + length - n))
        b[at : at + n] = rng.integers(0, 256, n, dtype=np.uint8).tobytes()
    elif kind == "crc_or_length":
        off, _ = chunks[int(rng.integers(len(chunks)))]
        field = int(rng.integers(4))
        if field == 0:    # the chunk's CRC: random or zero (zero means "no CRC" to mcap)
            b[off + 33 : off + 37] = struct.pack("<I", 0 if rng.random() < 0.5 else int(rng.integers(2**32)))
        elif field == 1:  # the chunk's record length: huge (once a MemoryError)
            b[off + 1 : off + 9] = struct.pack("<Q", int(rng.integers(2**40, 2**62)))
        elif field == 2:  # the chunk's uncompressed size
            b[off + 25 : off + 33] = struct.pack("<Q", int(rng.integers(2**63)))
        else:             # the footer's summary CRC
            b[-12:-8] = struct.pack("<I", int(rng.integers(2**32)))
    else:
        n = int(rng.integers(1, max(2, len(b) // 8)))
        src = int(rng.integers(0, len(b) - n))
        dst = int(rng.integers(0, len(b)))
        if rng.random() < 0.5:
            b[dst:dst] = b[src : src + n]                 # inserted copy
        else:
            b[dst : dst + n] = b[src : src + n]           # overwriting copy
    return kind, bytes(b)


@pytest.mark.timeout(300)
def test_every_mutant_is_read_correctly_or_refused(tmp_path, capsys):
    cams = default_cameras(32, 24)
    originals = [
        write_synthetic_episode(tmp_path / f"ep{i}.mcap", num_steps=12, seed=i, cameras=cams,
                                chunk_size=4096, small_chunk_steps=4)
        for i in range(3)
    ]
    rng = np.random.default_rng(SEED)
    counts: Counter[str] = Counter()
    by_kind: Counter[str] = Counter()
    failures: list[str] = []
    t0 = time.perf_counter()
    for orig in originals:
        data = orig.read_bytes()
        truth = decoded_content(orig)
        assert check_file(orig, deep=True) == []  # control: the undamaged file is read and passes
        chunks = _chunk_offsets(orig)
        for i in range(MUTANTS_PER_EPISODE):
            kind, bad = mutate(data, chunks, rng)
            by_kind[kind] += 1
            path = tmp_path / f"mutant-{orig.stem}-{i}.mcap"
            path.write_bytes(bad)
            started = time.perf_counter()
            try:
                same = decoded_content(path) == truth
                outcome = "read identical" if same else "SILENT CORRUPTION"
            except GhostError:
                outcome = "refused"
            except Exception as exc:  # noqa: BLE001 - the point of the test
                outcome = f"OTHER EXCEPTION {type(exc).__name__}"
            try:
                problems = check_file(path, deep=True)
                if not problems and bad != data:
                    outcome = "CHECK SAID OK FOR DAMAGED BYTES"
            except Exception as exc:  # noqa: BLE001
                outcome = f"CHECK RAISED {type(exc).__name__}"
            if time.perf_counter() - started > MAX_SECONDS_PER_MUTANT:
                outcome = "HANG"
            counts[outcome] += 1
            if outcome not in ("read identical", "refused"):
                failures.append(f"{path.name} ({kind}): {outcome}")
                path.rename(path.with_suffix(".failing"))
            else:
                path.unlink()
    seconds = time.perf_counter() - t0
    with capsys.disabled():
        print(f"\nfuzz: {sum(counts.values())} mutants in {seconds:.1f} s; outcomes {dict(counts)}; "
              f"kinds {dict(by_kind)}")
    assert not failures, failures[:20]
    assert counts["refused"] > 0.5 * sum(counts.values())  # the mutator really damages files
