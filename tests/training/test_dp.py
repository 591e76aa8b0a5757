"""Flat DP: π_lo's architecture conditioned on the instruction embedding, and the pluggable
global conditioning that MimicPlay's low level uses with its plan vector."""

from __future__ import annotations

from dataclasses import replace

import pytest
import torch

from ghost_logs.errors import TrainingError
from tests.training.diffusion_fixtures import (
    make_batch,
    one_torch_thread,  # noqa: F401  (fixture)
    random_stats,
    tiny,
)
from training.policies.diffusion.config import DiffusionConfig
from training.policies.diffusion.model import DiffusionPolicy
from training.policies.dp import DpConfig, DpPolicy
from training.policies.lo import LoConfig

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def make_model(config: DpConfig, seed: int = 0) -> DpPolicy:
    torch.manual_seed(seed)
    return DpPolicy(config, {"action": random_stats(seed=1), "state": random_stats(seed=2)})


@pytest.mark.parametrize("preset", ["cpu", pytest.param("paper", marks=pytest.mark.slow)])
def test_shapes_of_every_preset(preset):
    config = replace(getattr(DpConfig, preset)(), image_size=(40, 40))
    model = make_model(config)
    batch = make_batch(config, batch_size=2)
    assert batch["instruction_emb"].shape == (2, 384)
    assert torch.isfinite(model(batch)["loss"])
    actions = model.eval().predict_actions(batch, num_inference_steps=2)
    assert actions.shape == (2, 16, 10)


def test_same_architecture_as_lo_but_language_instead_of_heatmaps():
    dp, lo = DpConfig.paper(), LoConfig.paper()
    differing = {k for k, v in dp.to_dict().items() if lo.to_dict()[k] != v}
    assert differing == {"heatmap_mode", "cond_keys"}
    assert dp.cond_keys == (("instruction_emb", 384),) and dp.heatmap_mode == "none"


def test_heatmaps_are_ignored_and_the_instruction_is_used():
    config = tiny(DpConfig())
    model = make_model(config).eval()
    batch = make_batch(config, batch_size=2)

    def sample(b):
        return model.predict_actions(b, generator=torch.Generator().manual_seed(0))

    ref = sample(batch)
    no_heatmaps = {k: v for k, v in batch.items() if k != "heatmaps"}
    assert torch.equal(sample(no_heatmaps), ref)
    other = dict(batch, instruction_emb=batch["instruction_emb"].flip(0))
    assert not torch.allclose(sample(other), ref)


def test_missing_or_wrong_instruction_is_a_clear_error():
    config = tiny(DpConfig())
    model = make_model(config)
    batch = make_batch(config)
    with pytest.raises(TrainingError, match="instruction_emb"):
        model({k: v for k, v in batch.items() if k != "instruction_emb"})
    with pytest.raises(TrainingError, match="384"):
        model(dict(batch, instruction_emb=batch["instruction_emb"][:, :100]))


def test_gradient_reaches_every_parameter():
    config = tiny(DpConfig())
    model = make_model(config).train()
    model(make_batch(config, batch_size=4))["loss"].backward()
    for name, p in model.named_parameters():
        assert p.grad is not None and p.grad.abs().sum() > 0, name


def test_conditioning_on_a_plan_vector_for_mimicplay():
    config = tiny(DiffusionConfig(heatmap_mode="none", cond_keys=(("plan", 32),)))
    torch.manual_seed(0)
    model = DiffusionPolicy(config)
    batch = make_batch(config)
    assert batch["plan"].shape == (3, 32)
    plan = batch["plan"].clone().requires_grad_(True)
    model(dict(batch, plan=plan))["loss"].backward()
    assert plan.grad is not None and plan.grad.abs().sum() > 0  # the plan reaches the loss
    dims = model.obs_encoder.out_dim + 32
    assert model.global_cond_dim == dims


def test_dp_refuses_heatmaps():
    with pytest.raises(TrainingError, match="DpConfig"):
        DpConfig(heatmap_mode="channels")
