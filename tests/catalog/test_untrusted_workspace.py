"""A workspace from someone else: links, split files, sidecars, a damaged step table and names.

Every crafted input goes through the ``ghost`` entry point, where a user meets it. What must hold:
nothing outside the workspace changes (the outside folder's tree and bytes are compared before and
after), and every refusal is one line with no traceback.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Callable
from pathlib import Path

import duckdb
import numpy as np
import polars as pl
import pytest

from ghost_logs.cli.main import main
from ghost_logs.testing.episodes import write_synthetic_episode

ESC = "\x1b[31m"


def errors(stderr: str) -> str:
    """stderr without the warnings of plugin command groups that are not installed here."""
    return "".join(ln + "\n" for ln in stderr.splitlines() if not ln.startswith("ghost: warning: command group"))


def snapshot(root: Path) -> dict[str, tuple[str, bytes | str]]:
    """Every entry under ``root``: its kind and its bytes (files) or target (links)."""
    out: dict[str, tuple[str, bytes | str]] = {}
    for dirpath, dirnames, filenames in os.walk(root):
        for name in dirnames + filenames:
            p = Path(dirpath) / name
            key = p.relative_to(root).as_posix()
            if p.is_symlink():
                out[key] = ("link", os.readlink(p))
            elif p.is_dir():
                out[key] = ("dir", b"")
            else:
                out[key] = ("file", p.read_bytes())
    return out


def ghost(capsys, *argv: str) -> tuple[int, str, str]:
    capsys.readouterr()
    rc = main(list(argv))
    got = capsys.readouterr()
    return rc, got.out, errors(got.err)


def refused(capsys, *argv: str, rc: int = 2) -> str:
    """Run a command that must refuse: exit ``rc``, one line on stderr, no traceback."""
    code, _, err = ghost(capsys, *argv)
    assert code == rc, (argv, code, err)
    assert err.strip() and err.strip().count("\n") == 0, err
    assert "Traceback" not in err and "\x1b" not in err, err
    return err


@pytest.fixture
def outside(tmp_path) -> Path:
    """A folder beside the workspace holding someone's own files, which no command may touch."""
    root = tmp_path / "outside"
    (root / "dir").mkdir(parents=True)
    write_synthetic_episode(root / "v.mcap", num_steps=12, seed=99, with_images=False)
    write_synthetic_episode(root / "dir" / "w.mcap", num_steps=12, seed=98, with_images=False)
    (root / "keep.txt").write_text("mine\n")
    (root / "dir" / "steps-000009-deadbeef.duckdb").write_bytes(b"not yours")
    return root


def episode_id(ws: Path, path_key: str) -> str:
    con = duckdb.connect(str(ws / "catalog.duckdb"), read_only=True)
    try:
        return con.execute("SELECT episode_id FROM episodes WHERE path = ?", [path_key]).fetchone()[0]
    finally:
        con.close()


# --------------------------------------------------------------------------- links and paths
def test_a_symlinked_episode_is_indexed_by_its_own_path_and_read_only(ws, outside, capsys):
    w = str(ws)
    (ws / "episodes" / "l.mcap").symlink_to(outside / "v.mcap")
    before = snapshot(outside)
    assert ghost(capsys, "index", "-w", w, "-q")[0] == 0
    con = duckdb.connect(str(ws / "catalog.duckdb"), read_only=True)
    paths = {r[0] for r in con.execute("SELECT path FROM episodes WHERE status = 'ok'").fetchall()}
    con.close()
    assert "episodes/l.mcap" in paths and not any(p.startswith("/") for p in paths)  # relative, never the target
    eid = episode_id(ws, "episodes/l.mcap")
    assert "read-only" in refused(capsys, "episodes", "rm", eid, "-w", w)
    assert "read-only" in refused(capsys, "annotate", eid, "-w", w, "--step", "2", "--label", "reach")
    assert "read-only" in refused(capsys, "episodes", "set", eid, "-w", w, "--failure")
    assert "read-only" in refused(capsys, "episodes", "mv", eid, str(ws / "episodes" / "m.mcap"), "-w", w)
    assert snapshot(outside) == before
    assert (ws / "episodes" / "l.mcap").is_symlink()
    assert not list(ws.glob("episodes/l.*.json")) and not (ws / "episodes" / "m.mcap").exists()


@pytest.mark.parametrize("dest", ["{ws}/episodes/../../x.mcap", "{ws}/episodes/.mcap", "{ws}/episodes/a\nb.mcap",
                                  "{outside}/moved.mcap", "{ws}/splits.mcap", "{ws}/episodes/{esc}.mcap"])
def test_mv_stays_inside_the_workspace_episodes(ws, outside, capsys, dest):
    w = str(ws)
    (ws / "splits").mkdir()
    before, inside = snapshot(outside), snapshot(ws)
    target = dest.format(ws=ws, outside=outside, esc=ESC)
    refused(capsys, "episodes", "mv", str(ws / "episodes" / "ep0001.mcap"), target, "-w", w)
    assert snapshot(outside) == before and snapshot(ws) == inside
    assert not (ws.parent / "x.mcap").exists()


def test_mv_to_a_relative_path_out_of_the_workspace_is_refused(ws, outside, capsys, monkeypatch):
    monkeypatch.chdir(ws / "episodes")
    before = snapshot(outside)
    refused(capsys, "episodes", "mv", "ep0001.mcap", "../../outside.mcap", "-w", str(ws))
    refused(capsys, "episodes", "mv", "ep0001.mcap", "../../outside/", "-w", str(ws))
    assert snapshot(outside) == before and (ws / "episodes" / "ep0001.mcap").is_file()
    assert not (ws.parent / "outside.mcap").exists()


def test_mv_and_rm_inside_the_workspace_still_work(ws, capsys):
    w = str(ws)
    (ws / "episodes" / "real").mkdir()
    assert ghost(capsys, "annotate", str(ws / "episodes" / "ep0001.mcap"), "-w", w, "--step", "2",
                 "--label", "reach")[0] == 0
    assert ghost(capsys, "episodes", "mv", str(ws / "episodes" / "ep0001.mcap"), str(ws / "episodes" / "real"),
                 "-w", w)[0] == 0
    assert (ws / "episodes" / "real" / "ep0001.annotations.json").is_file()
    assert ghost(capsys, "episodes", "rm", str(ws / "episodes" / "real" / "ep0001.mcap"), "-w", w)[0] == 0
    assert not list((ws / "episodes" / "real").iterdir())


# --------------------------------------------------------------------------- crafted links (held out)
def _linked_folder(ws: Path, out: Path) -> list[str]:
    (ws / "episodes" / "shared").symlink_to(out / "dir", target_is_directory=True)
    return ["episodes", "rm", str(ws / "episodes" / "shared" / "w.mcap"), "-w", str(ws)]


def _outside_path_rm(ws: Path, out: Path) -> list[str]:
    return ["episodes", "rm", str(out / "v.mcap"), "-w", str(ws)]


def _outside_path_annotate(ws: Path, out: Path) -> list[str]:
    return ["annotate", str(out / "v.mcap"), "-w", str(ws), "--step", "1", "--label", "x"]


def _outside_path_set(ws: Path, out: Path) -> list[str]:
    return ["episodes", "set", str(out / "v.mcap"), "-w", str(ws), "--success"]


def _dotdot_path_rm(ws: Path, out: Path) -> list[str]:
    return ["episodes", "rm", str(ws / "episodes" / ".." / ".." / "outside" / "v.mcap"), "-w", str(ws)]


def _sidecar_link(ws: Path, out: Path) -> list[str]:
    (ws / "episodes" / "ep0001.annotations.json").symlink_to(out / "keep.txt")
    return ["annotate", str(ws / "episodes" / "ep0001.mcap"), "-w", str(ws), "--step", "1", "--label", "x"]


def _meta_sidecar_link(ws: Path, out: Path) -> list[str]:
    (ws / "episodes" / "ep0001.meta.json").symlink_to(out / "keep.txt")
    return ["episodes", "set", str(ws / "episodes" / "ep0001.mcap"), "-w", str(ws), "--failure"]


def _rrd_link_rm(ws: Path, out: Path) -> list[str]:
    (ws / "episodes" / "ep0001.rrd").symlink_to(out / "keep.txt")
    return ["episodes", "rm", str(ws / "episodes" / "ep0001.mcap"), "-w", str(ws)]


def _lock_link(ws: Path, out: Path) -> list[str]:
    (ws / "catalog.lock").symlink_to(out / "keep.txt")  # the lock is truncated and rewritten with a pid
    return ["index", "-w", str(ws)]


def _steps_folder_link(ws: Path, out: Path) -> list[str]:
    (ws / "catalog.steps").symlink_to(out / "dir", target_is_directory=True)  # unlisted generations are deleted
    return ["index", "-w", str(ws)]


def _splits_folder_link(ws: Path, out: Path) -> list[str]:
    (ws / "splits").symlink_to(out / "dir", target_is_directory=True)
    return ["split", "create", "s", "-w", str(ws), "--where", "true"]


def _mv_into_linked_folder(ws: Path, out: Path) -> list[str]:
    (ws / "episodes" / "out").symlink_to(out / "dir", target_is_directory=True)
    return ["episodes", "mv", str(ws / "episodes" / "ep0001.mcap"), str(ws / "episodes" / "out"), "-w", str(ws)]


def _sidecar_folder_rm(ws: Path, out: Path) -> list[str]:
    (ws / "episodes" / "ep0001.meta.json").mkdir()
    return ["episodes", "rm", str(ws / "episodes" / "ep0001.mcap"), "-w", str(ws)]


CRAFTED_LINKS: dict[str, Callable[[Path, Path], list[str]]] = {
    "linked folder": _linked_folder, "outside path rm": _outside_path_rm,
    "outside path annotate": _outside_path_annotate, "outside path set": _outside_path_set,
    "dotdot path rm": _dotdot_path_rm, "sidecar link": _sidecar_link, "meta sidecar link": _meta_sidecar_link,
    "rrd link rm": _rrd_link_rm, "lock link": _lock_link, "steps folder link": _steps_folder_link,
    "splits folder link": _splits_folder_link, "mv into linked folder": _mv_into_linked_folder,
    "sidecar folder rm": _sidecar_folder_rm,
}


@pytest.mark.parametrize("case", sorted(CRAFTED_LINKS))
def test_crafted_links_change_nothing_outside(ws, outside, capsys, case):
    if case in ("splits folder link",):
        assert ghost(capsys, "index", "-w", str(ws), "-q")[0] == 0
    argv = CRAFTED_LINKS[case](ws, outside)
    before = snapshot(outside)
    refused(capsys, *argv)
    assert snapshot(outside) == before


# --------------------------------------------------------------------------- split manifests
@pytest.fixture
def split_ws(ws, capsys) -> Path:
    w = str(ws)
    assert ghost(capsys, "index", "-w", w, "-q")[0] == 0
    assert ghost(capsys, "split", "create", "good", "-w", w, "--where", "kind = 'teleop'", "--val-frac", "0.4")[0] == 0
    return ws


def _manifest(ws: Path) -> dict:
    """The good split as a ``ghost.split/1`` file would hold it (the episode list inline): the
    layout whose every field a crafted file below attacks."""
    d = json.loads((ws / "splits" / "good.json").read_text())
    body = pl.read_parquet(ws / "splits" / d.pop("body")["file"])
    return {**d, "format": "ghost.split/1", "episodes": body.to_dicts()}


def _write(ws: Path, name: str, data: object) -> None:
    (ws / "splits" / f"{name}.json").write_text(data if isinstance(data, str) else json.dumps(data))


def _edit_entry(key: str, value: object, index: int = 0) -> Callable[[dict], object]:
    def edit(d: dict) -> dict:
        d["episodes"][index][key] = value
        return d
    return edit


def _drop_entry_key(key: str) -> Callable[[dict], object]:
    def edit(d: dict) -> dict:
        del d["episodes"][0][key]
        return d
    return edit


def _set(key: str, value: object) -> Callable[[dict], object]:
    def edit(d: dict) -> dict:
        d[key] = value
        return d
    return edit


def _same_episode_twice(d: dict) -> dict:
    e = dict(d["episodes"][0])
    e["split"] = "val" if e["split"] == "train" else "train"
    d["episodes"].append(e)
    d["counts"]["total"] += 1  # a careful forger keeps the header consistent; the entries still say no
    return d


def _entry_replaced(value: object) -> Callable[[dict], object]:
    def edit(d: dict) -> dict:
        d["episodes"][0] = value
        return d
    return edit


def _moved_to_val(d: dict) -> dict:  # an entry moved by hand, header left as it was
    e = next(e for e in d["episodes"] if e["split"] == "train")
    e["split"] = "val"
    return d


def _same_path_twice(d: dict) -> dict:
    d["episodes"][1]["path"] = d["episodes"][0]["path"]
    return d


MANIFESTS: dict[str, Callable[[dict], object]] = {
    # the defects as found
    "entry without path": _drop_entry_key("path"),
    "integer entry": _entry_replaced(7),
    "null path": _edit_entry("path", None),
    "NUL in path": _edit_entry("path", "episodes/a\0b.mcap"),
    "counts is text": _set("counts", "x"),
    "episode in train and val": _same_episode_twice,
    "entry without sha256": _drop_entry_key("sha256"),
    # held out
    "sha256 not hex": _edit_entry("sha256", "z" * 64),
    "sha256 short": _edit_entry("sha256", "ab"),
    "sha256 trailing newline": _edit_entry("sha256", "a" * 64 + "\n"),
    "size as text": _edit_entry("size_bytes", "12"),
    "size negative": _edit_entry("size_bytes", -1),
    "part unknown": _edit_entry("split", "test"),
    "num_steps bool": _edit_entry("num_steps", True),
    "annotations hash int": _edit_entry("annotations_sha256", 5),
    "episode id empty": _edit_entry("episode_id", ""),
    "same path twice": _same_path_twice,
    "header counts disagree": _moved_to_val,
    "episodes a dict": _set("episodes", {"a": 1}),
    "val_frac NaN": lambda d: json.dumps(d).replace('"val_frac": 0.4', '"val_frac": NaN'),
    "val_frac above 1": _set("val_frac", 1.5),
    "seed negative": _set("seed", -1),
    "seed too big": _set("seed", 2**70),
    "params a list": _set("params", [1]),
    "top level list": lambda d: [d],
    "format other": _set("format", "ghost.split/9"),
    "size beyond 64 bits": _edit_entry("size_bytes", 2**70),
    "nested too deeply": lambda d: "[" * 100_000 + "]" * 100_000,
    "not UTF-8": lambda d: "\udcff",
    "catalog stamp text": _set("catalog", "x"),
}


@pytest.mark.parametrize("case", sorted(MANIFESTS))
def test_crafted_split_files_are_refused_in_one_line(split_ws, capsys, case):
    w = str(split_ws)
    data = MANIFESTS[case](_manifest(split_ws))
    path = split_ws / "splits" / "bad.json"
    if data == "\udcff":
        path.write_bytes(b'{"format": "ghost.split/1", "name": "\xff"}')
    else:
        _write(split_ws, "bad", data)
    for cmd in ("check", "show"):
        err = refused(capsys, "split", cmd, "bad", "-w", w)
        assert "bad.json" in err, err
    # `split list` lists the readable split and reports the unreadable one in one line
    code, out, err = ghost(capsys, "split", "list", "-w", w)
    assert code == 1 and out.startswith("good\t") and "bad" not in out
    assert err.count("\n") == 1 and "unreadable split bad" in err and "Traceback" not in err
    assert ghost(capsys, "index", "-w", w, "-q")[0] == 0  # the index mirrors it with NULLs, no crash


def test_the_dashboard_lists_a_split_with_bad_counts_as_a_problem(split_ws):
    from ghost_logs.analysis.browse import split_summaries

    _write(split_ws, "bad", _set("counts", "x")(_manifest(split_ws)))
    rows = {r["name"]: r for r in split_summaries(split_ws).to_dicts()}
    assert rows["good"]["problem"] == "" and rows["good"]["total"] == len(_manifest(split_ws)["episodes"])
    assert "bad.json: counts" in rows["bad"]["problem"] and rows["bad"]["total"] is None


def test_split_errors_name_the_field(split_ws, capsys):
    _write(split_ws, "bad", _drop_entry_key("sha256")(_manifest(split_ws)))
    assert "episodes.0.sha256: required" in refused(capsys, "split", "check", "bad", "-w", str(split_ws))
    _write(split_ws, "bad", _same_episode_twice(_manifest(split_ws)))
    assert "in train and val" in refused(capsys, "split", "check", "bad", "-w", str(split_ws))


def test_split_show_counts_the_entries(split_ws, capsys):
    d = _manifest(split_ws)
    n_train = sum(e["split"] == "train" for e in d["episodes"])
    code, out, _ = ghost(capsys, "split", "show", "good", "-w", str(split_ws))
    assert code == 0 and f"{len(d['episodes'])} episodes: {n_train} train, {len(d['episodes']) - n_train} val" in out


def test_a_split_file_written_by_an_earlier_version_loads(split_ws, capsys):
    """The layout every version so far wrote (``ghost.split/1``): a null annotation hash, counts
    per task and embodiment, and keys a later version may add are kept."""
    d = _manifest(split_ws)
    d["episodes"] = d["episodes"][:1]
    e = d["episodes"][0]
    e["split"], e["annotations_sha256"] = "train", None
    d["counts"] = {"total": 1, "train": 1, "val": 0, "by_task": {e["task"]: {"train": 1, "val": 0}},
                   "by_embodiment": {e["embodiment"]: {"train": 1, "val": 0}}}
    d["later_key"] = {"anything": 1}
    _write(split_ws, "old", d)
    code, out, _ = ghost(capsys, "split", "show", "old", "-w", str(split_ws))
    assert code == 0 and "1 episodes: 1 train, 0 val" in out


def test_split_check_does_not_open_a_fifo(split_ws, capsys):
    d = _manifest(split_ws)
    os.mkfifo(split_ws / "episodes" / "pipe.mcap")
    d["episodes"][0]["path"] = "episodes/pipe.mcap"
    _write(split_ws, "fifo", d)
    code, out, _ = ghost(capsys, "split", "check", "fifo", "-w", str(split_ws))
    assert code == 1 and "not a regular file" in out


def test_split_names_are_matched_whole(split_ws, capsys):
    before = sorted(p.name for p in (split_ws / "splits").iterdir())
    refused(capsys, "split", "create", "abc\n", "-w", str(split_ws), "--where", "true")
    assert sorted(p.name for p in (split_ws / "splits").iterdir()) == before and "good.json" in before


def _body_edit(fn: Callable[[pl.DataFrame], pl.DataFrame]) -> Callable[[dict, pl.DataFrame], tuple[dict, object]]:
    def edit(header: dict, body: pl.DataFrame) -> tuple[dict, object]:
        bad = fn(body)
        return {**header, "body": {**header["body"], "rows": bad.height}}, bad
    return edit


def _null(col: str) -> Callable[[pl.DataFrame], pl.DataFrame]:
    return lambda b: b.with_columns(pl.when(pl.int_range(pl.len()) == 0).then(None).otherwise(pl.col(col)).alias(col))


def _first(col: str, value: object) -> Callable[[pl.DataFrame], pl.DataFrame]:
    return lambda b: b.with_columns(pl.when(pl.int_range(pl.len()) == 0).then(pl.lit(value)).otherwise(pl.col(col))
                                    .alias(col))


# A forger who rewrites the body and keeps its header's hash (and counts) consistent: the rows
# are checked as strictly as a ghost.split/1 file's entries.
BODIES: dict[str, tuple[Callable[[dict, pl.DataFrame], tuple[dict, object]], str]] = {
    "sha256 not hex": (_body_edit(_first("sha256", "z" * 64)), "episodes.0.sha256: not 64 lowercase hex"),
    "NUL in path": (_body_edit(_first("path", "episodes/a\0b.mcap")), "episodes.0.path: empty or holds a NUL"),
    "null episode id": (_body_edit(_null("episode_id")), "episodes.0.episode_id: required"),
    "part unknown": (_body_edit(_first("split", "test")), "episodes.0.split: not 'train' or 'val'"),
    "negative steps": (_body_edit(_first("num_steps", -1)), "episodes.0.num_steps: negative"),
    "size as text": (_body_edit(lambda b: b.with_columns(pl.col("size_bytes").cast(pl.Utf8))),
                     "episodes.size_bytes: column is String, expected Int64"),
    "no sha256 column": (_body_edit(lambda b: b.drop("sha256")), "episodes.sha256: required column missing"),
    "same episode twice": (_body_edit(lambda b: pl.concat([b, b.head(1)])), "is listed in"),
    "rows disagree": (lambda h, b: ({**h, "body": {**h["body"], "rows": b.height + 1}}, b), "its header says"),
    "not Parquet": (lambda h, b: (h, b"PAR1 not really"), "not readable Parquet"),
    "body a path": (lambda h, b: ({**h, "body": {**h["body"], "file": "../good.0123456789abcdef.parquet"}}, b),
                    "body.file: String should match pattern"),
}


def test_crafted_split_bodies_are_refused_in_one_line(split_ws, capsys):
    w, splits = str(split_ws), split_ws / "splits"
    good = json.loads((splits / "good.json").read_text())
    body = pl.read_parquet(splits / good["body"]["file"])
    for case, (craft, message) in BODIES.items():
        header, bad = craft({**good, "name": "bad"}, body)
        if isinstance(bad, pl.DataFrame):  # written by DuckDB, not by the code under test
            out = splits / "bad.tmp.parquet"
            con = duckdb.connect()
            con.register("bad_rows", bad)
            con.execute(f"COPY (SELECT * FROM bad_rows) TO '{out}' (FORMAT parquet)")
            con.close()
            bad = out.read_bytes()
            out.unlink()
        sha = hashlib.sha256(bad).hexdigest()
        header = {**header, "body": {**header["body"], "sha256": sha}}
        if not header["body"]["file"].startswith(".."):
            header["body"]["file"] = f"bad.{sha[:16]}.parquet"
            (splits / header["body"]["file"]).write_bytes(bad)
        (splits / "bad.json").write_text(json.dumps(header))
        err = refused(capsys, "split", "check", "bad", "-w", w)
        assert "bad" in err and message in err, (case, err)
    code, out, err = ghost(capsys, "split", "list", "-w", w)
    assert code == 1 and out.startswith("good\t") and err.count("\n") == 1, (out, err)


# --------------------------------------------------------------------------- sidecars
def _annotations(*entries: object, **top: object) -> dict:
    return {"format": "ghost.annotations/1", "episode_id": "", "annotations": list(entries), **top}


def _meta(outcome: object = None, metadata: object = None, **top: object) -> dict:
    return {"format": "ghost.episode-meta/1", "episode_id": "", "outcome": outcome if outcome is not None else {},
            "metadata": metadata if metadata is not None else {}, "editor": "", "edited_at": "", **top}


ANNOTATION_SIDECARS: dict[str, object] = {
    # the defects as found
    "step 10.7": _annotations({"step": 10.7, "label": "grasp"}),
    "step true": _annotations({"step": True, "label": "grasp"}),
    "label a dict": _annotations({"step": 3, "label": {"a": 1}}),
    "label with ANSI escape": _annotations({"step": 3, "label": f"{ESC}grasp"}),
    "a folder": "folder",
    # held out
    "step as text": _annotations({"step": "3", "label": "grasp"}),
    "step negative": _annotations({"step": -1, "label": "grasp"}),
    "step twice": _annotations({"step": 3, "label": "a"}, {"step": 3, "label": "b"}),
    "unknown key": _annotations({"step": 3, "label": "a", "stepp": 4}),
    "label empty": _annotations({"step": 3, "label": ""}),
    "label newline": _annotations({"step": 3, "label": "a\nINVALID forged line"}),
    "label NUL": _annotations({"step": 3, "label": "a\0b"}),
    "annotator escape": _annotations({"step": 3, "label": "a", "annotator": "\x1b]0;title\x07"}),
    "annotations a dict": {"format": "ghost.annotations/1", "annotations": {"3": "a"}},
    "entry a list": _annotations([3, "a"]),
    "format other": {"format": "ghost.annotations/2", "annotations": []},
    "too big": _annotations(*({"step": i, "label": "x" * 100} for i in range(20_000))),
    "a FIFO": "fifo",
    "a dangling link": "dangling",
}

META_SIDECARS: dict[str, object] = {
    # the defects as found
    "success yes": _meta({"success": "yes"}),
    "success 0": _meta({"success": 0}),
    # held out
    "score text": _meta({"score": "0.5"}),
    "score above 1": _meta({"score": 2}),
    "steps_completed float": _meta({"steps_completed": 1.5}),
    "outcome a list": _meta([True]),
    "outcome unknown key": _meta({"sucess": True}),
    "task escape": _meta(metadata={"task": f"{ESC}mug"}),
    "objects not text": _meta(metadata={"objects": [1, 2]}),
    "episode id int": _meta(episode_id=5),
    "outcome null": {**_meta(), "outcome": None},
    "a folder": "folder",
}


def _place(path: Path, content: object, outside: Path) -> None:
    if content == "folder":
        path.mkdir()
    elif content == "fifo":
        os.mkfifo(path)
    elif content == "dangling":
        path.symlink_to(outside / "gone.json")
    else:
        path.write_text(json.dumps(content))


@pytest.mark.parametrize("case", sorted(ANNOTATION_SIDECARS))
def test_crafted_annotation_sidecars_are_refused(ws, outside, capsys, case):
    w, ep = str(ws), ws / "episodes" / "ep0001.mcap"
    _place(ws / "episodes" / "ep0001.annotations.json", ANNOTATION_SIDECARS[case], outside)
    before = snapshot(outside)
    refused(capsys, "annotate", str(ep), "-w", w, "--step", "1", "--label", "reach")
    code, out, _ = ghost(capsys, "index", "-w", w)
    assert code == 0 and "\x1b" not in out
    invalid = [ln for ln in out.splitlines() if ln.startswith("INVALID episodes/ep0001.mcap")]
    assert len(invalid) == 1 and "annotations.json" in invalid[0], out
    assert snapshot(outside) == before


@pytest.mark.parametrize("case", sorted(META_SIDECARS))
def test_crafted_metadata_sidecars_are_refused(ws, outside, capsys, case):
    w, ep = str(ws), ws / "episodes" / "ep0001.mcap"
    _place(ws / "episodes" / "ep0001.meta.json", META_SIDECARS[case], outside)
    refused(capsys, "episodes", "set", str(ep), "-w", w, "--score", "0.5")
    code, out, _ = ghost(capsys, "index", "-w", w)
    invalid = [ln for ln in out.splitlines() if ln.startswith("INVALID episodes/ep0001.mcap")]
    assert code == 0 and len(invalid) == 1 and "meta.json" in invalid[0], out


def test_labels_must_be_printable_when_written(ws, capsys):
    ep = str(ws / "episodes" / "ep0001.mcap")
    refused(capsys, "annotate", ep, "-w", str(ws), "--step", "1", "--label", f"{ESC}reach")
    refused(capsys, "episodes", "set", ep, "-w", str(ws), "--failure-reason", "a\nb")
    assert not list(ws.glob("episodes/ep0001.*.json"))


def test_a_recorded_label_with_escape_codes_prints_escaped(tmp_path, capsys):
    from ghost_logs.log.records import EpisodeInfo, SubGoal
    from ghost_logs.log.writer import EpisodeWriter
    from ghost_logs.testing.episodes import default_cameras

    ws = tmp_path / "w"
    (ws / "episodes").mkdir(parents=True)
    kp = np.array([[0.0, 0, 0.1], [0, 0.02, 0.1], [0, -0.02, 0.1], [0, 0, 0.08]])
    with EpisodeWriter(ws / "episodes" / "e.mcap", EpisodeInfo(kind="teleop", embodiment="aloha-right",
                                                               task="t"), cameras=default_cameras(32, 24)) as wr:
        for _ in range(4):
            wr.write_step(keypoints=kp, gripper_opening_m=0.08, gripper_closed=False,
                          action=np.concatenate([kp[3], [1, 0, 0, 0, 1, 0], [0.08]]))
        wr.write_subgoal(SubGoal(index=0, step=2, label=f"{ESC}grasp\x1b[0m", keypoints=kp))
    assert ghost(capsys, "index", "-w", str(ws), "-q")[0] == 0
    code, out, _ = ghost(capsys, "episodes", "-w", str(ws), "--table", "subgoals", "--columns", "label")
    assert code == 0 and "\x1b" not in out and "\\x1b[31mgrasp" in out


# --------------------------------------------------------------------------- a damaged step table
@pytest.mark.parametrize("damage", ["deleted", "emptied", "garbage"])
def test_a_damaged_step_table_is_named_and_repaired_by_index(ws, capsys, damage):
    w = str(ws)
    assert ghost(capsys, "index", "-w", w, "-q")[0] == 0
    code, out, _ = ghost(capsys, "episodes", "-w", w, "--table", "steps", "--format", "json", "--columns", "step")
    steps = len(json.loads(out))
    for f in (ws / "catalog.steps").iterdir():
        if damage == "deleted":
            f.unlink()
        elif damage == "emptied":
            f.write_bytes(b"")
        else:
            f.write_bytes(os.urandom(4096))
    err = refused(capsys, "episodes", "-w", w, "--table", "steps")
    assert "ghost index" in err
    code, out, _ = ghost(capsys, "index", "-w", w)
    assert code == 0 and "repaired" in out
    code, out, _ = ghost(capsys, "episodes", "-w", w, "--table", "steps", "--format", "json", "--columns", "step")
    assert code == 0 and len(json.loads(out)) == steps
    code, out, _ = ghost(capsys, "index", "-w", w)
    assert "repaired" not in out and " 9 unchanged" in out
