"""MimicPlay-style baseline configuration: a latent planner (a CLS token on the π_hi transformer,
a GMM over the next waypoints of the grasp centre) and a Diffusion Policy conditioned on the
frozen plan. ``stage="high"`` trains the planner, ``stage="low"`` the DP with ``plan_run``'s
planner frozen."""

from __future__ import annotations

from dataclasses import dataclass, field, replace

from ghost_logs.errors import TrainingError
from training.configbase import ConfigBase
from training.policies.diffusion.config import DiffusionConfig
from training.policies.dp.config import DpConfig
from training.policies.hi.config import HiConfig

STAGES = ("high", "low")


def _low_of(dp: DpConfig) -> DiffusionConfig:
    """A DP config's fields without its conditioning: the plan key is added from the planner's width."""
    return DiffusionConfig.from_dict({**dp.to_dict(), "heatmap_mode": "none", "cond_keys": []})


@dataclass(frozen=True)
class MimicPlayConfig(ConfigBase):
    stage: str = "high"
    plan_run: str = ""                     # stage low: the planner run (id or folder) whose weights are frozen
    hi: HiConfig = field(default_factory=HiConfig)
    modes: int = 5
    waypoints: int = 10
    waypoint_every: int = 7
    min_std_m: float = 0.005
    kl_weight: float = 0.1
    low: DiffusionConfig = field(default_factory=lambda: _low_of(DpConfig.cpu()))  # the low level (no heatmaps)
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

    # The trainer keeps an EMA of the weights when the config's ``use_ema`` says so; for MimicPlay
    # that is the low level's setting (``--set low.use_ema=true``), as for DP. The planner keeps
    # none, as π_hi keeps none.
    @property
    def use_ema(self) -> bool:
        return self.stage == "low" and self.low.use_ema

    @property
    def ema_power(self) -> float:
        return self.low.ema_power

    @property
    def ema_max_decay(self) -> float:
        return self.low.ema_max_decay

    def low_config(self) -> DiffusionConfig:
        """The low level's Diffusion Policy config: ``low`` conditioned on the planner's plan (B, d_model)."""
        return replace(self.low, cond_keys=(("plan", self.hi.d_model),), heatmap_mode="none")

    @classmethod
    def cpu(cls) -> MimicPlayConfig:
        return cls()

    @classmethod
    def paper(cls) -> MimicPlayConfig:
        return cls(hi=HiConfig.paper(), low=_low_of(DpConfig.paper()), batch_size=128, lr=1e-4)
