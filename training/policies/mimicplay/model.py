"""MimicPlay-style baseline (Wang et al. 2023), on the π_hi transformer.

High level: a learned CLS token in front of π_hi's tokens; its output (B, D) is the latent plan.
A GMM decoder (``modes`` components, diagonal std) over the next ``waypoints`` grasp-centre
positions every ``waypoint_every`` steps, as offsets from the current gripper position; loss
-log p, plus ``kl_weight`` x KL between the batch's robot and human plan distributions (diagonal
Gaussians fitted to each group's plans) when both embodiments are in the batch.
Low level: the models' Diffusion Policy with the frozen plan as its ``plan`` conditioning key.
"""

from __future__ import annotations

import math
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from training.policies.hi.model import HiPolicy, mlp
from training.policies.mimicplay.config import MimicPlayConfig

HI_PREFIX = "hi_"  # the low level's batch carries the planner's inputs under these keys


class MimicPlayHigh(nn.Module):
    def __init__(self, config: MimicPlayConfig, stats: dict[str, Any] | None = None) -> None:
        super().__init__()
        c = self.config = config
        self.trunk = HiPolicy(c.hi)
        self.trunk.head.requires_grad_(False)  # π_hi's per-patch head is not part of this baseline
        self.cls = nn.Parameter(torch.randn(1, 1, c.hi.d_model) * 0.02)
        n = c.waypoints * 3
        self.decoder = mlp(c.hi.d_model, 2 * c.hi.d_model, c.modes * (1 + 2 * n))
        self.stats = dict(stats or {})

    def plan(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        """Latent plan (B, D): the CLS token's transformer output."""
        x, _ = self.trunk.encode(batch, extra=self.cls.expand(len(batch["gripper"]), -1, -1))
        return x[:, 0]

    def gmm(self, plan: torch.Tensor, origin: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """log mixing weights (B, M), means (B, M, W*3) m, stds (B, M, W*3) m."""
        c = self.config
        n = c.waypoints * 3
        h = self.decoder(plan).view(len(plan), c.modes, 1 + 2 * n)
        means = origin.repeat(1, c.waypoints)[:, None] + 0.1 * h[..., 1 : 1 + n]
        std = F.softplus(h[..., 1 + n :]) * 0.05 + c.min_std_m
        return torch.log_softmax(h[..., 0], -1), means, std

    def forward(self, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        plan = self.plan(batch)
        log_pi, mu, std = self.gmm(plan, batch["gripper"][:, :3])
        x = batch["waypoints"].flatten(1)[:, None]                              # (B, 1, W*3)
        log_n = (-0.5 * ((x - mu) / std) ** 2 - std.log() - 0.5 * math.log(2 * math.pi)).sum(-1)
        nll = -torch.logsumexp(log_pi + log_n, -1)                              # (B,)
        loss = nll.mean()
        kl = plan_kl(plan, batch["embodiment"])
        loss = loss + self.config.kl_weight * kl
        with torch.no_grad():
            best = mu[torch.arange(len(mu)), log_pi.argmax(-1)].view(len(mu), -1, 3)
            err = (best - batch["waypoints"]).norm(dim=-1).mean()
        return {"loss": loss, "nll": nll.mean().detach(), "kl": kl.detach(), "waypoint_err_m": err}


def plan_kl(plan: torch.Tensor, embodiment: torch.Tensor) -> torch.Tensor:
    """KL(robot || human) between diagonal Gaussians fitted to each group's plans; 0 unless both
    groups have at least two samples in the batch."""
    r, h = plan[embodiment == 0], plan[embodiment == 1]
    if len(r) < 2 or len(h) < 2:
        return plan.new_zeros(())
    mr, vr = r.mean(0), r.var(0) + 1e-4
    mh, vh = h.mean(0), h.var(0) + 1e-4
    return 0.5 * (vr / vh + (mh - mr) ** 2 / vh - 1 + vh.log() - vr.log()).sum()


class MimicPlayLow(nn.Module):
    """The Diffusion Policy of ``models`` conditioned on the frozen planner's latent plan."""

    def __init__(self, config: MimicPlayConfig, stats: dict[str, Any] | None = None) -> None:
        super().__init__()
        from training.policies.diffusion.model import DiffusionPolicy

        self.config = config
        self.high = MimicPlayHigh(config).requires_grad_(False).eval()
        self.policy = DiffusionPolicy(config.low_config(), stats)

    def train(self, mode: bool = True) -> MimicPlayLow:
        super().train(mode)
        self.high.eval()  # frozen planner
        return self

    def _with_plan(self, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        hi = {k[len(HI_PREFIX) :]: v for k, v in batch.items() if k.startswith(HI_PREFIX)}
        with torch.no_grad():
            return {**batch, "plan": self.high.plan(hi)}

    def forward(self, batch: dict[str, torch.Tensor], generator: torch.Generator | None = None) -> dict[str, torch.Tensor]:
        return self.policy(self._with_plan(batch), generator=generator)

    @torch.no_grad()
    def predict_actions(self, batch: dict[str, torch.Tensor], generator: torch.Generator | None = None, **kw: Any) -> torch.Tensor:
        return self.policy.predict_actions(self._with_plan(batch), generator=generator, **kw)


def MimicPlayPolicy(config: MimicPlayConfig, stats: dict[str, Any] | None = None) -> nn.Module:  # noqa: N802
    """The stage's model: the planner (``high``) or the plan-conditioned DP (``low``)."""
    return MimicPlayLow(config, stats) if config.stage == "low" else MimicPlayHigh(config, stats)
