"""Bad input: one line naming the file and what to do; nothing half-written in the workspace or OUT."""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd
import pyarrow.parquet as pq
import pytest

from ghost_logs.cli.main import main
from ghost_logs.interop.lerobot.export import export_lerobot
from ghost_logs.interop.lerobot.ingest import ingest_lerobot
from ghost_logs.interop.lerobot.layout import ExportError, LeRobotFormatError
from ghost_logs.testing.episodes import default_cameras, write_synthetic_episode
from ghost_logs.workspace import Workspace


def _edit_info(ds: Path, change) -> None:
    p = ds / "meta/info.json"
    info = json.loads(p.read_text())
    change(info)
    p.write_text(json.dumps(info))


def _refused(ds: Path, tmp_path: Path, capsys, *words: str) -> None:
    """Refused by the CLI on one line holding ``words``; the workspace holds no episode file."""
    ws = tmp_path / "ws_in"
    rc = main(["ingest", "lerobot", str(ds), "-w", str(ws), "-q"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1, err
    for w in words:
        assert w in err, err
    left = list((ws / "episodes").iterdir()) if (ws / "episodes").exists() else []
    assert left == []


def test_missing_meta(exported, tmp_path, capsys):
    _, ds = exported
    for f in (ds / "meta").rglob("*"):
        if f.is_file():
            f.unlink()
    for d in sorted((ds / "meta").rglob("*"), reverse=True):
        d.rmdir()
    (ds / "meta").rmdir()
    _refused(ds, tmp_path, capsys, str(ds), "no meta/ folder")


def test_unknown_codebase_version(exported, tmp_path, capsys):
    _, ds = exported
    _edit_info(ds, lambda i: i.update(codebase_version="v2.1"))
    _refused(ds, tmp_path, capsys, "meta/info.json", "'v2.1' is not supported", "convert")


def test_a_feature_the_data_file_lacks(exported, tmp_path, capsys):
    _, ds = exported
    _edit_info(ds, lambda i: i["features"].update({"observation.velocity": {"dtype": "float64", "shape": [6]}}))
    _refused(ds, tmp_path, capsys, "data/chunk-000/file-000.parquet", "lacks feature(s) observation.velocity")


def test_mismatched_lengths(exported, tmp_path, capsys):
    _, ds = exported
    p = ds / "meta/episodes/chunk-000/file-000.parquet"
    df = pd.read_parquet(p)
    df.loc[1, "length"] += 1
    df.to_parquet(p, index=False)
    _refused(ds, tmp_path, capsys, "file-000.parquet", "episode 1 has", "meta/episodes says")


def test_damaged_parquet(exported, tmp_path, capsys):
    _, ds = exported
    p = ds / "data/chunk-000/file-000.parquet"
    p.write_bytes(p.read_bytes()[: p.stat().st_size // 2])
    _refused(ds, tmp_path, capsys, str(p), "not a readable Parquet file", "re-download")


def test_damaged_mp4(exported, tmp_path, capsys):
    _, ds = exported
    key = "observation.images.top"
    _edit_info(ds, lambda i: i.update(video_path="videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4")
               or i["features"].update({key: {"dtype": "video", "shape": [48, 64, 3]}}))
    p = ds / "meta/episodes/chunk-000/file-000.parquet"
    df = pd.read_parquet(p)
    df[f"videos/{key}/chunk_index"] = 0
    df[f"videos/{key}/file_index"] = 0
    df[f"videos/{key}/from_timestamp"] = 0.0
    df.to_parquet(p, index=False)
    mp4 = ds / f"videos/{key}/chunk-000/file-000.mp4"
    mp4.parent.mkdir(parents=True)
    mp4.write_bytes(b"\x00\x00\x00\x18garbage-not-a-box" * 4)
    _refused(ds, tmp_path, capsys, str(mp4), "not an MP4 file")


def test_a_damaged_frame_of_the_last_episode_leaves_no_episode_behind(exported, tmp_path):
    """Found only while writing (after two episodes are complete): the batch removes them all."""
    _, ds = exported
    p = ds / "data/chunk-000/file-000.parquet"
    t = pq.read_table(p)
    col = t.column("observation.images.left").to_pylist()
    col[-1] = {"bytes": b"\x89PNG broken", "path": None}
    import pyarrow as pa

    t = t.set_column(t.column_names.index("observation.images.left"), "observation.images.left",
                     pa.array(col, type=t.schema.field("observation.images.left").type))
    pq.write_table(t, p)
    ws = tmp_path / "ws_in"
    with pytest.raises(LeRobotFormatError, match="not a decodable PNG/JPEG frame"):
        ingest_lerobot(ds, ws, progress=False)
    assert list((ws / "episodes").iterdir()) == []


def test_foreign_dataset_without_calibration_or_fk_is_refused(exported, tmp_path):
    _, ds = exported
    (ds / "meta/ghost/episodes.jsonl").unlink()
    _edit_info(ds, lambda i: i.pop("ghost"))
    with pytest.raises(LeRobotFormatError, match="camera 'left' has no calibration.*--calibration"):
        ingest_lerobot(ds, tmp_path / "w", progress=False)


def test_export_failing_half_way_leaves_no_dataset(tmp_path):
    """The third episode's camera differs: two episodes are written by then, and all of it goes."""
    from ghost_logs.catalog.indexer import index_workspace
    from ghost_logs.catalog.splits import create_split

    ws = Workspace(tmp_path / "ws")
    ws.episodes_dir.mkdir(parents=True)
    for i in range(3):
        write_synthetic_episode(ws.episodes_dir / f"ep{i}.mcap", seed=i, num_steps=6,
                                cameras=default_cameras(32, 24) if i == 2 else None)
    index_workspace(ws.root)
    split = create_split(ws.root, "mixed", "", val_frac=0.0)
    assert len(split.episodes) == 3  # whichever comes first sets the layout; a later one fails
    with pytest.raises(ExportError, match="camera 'left' is missing or not"):
        export_lerobot(ws.root, "mixed", tmp_path / "out", part="all", progress=False)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ws"]  # no OUT, no hidden partial folder


def test_export_refuses_an_existing_folder_and_mp4_without_pyav(exported_template, tmp_path, capsys):
    ws, _ = exported_template
    (tmp_path / "there").mkdir()
    rc = main(["export", "lerobot", "s", str(tmp_path / "there"), "-w", str(ws), "-q"])
    assert rc == 2 and "already exists" in capsys.readouterr().err
    try:
        import av  # noqa: F401
    except ModuleNotFoundError:
        rc = main(["export", "lerobot", "s", str(tmp_path / "v"), "--video", "h264", "-w", str(ws), "-q"])
        err = capsys.readouterr().err
        assert rc == 2 and "needs PyAV" in err and "--video images" in err
        assert not (tmp_path / "v").exists()
