"""The experiment driver's stages on a tiny protocol with the methods that need no training:
it runs end to end, a second run skips every finished stage, another config is refused."""

from __future__ import annotations

import json

import pytest

from ghost_logs.errors import TrainingError
from training.eval.experiment import Experiment, ExperimentConfig


def tiny(ws) -> ExperimentConfig:
    return ExperimentConfig(workspace=str(ws), robot_demos=1, human_demos=1, trials=1, width=48, height=36, max_steps=20,
                            methods=("expert", "noop"), latency_trials=0, workers=1)


@pytest.mark.slow
def test_stages_run_resume_and_refuse_another_config(tmp_path):
    text = Experiment(tiny(tmp_path), log=False).run()
    assert "| expert | mug-on-table |" in text and "| noop | plate-on-table |" in text
    state = tmp_path / "experiment"
    rec = json.loads((state / "record.json").read_text())
    assert rec["demos"] == {"plate-on-table/robot": 1, "plate-in-bin/robot": 1, "mug-in-bin/robot": 1,
                            "mug-on-table/human": 1}
    assert json.loads((state / "splits.json").read_text())["exp-robot"] <= 3
    marks = {p.name: p.stat().st_mtime_ns for p in state.glob("*.json")}
    again = Experiment(tiny(tmp_path), log=False).run()
    assert again.split("\n\n")[-2:] == text.split("\n\n")[-2:]  # same table
    assert {p.name: p.stat().st_mtime_ns for p in state.glob("*.json")} == marks  # nothing redone
    other = ExperimentConfig(**{**tiny(tmp_path).__dict__, "trials": 2})
    with pytest.raises(TrainingError, match="another experiment config"):
        Experiment(other, log=False).run()
