"""``--init-from``: a new run starts from another run's weights (its EMA where it kept one), its model
config and its normalisation statistics; a run that cannot start from them is refused before any
folder is made."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from ghost_logs.catalog.splits import create_split
from ghost_logs.errors import TrainingError
from tests.cli.parsers import run_ghost
from tests.training.train_fixtures import TINY_LO, tiny_hi, workspace  # noqa: F401
from training.runs import list_runs, load_checkpoint, read_run
from training.trainer import train

FAST = {"eval_every": 100, "save_every": 100, "log_every": 1, "val_max_samples": 8, "action_eval_batches": 1}
FROZEN = 1e-30  # an AdamW step of this lr leaves float32 weights as they are: the saved weights are the start


def test_a_warm_start_begins_at_the_source_runs_ema_weights_and_keeps_its_stats(workspace) -> None:  # noqa: F811
    src = train("dp", "robot", workspace, steps=4, overrides={**TINY_LO, "use_ema": True}, train_overrides=FAST,
                progress=False)
    create_split(workspace, "robot-a", "kind = 'teleop' AND task = 'task-a'", val_frac=0.0, seed=0, overwrite=True)
    run = train("dp", "robot-a", workspace, steps=1, overrides={"lr": FROZEN}, train_overrides=FAST,
                init_from=src.name, progress=False)
    a, b = load_checkpoint(src), load_checkpoint(run)
    shadow = a["ema"]["shadow_params"]
    names = [n for n, _ in _named_params(a)]
    assert len(names) == len(shadow)
    moved = 0
    for name, s in zip(names, shadow, strict=True):
        assert torch.allclose(b["model"][name], s, rtol=1e-6, atol=1e-12), name  # the EMA, not the raw weights
        moved += not torch.equal(a["model"][name], s)
    assert moved > 0  # the source's EMA differs from its raw weights, so the check above can tell them apart
    # the start's statistics, not those of the new split (which differ: another task's actions)
    fresh = load_checkpoint(train("dp", "robot-a", workspace, steps=1, overrides=TINY_LO, train_overrides=FAST,
                                  progress=False))
    differ = 0
    for part in ("action", "state"):
        for k in ("min", "max"):
            assert np.allclose(np.asarray(b["stats"][part][k]), np.asarray(a["stats"][part][k]))
            differ += not np.allclose(np.asarray(fresh["stats"][part][k]), np.asarray(a["stats"][part][k]))
    assert differ > 0
    # its config.json still serves as a --config (the start is recorded, not repeated)
    from ghost_logs.workspace import RunLayout
    from training.train_config import RunFile

    assert RunFile.read(RunLayout(run).config_path).config["lr"] == FROZEN
    assert b["config"]["down_dims"] == TINY_LO["down_dims"] and b["config"]["lr"] == FROZEN  # its config, --set over it
    assert read_run(run)["init_from"]["run_id"] == src.name and read_run(run)["init_from"]["step"] == 4


def _named_params(ck: dict) -> list[tuple[str, torch.Tensor]]:
    """The source model's parameters in ``model.parameters()`` order (the EMA's), by name."""
    from training.runs import build_model

    model, _ = build_model(ck["method"], ck["config"], ck["stats"])
    return list(model.named_parameters())


def test_a_start_of_another_method_or_architecture_is_refused_before_a_folder(workspace) -> None:  # noqa: F811
    src = train("hi", "all", workspace, steps=2, overrides=tiny_hi().to_dict(), train_overrides=FAST, progress=False)
    before = {r["run_id"] for r in list_runs(workspace)}
    with pytest.raises(TrainingError, match="is a 'hi' run"):
        train("dp", "robot", workspace, steps=1, init_from=src.name, progress=False)
    with pytest.raises(TrainingError, match="do not fit"):
        train("hi", "all", workspace, steps=1, overrides={"d_model": 48}, init_from=src.name, progress=False)
    with pytest.raises(TrainingError, match="no checkpoint at step 1"):
        train("hi", "all", workspace, steps=1, init_from=f"{src.name}@1", progress=False)
    assert {r["run_id"] for r in list_runs(workspace)} == before


def test_the_cli_refuses_init_from_with_resume_in_one_line(workspace, tmp_path) -> None:  # noqa: F811
    out = run_ghost("train", "hi", "--resume", "x", "--init-from", "y", "-w", str(workspace), cwd=tmp_path)
    assert out.returncode == 2 and "--init-from" in out.stderr and len(out.stderr.strip().splitlines()) == 1
