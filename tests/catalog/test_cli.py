from __future__ import annotations

import json

from ghost_logs.cli.catalog import parse_params
from ghost_logs.cli.main import main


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

    ep = json.loads((ws / "splits" / "t1.json").read_text())["episodes"][0]
    assert main(["annotate", ep["episode_id"], "-w", w, "--step", "2", "--label", "reach"]) == 0
    assert "annotations.json" in capsys.readouterr().out
    assert main(["split", "check", "t1", "-w", w]) == 1 and "sidecars changed" in capsys.readouterr().out


def test_errors_are_one_line_with_status_2(ws, capsys):
    w = str(ws)
    assert main(["episodes", "-w", w]) == 2
    assert capsys.readouterr().err.strip().count("\n") == 0
    main(["index", "-w", w])
    capsys.readouterr()
    for argv in (
        ["episodes", "-w", w, "--where", "1=1; DROP TABLE episodes"],
        ["episodes", "-w", w, "--where", "x IN (SELECT * FROM read_csv('/etc/passwd'))"],
        ["split", "create", "../../etc", "-w", w, "--where", "true"],
        ["split", "show", "nope", "-w", w],
        ["annotate", str(ws / "episodes" / "ep0001.mcap"), "-w", w, "--step", "999", "--label", "x"],
        ["episodes", "-w", w, "--where", "task = $t", "--param", "no-equals-sign"],
    ):
        assert main(argv) == 2, argv
        err = capsys.readouterr().err
        assert err.startswith("ghost: error: ") and err.strip().count("\n") == 0, err


def test_param_values_are_json_when_they_parse():
    assert parse_params(["a=3", "b=0.5", "c=true", "d=mug-in-bin", 'e="7"']) == {
        "a": 3, "b": 0.5, "c": True, "d": "mug-in-bin", "e": "7"}
