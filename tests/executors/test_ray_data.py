"""The catalog's Parquet export on object storage is readable by Ray Data, as by DuckDB and Polars
(tests/remote/test_s3.py): Ray Data reads the partitioned files from the S3 server on loopback
through the same fsspec filesystem, and its rows are the catalog's."""

from __future__ import annotations

from pathlib import Path

import pytest

from ghost_logs import storage
from ghost_logs.catalog.catalog import Catalog
from ghost_logs.catalog.export import export_parquet
from ghost_logs.catalog.indexer import index_workspace
from ghost_logs.testing.episodes import write_synthetic_episode
from tests.remote.conftest import bucket_url, s3  # noqa: F401 - the S3 server on loopback and a fresh bucket

pytestmark = pytest.mark.slow


def test_ray_data_reads_the_export_on_s3(ray_cluster, bucket_url: str, tmp_path: Path) -> None:  # noqa: F811
    import pyarrow.fs as pafs
    import ray.data
    from ray.data.datasource import Partitioning

    for i, task in enumerate(["mug-in-bin", "mug-in-bin", "plate-on-table"]):
        p = write_synthetic_episode(tmp_path / f"e{i}.mcap", num_steps=8, seed=i, task=task, with_images=False)
        storage.publish(Path(p), f"{bucket_url}/episodes/e{i}.mcap")
    index_workspace(bucket_url)
    out = f"{bucket_url}/export"
    export_parquet(bucket_url, out, partition_by="task")
    fs, root = storage.filesystem(out)
    ds = ray.data.read_parquet(f"{root}/episodes", filesystem=pafs.PyFileSystem(pafs.FSSpecHandler(fs)),
                               partitioning=Partitioning("hive"))
    rows = ds.select_columns(["episode_id", "num_steps", "task"]).take_all()
    with Catalog(bucket_url) as cat:
        want = cat.episodes("true", columns=["episode_id", "num_steps", "task"])
    assert sorted((r["episode_id"], r["num_steps"], r["task"]) for r in rows) == sorted(want.iter_rows())
