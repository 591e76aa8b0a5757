"""The one config base: every model and job config and preset survives real JSON text, nested
configs and tuples included; wrong types and unknown fields are one-line errors naming the field."""

from __future__ import annotations

import dataclasses
import json

import pytest

from ghost_logs.errors import GhostError
from training.configbase import ConfigBase


def _configs() -> list[tuple[str, ConfigBase]]:
    from training.augment import GripperNoiseConfig, ImageAugConfig
    from training.data import HiDataConfig, LoDataConfig
    from training.eval.config import EvalSpec, RolloutConfig
    from training.eval.experiment import ExperimentConfig
    from training.policies.mimicplay.config import MimicPlayConfig
    from training.preprocess import PreprocessConfig
    from training.registry import methods
    from training.trainer import TrainConfig, TrainOptions

    out: list[tuple[str, ConfigBase]] = [("options", TrainOptions(steps=3, overrides={"layers": 2}))]
    for m in methods().values():
        for preset, make in m.presets.items():
            out.append((f"{m.name}-{preset}", make()))
            out.append((f"train-{m.name}-{preset}", TrainConfig.preset(m.train_steps, preset)))
    out += [("mimicplay-low", MimicPlayConfig(stage="low", plan_run="r")), ("pre", PreprocessConfig()),
            ("img", ImageAugConfig.off()), ("grip", GripperNoiseConfig()), ("hidata", HiDataConfig(stride=3)),
            ("lodata", LoDataConfig()), ("rollout", RolloutConfig.paper()),
            ("spec", EvalSpec("noop", rollout=RolloutConfig(max_steps=20))), ("exp", ExperimentConfig.quick()),
            ("exp-paper", ExperimentConfig())]
    return out


def test_every_config_and_preset_round_trips_through_json_text() -> None:
    configs = _configs()
    assert len(configs) >= 20
    for name, cfg in configs:
        text = json.dumps(json.loads(cfg.to_json()))      # real JSON text: tuples become lists, configs objects
        back = type(cfg).from_json(text)
        assert back == cfg, name
        assert back.to_json() == cfg.to_json(), name
        for f in dataclasses.fields(cfg):                 # the types come back too, not only equal-looking values
            v, w = getattr(cfg, f.name), getattr(back, f.name)
            assert type(v) is type(w), (name, f.name)


def test_a_changed_nested_value_survives_the_round_trip() -> None:
    from training.policies.mimicplay.config import MimicPlayConfig

    cfg = MimicPlayConfig().with_overrides({"hi": {"pre": {"image_hw": [96, 128]}}, "low": {"down_dims": [8, 16]}})
    back = MimicPlayConfig.from_json(json.dumps(json.loads(cfg.to_json())))
    assert back.hi.pre.image_hw == (96, 128) and back.low.down_dims == (8, 16)
    assert back.low_config().cond_keys == (("plan", back.hi.d_model),)
    assert back.hi.pre.patch_px == MimicPlayConfig().hi.pre.patch_px   # a partial nested dict keeps the other values


def test_a_dotted_set_changes_one_nested_field() -> None:
    from training.cli import _parse_sets
    from training.policies.mimicplay.config import MimicPlayConfig

    sets = _parse_sets(["low.use_ema=true", "hi.pre.image_hw=[96, 128]", "low.down_dims=[8, 16]", "stage=low"])
    assert sets == {"low": {"use_ema": True, "down_dims": [8, 16]}, "hi": {"pre": {"image_hw": [96, 128]}}, "stage": "low"}
    base = MimicPlayConfig()
    cfg = base.with_overrides({**sets, "plan_run": "r"})
    assert cfg.low.use_ema and cfg.low.down_dims == (8, 16) and cfg.hi.pre.image_hw == (96, 128)
    assert cfg.low.horizon == base.low.horizon and cfg.hi.pre.patch_px == base.hi.pre.patch_px  # the rest kept
    # a nested object after a dotted field of the same config merges with it, whichever comes first
    for order in (["low.use_ema=true", 'low={"horizon": 8}'], ['low={"horizon": 8}', "low.use_ema=true"]):
        assert _parse_sets(order) == {"low": {"use_ema": True, "horizon": 8}}, order


@pytest.mark.parametrize(("args", "words"), [
    (["--set", "layers=abc"], ["HiConfig.layers", "int", "'abc'"]),
    (["--set", "lyers=3"], ["HiConfig", "'lyers'", "fields:", "layers"]),
    (["--set", "variances=[0.1, \"x\"]"], ["HiConfig.variances[1]", "float"]),
    (["--set", "pre={\"image_hw\": [8]}"], ["HiConfig.pre.image_hw", "2 values"]),
    (["--set", "batch_size=true"], ["HiConfig.batch_size", "int", "True"]),
    (["--set", "pre.image_hw=[8]"], ["HiConfig.pre.image_hw", "2 values"]),
    (["--set", "pre.imge_hw=[8, 8]"], ["HiConfig.pre", "'imge_hw'", "image_hw"]),
    (["--set", "pre..x=1"], ["--set", "dotted path"]),
    (["--train-set", "eval_evry=5"], ["TrainConfig", "'eval_evry'", "eval_every"]),
    (["--train-set", "seed=1.5"], ["TrainConfig.seed", "int"]),
])
def test_wrong_cli_values_are_one_line_errors_naming_the_field(tmp_path, capsys, args, words) -> None:
    from ghost_logs.cli.main import main

    rc = main(["train", "hi", "--split", "s", "-w", str(tmp_path), "--quiet", *args])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and err[0].startswith("ghost: error:"), err
    for w in words:
        assert w in err[0], (w, err[0])
    assert not (tmp_path / "runs").exists()


def test_wrong_types_in_code_are_ghost_errors_not_type_errors() -> None:
    from training.trainer import TrainConfig

    with pytest.raises(GhostError, match=r"TrainConfig.steps expects int, got '10'"):
        TrainConfig.from_dict({"steps": "10"})
    with pytest.raises(GhostError, match="expected an object of fields"):
        TrainConfig.from_dict([1, 2])
