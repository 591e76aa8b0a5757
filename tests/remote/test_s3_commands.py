"""The episode commands on a remote workspace (moto on loopback, see conftest): doctor, annotate,
episodes set|mv|rm, and the dashboards' data on it. Each effect is checked through another route
than the command's own: the bucket listed and read with boto3, the catalog queried with DuckDB,
the doctor's findings compared with those on the same bytes as local files."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from ghost_logs import storage
from ghost_logs.testing.episodes import default_cameras, write_synthetic_episode
from tests.remote.conftest import BUCKET

pytestmark = pytest.mark.slow


def _upload(tmp_path: Path, url: str, n: int) -> list[str]:
    out = []
    for i in range(n):
        p = write_synthetic_episode(tmp_path / f"ep{i}.mcap", num_steps=8, seed=i, task="mug-in-bin",
                                    cameras=default_cameras(32, 24))
        out.append(f"{url}/episodes/ep{i}.mcap")
        storage.publish(Path(p), out[-1])
    return out


def _keys(s3, url: str) -> set[str]:
    """The object names under ``url``, listed by boto3 (not through ghost_logs.storage)."""
    import boto3

    prefix = url.removeprefix(f"s3://{BUCKET}/") + "/"
    page = boto3.client("s3", endpoint_url=s3.endpoint).list_objects_v2(Bucket=BUCKET, Prefix=prefix)
    return {o["Key"].removeprefix(prefix) for o in page.get("Contents", [])}


def _body(s3, url: str) -> bytes:
    import boto3

    key = url.removeprefix(f"s3://{BUCKET}/")
    return boto3.client("s3", endpoint_url=s3.endpoint).get_object(Bucket=BUCKET, Key=key)["Body"].read()


def _catalog(url: str, sql: str) -> list[tuple]:
    """Rows of ``sql`` on the remote workspace's local catalog file, opened by DuckDB directly."""
    import duckdb

    from ghost_logs.workspace import Workspace

    con = duckdb.connect(str(Workspace.of(url).catalog_path), read_only=True)
    try:
        return con.execute(sql).fetchall()
    finally:
        con.close()


def test_doctor_walks_a_remote_workspace_as_the_local_files(s3, bucket_url: str, tmp_path: Path,
                                                            capsys: pytest.CaptureFixture[str]) -> None:
    """``ghost doctor -w s3://…`` lists the bucket (no index needed), reports what it reports on
    the same bytes as local files, and ``--fix trim`` uploads the trimmed copy beside the original."""
    import numpy as np

    from ghost_logs.cli.main import main
    from tests.doctor.builders import EpisodeSpec, write

    def idle(pos: np.ndarray, opening: np.ndarray) -> tuple[np.ndarray, np.ndarray]:  # ROB005: idle head and tail
        def hold(x: np.ndarray) -> np.ndarray:
            return np.concatenate([np.repeat(x[:1], 60, axis=0), x, np.repeat(x[-1:], 50, axis=0)])
        return hold(pos), hold(opening)

    urls = _upload(tmp_path, bucket_url, 1)
    write(tmp_path / "idle.mcap", EpisodeSpec(positions=idle))
    storage.publish(tmp_path / "idle.mcap", f"{bucket_url}/episodes/idle.mcap")
    assert main(["doctor", "-w", bucket_url, "--format", "json", "--fail-on", "warn"]) == 1
    remote = json.loads(capsys.readouterr().out)
    main(["doctor", str(tmp_path / "ep0.mcap"), str(tmp_path / "idle.mcap"), "--format", "json"])
    local = json.loads(capsys.readouterr().out)

    def rules(report: dict, base: str) -> list[tuple]:
        return sorted((f["path"].removeprefix(base), f["rule"], f["severity"], f["message"])
                      for f in report["findings"])

    assert rules(remote, f"{bucket_url}/episodes/") == rules(local, f"{tmp_path}/")
    assert "ROB005" in {f["rule"] for f in remote["findings"]}
    assert main(["doctor", f"{bucket_url}/episodes/idle.mcap", "--fix", "trim", "--fail-on", "error"]) == 0
    assert "wrote the trimmed copy s3://" in capsys.readouterr().err
    trimmed = {k for k in _keys(s3, f"{bucket_url}/episodes") if ".trim" in k}
    assert len(trimmed) == 1 and not any(Path(urls[0]).name in k for k in trimmed)
    from ghost_logs.log.reader import EpisodeReader

    with EpisodeReader(f"{bucket_url}/episodes/{trimmed.pop()}") as r:
        assert r.num_steps == 60 and r.record.info.extra["trimmed_from"]
    assert main(["doctor", f"{bucket_url}/nothing-here"]) == 2  # a prefix with no episode: one usage line
    assert "no .mcap episode object" in capsys.readouterr().err


def test_annotate_and_set_write_sidecars_beside_the_remote_episode(s3, bucket_url: str, tmp_path: Path,
                                                                  capsys: pytest.CaptureFixture[str]) -> None:
    from ghost_logs.catalog.indexer import index_workspace
    from ghost_logs.catalog.splits import check_split, create_split
    from ghost_logs.cli.main import main

    (url,) = _upload(tmp_path, bucket_url, 1)
    index_workspace(bucket_url)
    create_split(bucket_url, "before", "true", val_frac=0.0)
    assert main(["annotate", url, "--step", "3", "--label", "grasp", "-w", bucket_url]) == 0
    assert main(["episodes", "set", url, "--failure", "--task", "mug-on-table", "-w", bucket_url]) == 0
    assert _keys(s3, f"{bucket_url}/episodes") == {"ep0.mcap", "ep0.annotations.json", "ep0.meta.json"}
    ann = json.loads(_body(s3, f"{bucket_url}/episodes/ep0.annotations.json"))
    assert [(a["step"], a["label"]) for a in ann["annotations"]] == [(3, "grasp")]
    meta = json.loads(_body(s3, f"{bucket_url}/episodes/ep0.meta.json"))
    assert meta["outcome"] == {"success": False} and meta["metadata"] == {"task": "mug-on-table"}
    assert not check_split(bucket_url, "before").ok  # the sidecars changed what the split froze

    report = index_workspace(bucket_url)
    assert report.updated == [url]
    assert _catalog(bucket_url, "SELECT task, success FROM episodes") == [("mug-on-table", False)]
    assert _catalog(bucket_url, "SELECT step, label, origin FROM subgoals WHERE source = 'annotation'") == \
        [(3, "grasp", "sidecar")]
    again = index_workspace(bucket_url)  # the listing's ETags stand for the sidecars: nothing re-read
    assert (again.files_read, again.unchanged) == (0, 1)
    capsys.readouterr()
    assert main(["annotate", url, "--step", "2", "--label", "x", "-w", str(tmp_path / "ws")]) == 2  # a local workspace
    err = capsys.readouterr().err
    assert "not an object under" in err and err.count("\n") == 1


def test_mv_and_rm_carry_sidecars_and_the_catalog_follows(s3, bucket_url: str, tmp_path: Path,
                                                         capsys: pytest.CaptureFixture[str]) -> None:
    from ghost_logs.catalog.indexer import index_workspace
    from ghost_logs.cli.main import main

    urls = _upload(tmp_path, bucket_url, 2)
    assert main(["annotate", urls[0], "--step", "2", "--label", "grasp", "-w", bucket_url]) == 0
    assert main(["logs", "view", urls[0], "--no-images"]) == 0  # the .rrd goes beside the object
    index_workspace(bucket_url)
    (eid,) = _catalog(bucket_url, f"SELECT episode_id FROM episodes WHERE path = '{urls[0]}'")[0]
    new = f"{bucket_url}/episodes/moved/renamed.mcap"
    assert main(["episodes", "mv", urls[0], new, "-w", bucket_url]) == 0
    moved = {"moved/renamed.mcap", "moved/renamed.annotations.json", "moved/renamed.rrd"}
    assert _keys(s3, f"{bucket_url}/episodes") == {"ep1.mcap", *moved}
    assert _body(s3, new) == (tmp_path / "ep0.mcap").read_bytes()
    assert main(["episodes", "rm", urls[1], "-w", bucket_url]) == 0
    assert _keys(s3, f"{bucket_url}/episodes") == moved
    index_workspace(bucket_url)
    assert _catalog(bucket_url, "SELECT path, episode_id, status FROM episodes") == [(new, eid, "ok")]
    assert _catalog(bucket_url, "SELECT label FROM subgoals WHERE source = 'annotation'") == [("grasp",)]
    assert "moved" in capsys.readouterr().out
    (tmp_path / "stray.meta.json").write_text("{}")
    stray = f"{bucket_url}/episodes/gone.meta.json"  # a sidecar whose episode is not there
    storage.publish(tmp_path / "stray.meta.json", stray)
    assert index_workspace(bucket_url).orphaned == [stray]


def test_mv_refused_or_cut_off_leaves_the_old_name_whole(s3, bucket_url: str, tmp_path: Path,
                                                        monkeypatch: pytest.MonkeyPatch) -> None:
    from ghost_logs.catalog.annotations import annotate
    from ghost_logs.catalog.files import move_episode
    from ghost_logs.errors import CatalogError

    urls = _upload(tmp_path, bucket_url, 2)
    annotate(urls[0], 2, "grasp", workspace=bucket_url)
    before = _keys(s3, f"{bucket_url}/episodes")
    with pytest.raises(CatalogError, match="already exist") as err:  # the destination is taken
        move_episode(urls[0], urls[1], workspace=bucket_url)
    assert "\n" not in str(err.value) and _keys(s3, f"{bucket_url}/episodes") == before

    real = storage.copy_object
    calls: list[str] = []

    def cut_off(src: str, dst: str) -> None:  # the server goes away after the episode's copy
        calls.append(dst)
        if len(calls) == 2:
            s3.stop()
        real(src, dst)

    monkeypatch.setattr(storage, "copy_object", cut_off)
    try:
        with pytest.raises(storage.StorageError) as err:
            move_episode(urls[0], f"{bucket_url}/episodes/new.mcap", workspace=bucket_url)
    finally:
        s3.start()
    msg = str(err.value)
    assert "\n" not in msg and f"nothing was moved, {urls[0]} is unchanged" in msg
    assert f"{bucket_url}/episodes/new.mcap" in msg  # the copy it could not remove is named
    left = _keys(s3, f"{bucket_url}/episodes")
    assert left - before == {"new.mcap"}  # the named leftover, and every old object still there
    assert _body(s3, urls[0]) == (tmp_path / "ep0.mcap").read_bytes()

    monkeypatch.setattr(storage, "copy_object", real)
    storage.delete(f"{bucket_url}/episodes/new.mcap")

    def refused(url: str) -> None:  # every copy made, then the old name cannot be deleted
        raise storage.StorageError(f"{url}: deleting failed (AccessDenied)")

    monkeypatch.setattr(storage, "delete", refused)
    with pytest.raises(storage.StorageError) as err:
        move_episode(urls[0], f"{bucket_url}/episodes/new.mcap", workspace=bucket_url)
    msg = str(err.value)
    assert "\n" not in msg and "new.mcap is complete with its sidecars" in msg and "both names hold" in msg
    assert _keys(s3, f"{bucket_url}/episodes") == before | {"new.mcap", "new.annotations.json"}
    assert _body(s3, f"{bucket_url}/episodes/new.mcap") == _body(s3, urls[0])


def test_dashboard_data_on_a_remote_workspace(s3, bucket_url: str, tmp_path: Path,
                                              monkeypatch: pytest.MonkeyPatch) -> None:
    """What the Episodes page loads — the context's workspace, the episode table, one step's
    images — on an s3:// workspace: catalog from the local cache, frames from the bucket."""
    import numpy as np

    from dashboards import episodes as page
    from dashboards import frames
    from dashboards.context import cached_view, catalog_version, workspace
    from ghost_logs.analysis import browse
    from ghost_logs.analysis.episode_view import Overlays
    from ghost_logs.catalog.indexer import index_workspace
    from ghost_logs.log.reader import EpisodeReader

    urls = _upload(tmp_path, bucket_url, 2)
    index_workspace(bucket_url)
    monkeypatch.setattr("sys.argv", ["app.py", "--workspace", bucket_url])  # as `ghost dashboard -w URL` starts it
    ws = workspace()
    assert ws.remote == bucket_url and ws.name == bucket_url
    version = catalog_version(ws)
    table = page._table(ws.name, version, browse.EpisodeFilter())  # the page's cached data functions
    assert sorted(table["path"].to_list()) == urls
    view = cached_view(ws.name, version, table.filter(table["path"] == urls[1])["episode_id"][0])
    try:
        assert view.path == urls[1]
        plain = Overlays(keypoints=False, subgoal=False, heatmap=False, gmm=False, display_width_px=1)  # raw pixels
        got = {f.camera: f.rgb for f in view.frames(3, plain)}
        strip, tiles, _ = frames.compose(ws.name, version, view, None, 3, plain)  # what playback fetches
        assert strip[:2] == b"\xff\xd8" and len(tiles) >= len(got)  # a JPEG of every image of the step
    finally:
        cached_view.clear()
        page._table.clear()
    with EpisodeReader(tmp_path / "ep1.mcap") as r:  # the same step decoded from the local file
        want = r.step(3).color
    assert got and set(got) == set(want)
    for cam, rgb in want.items():
        assert np.array_equal(got[cam], rgb)


def test_an_import_into_a_remote_workspace_is_uploaded(s3, bucket_url: str, tmp_path: Path) -> None:
    """What every importer writes through (``OutputBatch``): written locally, uploaded whole, the local
    copy dropped; a name the bucket holds is refused before any work."""
    from ghost_logs.errors import IngestError
    from ghost_logs.ingest.common import OutputBatch
    from ghost_logs.workspace import Workspace

    batch = OutputBatch.for_workspace(bucket_url)
    with batch:
        tmp = batch.reserve("imported")
        write_synthetic_episode(tmp, num_steps=4, seed=3, cameras=default_cameras(32, 24))
        want = tmp.read_bytes()
    url = f"{bucket_url}/episodes/imported.mcap"
    assert batch.written == [url] and _body(s3, url) == want
    assert not list(Workspace.of(bucket_url).episodes_dir.rglob("*.mcap"))  # nothing left in the cache folder
    with pytest.raises(IngestError, match="already exists"):
        OutputBatch.for_workspace(bucket_url).check_free(["imported"])
    def drop(_local, url, *_a, **_k):
        raise storage.failure(url, "uploading", OSError("reset"))

    with pytest.MonkeyPatch.context() as m:  # an upload that fails leaves the episode in the cache folder
        m.setattr(storage, "_put", drop)
        with pytest.raises(storage.StorageError), OutputBatch.for_workspace(bucket_url) as b:
            write_synthetic_episode(b.reserve("second"), num_steps=4, seed=4, cameras=default_cameras(32, 24))
    left = Workspace.of(bucket_url).episodes_dir / "second.mcap"
    assert left.is_file() and not _keys(s3, f"{bucket_url}/episodes") & {"second.mcap"}
    with pytest.raises(IngestError, match=f"{left} is left in the local cache .* does not exist.*delete it"):
        OutputBatch.for_workspace(bucket_url).check_free(["second"])  # the local leftover named, not the URL
    left.unlink()


def test_lerobot_export_to_a_prefix_uploads_the_local_layout(s3, bucket_url: str, tmp_path: Path) -> None:
    from ghost_logs.catalog.indexer import index_workspace
    from ghost_logs.catalog.splits import create_split
    from ghost_logs.interop.lerobot.export import export_lerobot
    from ghost_logs.interop.lerobot.layout import ExportError

    _upload(tmp_path, bucket_url, 2)
    index_workspace(bucket_url)
    create_split(bucket_url, "s", "true", val_frac=0.0)
    out = f"{bucket_url}/datasets/s"
    r = export_lerobot(bucket_url, "s", out, part="all", video="images", progress=False)
    export_lerobot(bucket_url, "s", tmp_path / "ds", part="all", video="images", progress=False)
    local = {p.relative_to(tmp_path / "ds").as_posix() for p in (tmp_path / "ds").rglob("*") if p.is_file()}
    assert r.out == out and _keys(s3, out) == local and r.episodes == 2
    assert _body(s3, f"{out}/meta/info.json") == (tmp_path / "ds" / "meta" / "info.json").read_bytes()
    with pytest.raises(ExportError, match="already holds objects"):
        export_lerobot(bucket_url, "s", out, part="all", video="images", progress=False)
    out2, real_put, calls = f"{bucket_url}/datasets/s2", storage._put, []

    def fail_third(local, url, *a, **k):  # the link drops after two objects went up
        calls.append(url)
        if len(calls) == 3:
            raise storage.failure(url, "uploading", ConnectionError("reset"))
        return real_put(local, url, *a, **k)

    with pytest.MonkeyPatch.context() as m:
        m.setattr(storage, "_put", fail_third)
        with pytest.raises(ExportError, match="were deleted, so .* can be used again; the exported dataset is kept at") as e:
            export_lerobot(bucket_url, "s", out2, part="all", video="images", progress=False)
    assert _keys(s3, out2) == set() and not calls[0].endswith("meta/info.json")
    kept = Path(str(e.value).rsplit("kept at ", 1)[1].split(" (")[0])
    assert {p.relative_to(kept).as_posix() for p in kept.rglob("*") if p.is_file()} == local
    shutil.rmtree(kept.parent)
    order = []
    with pytest.MonkeyPatch.context() as m:
        m.setattr(storage, "_put", lambda local, url, *a, **k: (order.append(url), real_put(local, url, *a, **k))[1])
        export_lerobot(bucket_url, "s", out2, part="all", video="images", progress=False)  # the retry is not refused
    assert _keys(s3, out2) == local and order[-1] == f"{out2}/meta/info.json"  # the completion marker last
