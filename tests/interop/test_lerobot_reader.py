"""Our export loaded by LeRobot's own reader (``LeRobotDataset``, in its own venv: tools/lerobot_venv.sh)."""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import cv2
import numpy as np
import pytest

from bench.lerobot_loader import reader_env
from ghost_logs.log.reader import EpisodeReader
from ghost_logs.workspace import Workspace

ROOT = Path(__file__).resolve().parents[2]
VENV = Path(os.environ.get("LEROBOT_VENV", ROOT / ".cache" / "lerobot-venv"))


def _reader_env(tmp_path: Path) -> dict[str, str]:
    return reader_env(VENV, tmp_path / "hf")


needs_venv = pytest.mark.skipif(not any(VENV.glob(".built-*")), reason="LeRobot's reader venv is not built; run "
                                "tools/lerobot_venv.sh (once, downloads from PyPI)")


def _load(out: Path) -> tuple[dict, dict[str, np.ndarray]]:
    with np.load(out.with_suffix(".npz")) as z:
        return json.loads(out.read_text()), dict(z)


@pytest.fixture(scope="module")
def lerobot_read(exported_template, sim_video_export, tmp_path_factory) -> dict[str, tuple[dict, dict]]:
    """What LeRobotDataset reads of our PNG export ("images") and our default h264 export ("h264"), in one run."""
    tmp = tmp_path_factory.mktemp("lerobot-read")
    outs = {"images": (exported_template[1], tmp / "images.json"), "h264": (sim_video_export[1], tmp / "h264.json")}
    proc = subprocess.run([str(VENV / "bin" / "python"), str(Path(__file__).with_name("lerobot_reader.py")),
                           *(str(x) for pair in outs.values() for x in pair)], env=_reader_env(tmp),
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-4000:]
    return {k: _load(out) for k, (_, out) in outs.items()}


@pytest.mark.slow
@needs_venv
def test_lerobot_dataset_loads_our_export_with_every_value(exported_template, lerobot_read):
    ws, ds = exported_template
    got, arrays = lerobot_read["images"]
    info = json.loads((ds / "meta/info.json").read_text())
    lines = [json.loads(x) for x in (ds / "meta/ghost/episodes.jsonl").read_text().splitlines()]
    assert got["fps"] == 15 and got["num_episodes"] == len(lines) == 3
    assert got["features"] == {k: {"dtype": v["dtype"], "shape": v["shape"]} for k, v in info["features"].items()}
    # every state and action value, against the episode files themselves
    state, action, ep_of, frame_of = [], [], [], []
    for line in lines:
        with EpisodeReader(Workspace(ws).resolve(line["source_path"])) as r:
            for s in r.iter_steps(images=False):
                state.append(s.joints.position.tolist())
                action.append(s.action.tolist())
                ep_of.append(line["episode_index"])
                frame_of.append(s.index)
    assert got["len"] == len(state)
    # LeRobotDataset 0.4.4 hands float64 features out as float32 tensors (its hf_transform_to_torch calls
    # torch.tensor on Python floats): then every value must be exactly our value rounded to float32
    exact = {k: v == "torch.float64" for k, v in got["dtypes"].items()}
    for key, ours in (("observation.state", state), ("action", action)):
        want = np.asarray(ours, dtype=np.float64 if exact[key] else np.float32)
        np.testing.assert_array_equal(np.asarray(got[key], dtype=want.dtype), want, err_msg=key)
    assert got["episode_index"] == ep_of and got["frame_index"] == frame_of and got["index"] == list(range(len(state)))
    assert set(got["task"]) == {"put the red mug in the bin"}
    with EpisodeReader(Workspace(ws).resolve(lines[0]["source_path"])) as r:
        for k, s in enumerate(r.iter_steps(0, 3)):
            for cam in ("left", "right"):  # --video images: exact
                np.testing.assert_array_equal(arrays[f"frames/observation.images.{cam}"][k], s.color[cam])
    # delta_timestamps: the previous, current and next action of the same episode; padded at its ends
    dt = np.float64 if exact["action"] else np.float32
    for d in got["delta"]:
        i = d["index"]
        for j, off in enumerate((-1, 0, 1)):
            n = i + off
            inside = 0 <= n < len(state) and ep_of[n] == ep_of[i]
            assert d["action_is_pad"][j] == (not inside), (i, off)
            if inside:
                np.testing.assert_array_equal(np.asarray(d["action"][j], dtype=dt), np.asarray(action[n], dtype=dt))
        prev = i - 1 if i > 0 and ep_of[i - 1] == ep_of[i] else i
        np.testing.assert_array_equal(np.asarray(d["state"], dtype=dt), np.asarray([state[prev], state[i]], dtype=dt))


@pytest.fixture(scope="module")
def lerobot_written(tmp_path_factory) -> dict[str, tuple[Path, dict]]:
    """Two datasets written by LeRobot's API in one run: PNG images ("images") and its mp4 ("video")."""
    tmp = tmp_path_factory.mktemp("lerobot-written")
    pairs = {k: (tmp / k, tmp / f"{k}.json") for k in ("images", "video")}
    proc = subprocess.run([str(VENV / "bin" / "python"), str(Path(__file__).with_name("lerobot_writer.py")),
                           *(str(x) for pair in pairs.values() for x in pair)], env=_reader_env(tmp),
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-4000:]
    return {k: (ds, json.loads(out.read_text())) for k, (ds, out) in pairs.items()}


def _import_aloha(ds: Path, tmp_path: Path, hw: tuple[int, int]) -> list[Path]:
    import yaml

    from ghost_logs.interop.lerobot.ingest import ingest_lerobot

    h, w = hw
    calib = tmp_path / "cams.yaml"
    calib.write_text(yaml.safe_dump({"cameras": {"top": {
        "K": [[30.0, 0, w / 2], [0, 30.0, h / 2], [0, 0, 1]], "width": w, "height": h,
        "T_world_optical": np.eye(4).tolist(), "color_format": "png"}}}))
    paths = ingest_lerobot(ds, tmp_path / "ws", calibration=calib, fk="vx300s", name="aloha", progress=False)
    assert [p.name for p in paths] == ["aloha_000.mcap", "aloha_001.mcap"]
    return paths


@pytest.mark.slow
@needs_venv
def test_a_dataset_written_by_lerobot_imports_with_its_values(lerobot_written, tmp_path):
    ds, added = lerobot_written["images"]
    k = 0
    for e, p in enumerate(_import_aloha(ds, tmp_path, (24, 32))):
        with EpisodeReader(p) as r:
            assert r.record.info.instruction == added["task"][k] and r.record.info.fps == 50
            assert [s.step for s in r.subgoals()][:2] == [6 + e, 14]  # the gripper's close and open frames
            for s in r.iter_steps():
                np.testing.assert_array_equal(s.joints.position, np.asarray(added["state"][k], dtype=np.float32))
                np.testing.assert_array_equal(s.color["top"], np.asarray(added["frames"][k], dtype=np.uint8))
                k += 1
    assert k == len(added["state"])


@pytest.mark.slow
@needs_venv
def test_a_video_dataset_written_by_lerobot_imports_with_its_values(lerobot_written, tmp_path):
    """LeRobot's own mp4 (its default codec, episodes concatenated): our PyAV decode against its reader's."""
    ds, added = lerobot_written["video"]
    theirs = np.load(ds.parent / "video.npz")["frames"]
    assert sorted(p.name for p in ds.rglob("*.mp4")) == ["file-000.mp4"]  # both episodes in one file
    k, psnr, diff = 0, [], 0
    for p in _import_aloha(ds, tmp_path, (48, 64)):
        with EpisodeReader(p) as r:
            for s in r.iter_steps():
                assert r.record.info.instruction == added["task"][k]
                np.testing.assert_array_equal(s.joints.position, np.asarray(added["state"][k], dtype=np.float32))
                # the frame LeRobotDataset decodes for this row (colour conversion may round differently)
                diff = max(diff, int(np.abs(s.color["top"].astype(int) - theirs[k]).max()))
                psnr.append(cv2.PSNR(s.color["top"], np.asarray(added["frames"][k], dtype=np.uint8)))
                k += 1
    assert k == len(added["state"]) == len(theirs)
    print(f"LeRobot's mp4 against what was added: PSNR mean {np.mean(psnr):.1f} dB; ours vs its reader: max {diff}")
    assert diff <= 1  # measured 0: the same FFmpeg decodes both; 1 leaves room for the RGB conversion's rounding
    # what was added, through LeRobot's default encoder (SVT-AV1 CRF 30, 4:2:0: 30 dB on these gradients)
    assert np.mean(psnr) >= 25, np.mean(psnr)


def _source(ws: Path, ds: Path) -> tuple[list[dict[str, np.ndarray]], list[np.ndarray], list[int]]:
    """Per dataset frame, in order: our decoded colour frames, the joint state, the episode index."""
    frames, state, ep_of = [], [], []
    for line in (ds / "meta/ghost/episodes.jsonl").read_text().splitlines():
        d = json.loads(line)
        with EpisodeReader(Workspace(ws).resolve(d["source_path"])) as r:
            for s in r.iter_steps():
                frames.append(dict(s.color))
                state.append(s.joints.position)
                ep_of.append(d["episode_index"])
    return frames, state, ep_of


@pytest.mark.slow
@needs_venv
def test_lerobot_dataset_decodes_our_h264_export_within_codec_loss(sim_video_export, lerobot_read):
    ws, ds = sim_video_export
    got, arrays = lerobot_read["h264"]
    frames, state, ep_of = _source(ws, ds)
    assert got["len"] == len(frames) and got["num_episodes"] == 2 and got["fps"] == 15
    info = json.loads((ds / "meta/info.json").read_text())
    assert got["features"] == {k: {"dtype": v["dtype"], "shape": v["shape"]} for k, v in info["features"].items()}
    assert sorted(got["video_keys"]) == [f"observation.images.{c}" for c in sorted(frames[0])]
    np.testing.assert_array_equal(np.asarray(got["observation.state"], np.float32), np.asarray(state, np.float32))
    psnr = [cv2.PSNR(arrays[f"frames/{key}"][i], frames[i][key.split(".")[-1]])
            for key in got["video_keys"] for i in range(len(frames))]
    print(f"{got['video_backend']}: PSNR over {len(psnr)} frames mean {np.mean(psnr):.1f} dB, min {np.min(psnr):.1f} dB")
    assert np.mean(psnr) >= 40, np.mean(psnr)
    for key in got["video_keys"]:  # delta_timestamps [-1/fps, 0]: the previous frame of the same episode, padded at its start
        for d in got["delta"]:
            i = d["index"]
            first = i == 0 or ep_of[i - 1] != ep_of[i]
            assert d[f"{key}_is_pad"] == [first, False], i
            np.testing.assert_array_equal(arrays[f"delta/{key}"][i, 1], arrays[f"frames/{key}"][i])
            np.testing.assert_array_equal(arrays[f"delta/{key}"][i, 0], arrays[f"frames/{key}"][i if first else i - 1])
