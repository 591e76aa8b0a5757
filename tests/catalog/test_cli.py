from __future__ import annotations

import argparse
import csv
import io
import json

import duckdb
import pytest

from ghost_logs.catalog.schema import QUERYABLE_TABLES
from ghost_logs.catalog.splits import load_split
from ghost_logs.cli.catalog import parse_params
from ghost_logs.cli.main import build_parser, main
from ghost_logs.workspace import Workspace


def errors(stderr: str) -> str:
    """stderr without the warnings of plugin command groups that are not installed here."""
    return "".join(ln + "\n" for ln in stderr.splitlines() if not ln.startswith("ghost: warning: command group"))


def test_index_episodes_split_annotate_from_the_command_line(ws, capsys):
    w = str(ws)
    assert main(["index", "--workspace", w]) == 0
    assert "9 added" in capsys.readouterr().out
    assert main(["episodes", "-w", w, "--where", "kind = $k AND num_steps >= $n", "--param", "k=teleop",
                 "--param", "n=10", "--format", "json", "--columns", "path,kind,num_steps"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert len(rows) == 6 and {r["kind"] for r in rows} == {"teleop"}
    assert main(["episodes", "-w", w, "--table", "steps", "--where", "step = 0", "--format", "csv",
                 "--columns", "episode_id,step,keypoints_m"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert lines[0] == "episode_id,step,keypoints_m" and len(lines) == 10
    assert main(["episodes", "-w", w]) == 0 and "episodes/ep0000.mcap" in capsys.readouterr().out

    assert main(["split", "create", "t1", "-w", w, "--where", "task = $t", "--param", "t=mug-in-bin",
                 "--val-frac", "0.34", "--seed", "1"]) == 0
    assert "t1.json" in capsys.readouterr().out
    assert main(["split", "list", "-w", w]) == 0 and capsys.readouterr().out.startswith("t1\t")
    assert main(["split", "show", "t1", "-w", w]) == 0 and "mug-in-bin" in capsys.readouterr().out
    assert main(["split", "check", "t1", "-w", w]) == 0 and "unchanged" in capsys.readouterr().out

    ep = load_split(ws, "t1").episodes[0]
    assert main(["annotate", ep["episode_id"], "-w", w, "--step", "2", "--label", "reach"]) == 0
    assert "annotations.json" in capsys.readouterr().out
    assert main(["split", "check", "t1", "-w", w]) == 1 and "sidecars changed" in capsys.readouterr().out


def test_errors_are_one_line_with_status_2(ws, capsys):
    w = str(ws)
    assert main(["episodes", "-w", w]) == 2
    assert errors(capsys.readouterr().err).strip().count("\n") == 0
    main(["index", "-w", w])
    capsys.readouterr()
    for argv in (
        ["episodes", "-w", w, "--where", "1=1; DROP TABLE episodes"],
        ["episodes", "-w", w, "--where", "x IN (SELECT * FROM read_csv('/etc/passwd'))"],
        ["split", "create", "../../etc", "-w", w, "--where", "true"],
        ["split", "show", "nope", "-w", w],
        ["annotate", str(Workspace(ws).episodes_dir / "ep0001.mcap"), "-w", w, "--step", "999", "--label", "x"],
        ["episodes", "-w", w, "--where", "task = $t", "--param", "no-equals-sign"],
    ):
        assert main(argv) == 2, argv
        err = errors(capsys.readouterr().err)
        assert err.startswith("ghost: error: ") and err.strip().count("\n") == 0, err


def test_param_values_are_json_when_they_parse():
    assert parse_params(["a=3", "b=0.5", "c=true", "d=mug-in-bin", 'e="7"']) == {
        "a": 3, "b": 0.5, "c": True, "d": "mug-in-bin", "e": "7"}


# --------------------------------------------------------------------------- item 5: the CLI a user meets
@pytest.fixture
def indexed_ws(ws):
    assert main(["index", "-w", str(ws), "-q"]) == 0
    assert main(["split", "create", "all", "-w", str(ws), "--where", "true"]) == 0
    assert main(["index", "-w", str(ws), "-q"]) == 0  # mirrors the split into the splits table
    return ws


@pytest.mark.parametrize("table", QUERYABLE_TABLES)
def test_every_table_prints_in_every_format(indexed_ws, capsys, table):
    w = str(indexed_ws)
    capsys.readouterr()
    con = duckdb.connect(str(Workspace(indexed_ws).catalog_path), read_only=True)
    n = con.execute(f"SELECT count(*) FROM {table}" if table != "steps" else  # steps live in generation files
                    "SELECT sum(num_steps) FROM episodes").fetchone()[0]
    for fmt in ("table", "csv", "json"):
        assert main(["episodes", "-w", w, "--table", table, "--format", fmt]) == 0, (table, fmt)
        out = capsys.readouterr().out
        if fmt == "table":
            assert out.strip().endswith(f"({n} rows)")
        elif fmt == "csv":
            assert len(list(csv.reader(io.StringIO(out)))) == n + 1
        else:
            assert len(json.loads(out)) == n


def test_ghost_workspace_is_honoured(ws, capsys, monkeypatch, tmp_path):
    monkeypatch.setenv("GHOST_WORKSPACE", str(ws))
    monkeypatch.chdir(tmp_path)
    assert main(["index", "-q"]) == 0 and "9 added" in capsys.readouterr().out
    assert main(["episodes", "--format", "json", "--columns", "path"]) == 0
    assert len(json.loads(capsys.readouterr().out)) == 9
    assert main(["stats"]) == 0 and "mug-in-bin" in capsys.readouterr().out
    assert main(["logs", "synth", "--episodes", "1", "--steps", "5", "-q"]) == 0
    assert (Workspace(ws).episodes_dir / "synthetic-00000.mcap").is_file()


def _commands(parser: argparse.ArgumentParser, path: tuple[str, ...] = ()):
    yield path, parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from _commands(sub, (*path, name))


def test_every_flag_has_help_and_workspace_commands_take_w_and_q():
    progress = {("index",), ("logs", "check"), ("logs", "synth"), ("split", "list"), ("ingest", "rosbag"),
                ("ingest", "aloha-hdf5"), ("ingest", "human-video")}
    seen = set()
    for path, p in _commands(build_parser()):
        if path and path[0] not in ("logs", "index", "episodes", "stats", "split", "catalog", "annotate", "ingest"):
            continue  # plugin groups are tested by their packages
        flags = {s for a in p._actions for s in a.option_strings}
        for a in p._actions:
            if not isinstance(a, argparse._SubParsersAction | argparse._HelpAction):
                assert a.help, (path, a.dest)
        if "--workspace" in flags:
            assert "-w" in flags, path
        if path in progress:
            assert {"-q", "--quiet"} <= flags, path
        seen.add(path)
    assert progress <= seen


def test_version(capsys):
    with pytest.raises(SystemExit) as e:
        main(["--version"])
    assert e.value.code == 0 and capsys.readouterr().out.startswith("ghost ")


def test_unknown_column_lists_the_valid_ones(indexed_ws, capsys):
    w = str(indexed_ws)
    assert main(["episodes", "-w", w, "--columns", "path,tsak"]) == 2
    err = errors(capsys.readouterr().err)
    assert "'tsak'" in err and "task" in err and "num_steps" in err
    assert main(["episodes", "-w", w, "--where", "tsak = 'x'"]) == 2
    err = errors(capsys.readouterr().err)
    assert "tsak" in err and "columns of 'episodes' are:" in err and "embodiment" in err


def test_split_list_on_a_missing_workspace_is_an_error(tmp_path, capsys):
    assert main(["split", "list", "-w", str(tmp_path / "nope")]) == 2
    assert "does not exist" in capsys.readouterr().err


# --------------------------------------------------------------------------- item 6
def test_stats_counts_per_task_within_the_sandbox(indexed_ws, capsys):
    w = str(indexed_ws)
    assert main(["stats", "-w", w, "--format", "json", "--where", "kind = $k", "--param", "k=teleop"]) == 0
    rows = {r["task"]: r for r in json.loads(capsys.readouterr().out)}
    con = duckdb.connect(str(Workspace(indexed_ws).catalog_path), read_only=True)
    ref = con.execute("SELECT task, count(*), count(success), sum(CASE WHEN success THEN 1 ELSE 0 END) "
                      "FROM episodes WHERE kind = 'teleop' GROUP BY task").fetchall()
    assert len(rows) == len(ref) > 1
    for task, n, with_outcome, wins in ref:
        r = rows[task]
        assert (r["episodes"], r["with_outcome"], r["successes"]) == (n, with_outcome, wins)
        assert r["success_rate"] == pytest.approx(wins / with_outcome)
    for bad in (["--where", "true) GROUP BY task --"], ["--where", "x IN (SELECT * FROM read_csv('/etc/passwd'))"],
                ["--by", "task; DROP TABLE episodes"]):
        assert main(["stats", "-w", w, *bad]) == 2, bad
        capsys.readouterr()


def test_logs_view_never_destroys_its_input(indexed_ws, tmp_path, capsys):
    ep = Workspace(indexed_ws).episodes_dir / "ep0001.mcap"
    before = ep.read_bytes()
    for argv in (["--rrd", str(ep)], ["--rrd", str(tmp_path / "no" / "such" / "x.rrd")], ["--every", "0"]):
        with pytest.raises(SystemExit) if argv[0] == "--every" else _nothing():
            assert main(["logs", "view", str(ep), *argv]) == 2, argv
        assert ep.read_bytes() == before
        err = errors(capsys.readouterr().err)
        assert err.startswith(("ghost: error", "usage")) and "Traceback" not in err


class _nothing:
    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False


def test_logs_check_on_a_folder(indexed_ws, capsys):
    (Workspace(indexed_ws).episodes_dir / "sub").mkdir()
    (Workspace(indexed_ws).episodes_dir / "sub" / "bad.mcap").write_bytes(b"junk")
    assert main(["logs", "check", str(Workspace(indexed_ws).episodes_dir), "-q"]) == 1
    out, err = capsys.readouterr()
    assert "bad.mcap" in out and "1 of 10 files invalid" in err


def test_rm_and_mv_carry_sidecars_and_index_reports_orphans(indexed_ws, capsys):
    w, eps = str(indexed_ws), Workspace(indexed_ws).episodes_dir
    assert main(["annotate", str(eps / "ep0001.mcap"), "-w", w, "--step", "3", "--label", "reach"]) == 0
    assert main(["episodes", "set", str(eps / "ep0001.mcap"), "-w", w, "--failure", "--failure-reason", "slip"]) == 0
    (eps / "ep0001.rrd").write_bytes(b"rrd")
    (eps / "moved").mkdir()
    assert main(["episodes", "mv", str(eps / "ep0001.mcap"), str(eps / "moved" / "renamed.mcap"), "-w", w]) == 0
    assert sorted(p.name for p in (eps / "moved").iterdir()) == [
        "renamed.annotations.json", "renamed.mcap", "renamed.meta.json", "renamed.rrd"]
    assert not any(eps.glob("ep0001.*"))
    capsys.readouterr()
    assert main(["split", "check", "all", "-w", w]) == 1
    assert main(["index", "-w", w, "-q"]) == 0
    capsys.readouterr()
    assert main(["split", "check", "all", "-w", w]) == 1
    assert "ep0001.mcap: moved to episodes/moved/renamed.mcap" in capsys.readouterr().out
    with duckdb.connect(str(Workspace(indexed_ws).catalog_path), read_only=True) as con:
        row = con.execute("SELECT success, failure_reason, num_subgoals FROM episodes WHERE path LIKE '%renamed%'").fetchone()
    assert row[:2] == (False, "slip")  # the sidecars came along

    # deleting by hand orphans the sidecars: the indexer says so
    assert main(["annotate", str(eps / "ep0002.mcap"), "-w", w, "--step", "3", "--label", "reach"]) == 0
    (eps / "ep0002.mcap").unlink()
    capsys.readouterr()
    assert main(["index", "-w", w]) == 0
    out = capsys.readouterr().out
    assert "ORPHANED episodes/ep0002.annotations.json" in out and "1 sidecar(s) without their episode" in out
    # `episodes rm` takes everything with it
    (eps / "ep0003.rrd").write_bytes(b"rrd")
    assert main(["annotate", str(eps / "ep0003.mcap"), "-w", w, "--step", "3", "--label", "reach"]) == 0
    assert main(["episodes", "rm", str(eps / "ep0003.mcap"), "-w", w]) == 0
    assert not any(eps.glob("ep0003.*"))


def test_outcome_correction_survives_a_full_reindex(indexed_ws, capsys):
    w, ep = str(indexed_ws), Workspace(indexed_ws).episodes_dir / "ep0004.mcap"
    before = ep.read_bytes()
    eid = next(e["episode_id"] for e in load_split(indexed_ws, "all").episodes if e["path"].endswith("ep0004.mcap"))
    assert main(["episodes", "-w", w, "set", eid, "--success", "--score", "0.75", "--task", "plate-in-bin",
                 "--editor", "qa"]) == 0
    assert ep.read_bytes() == before  # the recording is never rewritten
    for full in ([], ["--full"]):
        assert main(["index", "-w", w, "-q", *full]) == 0
        with duckdb.connect(str(Workspace(indexed_ws).catalog_path), read_only=True) as con:
            assert con.execute("SELECT success, score, task FROM episodes WHERE episode_id = ?", [eid]).fetchone() == (
                True, 0.75, "plate-in-bin")
    assert main(["episodes", "set", str(ep), "-w", w, "--score", "2"]) == 2
    assert "score" in errors(capsys.readouterr().err)


def test_full_reindex_reports_external_paths_it_drops(ws, tmp_path, capsys):
    ext = tmp_path / "external"
    ext.mkdir()
    (Workspace(ws).episodes_dir / "ep0005.mcap").rename(ext / "ext.mcap")
    w = str(ws)
    assert main(["index", "-w", w, str(ext), "-q"]) == 0
    assert main(["index", "-w", w, "--full", "-q"]) == 0  # a rebuild keeps externally indexed files
    with duckdb.connect(str(Workspace(ws).catalog_path), read_only=True) as con:
        assert con.execute("SELECT count(*) FROM episodes WHERE path LIKE '%ext.mcap'").fetchone()[0] == 1
    (ext / "ext.mcap").unlink()
    capsys.readouterr()
    assert main(["index", "-w", w, "--full", "-q"]) == 0
    assert "1 removed" in capsys.readouterr().out


def test_summaries_run_within_the_query_bounds(tmp_path):
    from ghost_logs.catalog.bounds import QueryLimits
    from ghost_logs.catalog.catalog import Catalog
    from ghost_logs.errors import QueryError
    from ghost_logs.testing.catalog import synthetic_catalog

    synthetic_catalog(tmp_path, 40, seed=2)
    slow = ("(SELECT count(*) FROM episodes a, episodes b, episodes c, episodes d, episodes e, episodes f "
            "WHERE a.num_steps + b.num_steps + c.num_steps + d.num_steps + e.num_steps + f.num_steps >= 0) > 0")
    with Catalog(tmp_path, limits=QueryLimits(timeout_s=0.5)) as cat:
        with pytest.raises(QueryError, match=r"summary of 'episodes'.*time bound of 0.5 s"):
            cat.summary("task", slow)
        assert cat.summary("task").height > 1  # usable afterwards
    with Catalog(tmp_path, limits=QueryLimits(max_rows=3)) as cat:
        with pytest.raises(QueryError, match="more than 3 groups"):
            cat.summary("path")
        with pytest.raises(QueryError, match="would build"):  # the static bounds of a predicate apply too
            cat.summary("task", "length(repeat(task, 100000000)) > 0")


def test_a_plugin_that_fails_to_load_warns_and_a_missing_one_is_silent(monkeypatch, capsys):
    from importlib.metadata import EntryPoint

    import ghost_logs.cli.main as cli_main

    eps = [EntryPoint("absent", "package_not_installed_here.cli:register", "ghost.commands"),
           EntryPoint("broken", "ghost_logs.cli.common:no_such_register", "ghost.commands")]
    monkeypatch.setattr(cli_main, "entry_points", lambda group: eps)
    assert main(["split", "list", "-w", "/nonexistent-ws"]) == 2  # the built-in commands still work
    err = capsys.readouterr().err
    assert "'broken'" in err and "failed to load" in err and "absent" not in err


# --------------------------------------------------------------------------- the first hour: items 9 and 10
@pytest.mark.parametrize("where", ["task = mug-in-bin", 'task = "mug-in-bin"', "task = plate-on-table AND success"])
def test_a_text_value_without_single_quotes_gets_the_fixed_predicate(indexed_ws, capsys, where):
    w = str(indexed_ws)
    for cmd in (["episodes"], ["stats"], ["split", "create", "s"]):
        assert main([*cmd, "-w", w, "--where", where]) == 2, cmd
        err = errors(capsys.readouterr().err)
        assert err.count("\n") == 1 and "SQL strings take single quotes: " in err, err
        fixed = err.split("SQL strings take single quotes: ")[1].strip()
        # the suggested predicate is the one that works
        assert main(["episodes", "-w", w, "--where", fixed, "--format", "json"]) == 0
        rows = json.loads(capsys.readouterr().out)
        assert rows and {r["task"] for r in rows} == {where.split("=")[1].split()[0].strip('"')}


def test_a_valid_subtraction_gets_no_quote_hint(indexed_ws, capsys):
    assert main(["episodes", "-w", str(indexed_ws), "--where", "num_steps-1 > nosuch"]) == 2
    err = errors(capsys.readouterr().err)
    assert "nosuch" in err and "single quotes" not in err


def test_stats_of_a_table_without_a_task_column_groups_by_the_episodes_task(indexed_ws, capsys):
    w = str(indexed_ws)
    assert main(["stats", "-w", w, "--table", "subgoals", "--format", "json"]) == 0
    rows = {r["task"]: r for r in json.loads(capsys.readouterr().out)}
    con = duckdb.connect(str(Workspace(indexed_ws).catalog_path), read_only=True)
    ref = con.execute("SELECT e.task, count(*), count(DISTINCT s.episode_id) FROM subgoals s "
                      "JOIN episodes e USING (episode_id) GROUP BY e.task").fetchall()
    assert len(ref) > 1 and {t: (r["rows"], r["episodes"]) for t, r in rows.items()} == {
        t: (n, e) for t, n, e in ref}
    # a table with neither a task nor an episode id: one total row
    assert main(["stats", "-w", w, "--table", "splits", "--format", "json"]) == 0
    assert len(json.loads(capsys.readouterr().out)) == 1
    assert main(["stats", "-w", w, "--table", "subgoals", "--by", "nosuch"]) == 2
    assert "nosuch" in errors(capsys.readouterr().err)


def test_mv_into_a_new_folder_creates_it_inside_the_workspace_only(indexed_ws, tmp_path, capsys):
    w, eps = str(indexed_ws), Workspace(indexed_ws).episodes_dir
    assert main(["annotate", str(eps / "ep0001.mcap"), "-w", w, "--step", "3", "--label", "reach"]) == 0
    assert main(["episodes", "mv", str(eps / "ep0001.mcap"), str(eps / "real") + "/", "-w", w]) == 0
    assert sorted(p.name for p in (eps / "real").iterdir()) == ["ep0001.annotations.json", "ep0001.mcap"]
    assert main(["episodes", "mv", str(eps / "ep0002.mcap"), str(eps / "a" / "b" / "two.mcap"), "-w", w]) == 0
    assert (eps / "a" / "b" / "two.mcap").is_file() and not (eps / "ep0002.mcap").exists()
    capsys.readouterr()
    # a folder that would leave episodes/ is refused, and nothing is created on the way
    for dest in (str(tmp_path / "outside") + "/", str(eps / "new" / ".." / ".." / ".." / "escape") + "/"):
        assert main(["episodes", "mv", str(eps / "ep0003.mcap"), dest, "-w", w]) == 2, dest
        assert "outside" in errors(capsys.readouterr().err)
    assert not (tmp_path / "outside").exists() and not (eps / "new").exists()
    assert not (indexed_ws.parent / "escape").exists() and (eps / "ep0003.mcap").is_file()
    assert main(["index", "-w", w, "-q"]) == 0
    with duckdb.connect(str(Workspace(indexed_ws).catalog_path), read_only=True) as con:
        paths = {r[0] for r in con.execute("SELECT path FROM episodes").fetchall()}
    assert {"episodes/real/ep0001.mcap", "episodes/a/b/two.mcap"} <= paths
