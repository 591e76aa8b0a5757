"""The experiment driver's stages on a tiny protocol with the methods that need no training:
it runs end to end, a second run skips every finished stage, another config is refused."""

from __future__ import annotations

import json

import pytest

from ghost_logs.errors import TrainingError
from ghost_logs.workspace import Workspace
from training.eval.experiment import Experiment, ExperimentConfig


def tiny(ws) -> ExperimentConfig:
    # long enough for the scripted expert to finish both tasks (it needs ~120-200 steps)
    return ExperimentConfig(workspace=str(ws), robot_demos=1, human_demos=1, trials=1, width=48, height=36, max_steps=300,
                            methods=("expert", "noop"), latency_trials=0, workers=1)


def _rows(text: str) -> dict[tuple[str, str], list[str]]:
    """(label, task) -> the report row's cells."""
    cells = [line.strip("|").split(" | ") for line in text.splitlines() if line.startswith("| ") and "±" in line]
    return {(c[0].strip(), c[1].strip()): [x.strip() for x in c] for c in cells}


@pytest.mark.slow
def test_stages_run_resume_and_refuse_another_config(tmp_path):
    text = Experiment(tiny(tmp_path), log=False).run()
    rows = _rows(text)
    for task in ("plate-on-table", "mug-on-table"):  # the values, not only the rows: expert succeeds, noop does not
        assert rows[("expert", task)][3:5] == ["1", "100.0 ± 0.0"], rows[("expert", task)]
        assert rows[("noop", task)][3:5] == ["1", "0.0 ± 0.0"], rows[("noop", task)]
    state = Workspace(tmp_path).experiment_dir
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


@pytest.mark.slow
def test_training_runs_in_parallel_workers_and_mimicplay_waits_for_its_planner(tmp_path):
    from tests.training.train_fixtures import TINY_LO, tiny_hi
    from training.runs import load_checkpoint

    low = {k: v for k, v in TINY_LO.items() if k not in ("batch_size", "warmup_steps")}
    cfg = ExperimentConfig(
        workspace=str(tmp_path), robot_demos=1, human_demos=1, trials=1, width=48, height=36, max_steps=16,
        methods=("mimicplay", "oracle"), latency_trials=0, workers=2,
        train_steps={"dp": 2, "lo": 2, "hi": 2, "mimicplay": 2},
        model_overrides={"dp": dict(TINY_LO), "lo": dict(TINY_LO),
                         "mimicplay": {"hi": tiny_hi().to_dict(), "batch_size": 4, "warmup_steps": 1,
                                       "low": {**low, "heatmap_mode": "none"}}})
    text = Experiment(cfg, log=False).run()
    assert "| mimicplay | mug-on-table |" in text and "| oracle | plate-on-table |" in text
    state = Workspace(tmp_path).experiment_dir
    runs = {n: json.loads((state / f"train-{n}.json").read_text())["run"] for n in ("lo", "mimicplay-high", "mimicplay")}
    assert len(set(runs.values())) == 3  # three separate runs; nothing else was needed
    assert not (state / "train-dp.json").exists() and not (state / "train-hi-robot.json").exists()
    low_ck = load_checkpoint(Workspace(tmp_path).runs_dir / runs["mimicplay"])
    assert low_ck["config"]["stage"] == "low" and low_ck["config"]["plan_run"] == runs["mimicplay-high"]
    assert low_ck["config"]["batch_size"] == TINY_LO["batch_size"]  # the low level trains as DP does


@pytest.mark.slow
def test_ctrl_c_says_what_was_kept_and_how_to_resume(tmp_path):
    import os
    import signal
    import subprocess
    import sys
    import time

    from tests.cli.parsers import default_sigint, ghost_env

    ws = tmp_path / "exp"
    argv = ["--quick", "-w", str(ws), "--workers", "1", "--methods", "noop"]
    p = subprocess.Popen([sys.executable, "-m", "training.eval.experiment", *argv], cwd=tmp_path, env=ghost_env(),
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
                         preexec_fn=default_sigint)
    episodes = Workspace(ws).episodes_dir
    while p.poll() is None and not (episodes.is_dir() and any(episodes.rglob("*.mcap*"))):  # a demo is being written
        time.sleep(0.05)
    os.killpg(p.pid, signal.SIGINT)  # what Ctrl-C in a terminal does: the whole process group
    out, err = p.communicate(timeout=300)
    lines = [x for x in err.replace("\r", "\n").splitlines() if "experiment" in x]  # not the progress bars
    assert p.returncode == 130 and "Traceback" not in err, err[-3000:]
    assert len(lines) == 1 and lines[0].startswith("experiment: interrupted;") and "no stage finished yet" in lines[0]
    assert f"resume with `python -m training.eval.experiment {' '.join(argv)}`" in lines[0], lines[0]


def test_protocols_and_the_eval_seed_come_from_the_command_line(tmp_path):
    import dataclasses

    from sim.record import RecordJob
    from training.eval.experiment import config_of_args, parser

    def cfg(*argv: str) -> ExperimentConfig:
        return config_of_args(parser().parse_args(["-w", str(tmp_path), *argv]))

    paper, default = cfg("--protocol", "paper"), cfg()
    assert (paper.protocol, default.protocol) == ("paper", "default")
    # the paper's 20 clean demos per task and its short CPU runs; the default protocol: 60 demos,
    # each model trained to its validation plateau, EMA weights for the diffusion policies
    assert (paper.robot_demos, paper.human_demos) == (20, 20)
    assert (default.robot_demos, default.human_demos) == (60, 60)
    assert paper.train_steps == {"dp": 1000, "lo": 1000, "hi": 2500, "mimicplay": 2500} and paper.model_overrides == {}
    assert default.train_steps == {"dp": 2000, "lo": 2000, "hi": 10000, "mimicplay": 2500}
    assert default.model_overrides["lo"] == {"use_ema": True} == default.model_overrides["dp"]
    assert default.recovery_demos == 0 and default.dart_noise_m == default.miss_prob == 0
    from training.eval.experiment import Experiment as Exp
    from training.eval.experiment import protocol_runs

    for cfg_, ema in ((default, True), (paper, False)):  # what the runs are made with
        method, recipe = protocol_runs()["lo"]
        assert method.make_config("cpu", Exp(cfg_, log=False)._overrides(method, recipe, {})).use_ema is ema
        # MimicPlay's low level is a DP and trains as DP does, EMA included; its planner keeps none
        method, recipe = protocol_runs()["mimicplay"]
        low = method.make_config("cpu", Exp(cfg_, log=False)._overrides(method, recipe, {"mimicplay-high": "RUN"}))
        assert (low.stage, low.plan_run, low.low.use_ema, low.use_ema) == ("low", "RUN", ema, ema)
        method, recipe = protocol_runs()["mimicplay-high"]
        assert method.make_config("cpu", Exp(cfg_, log=False)._overrides(method, recipe, {})).use_ema is False
    quick = cfg("--quick", "--protocol", "paper", "--eval-seed", "0")
    assert (quick.protocol, quick.eval_seed, quick.robot_demos) == ("paper", 0, ExperimentConfig.quick().robot_demos)
    assert cfg("--eval-seed", "123456").eval_seed == 123456 and json.loads(cfg("--eval-seed", "5").to_json())["eval_seed"] == 5
    with pytest.raises(TrainingError, match="eval_seed"):
        cfg("--eval-seed", "-1")
    with pytest.raises(TrainingError, match="paper protocol records clean demos"):
        ExperimentConfig(protocol="paper", recovery_demos=2, dart_noise_m=0.01)
    with pytest.raises(TrainingError, match="miss_prob"):
        ExperimentConfig(miss_prob=1.5)
    takes = "dart_noise_m" in {f.name for f in dataclasses.fields(RecordJob)}
    if takes:  # the recorder has the option: the config holds it
        assert ExperimentConfig(recovery_demos=2, dart_noise_m=0.01).dart_noise_m == 0.01
    else:
        with pytest.raises(TrainingError, match="does not take this option yet"):
            ExperimentConfig(recovery_demos=2, dart_noise_m=0.01)


def test_a_workspace_of_another_protocol_is_refused_in_one_line(tmp_path):
    Experiment(ExperimentConfig(workspace=str(tmp_path), protocol="paper"), log=False).check_config()
    stored = json.loads((Workspace(tmp_path).experiment_dir / "config.json").read_text())
    assert stored["protocol"] == "paper"
    with pytest.raises(TrainingError) as e:
        Experiment(ExperimentConfig(workspace=str(tmp_path)), log=False).check_config()
    assert "'paper' protocol" in str(e.value) and "--protocol paper" in str(e.value) and "\n" not in str(e.value)
    Experiment(ExperimentConfig(workspace=str(tmp_path), protocol="paper"), log=False).check_config()  # same: resumes
    # a workspace started before protocols existed held the paper protocol's config
    (Workspace(tmp_path).experiment_dir / "config.json").write_text(
        json.dumps({k: v for k, v in stored.items() if k not in ("protocol", "recovery_demos", "dart_noise_m", "miss_prob")}))
    Experiment(ExperimentConfig(workspace=str(tmp_path), protocol="paper"), log=False).check_config()


def test_a_workspace_of_the_former_default_resumes_as_the_paper_protocol(tmp_path):
    """Before the default protocol became the 60-demo recipe it recorded the paper's numbers under
    the label 'default': such a workspace resumes with --protocol paper; another config names what differs."""
    paper = ExperimentConfig.of_protocol("paper").with_overrides({"workspace": str(tmp_path)})
    state = Workspace(tmp_path).experiment_dir
    state.mkdir(parents=True)
    (state / "config.json").write_text(json.dumps({**json.loads(paper.to_json()), "protocol": "default"}))
    Experiment(paper, log=False).check_config()  # resumes
    with pytest.raises(TrainingError, match="'paper' protocol"):
        Experiment(ExperimentConfig(workspace=str(tmp_path)), log=False).check_config()
    with pytest.raises(TrainingError) as e:
        Experiment(paper.with_overrides({"trials": 7}), log=False).check_config()
    assert "trials differ" in str(e.value) and "\n" not in str(e.value)
