from __future__ import annotations

import hashlib
import json
import os

import duckdb
import numpy as np
import pytest

import ghost_logs.catalog.split_manifest as manifest_mod
import ghost_logs.catalog.splits as splits_mod
from ghost_logs.catalog.annotations import annotate
from ghost_logs.catalog.indexer import index_workspace
from ghost_logs.catalog.schema import SCHEMA_VERSION
from ghost_logs.catalog.splits import (
    assign,
    check_split,
    create_split,
    list_splits,
    load_split,
    require_split,
)
from ghost_logs.errors import CatalogError, QueryError
from ghost_logs.testing.episodes import write_synthetic_episode
from ghost_logs.workspace import Workspace


@pytest.fixture
def indexed(indexed200):
    assert index_workspace(indexed200).files_read == 0  # the copied catalog is valid as is
    return indexed200


def on_disk(ws, name: str) -> tuple[dict, list[dict]]:
    """A split's header as JSON and its body's rows as DuckDB reads the Parquet file (by episode id)."""
    d = json.loads((Workspace(ws).splits_dir / f"{name}.json").read_text())
    body = Workspace(ws).splits_dir / d["body"]["file"]
    assert d["body"]["sha256"] == hashlib.sha256(body.read_bytes()).hexdigest()
    con = duckdb.connect()
    try:
        rel = con.sql("SELECT * FROM read_parquet($p) ORDER BY episode_id", params={"p": str(body)})
        cols = rel.columns
        return d, [dict(zip(cols, row, strict=True)) for row in rel.fetchall()]
    finally:
        con.close()


def test_create_freezes_ok_episodes_with_hashes_and_stratified_assignment(indexed):
    s = create_split(indexed, "robot-v1", "kind = $k", {"k": "teleop"}, val_frac=0.2, seed=3)
    d, rows = on_disk(indexed, "robot-v1")
    assert d == s.header and d["format"] == "ghost.split/2" and d["body"]["rows"] == 150
    assert rows == s.episodes == load_split(indexed, "robot-v1").episodes  # the body as DuckDB reads it
    d["episodes"] = rows
    assert d["predicate"] == "kind = $k" and d["params"] == {"k": "teleop"} and d["seed"] == 3
    assert d["counts"]["total"] == 150 and {e["kind"] for e in d["episodes"]} == {"teleop"}
    for e in d["episodes"]:
        assert len(e["sha256"]) == 64 and (indexed / e["path"]).is_file() and e["split"] in ("train", "val")
    # stratified: each task gets round(0.2 * 50) = 10 val episodes
    assert d["counts"]["by_task"] == {t: {"train": 40, "val": 10} for t in ("mug-in-bin", "plate-in-bin", "plate-on-table")}
    assert d["counts"]["by_embodiment"] == {"aloha-right": {"train": 120, "val": 30}}
    assert d["created_at"] and d["software_version"] and d["catalog"]["schema_version"] == SCHEMA_VERSION
    assert "broken" not in json.dumps(d["episodes"])  # invalid files never enter a split


def test_assignment_matches_a_plain_python_reference():
    """The column-wise assignment against the per-episode loop it replaced, on shuffled ids."""
    def reference(ids, strata, val_frac, seed):
        rng, groups, out = np.random.default_rng(seed), {}, {}
        for i, s in zip(ids, strata, strict=True):
            groups.setdefault(s, []).append(i)
        n_val = splits_mod._val_counts({s: len(g) for s, g in groups.items()}, val_frac)
        for s in sorted(groups):
            members = sorted(groups[s])
            for rank, j in enumerate(rng.permutation(len(members))):
                out[members[j]] = "val" if rank < n_val[s] else "train"
        return out

    gen = np.random.default_rng(7)
    ids = [f"{gen.integers(0, 2**40):x}-é{k}" for k in range(3000)]
    strata = [str(x) for x in gen.choice(["mug", "plate", "Z", "None", "ä"], 3000, p=[0.5, 0.3, 0.1, 0.09, 0.01])]
    for frac, seed in ((0.1, 0), (0.33, 5)):
        assert assign(ids, strata, frac, seed) == reference(ids, strata, frac, seed)
        assert assign(sorted(ids), strata, frac, seed) == reference(sorted(ids), strata, frac, seed)


def test_a_split_carries_the_sha256_of_its_file_as_written_and_as_read(indexed):
    made = create_split(indexed, "hashed", "kind = 'teleop'", val_frac=0.2, seed=1)
    path = Workspace(indexed).splits_dir / "hashed.json"
    assert made.manifest_sha256 == hashlib.sha256(path.read_bytes()).hexdigest()
    assert load_split(indexed, "hashed").manifest_sha256 == made.manifest_sha256
    # any byte of the manifest counts, even one JSON ignores: a run checks the file it trained from
    path.write_bytes(path.read_bytes() + b"\n")
    again = load_split(indexed, "hashed")
    assert again.data == made.data
    assert again.manifest_sha256 == hashlib.sha256(path.read_bytes()).hexdigest() != made.manifest_sha256


def test_assignment_is_seeded_and_depends_only_on_the_set():
    ids = [f"id{i:03d}" for i in range(100)]
    strata = ["a" if i % 3 else "b" for i in range(100)]
    a = assign(ids, strata, 0.25, seed=0)
    assert a == assign(list(reversed(ids)), list(reversed(strata)), 0.25, seed=0)
    assert a != assign(ids, strata, 0.25, seed=1)
    # the validation share is taken over the whole split, each stratum within one of its exact share
    assert sum(v == "val" for v in a.values()) == 25
    for stratum, size in (("a", 66), ("b", 34)):
        n_val = sum(a[i] == "val" for i, s in zip(ids, strata, strict=True) if s == stratum)
        assert abs(n_val - 0.25 * size) < 1
    with pytest.raises(CatalogError, match="val-frac"):
        assign(ids, strata, 1.0, seed=0)


def test_small_strata_do_not_all_round_to_an_empty_validation_set():
    ids = [f"id{i}" for i in range(8)]
    strata = ["t0", "t0", "t1", "t1", "t2", "t2", "t3", "t3"]
    a = assign(ids, strata, 0.1, seed=0)
    assert sum(v == "val" for v in a.values()) == 1  # round(0.8) over the split, not round(0.2) per task
    b = assign(ids, strata, 0.5, seed=0)
    for t in set(strata):  # every task keeps a training episode and gives one to val
        assert sorted(b[i] for i, s in zip(ids, strata, strict=True) if s == t) == ["train", "val"]
    assert assign(["only"], ["t"], 0.5, seed=0) == {"only": "train"}


def test_singleton_strata_still_give_a_validation_share():
    # ten tasks with one episode each (a real-robot collection of many small tasks): 0.2 of 10 is 2
    ids = [f"id{i}" for i in range(10)]
    a = assign(ids, [f"task{i}" for i in range(10)], 0.2, seed=3)
    assert sum(v == "val" for v in a.values()) == 2
    # mixed: the bigger strata give first and keep a training episode; singletons give only if needed
    strata = ["a", "a", "a", "b", "c", "d", "e", "f"]
    b = assign([f"x{i}" for i in range(8)], strata, 0.5, seed=0)
    assert sum(v == "val" for v in b.values()) == 4
    assert sorted(b[f"x{i}"] for i in range(3)) == ["train", "val", "val"]  # a keeps one for training


def test_create_refuses_a_stale_catalog_and_the_cli_reindexes_saying_so(indexed, capsys):
    from ghost_logs.cli.main import main

    eps = sorted(Workspace(indexed).episodes_dir.glob("ep00[0-9]*.mcap"))
    write_synthetic_episode(eps[3], num_steps=20, seed=777, overwrite=True, task="mug-in-bin")
    annotate(eps[6], 2, "reach")
    with pytest.raises(CatalogError, match=r"stale for 2 of the files.*ghost index"):
        create_split(indexed, "s", "task = 'mug-in-bin'")
    assert list_splits(indexed) == []
    capsys.readouterr()
    assert main(["split", "create", "s", "-w", str(indexed), "--where", "task = 'mug-in-bin'"]) == 0
    assert "catalog was stale for 2 file(s)" in capsys.readouterr().err
    assert check_split(indexed, "s").ok  # a fresh split always passes its check
    assert main(["split", "create", "s2", "-w", str(indexed), "--where", "true", "--no-reindex"]) == 0


def test_a_predicate_cannot_close_the_status_filter(indexed):
    with pytest.raises(QueryError, match="unbalanced"):
        create_split(indexed, "escape", "task = 'nope') OR (TRUE")
    assert not (Workspace(indexed).splits_dir / "escape.json").exists()


def test_same_query_and_seed_give_the_same_split(indexed):
    a = create_split(indexed, "a", "task = 'mug-in-bin'", seed=5)
    b = create_split(indexed, "b", "task = 'mug-in-bin'", seed=5)
    assert a.data["episodes"] == b.data["episodes"]
    c = create_split(indexed, "c", "task = 'mug-in-bin'", seed=5, stratify="source")  # a column the body lacks
    assert c.ids() == a.ids() and set(c.frame.columns) == set(a.frame.columns)


def test_split_names_are_validated(indexed):
    for bad in ("../escape", "a/b", "", ".hidden", "x" * 200, "name.json", "a\\b", "..", "sp ace"):
        with pytest.raises(CatalogError, match="not allowed"):
            create_split(indexed, bad, "true")
    assert not (indexed.parent / "escape.json").exists()


def test_existing_split_is_frozen_unless_overwrite(indexed):
    create_split(indexed, "s", "true")
    with pytest.raises(CatalogError, match="frozen"):
        create_split(indexed, "s", "true")
    create_split(indexed, "s", "kind = 'human'", overwrite=True)
    assert load_split(indexed, "s").data["counts"]["total"] == 50
    assert list_splits(indexed) == ["s"]


def test_empty_result_is_an_error(indexed):
    with pytest.raises(CatalogError, match="no ok episode matches"):
        create_split(indexed, "none", "task = 'nope'")


def test_check_fails_when_a_file_changed_vanished_or_was_reannotated(indexed):
    s = create_split(indexed, "s", "task = 'plate-in-bin'")
    assert check_split(indexed, "s").ok
    paths = [indexed / e["path"] for e in s.episodes]
    # touched but identical: still ok (hashed because mtime moved)
    st = paths[0].stat()
    os.utime(paths[0], ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))
    assert check_split(indexed, "s").ok
    write_synthetic_episode(paths[1], num_steps=20, seed=12345, overwrite=True)
    paths[2].unlink()
    annotate(paths[3], 4, "reach")
    r = check_split(indexed, "s")
    assert not r.ok and r.missing == [s.episodes[2]["path"]]
    assert dict(r.changed) == {s.episodes[1]["path"]: "content changed (sha256 differs)",
                               s.episodes[3]["path"]: "sidecars changed (sub-goal annotations or outcome/metadata)"}
    with pytest.raises(CatalogError, match="1 missing"):
        require_split(indexed, "s")


def test_check_full_hashes_even_when_size_and_mtime_match(indexed):
    s = create_split(indexed, "s", "task = 'plate-in-bin'")
    p = indexed / s.episodes[0]["path"]
    st = p.stat()
    data = bytearray(p.read_bytes())
    data[len(data) // 2] ^= 0xFF  # same size; restore the mtime to hide the edit
    p.write_bytes(bytes(data))
    os.utime(p, ns=(st.st_atime_ns, st.st_mtime_ns))
    assert check_split(indexed, "s").ok
    assert not check_split(indexed, "s", full=True).ok


def test_split_write_is_atomic(indexed, monkeypatch):
    create_split(indexed, "s", "true")
    before = (Workspace(indexed).splits_dir / "s.json").read_bytes()

    def broken_fsync(fd):  # the new text is written, then the disk fails before the rename
        raise OSError("disk full")

    monkeypatch.setattr(splits_mod.os, "fsync", broken_fsync)
    with pytest.raises(OSError):
        create_split(indexed, "s", "kind = 'human'", overwrite=True)
    assert (Workspace(indexed).splits_dir / "s.json").read_bytes() == before
    body = json.loads(before)["body"]["file"]
    assert sorted(p.name for p in Workspace(indexed).splits_dir.iterdir()) == [body, "s.json"]
    assert load_split(indexed, "s").counts["total"] == 200


def test_a_write_cut_between_body_and_header_leaves_the_old_split(indexed, monkeypatch):
    old = create_split(indexed, "s", "true")
    real = manifest_mod.atomic_write_text

    def killed(path, text):  # the new body is in place; the process dies before the header's rename
        raise KeyboardInterrupt

    monkeypatch.setattr(manifest_mod, "atomic_write_text", killed)
    with pytest.raises(KeyboardInterrupt):
        create_split(indexed, "s", "kind = 'human'", overwrite=True)
    again = load_split(indexed, "s")
    assert again.manifest_sha256 == old.manifest_sha256 and again.episodes == old.episodes
    assert len(list(Workspace(indexed).splits_dir.glob("s.*.parquet"))) == 2  # the stray new body
    monkeypatch.setattr(manifest_mod, "atomic_write_text", real)
    new = create_split(indexed, "s", "kind = 'human'", overwrite=True)  # the next write collects it
    assert sorted(p.name for p in Workspace(indexed).splits_dir.iterdir()) == [new.header["body"]["file"], "s.json"]


def test_a_body_that_does_not_match_its_header_is_refused_in_one_line(indexed):
    from ghost_logs.cli.main import main

    create_split(indexed, "s", "true")
    create_split(indexed, "t", "kind = 'human'")
    d = json.loads((Workspace(indexed).splits_dir / "s.json").read_text())
    body = Workspace(indexed).splits_dir / d["body"]["file"]
    other = next(Workspace(indexed).splits_dir.glob("t.*.parquet"))
    body.write_bytes(other.read_bytes())  # a valid body, of another split
    with pytest.raises(CatalogError, match=r"sha256 is .*its header s.json says") as exc:
        load_split(indexed, "s")
    assert "\n" not in str(exc.value) and body.name in str(exc.value)
    assert main(["split", "check", "s", "-w", str(indexed)]) == 2
    body.unlink()
    with pytest.raises(CatalogError, match=f"its body {body.name} is missing"):
        load_split(indexed, "s")
    assert load_split(indexed, "t").counts["total"] == 50


def test_load_missing_or_foreign_split(indexed):
    create_split(indexed, "real", "true")
    with pytest.raises(CatalogError, match=r"no split named 'nope' \(splits: real\)"):
        load_split(indexed, "nope")
    (Workspace(indexed).splits_dir / "foreign.json").write_text('{"hello": 1}')
    with pytest.raises(CatalogError, match="not a GHOST split"):
        load_split(indexed, "foreign")


def test_index_mirrors_splits_into_the_catalog(indexed):
    from ghost_logs.catalog.catalog import Catalog

    create_split(indexed, "s", "true", val_frac=0.5)
    index_workspace(indexed)
    with Catalog(indexed) as cat:
        row = cat.splits().row(0, named=True)
    assert row["name"] == "s" and row["num_train"] + row["num_val"] == 200 and row["predicate"] == "true"


def test_split_files_are_readable_by_others_sharing_the_workspace(indexed):
    old = os.umask(0o022)
    try:
        create_split(indexed, "shared", "true")
    finally:
        os.umask(old)
    assert (Workspace(indexed).splits_dir / "shared.json").stat().st_mode & 0o777 == 0o644
