"""The .rrd export of a rollout holds its goal predictions over time and the annotation sidecar;
checked by opening the recording with Rerun's own tools (``rerun rrd verify`` / ``print``)."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

from ghost_logs.catalog.annotations import annotate
from ghost_logs.cli.main import main
from ghost_logs.testing.rollouts import RolloutSpec, write_synthetic_rollout

RERUN = Path(sys.executable).with_name("rerun")
ENV = {**os.environ, "RERUN_ANALYTICS": "false"}


def rows_per_entity(rrd: Path) -> dict[str, int]:
    verify = subprocess.run([str(RERUN), "rrd", "verify", str(rrd)], capture_output=True, text=True, env=ENV, timeout=120)
    assert verify.returncode == 0, verify.stdout + verify.stderr
    printed = subprocess.run([str(RERUN), "rrd", "print", str(rrd)], capture_output=True, text=True, env=ENV,
                             timeout=120)
    rows: dict[str, int] = {}
    for n, entity in re.findall(r"with (\d+) rows .*? - (/\S+) - ", printed.stdout + printed.stderr):
        rows[entity] = rows.get(entity, 0) + int(n)
    return rows


def test_rollout_rrd_has_gmm_components_goals_and_annotations(tmp_path):
    spec = RolloutSpec(num_steps=24, predict_every=4, goal_offset_m=0.02, with_subgoals=True)  # the file's own
    ep = write_synthetic_rollout(tmp_path / "rollout.mcap", spec)
    annotate(ep, 3, "touch")
    annotate(ep, 7, "lift")
    out = tmp_path / "rollout.rrd"
    assert main(["logs", "view", str(ep), "--rrd", str(out), "--no-images"]) == 0
    rows = rows_per_entity(out)
    predictions = len(range(0, spec.num_steps, spec.predict_every))  # one every predict_every steps
    for entity in ("/world/policy/goal/components", "/world/policy/goal/sampled", "/world/policy/goal/target",
                   "/policy/goal/error_m"):
        assert rows.get(entity) == predictions, (entity, rows)
    assert "/world/annotations/0_touch" in rows and "/world/annotations/1_lift" in rows
    assert "/world/subgoals/0_grasp" in rows
