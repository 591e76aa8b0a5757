"""π_hi: GHOST's dense per-patch GMM sub-goal transformer (trained; evaluated inside ``ghost``)."""

from __future__ import annotations

from typing import Any

from training.policies.hi.config import HiConfig
from training.registry import DataRequest, ExperimentPart, Method, RunRecipe


def _model(cfg: HiConfig, stats: dict[str, Any]) -> Any:
    from training.policies.hi.model import HiPolicy

    return HiPolicy(cfg, stats)


def _datasets(cfg: HiConfig, req: DataRequest) -> tuple[Any, Any]:
    from training.data import HiDataConfig, hi_datasets

    return hi_datasets(req, cfg.pre, HiDataConfig(image_aug=cfg.image_aug, gripper_noise=cfg.gripper_noise,
                                                  start_steps=cfg.start_steps, start_repeat=cfg.start_repeat),
                       HiDataConfig(stride=req.val_stride))


METHOD = Method(
    name="hi", summary="π_hi: next sub-goal of the gripper from RGB-D patches (GMM per patch)", offline_eval="eval-goals",
    config_cls=HiConfig, presets={"cpu": HiConfig.cpu, "paper": HiConfig.paper}, train_steps=2000,
    model=_model, preprocess=lambda cfg: cfg.pre, datasets=_datasets,
    keys=lambda cfg: ("rgb", "patch_xyz", "patch_valid", "gripper", "instruction_emb", "embodiment", "target"),
    experiment=ExperimentPart(runs=(RunRecipe("hi-robot", "exp-robot", "hi", order=4),
                                    RunRecipe("hi-human", "exp-robot-human", "hi", order=5)),
                              # default: to the plateau of the validation curve (docs/training.md); the
                              # paper protocol keeps the earlier clock-sized CPU run
                              steps={"hi": 10000}, paper_steps={"hi": 2500},
                              quick_steps={"hi": 300}, quick_overrides={"hi": {"batch_size": 16}}),
)
