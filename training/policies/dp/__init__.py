"""The flat Diffusion Policy baseline conditioned on the instruction embedding (trained and evaluated)."""

from __future__ import annotations

from typing import Any

from training.policies.diffusion.config import QUICK_OVERRIDES
from training.policies.dp.config import DpConfig
from training.registry import DataRequest, EvalEntry, ExperimentPart, Method, RunRecipe

__all__ = ["METHOD", "DpConfig", "DpPolicy"]


def __getattr__(name: str) -> Any:  # the model (torch) only when asked for
    if name == "DpPolicy":
        from training.policies.dp.model import DpPolicy

        return DpPolicy
    raise AttributeError(name)


def _model(cfg: DpConfig, stats: dict[str, Any]) -> Any:
    from training.policies.dp.model import DpPolicy

    return DpPolicy(cfg, stats)


def _datasets(cfg: DpConfig, req: DataRequest) -> tuple[Any, Any]:
    from training.data import lo_datasets

    return lo_datasets(req, cfg.preprocess(), cfg.obs_horizon, cfg.horizon, keys=cfg.batch_keys())


def _policy(loaded: dict[str, Any], workspace: str, rc: Any) -> Any:
    from training.live.learned import LearnedPolicy, Levels, ckpt

    run = loaded["run"]
    return LearnedPolicy("dp", Levels.of_run(run), workspace, rc, ckpt("run", run))


METHOD = Method(
    name="dp", summary="DP: the flat, language-conditioned Diffusion Policy", offline_eval="eval-actions",
    robot_only=lambda cfg: True,  # learns from robot actions only
    config_cls=DpConfig, presets={"cpu": DpConfig.cpu, "paper": DpConfig.paper}, model=_model,
    preprocess=lambda cfg: cfg.preprocess(), datasets=_datasets,
    keys=lambda cfg: cfg.batch_keys(),
    eval_runs={"run": "dp"}, policy=_policy,
    experiment=ExperimentPart(runs=(RunRecipe("dp", "exp-robot", "dp", order=2),),
                              evals=(EvalEntry("dp", {"run": "dp"}, latency="baseline"),),
                              steps={"dp": 2000}, overrides={"dp": {"use_ema": True}},
                              paper_steps={"dp": 1000}, quick_steps={"dp": 500}, quick_overrides={"dp": QUICK_OVERRIDES}),
)
