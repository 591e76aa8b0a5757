"""``ghost train {hi,lo,dp,mimicplay}`` and ``ghost eval-goals``: thin wrappers over
:func:`training.trainer.train` and :func:`training.goals.eval_goals`."""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from ghost_logs.cli.common import add_options
from ghost_logs.errors import TrainingError
from training.configbase import merge_fields


def _parse_sets(items: list[str] | None) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for item in items or []:
        if "=" not in item:
            raise TrainingError(f"--set {item!r}: use FIELD=VALUE (VALUE as JSON, e.g. layers=3 or lr=3e-4)")
        k, v = item.split("=", 1)
        try:
            value = json.loads(v)
        except ValueError:
            value = v
        # a dotted field names a nested config's field: low.use_ema=true is low={"use_ema": true}
        *parents, leaf = k.split(".")
        if not leaf or not all(parents):
            raise TrainingError(f"--set {item!r}: FIELD is a field name or a dotted path to one (e.g. low.use_ema)")
        node = out
        for name in parents:
            child = node.get(name)
            if not isinstance(child, dict):
                child = node[name] = {}
            node = child
        # a later nested object merges with what earlier --set gave the same config, as with the config
        old = node.get(leaf)
        node[leaf] = merge_fields(old, value) if isinstance(old, dict) and isinstance(value, dict) else value
    return out


def require_positive(args: argparse.Namespace, *options: str) -> None:
    """Refuse, before any work, an integer option below 1: one line naming it (``--max-samples`` from ``max_samples``)."""
    for name in options:
        v = getattr(args, name, None)
        if v is not None and v < 1:
            flag = f"-{name}" if len(name) == 1 else f"--{name.replace('_', '-')}"
            raise TrainingError(f"{flag} must be a whole number >= 1, got {v}")


def _check_train_args(args: argparse.Namespace) -> Any:
    """Everything ``ghost train`` can check before torch is imported (a fraction of a second): the
    options, the ``--config`` file, the settings' types and that the split exists.
    Returns the resolved ``training.train_config.TrainRequest``."""
    from training.registry import get_method
    from training.train_config import TrainRequest, fresh_settings, resolve_request

    require_positive(args, "steps")
    sets, train_sets = _parse_sets(args.set), _parse_sets(args.train_set)
    if args.resume:
        if sets or train_sets or args.config or args.preset or args.log or args.init_from:
            raise TrainingError("--set / --train-set / --config / --preset / --log / --init-from do not apply to --resume: a resumed "
                                "run keeps its config and loggers (only --steps changes its length); start a new run "
                                "to change them")
        return TrainRequest(args.split or "", "cpu", {}, {})
    method = get_method(args.method)
    req = resolve_request(method, args.config, args.split, args.preset, sets, train_sets, args.log)
    if not req.split:
        raise TrainingError("ghost train needs --split NAME (or a --config with split:, or --resume RUN)")
    fresh_settings(method, req.preset, args.steps, req.overrides, req.train_overrides, args.config)  # their types, now
    from ghost_logs.catalog.splits import load_split

    load_split(args.workspace, req.split)  # a missing split: its one-line error, now
    return req


def _train(args: argparse.Namespace) -> int:
    req = _check_train_args(args)
    from training.trainer import TrainingInterrupted, dist_info, train

    try:
        run = train(args.method, req.split, args.workspace, preset=req.preset, steps=args.steps, resume=args.resume,
                    device=args.device, overrides=req.overrides, train_overrides=req.train_overrides,
                    progress=not args.quiet, log=req.log, init_from=args.init_from)
    except TrainingInterrupted as exc:
        if dist_info()[0] == 0:
            print(_interrupted(exc.run_dir, exc.step, args.workspace), file=sys.stderr)
        return 130
    if dist_info()[0] != 0:  # under torchrun: rank 0 reports the run, once its final state is written
        return 0
    print(run_summary(run, args.workspace))
    return 0


def _interrupted(run_dir: Any, step: int, workspace: str) -> str:
    if step == 0:
        return f"ghost: interrupted before the first step; nothing to keep ({run_dir})"
    return (f"ghost: interrupted: run {run_dir.name} paused at step {step}, checkpoint saved; continue it with "
            f"`ghost train {_method_of(run_dir)} --resume {run_dir.name} -w {workspace}`")


def _method_of(run_dir: Any) -> str:
    from training.runs import read_run

    return str(read_run(run_dir)["method"])


SHOWN = ("loss", "val_loss", "val_grasp_err_m", "val_action_pos_err_m", "val_action_rot_err_deg")


def run_summary(run: Any, workspace: str) -> str:
    """A finished (or paused) run in a few lines: id, status, steps, final metrics, and what to run next."""
    from training.registry import methods
    from training.runs import read_run

    info = read_run(run)
    final = info.get("final", {})
    shown = ", ".join(f"{k} {final[k]:.4g}" for k in SHOWN if isinstance(final.get(k), int | float)) or "no metrics"
    rid, split, m = info["run_id"], info["split"], info["method"]
    lines = [f"run {rid}: {info['status']} at step {info.get('last_step')} of {info.get('steps')} ({shown})",
             f"  folder: {run}", "next:"]
    if info["status"] == "paused":
        lines.append(f"  ghost train {m} --resume {rid} -w {workspace}")
    offline = methods()[m].offline_eval if m in methods() else ""
    if offline:
        lines.append(f"  ghost {offline} --run {rid} --split {split} -w {workspace}")
    for name, em in sorted(methods().items()):
        roles = [role for role, want in (em.eval_runs or {}).items() if want == m]
        if em.evaluable and roles:  # the first method this run is a level of, its other levels to fill in
            runs = [f"--{r} {rid if r == roles[0] else w.upper() + '_RUN'}" for r, w in (em.eval_runs or {}).items()]
            lines.append(f"  ghost eval --method {name} {' '.join(runs)} --task TASK -w {workspace}")
            break
    return "\n".join(lines)


def _eval_goals(args: argparse.Namespace) -> int:
    require_positive(args, "k")
    from training.goals import eval_goals, mean_goal_baseline

    if args.mean_baseline:
        for emb, m in mean_goal_baseline(args.workspace, args.mean_baseline, args.split, args.part, not args.quiet).items():
            print(f"mean-goal baseline (train: {args.mean_baseline}) on {args.split}/{args.part} {emb:12s} n={int(m['n'])}: "
                  f"grasp-centre error median {100 * m['mean_goal_grasp_median_m']:.2f} cm (one mean), "
                  f"{100 * m['label_mean_goal_grasp_median_m']:.2f} cm (mean per sub-goal label)")
        return 0
    if not args.run:
        raise TrainingError("eval-goals needs --run RUN (or --mean-baseline TRAIN_SPLIT)")

    summary = eval_goals(args.run, args.split, args.workspace, part=args.part, step=args.step, k=args.k,
                         seed=args.seed, device=args.device, progress=not args.quiet)
    print(summary.text())
    return 0


def _eval_actions(args: argparse.Namespace) -> int:
    require_positive(args, "stride", "max_samples")
    from training.metrics import heldout_action_errors
    from training.runs import record_evaluation, resolve_run

    r = heldout_action_errors(args.run, args.workspace, args.split, args.part, stride=args.stride,
                              max_samples=args.max_samples, seed=args.seed, step=args.step)
    run_dir = resolve_run(args.run, args.workspace)
    record_evaluation(run_dir, "actions", f"{args.split}/{args.part}@{r['step']}", r)
    print(f"eval-actions {r['run']}@{r['step']} on {args.split}/{args.part}: {r['samples']} samples of {r['episodes']} "
          f"episodes; position error median {100 * r['policy_pos_err_m_median']:.2f} cm "
          f"(hold still: {100 * r['hold_pos_err_m_median']:.2f} cm), rotation {r['policy_rot_err_deg_median']:.1f} deg "
          f"-> {run_dir}/config.json (evaluations.actions)")
    return 0


def _runs_list(args: argparse.Namespace) -> int:
    from ghost_logs.cli.common import existing_workspace, print_frame
    from training.runs import runs_table

    existing_workspace(args.workspace)
    df = runs_table(args.workspace)
    if args.format == "table":  # rounded, and the folder only with --wide: the run ids stay whole in 120 columns
        import polars as pl

        df = df.with_columns(pl.col("loss", "val_loss", "val_err_cm").round(3))
        if not args.wide:
            df = df.drop("path")
    print_frame(df, args.format, wide=args.wide)
    return 0


def _runs_convert(args: argparse.Namespace) -> int:
    from training.runs import convert_run, resolve_run

    run_dir = resolve_run(args.run, args.workspace)
    done = convert_run(run_dir, trust_pickle=args.trust_pickle)
    print(f"{run_dir}: {len(done)} checkpoint(s) converted to tensors and plain data"
          + ("" if done else " (all already were)"))
    return 0


def _runs_export(args: argparse.Namespace) -> int:
    from ghost_logs import storage
    from training.run_export import export_run

    out = export_run(args.run, args.out, workspace=args.workspace, dtype=args.dtype, overwrite=args.overwrite)
    if isinstance(out, str):  # uploaded
        size = sum(st.size_bytes for st in storage.list_files(out, "").values())
        print(f"wrote {out} ({size / 1e6:.1f} MB, {args.dtype}); SHA256SUMS, uploaded last, lists every file's hash")
        return 0
    size = sum(p.stat().st_size for p in out.rglob("*") if p.is_file())
    print(f"wrote {out} ({size / 1e6:.1f} MB, {args.dtype}); check it with `cd {out} && sha256sum -c SHA256SUMS`")
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    from training.registry import methods, trainable

    p = subparsers.add_parser("train", help=f"train a policy from a split ({', '.join(trainable())})",
                              description="Train a policy from a frozen split into W/runs/<run-id>/. "
                                          "The same command runs under `torchrun --nproc_per_node N` (DDP).")
    p.add_argument("method", choices=trainable(),
                   help="which policy to train: " + "; ".join(f"{n}: {methods()[n].summary}" for n in trainable()))
    p.add_argument("--split", default=None,
                   help="split name (W/splits/NAME.json); refused if its files changed (a resumed run keeps its own)")
    add_options(p, workspace="holding splits/ and runs/", quiet=True)
    p.add_argument("--preset", choices=["cpu", "paper"], default=None,
                   help="cpu (the default): sized to train in minutes on a laptop CPU; paper: the paper's sizes, for GPUs")
    p.add_argument("--config", metavar="FILE", default=None,
                   help="YAML settings of a new run: method, split, preset, config (model fields), train (run "
                        "settings); a run's config.json repeats that run. The options here override the file's")
    p.add_argument("--steps", type=int, default=None, help="total optimiser steps (default: the preset's)")
    p.add_argument("--resume", metavar="RUN", default=None, help="continue run RUN (id or folder) from its latest checkpoint")
    p.add_argument("--init-from", metavar="RUN[@STEP]", default=None,
                   help="warm start (fine-tuning, a DAgger round): a new run that starts from run RUN's weights (its "
                        "EMA where it kept one; latest checkpoint unless @STEP), with its model config (--set over "
                        "it) and normalisation statistics; optimiser and schedule start fresh")
    p.add_argument("--device", default="cpu", help="cpu or cuda (cuda:N)")
    p.add_argument("--log", "--loggers", dest="log", action="append", metavar="NAMES",
                   help="also log the metrics to tensorboard (W/runs/RUN/tensorboard/) and/or wandb-offline "
                        "(W/runs/RUN/wandb/, never online): a comma list or repeated (default: none); under torchrun spell it --loggers")
    p.add_argument("--set", action="append", metavar="FIELD=VALUE", help="override a model-config field (repeatable)")
    p.add_argument("--train-set", action="append", metavar="FIELD=VALUE",
                   help="override a run setting: eval_every, save_every, seed, num_workers, ... (repeatable)")
    p.set_defaults(func=_train)

    g = subparsers.add_parser("eval-goals", help="offline sub-goal error of a π_hi run on a split -> catalog goal_predictions",
                              description="Predict every sample's next sub-goal with a π_hi run and write per-sample "
                                          "error (per keypoint, m), NLL and best-of-K error to the catalog.")
    g.add_argument("--run", default=None, help="π_hi run id or folder")
    g.add_argument("--mean-baseline", metavar="TRAIN_SPLIT", default=None,
                   help="instead of a run: score the 'predict the training mean sub-goal' baseline of TRAIN_SPLIT")
    _add_evaluation_options(g, "holding splits/, runs/ and catalog.duckdb")
    g.add_argument("-k", type=int, default=5, help="top-K mixture components kept per prediction (default 5)")
    g.add_argument("--seed", type=int, default=0, help="seed of the sampled goals")
    g.add_argument("--device", default="cpu", help="cpu or cuda")
    g.set_defaults(func=_eval_goals)
    _register_eval_actions(subparsers)
    _register_runs(subparsers)


def _add_evaluation_options(p: argparse.ArgumentParser, workspace: str) -> None:
    """What the offline evaluations share: the split and its part, the shared options, the checkpoint step."""
    p.add_argument("--split", required=True, help="split to evaluate on")
    p.add_argument("--part", choices=["val", "train", "all"], default="val", help="which part of the split (default val)")
    add_options(p, workspace=workspace, quiet=True)
    p.add_argument("--step", type=int, default=None, help="checkpoint step (default: latest)")


def _register_eval_actions(subparsers: argparse._SubParsersAction) -> None:
    a = subparsers.add_parser("eval-actions", help="held-out action-chunk error of a run on a split -> the run's config.json",
                              description="Sample the action chunk of evenly spaced samples of the split's robot episodes "
                                          "and compare it with the recorded actions (position m, rotation deg, gripper m; "
                                          "whole chunk and executed steps), beside the hold-still baseline. The numbers "
                                          "go to the run's config.json (evaluations.actions), which the Runs page shows.")
    a.add_argument("--run", required=True, help="run id or folder of a run that predicts action chunks")
    _add_evaluation_options(a, "holding splits/ and runs/")
    a.add_argument("--stride", type=int, default=5, help="every n-th step of each episode (default 5)")
    a.add_argument("--max-samples", type=int, default=256, help="at most this many samples, evenly spaced")
    a.add_argument("--seed", type=int, default=0, help="seed of the sampled chunks and of the loss's noise")
    a.set_defaults(func=_eval_actions)


def _register_runs(subparsers: argparse._SubParsersAction) -> None:
    r = subparsers.add_parser("runs", help="training runs: list them (the default), convert old checkpoints, export a slim copy",
                              description="Without a command: `ghost runs list`.")
    add_options(r, workspace="holding runs/", table="table")
    r.set_defaults(func=_runs_list)
    rs = r.add_subparsers(dest="runs_command", metavar="COMMAND")
    li = rs.add_parser("list", help="every run of the workspace: method, split, steps, status, last metrics, folder",
                       description="One row per run folder of W/runs, oldest first: the steps done and planned, the "
                                   "status (running, paused, finished, failed), the last logged loss, validation loss "
                                   "and validation error (π_hi: grasp centre; π_lo / DP: action position; cm); the folder with --wide "
                                   "or in csv / json.")
    add_options(li, workspace="holding runs/", inherited=True, table="table")
    li.set_defaults(func=_runs_list)
    c = rs.add_parser("convert", help="rewrite a run's pickled checkpoints as tensors and plain data (explicit trust)",
                      description="Checkpoints are read as tensors and plain data only; older (pickled) ones are "
                                  "refused. This unpickles a run's checkpoints once, which runs any code they hold, "
                                  "and rewrites them in the safe form.")
    c.add_argument("run", help="run id or folder")
    c.add_argument("--trust-pickle", action="store_true", help="required: you trust the source of these checkpoints")
    add_options(c, workspace="holding runs/", inherited=True)
    c.set_defaults(func=_runs_convert)
    x = rs.add_parser("export", help="a slim copy of a run to hand out: evaluation weights only (EMA if kept), float16",
                      description="Writes OUT/ with the run's config, statistics and its latest checkpoint's evaluation "
                                  "weights (the EMA where the run kept one), no optimiser or RNG state, and SHA256SUMS. "
                                  "It evaluates like the run (`ghost eval --lo OUT`) but cannot be resumed.")
    x.add_argument("run", help="run id or folder")
    x.add_argument("out", help="folder to write (refused if it exists, unless --overwrite)")
    x.add_argument("--dtype", choices=["float16", "float32"], default="float16", help="weights' type (default float16)")
    x.add_argument("--overwrite", action="store_true", help="replace OUT if it exists")
    add_options(x, workspace="holding runs/", inherited=True)
    x.set_defaults(func=_runs_export)
