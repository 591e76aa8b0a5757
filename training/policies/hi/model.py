"""π_hi: the dense per-patch GMM sub-goal transformer (paper section IV-B, appendix A.1).

Read top to bottom: backbones (patch features per camera), then :class:`HiPolicy` (tokens,
transformer, per-patch head), then the loss. Shapes: B batch, N cameras, P patches per camera,
T = N*P patch tokens, D model width, Cb backbone width.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import torch
import torch.nn.functional as F
from torch import nn

from ghost_logs.errors import TrainingError
from training.policies.hi.config import HiConfig

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


def mlp(d_in: int, d_hidden: int, d_out: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(d_in, d_hidden), nn.GELU(), nn.Linear(d_hidden, d_out))


# ----------------------------------------------------------------------------- backbones
class ScratchViT(nn.Module):
    """A small ViT trained from scratch: a conv stem down to the patch grid, learned 2-D position
    embeddings, ``vit_layers`` transformer blocks. (B, 3, H, W) -> (B, P, Cb)."""

    def __init__(self, cfg: HiConfig) -> None:
        super().__init__()
        w, p = cfg.vit_width, cfg.pre.patch_px
        if p % 4 == 0:  # two stride-2 3x3 convs, then a p/4 patchify: cheaper and better than one big patchify
            self.stem = nn.Sequential(
                nn.Conv2d(3, w // 2, 3, 2, 1), nn.GroupNorm(8, w // 2), nn.GELU(),
                nn.Conv2d(w // 2, w, 3, 2, 1), nn.GroupNorm(8, w), nn.GELU(),
                nn.Conv2d(w, w, p // 4, p // 4),
            )
        else:
            self.stem = nn.Conv2d(3, w, p, p)
        gh, gw = cfg.pre.grid_hw
        self.pos = nn.Parameter(torch.randn(1, gh * gw, w) * 0.02)
        layer = nn.TransformerEncoderLayer(w, max(1, w // 32), w * 2, 0.0, "gelu", batch_first=True, norm_first=True)
        self.blocks = nn.TransformerEncoder(layer, cfg.vit_layers, enable_nested_tensor=False) if cfg.vit_layers else None
        self.out_dim = w

    def forward(self, rgb: torch.Tensor) -> torch.Tensor:
        x = self.stem(rgb)                                   # (B, Cb, gh, gw)
        x = x.flatten(2).transpose(1, 2) + self.pos          # (B, P, Cb)
        return self.blocks(x) if self.blocks is not None else x


class FrozenDino(nn.Module):
    """A frozen DINOv2 (or v3 / with-registers) from a local ``transformers`` folder. The image is
    resized so the model's patch grid equals the preprocessing grid. (B, 3, H, W) -> (B, P, Cb)."""

    def __init__(self, cfg: HiConfig) -> None:
        super().__init__()
        path = Path(cfg.backbone_path)
        if not (path / "config.json").is_file():
            raise TrainingError(f"backbone folder {path} does not exist or has no config.json; point backbone_path "
                                "at a local transformers DINOv2/DINOv3 folder (nothing is downloaded)")
        from transformers import AutoModel

        self.model = AutoModel.from_pretrained(str(path), local_files_only=True)
        self.model.eval().requires_grad_(False)
        mc = self.model.config
        self.model_patch = int(mc.patch_size)
        self.skip = 1 + int(getattr(mc, "num_register_tokens", 0) or 0)  # CLS + registers before the patches
        self.grid = cfg.pre.grid_hw
        self.out_dim = int(mc.hidden_size)
        self.register_buffer("mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1), persistent=False)

    def train(self, mode: bool = True) -> FrozenDino:
        super().train(mode)
        self.model.eval()  # frozen: no dropout, ever
        return self

    @torch.no_grad()
    def forward(self, rgb: torch.Tensor) -> torch.Tensor:
        gh, gw = self.grid
        x = F.interpolate(rgb, size=(gh * self.model_patch, gw * self.model_patch), mode="bilinear", align_corners=False)
        out = self.model(pixel_values=(x - self.mean) / self.std).last_hidden_state
        return out[:, self.skip : self.skip + gh * gw]      # (B, P, Cb)


def make_backbone(cfg: HiConfig) -> nn.Module:
    return FrozenDino(cfg) if cfg.backbone == "dinov2" else ScratchViT(cfg)


# ----------------------------------------------------------------------------- the policy
@dataclass
class GoalOutput:
    """Top-K mixture components and a sample. ``weights`` (B, K), ``means`` (B, K, 4, 3) m,
    ``sample`` (B, 4, 3) m; also the whole mixture: ``log_weights`` (B, T) and ``all_means`` (B, T, 4, 3)."""

    weights: torch.Tensor
    means: torch.Tensor
    sample: torch.Tensor
    log_weights: torch.Tensor
    all_means: torch.Tensor


class HiPolicy(nn.Module):
    def __init__(self, config: HiConfig, stats: dict[str, torch.Tensor] | None = None) -> None:
        super().__init__()
        c = self.config = config
        self.backbone = make_backbone(c)
        n_cam = len(c.pre.cameras)
        self.pos_mlp = mlp(3, c.pos_dim, c.pos_dim)                      # MLP(3 -> 128 -> 128)
        self.no_depth = nn.Parameter(torch.zeros(c.pos_dim))             # position feature of a patch without depth
        self.patch_proj = nn.Linear(self.backbone.out_dim + c.pos_dim, c.d_model)
        self.camera_emb = nn.Parameter(torch.randn(n_cam, c.d_model) * 0.02)
        self.gripper_tok = mlp(10, c.d_model, c.d_model)
        self.instruction_tok = mlp(c.instruction_dim, c.d_model, c.d_model)
        # FiLM of the patch features by the instruction: which object is meant ("the pink plate") is
        # a per-patch question; one instruction token among ~100 patch tokens is a weak way to ask it
        # (π_hi trained that way picks the named object at chance on unseen layouts, docs/training.md).
        self.film = None
        if c.instruction_film:
            self.film = mlp(c.instruction_dim, c.d_model, 2 * self.backbone.out_dim)
            nn.init.zeros_(self.film[-1].weight)   # starts as the identity
            nn.init.zeros_(self.film[-1].bias)
        self.embodiment_tok = nn.Embedding(c.num_embodiments, c.d_model)
        self.registers = nn.Parameter(torch.randn(c.registers, c.d_model) * 0.02)
        layer = nn.TransformerEncoderLayer(c.d_model, c.heads, c.d_model * c.ff_mult, c.dropout, "gelu",
                                           batch_first=True, norm_first=True)
        self.encoder = nn.TransformerEncoder(layer, c.layers, enable_nested_tensor=False)
        self.norm = nn.LayerNorm(c.d_model)
        self.head = nn.Linear(c.d_model, 1 + 4 * 3)                      # mixing logit + 4 residuals
        nn.init.zeros_(self.head.weight)
        nn.init.zeros_(self.head.bias)
        self.stats = dict(stats or {})

    # -- tokens and transformer ---------------------------------------------------------
    def encode(self, batch: dict[str, torch.Tensor], drop: torch.Tensor | None = None,
               extra: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """Transformer outputs of all tokens (B, E + 3 + R + T, D) and the patch outputs (B, T, D).
        ``extra`` (B, E, D): tokens put in front (MimicPlay's CLS)."""
        rgb, xyz, valid = batch["rgb"], batch["patch_xyz"], batch["patch_valid"]
        B, N = rgb.shape[:2]
        feats = self.backbone(rgb.flatten(0, 1))                         # (B*N, P, Cb)
        P = feats.shape[1]
        feats = feats.view(B, N, P, -1)
        if self.film is not None:
            gamma, beta = self.film(batch["instruction_emb"]).chunk(2, -1)      # (B, Cb) each
            feats = feats * (1 + gamma[:, None, None]) + beta[:, None, None]
        pos = self.pos_mlp(xyz)                                          # (B, N, P, pos_dim)
        pos = torch.where(valid[..., None], pos, self.no_depth)          # a flag, not a point at the camera
        patches = self.patch_proj(torch.cat([feats, pos], -1)) + self.camera_emb[None, :, None]
        patches = patches.flatten(1, 2)                                  # (B, T, D)
        prefix = torch.stack([self.gripper_tok(batch["gripper"]), self.instruction_tok(batch["instruction_emb"]),
                              self.embodiment_tok(batch["embodiment"])], 1)   # (B, 3, D)
        parts = [prefix, self.registers.expand(B, -1, -1), patches]
        if extra is not None:
            parts.insert(0, extra)
        x = torch.cat(parts, 1)
        n_prefix = x.shape[1] - patches.shape[1]
        pad = None
        if drop is not None:                                             # dropped patch tokens are not attended to
            pad = torch.cat([torch.zeros(B, n_prefix, dtype=torch.bool, device=x.device), drop], 1)
        x = self.norm(self.encoder(x, src_key_padding_mask=pad))
        return x, x[:, n_prefix:]

    def mixture(self, batch: dict[str, torch.Tensor], drop: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Per-patch mixture: logits (B, T), means (B, T, 4, 3) m, component mask (B, T) bool."""
        _, out = self.encode(batch, drop)
        h = self.head(out)                                               # (B, T, 13)
        centres = batch["patch_xyz"].flatten(1, 2)                       # (B, T, 3)
        means = centres[:, :, None, :] + self.config.residual_scale_m * h[..., 1:].view(*h.shape[:2], 4, 3)
        mask = batch["patch_valid"].flatten(1, 2)
        if drop is not None:
            mask = mask & ~drop
        return h[..., 0], means, mask

    def token_dropout(self, batch: dict[str, torch.Tensor], generator: torch.Generator | None = None) -> torch.Tensor:
        """(B, T) bool: none (60 %), a U(0, 0.3) fraction of patch tokens (30 %), a whole camera (10 %)."""
        c = self.config
        B, N, P = batch["patch_valid"].shape
        dev = batch["patch_valid"].device
        u = torch.rand(B, generator=generator).to(dev)
        frac = torch.rand(B, generator=generator).to(dev) * c.token_drop_max_frac
        some = (u >= c.token_drop_p[0]) & (u < c.token_drop_p[0] + c.token_drop_p[1])
        cam = (u >= c.token_drop_p[0] + c.token_drop_p[1]) & (N > 1)
        drop = (torch.rand(B, N * P, generator=generator).to(dev) < frac[:, None]) & some[:, None]
        which = torch.randint(0, N, (B,), generator=generator).to(dev)
        cam_mask = (torch.arange(N, device=dev)[None] == which[:, None]).repeat_interleave(P, 1)
        return drop | (cam_mask & cam[:, None])

    # -- training -----------------------------------------------------------------------
    def forward(self, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        drop = self.token_dropout(batch) if self.training and self.config.token_drop_p[0] < 1 else None
        logits, means, mask = self.mixture(batch, drop)
        if drop is not None:  # a sample left without any component (all dropped) keeps its tokens
            empty = ~mask.any(1)
            if empty.any():
                logits, means, mask = self.mixture(batch, torch.where(empty[:, None], False, drop))
        loss, per = gmm_loss(logits, means, batch["target"], mask, self.config)
        with torch.no_grad():
            best = logits.masked_fill(~mask, -torch.inf).argmax(1)
            mode = means[torch.arange(len(best)), best]                 # (B, 4, 3)
            err = (mode - batch["target"]).norm(dim=-1)                 # (B, 4)
        return {"loss": loss, "nll": per.mean().detach(), "mode_err_m": err.mean().detach(),
                "grasp_err_m": err[:, 3].median().detach()}

    # -- inference ----------------------------------------------------------------------
    @torch.no_grad()
    def predict_goal(self, batch: dict[str, torch.Tensor], k: int = 5, generator: torch.Generator | None = None) -> GoalOutput:
        logits, means, mask = self.mixture(batch)
        log_w = torch.log_softmax(logits.masked_fill(~mask, -torch.inf), 1)   # (B, T)
        w = log_w.exp()
        top_w, top_i = w.topk(min(k, w.shape[1]), 1)
        idx = torch.multinomial(w, 1, generator=generator).squeeze(1)          # sample a patch
        ar = torch.arange(len(idx))
        return GoalOutput(top_w, means[ar[:, None], top_i], means[ar, idx], log_w, means)


def gmm_loss(logits: torch.Tensor, means: torch.Tensor, target: torch.Tensor, mask: torch.Tensor,
             cfg: HiConfig) -> tuple[torch.Tensor, torch.Tensor]:
    """The π_hi loss, per sample summed over the fixed variances:

        sum_s2 [ -logsumexp_i(-0.5 * sum_k ||mu_ik - e_k||^2 / s2 + max(log_softmax(w)_i, floor))
                 + u * -logsumexp_i(-0.5 * sum_k ||mu_ik - e_k||^2 / s2 + max(log(1/n), floor)) ]

    over the valid components i (``mask``; n of them). logits (B, T), means (B, T, 4, 3), target
    (B, 4, 3) m -> (mean over samples, per-sample (B,)).
    """
    neg = -torch.inf
    log_w = torch.log_softmax(logits.masked_fill(~mask, neg), 1).clamp_min(cfg.log_weight_floor).masked_fill(~mask, neg)
    n = mask.sum(1, keepdim=True).clamp_min(1)
    log_u = torch.log(1.0 / n.to(logits.dtype)).clamp_min(cfg.log_weight_floor).expand_as(logits).masked_fill(~mask, neg)
    d2 = ((means - target[:, None]) ** 2).sum((-1, -2))                  # (B, T) sum over 4 keypoints
    per = torch.zeros(len(logits), dtype=logits.dtype, device=logits.device)
    for s2 in cfg.variances:
        e = -0.5 * d2 / s2
        per = per - torch.logsumexp(e + log_w, 1) - cfg.uniform_weight * torch.logsumexp(e + log_u, 1)
    return per.mean(), per


def gaussian_nll(log_w: torch.Tensor, means: torch.Tensor, target: torch.Tensor, sigma_m: float) -> torch.Tensor:
    """Proper NLL (nats) of the target (B, 4, 3) under the isotropic mixture with std ``sigma_m``
    over the 12 coordinates: (B,). ``log_w`` (B, T) with -inf for masked components."""
    d2 = ((means - target[:, None]) ** 2).sum((-1, -2))
    log_norm = -0.5 * 12 * math.log(2 * math.pi * sigma_m**2)
    return -torch.logsumexp(log_w - 0.5 * d2 / sigma_m**2 + log_norm, 1)
