"""``--video h264|av1``: frames as mp4 (PyAV), one stream per camera, episodes back to back in it."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pandas as pd

from ghost_logs.cli.main import main
from ghost_logs.interop.lerobot.export import export_lerobot
from ghost_logs.interop.lerobot.ingest import ingest_lerobot
from ghost_logs.log.reader import EpisodeReader


def _frames(path: Path) -> tuple[dict[str, np.ndarray], np.ndarray]:
    with EpisodeReader(path) as r:
        steps = list(r.iter_steps())
    cams = steps[0].color
    return ({c: np.stack([s.color[c] for s in steps]) for c in cams},
            np.stack([s.joints.position for s in steps]))


def test_h264_export_imports_back_within_codec_loss_frame_by_frame(sim_video_export, tmp_path):
    ws, ds = sim_video_export
    info = json.loads((ds / "meta/info.json").read_text())
    feat = info["features"]["observation.images.left"]
    assert feat["dtype"] == "video" and feat["info"]["video.codec"] == "h264" and feat["info"]["video.fps"] == 15
    assert info["features"]["observation.depth.left"]["dtype"] == "image"  # depth stays lossless in the rows
    eps = pd.read_parquet(ds / "meta/episodes/chunk-000/file-000.parquet")
    # both episodes in one file per camera, the second starting where the first ends
    assert (eps["videos/observation.images.left/file_index"] == 0).all()
    assert eps["videos/observation.images.left/from_timestamp"].iloc[1] == eps["length"].iloc[0] / 15
    import av

    with av.open(str(ds / "videos/observation.images.left/chunk-000/file-000.mp4")) as c:
        assert c.streams.video[0].codec_context.name == "h264" and c.streams.video[0].frames == eps["length"].sum()
    back = ingest_lerobot(ds, tmp_path / "back", progress=False)
    psnr = []
    for p in back:
        ours, state = _frames(Path(ws) / "episodes" / p.name)
        got, got_state = _frames(p)
        np.testing.assert_array_equal(got_state, state)
        for cam, frames in ours.items():
            assert got[cam].shape == frames.shape
            for k in range(len(frames)):
                psnr.append(cv2.PSNR(frames[k], got[cam][k]))
                if k:  # the frame of its own step, not a neighbour's
                    assert psnr[-1] > cv2.PSNR(frames[k - 1], got[cam][k]) or np.array_equal(frames[k - 1], frames[k])
        with EpisodeReader(Path(ws) / "episodes" / p.name) as a, EpisodeReader(p) as b:
            for sa, sb in zip(a.iter_steps(), b.iter_steps(), strict=True):
                for cam, d in sa.depth_mm.items():
                    np.testing.assert_array_equal(sb.depth_mm[cam], d)
    print(f"h264 PSNR over {len(psnr)} frames: mean {np.mean(psnr):.1f} dB, min {np.min(psnr):.1f} dB")
    assert np.mean(psnr) >= 40, np.mean(psnr)


def test_av1_export_decodes(exported_template, tmp_path):
    ws, _ = exported_template
    export_lerobot(ws, "s", tmp_path / "ds", part="all", video="av1", cameras=["left"], progress=False)
    info = json.loads((tmp_path / "ds/meta/info.json").read_text())
    assert info["features"]["observation.images.left"]["info"]["video.codec"] == "av1"
    import av

    with av.open(str(tmp_path / "ds/videos/observation.images.left/chunk-000/file-000.mp4")) as c:
        n = sum(1 for _ in c.decode(video=0))
    assert n == info["total_frames"]


def test_a_cut_off_mp4_is_refused_naming_it(exported_template, tmp_path, capsys):
    ws, _ = exported_template
    ds = tmp_path / "ds"
    export_lerobot(ws, "s", ds, part="all", cameras=["left"], progress=False)
    mp4 = ds / "videos/observation.images.left/chunk-000/file-000.mp4"
    mp4.write_bytes(mp4.read_bytes()[: mp4.stat().st_size // 2])
    rc = main(["ingest", "lerobot", str(ds), "-w", str(tmp_path / "w"), "-q"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1 and str(mp4) in err and "re-download" in err, err
    assert not (tmp_path / "w/episodes").exists() or not list((tmp_path / "w/episodes").iterdir())


def test_an_mp4_ending_before_its_last_episode_is_named_and_nothing_is_kept(exported_template, tmp_path, capsys):
    """Found only while writing (the earlier episodes are done by then): one line, and no episode stays."""
    ws, _ = exported_template
    ds = tmp_path / "ds"
    export_lerobot(ws, "s", ds, part="all", cameras=["left"], progress=False)
    p = ds / "meta/episodes/chunk-000/file-000.parquet"
    eps = pd.read_parquet(p)
    eps.loc[eps.index[-1], "videos/observation.images.left/from_timestamp"] += 5 / 15  # 5 frames past its start
    eps.to_parquet(p, index=False)
    rc = main(["ingest", "lerobot", str(ds), "-w", str(tmp_path / "w"), "-q"])
    err = capsys.readouterr().err.strip()
    mp4 = ds / "videos/observation.images.left/chunk-000/file-000.mp4"
    assert rc == 2 and len(err.splitlines()) == 1 and str(mp4) in err and "ends after" in err, err
    assert list((tmp_path / "w/episodes").iterdir()) == []
