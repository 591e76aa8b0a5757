"""MimicPlay-style baseline configuration: a latent planner (a CLS token on the π_hi transformer,
a GMM over the next waypoints of the grasp centre) and a Diffusion Policy conditioned on the
frozen plan. ``stage="high"`` trains the planner, ``stage="low"`` the DP with ``plan_run``'s
planner frozen."""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field, replace
from typing import Any

from ghost_logs.errors import TrainingError
from training.policies.hi.config import HiConfig

STAGES = ("high", "low")


def _default_low() -> dict[str, Any]:
    from training.policies.dp.config import DpConfig

    d = DpConfig.cpu().to_dict()
    d.update(heatmap_mode="none", cond_keys=[])  # the plan key is added from the planner's width
    return json.loads(json.dumps(d))


@dataclass(frozen=True)
class MimicPlayConfig:
    stage: str = "high"
    plan_run: str = ""                     # stage low: the planner run (id or folder) whose weights are frozen
    hi: HiConfig = field(default_factory=HiConfig)
    modes: int = 5
    waypoints: int = 10
    waypoint_every: int = 7
    min_std_m: float = 0.005
    kl_weight: float = 0.1
    low: dict[str, Any] = field(default_factory=_default_low)   # a DiffusionConfig's fields (no heatmaps)
    # optimisation of the stage being trained
    batch_size: int = 16
    lr: float = 1e-3
    betas: tuple[float, float] = (0.95, 0.999)
    weight_decay: float = 1e-4
    warmup_steps: int = 100
    lr_schedule: str = "cosine"

    def __post_init__(self) -> None:
        if self.stage not in STAGES:
            raise TrainingError(f"mimicplay stage {self.stage!r} is not one of {', '.join(STAGES)}")
        if self.stage == "low" and not self.plan_run:
            raise TrainingError("mimicplay stage 'low' needs plan_run: the run id of a trained stage-'high' planner "
                                "(`ghost train mimicplay --set stage=low --set plan_run=RUN ...`)")
        if self.modes < 1 or self.waypoints < 1 or self.waypoint_every < 1:
            raise TrainingError("mimicplay modes, waypoints and waypoint_every must be >= 1")

    def low_config(self) -> Any:
        from training.policies.diffusion.config import DiffusionConfig

        d = dict(self.low)
        d["cond_keys"] = [("plan", self.hi.d_model)]
        d["heatmap_mode"] = "none"
        return DiffusionConfig.from_dict(d)

    @classmethod
    def cpu(cls) -> MimicPlayConfig:
        return cls()

    @classmethod
    def paper(cls) -> MimicPlayConfig:
        from training.policies.dp.config import DpConfig

        low = json.loads(json.dumps(DpConfig.paper().to_dict()))
        low.update(heatmap_mode="none", cond_keys=[])
        return cls(hi=HiConfig.paper(), low=low, batch_size=128, lr=1e-4)

    def to_dict(self) -> dict[str, Any]:
        return json.loads(json.dumps(asdict(self)))

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> MimicPlayConfig:
        d = dict(d)
        hi = d.pop("hi", None)
        kw = {k: tuple(v) if isinstance(v, list) else v for k, v in d.items()}
        cfg = cls(**kw)
        return replace(cfg, hi=HiConfig.from_dict(hi)) if hi is not None else cfg
