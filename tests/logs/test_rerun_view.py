from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from ghost_logs.cli.main import main

RERUN = Path(sys.executable).with_name("rerun")
ENV = {**os.environ, "RERUN_ANALYTICS": "false"}


def test_view_exports_a_valid_rerun_recording(episode, tmp_path):
    out = tmp_path / "ep.rrd"
    assert main(["logs", "view", str(episode), "--rrd", str(out)]) == 0
    verify = subprocess.run([str(RERUN), "rrd", "verify", str(out)], capture_output=True, text=True, env=ENV, timeout=120)
    assert verify.returncode == 0, verify.stdout + verify.stderr
    printed = subprocess.run([str(RERUN), "rrd", "print", str(out)], capture_output=True, text=True, env=ENV, timeout=120)
    text = printed.stdout + printed.stderr
    for entity in ("world/cameras/left/color", "world/cameras/right/depth", "world/ee/keypoints", "world/subgoals/0_grasp"):
        assert entity in text, entity
