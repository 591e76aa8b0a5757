"""π_hi model: the frozen DINOv2 path from a local folder, invalid patches, top-K inference."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from tests.training.train_fixtures import tiny_hi
from training.policies.hi.model import HiPolicy


def batch(cfg, B: int = 2, seed: int = 0) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    N, (h, w) = len(cfg.pre.cameras), cfg.pre.image_hw
    P = cfg.pre.grid_hw[0] * cfg.pre.grid_hw[1]
    return {"rgb": torch.rand(B, N, 3, h, w, generator=g), "patch_xyz": torch.rand(B, N, P, 3, generator=g),
            "patch_valid": torch.rand(B, N, P, generator=g) > 0.3, "gripper": torch.rand(B, 10, generator=g),
            "instruction_emb": torch.rand(B, 384, generator=g), "embodiment": torch.tensor([0, 1][:B]),
            "target": torch.rand(B, 4, 3, generator=g)}


def test_frozen_dinov2_from_a_local_folder(tmp_path: Path) -> None:
    from transformers import Dinov2Config, Dinov2Model

    folder = tmp_path / "tiny-dinov2"
    Dinov2Model(Dinov2Config(hidden_size=32, num_hidden_layers=1, num_attention_heads=2, intermediate_size=64,
                             patch_size=4, image_size=32)).save_pretrained(folder)
    cfg = tiny_hi(backbone="dinov2", backbone_path=str(folder))
    model = HiPolicy(cfg)
    assert model.backbone.out_dim == 32
    assert not any(p.requires_grad for p in model.backbone.parameters())
    b = batch(cfg)
    out = model(b)
    out["loss"].backward()
    assert torch.isfinite(out["loss"])
    assert all(p.grad is None for p in model.backbone.parameters())
    assert model.head.weight.grad is not None
    feats = model.backbone(b["rgb"][:, 0])
    assert feats.shape == (2, cfg.pre.grid_hw[0] * cfg.pre.grid_hw[1], 32)


def test_missing_backbone_folder_is_a_clear_error(tmp_path: Path) -> None:
    from ghost_logs.errors import TrainingError

    with pytest.raises(TrainingError, match="backbone folder .* does not exist"):
        HiPolicy(tiny_hi(backbone="dinov2", backbone_path=str(tmp_path / "nothing")))


def test_invalid_patches_are_never_components_and_topk_is_sorted() -> None:
    cfg = tiny_hi()
    torch.manual_seed(0)
    model = HiPolicy(cfg).eval()
    with torch.no_grad():
        model.head.weight.normal_(0, 1.0)  # a trained-looking head: non-uniform weights
    b = batch(cfg)
    g = model.predict_goal(b, k=4, generator=torch.Generator().manual_seed(0))
    valid = b["patch_valid"].flatten(1)
    assert torch.all(g.log_weights[~valid] == -torch.inf)
    assert torch.allclose(g.log_weights.exp().sum(1), torch.ones(2, dtype=g.log_weights.dtype))
    assert torch.all(g.weights[:, :-1] >= g.weights[:, 1:])
    # the sample is one of the valid components' means
    for i in range(2):
        d = (g.all_means[i][valid[i]] - g.sample[i]).abs().sum((-1, -2))
        assert d.min() == 0


def test_token_dropout_fractions() -> None:
    cfg = tiny_hi(token_drop_p=(0.6, 0.3, 0.1))
    model = HiPolicy(cfg)
    b = batch(cfg, B=2)
    b = {k: v.repeat(2000, *[1] * (v.dim() - 1)) for k, v in b.items()}
    drop = model.token_dropout(b, torch.Generator().manual_seed(0))
    P = cfg.pre.grid_hw[0] * cfg.pre.grid_hw[1]
    per_cam = drop.view(len(drop), 2, P)
    whole_cam = (per_cam.all(-1).any(-1)) & ~(per_cam.all(-1).all(-1))
    none = ~drop.any(1)
    T = drop.shape[1]
    # none: the 60 % branch, plus the 30 % branch when no token happens to fall under f ~ U(0, .3):
    # E[(1 - f)^T] = (1 - 0.7^(T+1)) / (0.3 (T+1))
    expected_none = 0.6 + 0.3 * (1 - 0.7 ** (T + 1)) / (0.3 * (T + 1))
    assert abs(none.float().mean() - expected_none) < 0.03
    assert abs(whole_cam.float().mean() - 0.1) < 0.03


def test_instruction_film_starts_as_the_identity_and_then_conditions_the_patches() -> None:
    """``instruction_film``: at init the mixture equals the model without FiLM (same other weights);
    once its output layer (and the zero-initialised head) is nonzero, two instructions give
    different mixtures even with the instruction token itself silenced."""
    from dataclasses import replace

    torch.manual_seed(0)
    cfg = replace(tiny_hi(), instruction_film=True)
    film, plain = HiPolicy(cfg).eval(), HiPolicy(replace(cfg, instruction_film=False)).eval()
    plain.load_state_dict({k: v for k, v in film.state_dict().items() if not k.startswith("film.")})
    b = batch(cfg)
    with torch.no_grad():
        for got, want in zip(film.mixture(b), plain.mixture(b), strict=True):
            assert torch.equal(got, want)
        torch.nn.init.normal_(film.film[-1].weight, std=0.5)
        torch.nn.init.normal_(film.head.weight, std=0.5)  # the head starts at zero: nothing would show
        for p in film.instruction_tok.parameters():
            p.zero_()
        other = dict(b, instruction_emb=torch.roll(b["instruction_emb"], 1, dims=-1))
        assert not torch.allclose(film.mixture(b)[0], film.mixture(other)[0])
