"""π_lo: the goal-heatmap-conditioned Diffusion Policy of GHOST (trained; evaluated in ``ghost`` and ``oracle``)."""

from __future__ import annotations

from typing import Any

from training.policies.diffusion.config import QUICK_OVERRIDES
from training.policies.lo.config import LoConfig
from training.registry import DataRequest, ExperimentPart, Method, RunRecipe

__all__ = ["METHOD", "LoConfig", "LoPolicy"]


def __getattr__(name: str) -> Any:  # the model (torch) only when asked for
    if name == "LoPolicy":
        from training.policies.lo.model import LoPolicy

        return LoPolicy
    raise AttributeError(name)


def _model(cfg: LoConfig, stats: dict[str, Any]) -> Any:
    from training.policies.lo.model import LoPolicy

    return LoPolicy(cfg, stats)


def _datasets(cfg: LoConfig, req: DataRequest) -> tuple[Any, Any]:
    from training.data import lo_datasets

    return lo_datasets(req, cfg.preprocess(), cfg.obs_horizon, cfg.horizon, keys=cfg.batch_keys())


METHOD = Method(
    name="lo", summary="π_lo: action chunks from goal heatmaps and proprioception (Diffusion Policy)",
    offline_eval="eval-actions", robot_only=lambda cfg: True,  # π_lo learns from robot actions only
    config_cls=LoConfig, presets={"cpu": LoConfig.cpu, "paper": LoConfig.paper}, model=_model,
    preprocess=lambda cfg: cfg.preprocess(), datasets=_datasets,
    keys=lambda cfg: cfg.batch_keys(),
    # one π_lo, shared by both GHOST variants and the oracle, as in the paper
    experiment=ExperimentPart(runs=(RunRecipe("lo", "exp-robot", "lo", order=3),), steps={"lo": 2000},
                              overrides={"lo": {"use_ema": True}}, paper_steps={"lo": 1000},
                              quick_steps={"lo": 500}, quick_overrides={"lo": QUICK_OVERRIDES}),
)
