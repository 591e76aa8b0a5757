"""``$GHOST_WORKSPACE`` is honoured by every command that takes a workspace, plugged-in groups
included: each runs through the installed ``ghost`` entry point, in a subprocess, from a folder
that is not the workspace, and must read or write the environment's workspace — never
``./ghost_workspace``. The commands covered are checked against those whose parser has
``--workspace`` (tests/cli/parsers.py), so a new one must be added here."""

from __future__ import annotations

import csv
import io
import json
import shutil
from pathlib import Path

import pytest

from tests.cli.parsers import commands, ghost_env, option, run_ghost
from tests.ingest import bags
from tests.ingest.test_aloha_hdf5 import write_calib, write_h5
from tests.ingest.test_human_video import make_demo
from tests.ingest.test_rosbag import write_mapping

pytestmark = pytest.mark.slow


class Ghost:
    def __init__(self, cwd: Path, workspace: Path) -> None:
        self.cwd, self.workspace, self.ran = cwd, workspace, set()
        self.env = ghost_env(GHOST_WORKSPACE=str(workspace))

    def __call__(self, *args: str, rc: int = 0) -> str:
        """Run ``ghost ARGS``; the command's words (before the first option or operand) are noted."""
        out = run_ghost(*args, cwd=self.cwd, env=self.env)
        assert out.returncode == rc, f"ghost {' '.join(args)} -> {out.returncode}\n{out.stdout}\n{out.stderr}"
        self.ran.add(self.command(args))
        return out.stdout + out.stderr

    @staticmethod
    def command(args: tuple[str, ...]) -> tuple[str, ...]:
        known = set(commands())
        words: tuple[str, ...] = ()
        for a in args:
            if (*words, a) not in known and not any(k[: len(words) + 1] == (*words, a) for k in known):
                break
            words = (*words, a)
        return words


def test_every_workspace_command_uses_ghost_workspace(tmp_path):
    ws, elsewhere = tmp_path / "env-ws", tmp_path / "elsewhere"
    ws.mkdir()
    elsewhere.mkdir()
    ghost = Ghost(elsewhere, ws)

    # ghost_logs: write, index, list, correct, annotate, split, export
    ghost("logs", "synth", "--episodes", "3", "--steps", "30", "-q")
    assert sorted(p.name for p in (ws / "episodes").glob("*.mcap")) == [f"synthetic-0000{i}.mcap" for i in range(3)]
    assert "3 added" in ghost("index", "-q") and (ws / "catalog.duckdb").is_file()
    rows = json.loads(ghost("episodes", "--format", "json", "--columns", "episode_id,path"))
    ids = {Path(r["path"]).name: r["episode_id"] for r in rows}
    assert sorted(ids) == [f"synthetic-0000{i}.mcap" for i in range(3)]
    stats = list(csv.DictReader(io.StringIO(ghost("stats", "--by", "", "--format", "csv"))))
    assert int(stats[0]["episodes"]) == 3
    # an episode id is looked up in the workspace's catalog: only the environment's has these ids
    assert str(ws) in ghost("episodes", "set", ids["synthetic-00000.mcap"], "--failure-reason", "dropped")
    assert (ws / "episodes" / "synthetic-00000.meta.json").is_file()
    ghost("annotate", ids["synthetic-00001.mcap"], "--step", "3", "--label", "grasp")
    assert (ws / "episodes" / "synthetic-00001.annotations.json").is_file()
    ghost("episodes", "mv", ids["synthetic-00002.mcap"], str(ws / "episodes" / "moved.mcap"))
    assert (ws / "episodes" / "moved.mcap").is_file()
    ghost("index", "-q")
    ghost("split", "create", "all", "--where", "true", "--val-frac", "0.5", "-q")
    assert (ws / "splits" / "all.json").is_file()
    assert ghost("split", "list").startswith("all\t")
    assert "split all" in ghost("split", "show", "all")
    ghost("split", "check", "all")
    assert json.loads(ghost("doctor", "--format", "json"))["episodes"] == 3  # the environment's 3, not elsewhere's 0
    ghost("export", "lerobot", "all", str(tmp_path / "lerobot"), "--part", "all", "-q")
    assert (tmp_path / "lerobot" / "meta" / "info.json").is_file()
    assert "episodes 3" in ghost("catalog", "export", str(tmp_path / "parquet"), "--partition-by", "none")
    assert "removed" in ghost("episodes", "rm", ids["synthetic-00002.mcap"])  # the moved one, by its id
    assert not (ws / "episodes" / "moved.mcap").exists()

    # ingest: each format writes into the environment's workspace
    ghost("ingest", "human-video", str(make_demo(tmp_path / "demo")), "--name", "hand_1", "-q")
    ghost("ingest", "aloha-hdf5", str(write_h5(tmp_path / "ep7.hdf5")), "-c", str(write_calib(tmp_path)),
          "--task", "mug-in-bin", "-q")
    bag = bags.write_bag(tmp_path / "bag", bags.BagSpec(duration_s=1.0))
    ghost("ingest", "rosbag", str(bag), "--mapping", str(write_mapping(tmp_path)), "--name", "bag_1", "-q")
    assert {"hand_1.mcap", "ep7.mcap", "bag_1.mcap"} <= {p.name for p in (ws / "episodes").glob("*.mcap")}
    # our own export keeps its episode ids, so importing it back into the same workspace is refused as
    # a duplicate of the environment's episode (named in the message)
    assert str(ws / "episodes") in ghost("ingest", "lerobot", str(tmp_path / "lerobot"), "--name", "lr", "-q", rc=2)
    assert not list((ws / "episodes").glob("lr_*.mcap"))

    # sim: a recording that would overwrite the environment's complete episode is refused, naming it
    # (an empty or incomplete file would be recorded again: only a finished episode is protected)
    placeholder = ws / "episodes" / "mug-in-bin_robot_s7_0000.mcap"
    shutil.copyfile(ws / "episodes" / "hand_1.mcap", placeholder)
    assert f"{placeholder} already exists" in ghost("sim", "record", "--task", "mug-in-bin", "--seed", "7", "-q", rc=2)
    placeholder.unlink()

    # training: the split and run are looked up in the environment's workspace
    assert str(ws / "splits" / "none.json") in ghost("train", "hi", "--split", "none", "-q", rc=2)
    assert str(ws / "runs") in ghost("eval-goals", "--run", "none", "--split", "all", "-q", rc=2)
    assert str(ws / "runs") in ghost("eval-actions", "--run", "none", "--split", "all", "-q", rc=2)
    assert str(ws / "runs") in ghost("runs", "convert", "none", "--trust-pickle", rc=2)
    assert str(ws / "runs") in ghost("runs", "export", "none", str(ws / "out"), rc=2)
    assert "(0 rows)" in ghost("runs") and json.loads(ghost("runs", "list", "--format", "json")) == []

    # eval writes rollouts there, and report reads them back from its catalog
    assert str(ws / "episodes" / "rollouts") in ghost("eval", "--method", "noop", "--task", "mug-in-bin",
                                                      "--trials", "1", "--max-steps", "10", "--width", "64",
                                                      "--height", "48", "-q")
    rows = json.loads(ghost("report", "--format", "json"))
    assert [(r["label"], r["n"]) for r in rows] == [("noop", 1)]
    # relabel writes its copies there (and the copy is training data, not another trial)
    assert str(ws / "episodes" / "relabelled") in ghost("relabel", str(ws / "episodes" / "rollouts"))
    assert [r["n"] for r in json.loads(ghost("report", "--format", "json"))] == [1]

    # the dashboard serves the environment's workspace (a missing one: it stops with an error naming it)
    ghost.env["GHOST_WORKSPACE"] = str(tmp_path / "missing-ws")
    assert str(tmp_path / "missing-ws") in ghost("dashboard", "--port", "8765", rc=2)

    assert not (elsewhere / "ghost_workspace").exists()
    with_ws = {path for path, p in commands().items() if option(p, "workspace")}
    assert with_ws <= ghost.ran, f"commands taking a workspace not run here: {sorted(with_ws - ghost.ran)}"
