"""MimicPlay-style baseline (Wang et al. 2023), on the π_hi transformer: ``stage="high"`` trains the
latent planner on π_hi-style samples; ``stage="low"`` a Diffusion Policy conditioned on the frozen
planner of run ``plan_run`` (loaded before its first step). Evaluated from a stage-``low`` run."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from ghost_logs.errors import TrainingError
from training.policies.mimicplay.config import MimicPlayConfig
from training.registry import DataRequest, EvalEntry, ExperimentPart, Method, RunRecipe


def _model(cfg: MimicPlayConfig, stats: dict[str, Any]) -> Any:
    from training.policies.mimicplay.model import MimicPlayPolicy

    return MimicPlayPolicy(cfg, stats)


def _preprocess(cfg: MimicPlayConfig) -> Any:
    return cfg.hi.pre if cfg.stage == "high" else cfg.low_config().preprocess()


def _datasets(cfg: MimicPlayConfig, req: DataRequest) -> tuple[Any, Any]:
    from training.data import HiDataConfig, hi_datasets, lo_datasets

    if cfg.stage == "low":  # a π_lo-style dataset, with the frozen planner's inputs
        low = cfg.low_config()
        return lo_datasets(req, low.preprocess(), low.obs_horizon, low.horizon, hi_pre=cfg.hi.pre, keys=_keys(cfg))
    way = {"waypoints": cfg.waypoints, "waypoint_every": cfg.waypoint_every}
    return hi_datasets(req, cfg.hi.pre, HiDataConfig(image_aug=cfg.hi.image_aug, gripper_noise=cfg.hi.gripper_noise, **way),
                       HiDataConfig(stride=req.val_stride, **way))


def _keys(cfg: MimicPlayConfig) -> tuple[str, ...]:
    if cfg.stage == "low":  # the DP's keys (its plan is computed from the planner's hi_* inputs)
        return tuple(k for k in cfg.low_config().batch_keys() if k != "plan")
    return ("rgb", "patch_xyz", "patch_valid", "gripper", "instruction_emb", "embodiment", "waypoints")


def _prepare(model: Any, cfg: MimicPlayConfig, workspace: Path) -> None:
    """The low stage starts from the trained planner's weights, frozen."""
    if cfg.stage != "low":
        return
    from training import runs as R

    ck = R.load_checkpoint(R.resolve_run(cfg.plan_run, workspace))
    if ck["method"] != METHOD.name or ck["config"].get("stage") != "high":
        raise TrainingError(f"plan_run {cfg.plan_run!r} is not a MimicPlay stage-'high' run")
    model.high.load_state_dict(ck["model"])


def _low_overrides(model_overrides: Any, runs: Any) -> dict[str, Any]:
    """The protocol's low level: MimicPlay's overrides, its planner frozen, and DP's batch, lr and
    EMA (its low level is a DP: it trains as DP does)."""
    from training.registry import get_method

    dp = get_method("dp")
    dp_cfg = dp.make_config("cpu", model_overrides.get(dp.name) or None)
    own = dict(model_overrides.get(METHOD.name) or {})
    low = {"use_ema": dp_cfg.use_ema, **(own.pop("low", None) or {})}
    return {**own, "stage": "low", "plan_run": runs["mimicplay-high"], "low": low,
            "batch_size": dp_cfg.batch_size, "lr": dp_cfg.lr}


def _policy(loaded: dict[str, Any], workspace: str, rc: Any) -> Any:
    from training.live.learned import LearnedPolicy, Levels, ckpt
    from training.live.policy import timed

    class MimicPlayRollout(LearnedPolicy):
        def plan(self, goals: Any) -> tuple[Any, None]:
            with timed(self.timings, "hi"):  # the frozen planner's latent plan (1, D)
                return {"plan": self.levels.hi.plan(self.inputs.hi_batch(self.levels.hi_pre, self.history[-1]))}, None

    run = loaded["run"]
    mc = run.config
    if mc.stage != "low":
        raise TrainingError(f"mimicplay run {run.run_id} is a stage-{mc.stage!r} planner; evaluate "
                            "its stage-'low' run (trained with --set stage=low --set plan_run=...)")
    low = mc.low_config()
    levels = Levels(run.model.policy, low.preprocess(), int(low.obs_horizon), run.model.high, mc.hi.pre)
    return MimicPlayRollout("mimicplay", levels, workspace, rc, f"{ckpt('run', run)},plan={mc.plan_run}")


METHOD = Method(
    name="mimicplay", summary="MimicPlay: a latent planner (stage high) feeding a Diffusion Policy (stage low)",
    config_cls=MimicPlayConfig, presets={"cpu": MimicPlayConfig.cpu, "paper": MimicPlayConfig.paper},
    model=_model, preprocess=_preprocess, datasets=_datasets, prepare=_prepare, keys=_keys,
    robot_only=lambda cfg: cfg.stage == "low",  # the low stage learns from robot actions only
    needs_runs=lambda cfg: {"plan_run": cfg.plan_run} if cfg.stage == "low" else {},
    eval_runs={"run": "mimicplay"}, policy=_policy,
    # the planner learns from robot and human demos (as π_hi does), the low level from the robot
    # demos with the planner frozen, as in the paper's comparison; the low level runs DP's steps
    experiment=ExperimentPart(
        runs=(RunRecipe("mimicplay-high", "exp-robot-human", "mimicplay", order=0),
              RunRecipe("mimicplay", "exp-robot", "dp", order=1, after="mimicplay-high", overrides=_low_overrides)),
        evals=(EvalEntry("mimicplay", {"run": "mimicplay"}),), steps={"mimicplay": 2500},
        quick_steps={"mimicplay": 300}, quick_overrides={"mimicplay": {"batch_size": 16}}),
)
