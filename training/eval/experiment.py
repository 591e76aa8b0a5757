"""The paper's pick-and-place protocol, end to end: ``make experiment`` (``python -m training.eval.experiment``).

Stages, each resumable (a finished stage leaves ``<workspace>/experiment/<stage>.json`` and is
skipped next time; the eval stage resumes rollout by rollout):

1. ``record`` — robot demos of ``plate-on-table``, ``plate-in-bin``, ``mug-in-bin``; human
   demos of ``mug-on-table`` (the paper: 20 each);
2. ``index`` + ``splits`` — ``exp-robot`` (successful robot demos: π_lo, DP, π_hi robot-only,
   MimicPlay's low level) and ``exp-robot-human`` (+ the human demos: π_hi, MimicPlay's planner);
3. ``train`` — DP, π_lo (shared by both GHOST variants and the oracle, as in the paper), π_hi
   robot-only, π_hi with human data, MimicPlay;
4. ``eval`` — ``trials`` rollouts of each method on ``plate-on-table`` (in distribution) and
   ``mug-on-table`` (out of distribution), plus the oracle, on held-out seeds;
5. ``latency`` — ghost vs dp inference time per step, alternating rollouts in one process (the
   rows marked ``latency`` in the methods' protocol parts);
6. ``report`` — the table, also written to ``<workspace>/experiment/report.md``.

``--protocol``: ``paper`` is the paper's data (20 clean demos per task); ``default`` is the
protocol that holds recovery data — today the paper's, plus ``recovery_demos`` per
in-distribution task recorded with the recorder's ``dart_noise_m`` / ``miss_prob`` options (0 by
default: none). ``--quick`` is a smaller protocol for this 2-core machine (fewer demos, steps and
trials); the config (protocol included) says exactly what runs, is kept in
``experiment/config.json`` (a workspace holds one config), and ``report.md`` records it beside
the numbers. ``--eval-seed`` picks the held-out eval seeds (refused when a demo used one).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from ghost_logs.errors import GhostError, TrainingError
from ghost_logs.workspace import Workspace
from training.configbase import ConfigBase
from training.registry import EvalEntry, Method, RunRecipe, methods

ID_TASKS = ("plate-on-table", "plate-in-bin", "mug-in-bin")
HUMAN_TASK = "mug-on-table"
EVAL_TASKS = ("plate-on-table", "mug-on-table")
PROTOCOLS = ("default", "paper")
RECOVERY_SEED_OFFSET = 1  # recovery demos come from record_seed + this: other seeds, other files
RECOVERY_OPTIONS = ("dart_noise_m", "miss_prob")  # the recorder's (RecordJob's) recovery fields
PRE_PROTOCOL_FIELDS = {"protocol": "paper", "recovery_demos": 0, "dart_noise_m": 0.0, "miss_prob": 0.0}


def protocol_runs() -> dict[str, tuple[Method, RunRecipe]]:
    """Every training run of the protocol by name, from the methods' ``experiment`` parts."""
    return {r.name: (m, r) for m in methods().values() for r in m.experiment.runs}


def protocol_rows() -> dict[str, tuple[Method, EvalEntry]]:
    """Every row of the protocol's table by label, in method order."""
    return {e.label: (m, e) for _, m in sorted(methods().items()) for e in m.experiment.evals}


def _merged(attr: str) -> dict:
    return {k: v for m in methods().values() for k, v in getattr(m.experiment, attr).items()}


@dataclass
class ExperimentConfig(ConfigBase):
    """The protocol's numbers. Defaults: the default protocol — 60 demos per task (robot) and of
    ``mug-on-table`` (human), the paper's trial counts, CPU presets trained to their validation
    plateau with EMA weights for the diffusion policies (``of_protocol("paper")``: the paper's 20
    demos and the earlier shorter runs)."""

    workspace: str = "experiment_workspace"
    robot_demos: int = 60            # per in-distribution task
    human_demos: int = 60            # of mug-on-table
    record_seed: int = 0
    eval_seed: int = 1000
    trials: int = 30                 # per method and eval task
    width: int = 160                 # camera resolution of demos and rollouts
    height: int = 120
    max_steps: int = 300             # rollout time limit, control steps (15 Hz)
    # run lengths by the protocol runs' steps keys (the methods' ExperimentPart.steps)
    train_steps: dict[str, int] = field(default_factory=lambda: _merged("steps"))
    # model-config overrides per trained method, on top of the CPU preset
    model_overrides: dict[str, dict] = field(default_factory=lambda: _merged("overrides"))
    workers: int = 2
    torch_threads: int = 1           # training and rollouts: one thread per process on shared cores
    latency_trials: int = 3          # measured vs baseline rollouts, alternating, for the per-step latency (0: skip)
    methods: tuple[str, ...] = field(default_factory=lambda: tuple(k for k, (_, e) in protocol_rows().items() if e.default))
    protocol: str = "default"        # default (may hold recovery data) | paper (clean demos only)
    recovery_demos: int = 0          # default protocol: extra robot demos per in-distribution task with ...
    dart_noise_m: float = 0.0        # ... this DART noise on the executed actions (the expert's labelled apart)
    miss_prob: float = 0.0           # ... and this chance of a deliberate miss and re-grasp

    def __post_init__(self) -> None:
        self._check_protocol()
        for what, v in (("robot_demos", self.robot_demos), ("human_demos", self.human_demos), ("trials", self.trials),
                        ("workers", self.workers)):
            if not isinstance(v, int) or v < 1:
                raise TrainingError(f"experiment {what} must be a positive integer, got {v!r}")
        unknown = set(self.methods) - set(protocol_rows())
        if unknown:
            raise TrainingError(f"experiment methods {sorted(unknown)} are not known; rows: {', '.join(protocol_rows())}")
        bad = {k: v for k, v in self.train_steps.items() if not isinstance(v, int) or v < 1}
        if bad:
            raise TrainingError(f"experiment train_steps must be positive integers, got {bad}")

    def _check_protocol(self) -> None:
        from training.eval.seeds import MAX_SEED

        if self.protocol not in PROTOCOLS:
            raise TrainingError(f"experiment protocol {self.protocol!r} is not one of {', '.join(PROTOCOLS)}")
        s = self.eval_seed
        if isinstance(s, bool) or not isinstance(s, int) or not 0 <= s <= MAX_SEED:
            raise TrainingError(f"experiment eval_seed {s!r} is not valid: use an integer from 0 to {MAX_SEED}")
        if isinstance(self.recovery_demos, bool) or not isinstance(self.recovery_demos, int) or self.recovery_demos < 0:
            raise TrainingError(f"experiment recovery_demos must be an integer >= 0, got {self.recovery_demos!r}")
        for what in RECOVERY_OPTIONS:
            v = getattr(self, what)
            if isinstance(v, bool) or not isinstance(v, int | float) or not 0 <= v < float("inf"):
                raise TrainingError(f"experiment {what} must be a finite number >= 0, got {v!r}")
        if self.miss_prob > 1:
            raise TrainingError(f"experiment miss_prob is a probability in [0, 1], got {self.miss_prob!r}")
        recovery = self.recovery_demos > 0 and any(getattr(self, w) for w in RECOVERY_OPTIONS)
        if self.protocol == "paper" and (self.recovery_demos or any(getattr(self, w) for w in RECOVERY_OPTIONS)):
            raise TrainingError("the paper protocol records clean demos only; set recovery_demos, dart_noise_m and "
                                "miss_prob with --protocol default")
        if recovery:
            missing = [w for w in RECOVERY_OPTIONS if getattr(self, w) and w not in _recorder_options()]
            if missing:
                raise TrainingError(f"experiment {', '.join(missing)}: the recorder (sim.record.RecordJob) does not "
                                    "take this option yet; leave it at 0")

    @classmethod
    def of_protocol(cls, protocol: str = "default", quick: bool = False) -> ExperimentConfig:
        """The protocol's config (``quick``: at the 2-core machine's sizes, the same for both).
        ``paper``: the paper's 20 clean demos per task and the shorter CPU runs of the first
        results (``ExperimentPart.paper_steps``), no EMA; ``default``: the class defaults, the one
        whose recovery fields may be set."""
        cfg = cls.quick() if quick else cls()
        if protocol == "paper" and not quick:  # replaced, not merged: the paper's runs have no overrides
            cfg = replace(cfg, robot_demos=20, human_demos=20, model_overrides={},
                          train_steps={**_merged("steps"), **_merged("paper_steps")})
        return cfg.with_overrides({"protocol": protocol}, "experiment config")

    @classmethod
    def quick(cls) -> ExperimentConfig:
        """What fits this shared 2-core machine in well under an hour."""
        return cls(workspace="experiment_quick", robot_demos=6, human_demos=6, trials=4, width=96, height=72,
                   max_steps=150, train_steps=_merged("quick_steps"), model_overrides=_merged("quick_overrides"),
                   workers=2, latency_trials=2)


def _was_paper(stored: dict[str, Any]) -> bool:
    """Whether a stored config labelled ``default`` holds what is now the paper protocol's numbers
    (the default protocol recorded the paper's data until it became the 60-demo recipe)."""
    paper = json.loads(ExperimentConfig.of_protocol("paper").to_json())
    keys = ("robot_demos", "human_demos", "train_steps", "model_overrides")
    return all(stored.get(k) == paper[k] for k in keys)


def _recorder_options() -> set[str]:
    """The recovery options the recorder's job accepts (the fields of ``sim.record.RecordJob``)."""
    import dataclasses

    from sim.record import RecordJob

    return {f.name for f in dataclasses.fields(RecordJob)} & set(RECOVERY_OPTIONS)


class Experiment:
    def __init__(self, cfg: ExperimentConfig, log: bool = True) -> None:
        self.cfg = cfg
        self.ws = Path(cfg.workspace)
        self.state = Workspace.of(self.ws).experiment_dir
        self.log = log
        self.timings: dict[str, float] = {}

    def say(self, msg: str) -> None:
        if self.log:
            print(f"[experiment] {msg}", flush=True)

    def stage(self, name: str, fn) -> dict:  # noqa: ANN001 - a stage body
        marker = self.state / f"{name}.json"
        if marker.exists():
            self.say(f"{name}: done earlier, skipped ({marker})")
            return json.loads(marker.read_text())
        self.say(f"{name} ...")
        t0 = time.perf_counter()
        out = fn() or {}
        out["seconds"] = time.perf_counter() - t0
        self._mark(name, out)
        self.say(f"{name}: {out['seconds']:.0f} s")
        return out

    def _mark(self, name: str, out: dict) -> None:
        """A finished (sub-)stage's marker, written atomically: a killed run never leaves half of one."""
        from ghost_logs.atomic import atomic_write_text

        atomic_write_text(self.state / f"{name}.json", json.dumps(out, indent=2, sort_keys=True))

    # ------------------------------------------------------------------ stages
    def record(self) -> dict:
        from sim.record import RecordJob, episode_path, record_episodes

        c = self.cfg
        jobs = [(t, "robot", c.robot_demos) for t in ID_TASKS] + [(HUMAN_TASK, "human", c.human_demos)]
        for task, emb, n in jobs:
            if all(episode_path(self.ws, task, emb, c.record_seed, i).exists() for i in range(n)):
                continue
            record_episodes(RecordJob(task, emb, n, c.record_seed, self.ws, workers=c.workers, width=c.width,
                                      height=c.height, overwrite=True))
        out: dict[str, Any] = {"demos": {f"{t}/{e}": n for t, e, n in jobs}}
        if c.recovery_demos and any(getattr(c, w) for w in RECOVERY_OPTIONS):
            out["recovery_demos"] = self._record_recovery()
        return out

    def _record_recovery(self) -> dict[str, int]:
        """The default protocol's recovery demos: the recorder's options (validated by the config)."""
        from sim.record import RecordJob, episode_path, record_episodes

        c = self.cfg
        seed = c.record_seed + RECOVERY_SEED_OFFSET
        options = {w: getattr(c, w) for w in RECOVERY_OPTIONS if getattr(c, w)}
        for task in ID_TASKS:
            if all(episode_path(self.ws, task, "robot", seed, i).exists() for i in range(c.recovery_demos)):
                continue
            record_episodes(RecordJob(task, "robot", c.recovery_demos, seed, self.ws, workers=c.workers, width=c.width,  # type: ignore[call-arg]
                                      height=c.height, overwrite=True, **options))
        return {f"{t}/robot": c.recovery_demos for t in ID_TASKS}

    def splits(self) -> dict:
        from ghost_logs.catalog.indexer import index_workspace
        from ghost_logs.catalog.splits import create_split

        index_workspace(self.ws)
        robot = create_split(self.ws, "exp-robot", "kind = 'teleop' AND success", val_frac=0.1, seed=0, overwrite=True)
        both = create_split(self.ws, "exp-robot-human", "kind IN ('teleop', 'human') AND success", val_frac=0.1, seed=0,
                            overwrite=True)
        return {"exp-robot": len(robot.episodes), "exp-robot-human": len(both.episodes)}

    def needed_runs(self) -> list[tuple[Method, RunRecipe]]:
        """The protocol runs the chosen rows need (and the runs those are built on), in schedule order."""
        rows, recipes = protocol_rows(), protocol_runs()
        todo = [name for label in self.cfg.methods for name in rows[label][1].runs.values()]
        names: set[str] = set()
        while todo:
            name = todo.pop()
            if name not in recipes:
                raise TrainingError(f"experiment run {name!r} is no method's protocol run")
            if name not in names:
                names.add(name)
                todo += [recipes[name][1].after] if recipes[name][1].after else []
        return sorted((recipes[n] for n in names), key=lambda mr: (mr[1].order, mr[1].name))

    def _overrides(self, method: Method, recipe: RunRecipe, runs: dict[str, str]) -> dict | None:
        if recipe.overrides is not None:
            return recipe.overrides(self.cfg.model_overrides, runs)
        return dict(self.cfg.model_overrides.get(method.name) or {}) or None

    def train(self) -> dict:
        """Every needed run, ``workers`` at a time in separate processes (one torch thread each); a
        run built on another starts once that one has finished. Each run is its own sub-stage
        (``train-<name>.json``), so an interrupted train stage keeps the runs it finished."""
        import concurrent.futures as cf
        import multiprocessing as mp

        needed = self.needed_runs()
        runs: dict[str, str] = {}
        todo: list[tuple[Method, RunRecipe]] = []
        for m, r in needed:
            marker = self.state / f"train-{r.name}.json"
            if marker.exists():
                runs[r.name] = json.loads(marker.read_text())["run"]
                self.say(f"train-{r.name}: done earlier, skipped ({marker})")
            else:
                todo.append((m, r))
        ctx = mp.get_context("spawn")  # torch and MuJoCo do not survive fork well
        with cf.ProcessPoolExecutor(max_workers=max(1, self.cfg.workers), mp_context=ctx) as pool:
            running: dict[cf.Future, tuple[str, float]] = {}
            while todo or running:
                self._submit(pool, todo, running, runs)
                if not running:
                    raise TrainingError(f"experiment runs {[r.name for _, r in todo]} wait for runs that were not trained")
                done, _ = cf.wait(running, return_when=cf.FIRST_COMPLETED)
                for fut in done:
                    name, t0 = running.pop(fut)
                    run = fut.result()  # a failed run stops the stage, its error in one line
                    runs[name] = run
                    out = {"run": run, "seconds": time.perf_counter() - t0}
                    self._mark(f"train-{name}", out)
                    self.say(f"train-{name}: {out['seconds']:.0f} s ({run})")
        return {"runs": {r.name: runs[r.name] for _, r in needed}}

    def _submit(self, pool: Any, todo: list[tuple[Method, RunRecipe]], running: dict, runs: dict[str, str]) -> None:
        """Start the runs whose prerequisites are done while workers are free (schedule order)."""
        ready = [(m, r) for m, r in todo if not r.after or r.after in runs]
        while ready and len(running) < max(1, self.cfg.workers):
            m, r = ready.pop(0)
            todo.remove((m, r))
            self.say(f"train-{r.name} ...")
            fut = pool.submit(_train_run, m.name, r.split, str(self.ws), self.cfg.train_steps[r.steps_key],
                              self._overrides(m, r, runs), self.cfg.torch_threads)
            running[fut] = (r.name, time.perf_counter())

    def evaluate(self, runs: dict[str, str]) -> dict:
        from training.eval.config import EvalSpec, RolloutConfig
        from training.eval.evaluate import evaluate

        c = self.cfg
        rc = RolloutConfig(max_steps=c.max_steps, width=c.width, height=c.height, torch_threads=c.torch_threads)
        rows = protocol_rows()  # label -> (method, row): the same protocol for every method
        out = {}
        for m in c.methods:
            t0 = time.perf_counter()
            method, row = rows[m]
            spec = EvalSpec(method.name, {role: runs.get(name, "") for role, name in row.runs.items()}, m, rc)
            s = evaluate(spec, list(EVAL_TASKS), c.trials, c.eval_seed, self.ws, workers=c.workers)
            out[m] = {"success_rate": s.success_rate, "seconds": time.perf_counter() - t0}
            self.say(f"eval {m}: {100 * s.success_rate:.0f}% over {len(s.results)} rollouts")
        return out

    def latency_specs(self, runs: dict[str, str]) -> tuple[Any, Any] | None:
        """The latency stage's (measured, baseline) eval specs, or None when a run they need is missing."""
        from training.eval.config import EvalSpec, RolloutConfig

        c = self.cfg
        rc = RolloutConfig(max_steps=c.max_steps, width=c.width, height=c.height, torch_threads=c.torch_threads)
        sides = {e.latency: (m, e) for m, e in protocol_rows().values() if e.latency}
        if set(sides) != {"measured", "baseline"} or not all(n in runs for _, e in sides.values() for n in e.runs.values()):
            return None
        (ma, ea), (mb, eb) = sides["measured"], sides["baseline"]
        return (EvalSpec(ma.name, {role: runs[n] for role, n in ea.runs.items()}, ea.label, rc),
                EvalSpec(mb.name, {role: runs[n] for role, n in eb.runs.items()}, eb.label, rc))

    def latency(self, specs: tuple[Any, Any]) -> dict:
        from training.eval.latency import measure_latency

        c = self.cfg
        lat = measure_latency(self.ws, specs[0], specs[1], HUMAN_TASK, c.latency_trials, c.eval_seed + 1,
                              specs[0].rollout, self.state / "latency")
        self.say(lat.text())
        return {"text": lat.text(), "measured": lat.measured, "baseline": lat.baseline, "measured_ms": lat.measured_ms,
                "measured_hi_ms": lat.measured_hi_ms, "measured_lo_ms": lat.measured_lo_ms,
                "baseline_ms": lat.baseline_ms, "ratio": lat.ratio}

    def check_config(self) -> None:
        """A workspace belongs to one config: resuming with another would mix their stages."""
        path = self.state / "config.json"
        mine = self.cfg.to_json()
        if path.exists():
            # A config from before protocols existed held the paper's, without recovery data.
            theirs = {**PRE_PROTOCOL_FIELDS, **json.loads(path.read_text())}
            if theirs["protocol"] == "default" and _was_paper(theirs):
                theirs["protocol"] = "paper"  # the default protocol before it became the 60-demo one
            was = theirs["protocol"]
            if was != self.cfg.protocol:
                raise TrainingError(f"{self.ws} holds an experiment of the {was!r} protocol, not {self.cfg.protocol!r}; "
                                    f"resume with --protocol {was} or use another --workspace")
            ours = json.loads(mine)
            if theirs != ours:
                differ = sorted(k for k in set(theirs) | set(ours) if theirs.get(k) != ours.get(k) and k != "protocol")
                raise TrainingError(f"{self.ws} was started with another experiment config ({path}: "
                                    f"{', '.join(differ)} differ); resume with the same flags or use another "
                                    "--workspace")
            return
        self.state.mkdir(parents=True, exist_ok=True)
        path.write_text(mine)

    def run(self) -> str:
        t0 = time.perf_counter()
        self.check_config()
        self.stage("record", self.record)
        self.stage("splits", self.splits)
        runs = self.stage("train", self.train)
        self.stage("eval", lambda: self.evaluate(runs.get("runs", {})))
        r = runs.get("runs", {})
        specs = self.latency_specs(r) if self.cfg.latency_trials else None
        lat = self.stage("latency", lambda: self.latency(specs)) if specs else {}
        from training.eval.report import report

        table = report(self.ws)
        total = time.perf_counter() - t0
        stages = {p.stem: json.loads(p.read_text()).get("seconds", 0.0) for p in sorted(self.state.glob("*.json"))
                  if p.stem != "config"}
        text = (f"# Experiment report\n\nconfig: `{self.cfg.to_json()}`\n\n"
                f"stage seconds: {json.dumps({k: round(v) for k, v in stages.items()})}; this invocation: {total:.0f} s\n\n"
                f"{table}\n\n" + (f"latency: {lat['text']}\n" if lat else ""))
        (self.state / "report.md").write_text(text)
        return text


def _train_run(method: str, split: str, workspace: str, steps: int, overrides: dict | None, threads: int) -> str:
    """One training run in a worker process -> its run id."""
    import torch

    from training.trainer import train

    torch.set_num_threads(threads)
    return Path(train(method, split, workspace, preset="cpu", steps=steps, overrides=overrides, progress=False)).name


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m training.eval.experiment", description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true", help="the small protocol for a 2-core machine")
    p.add_argument("--protocol", choices=PROTOCOLS, default="default",
                   help="paper: the paper's clean demos; default: the protocol that holds recovery data")
    p.add_argument("--eval-seed", type=int, help="override: the eval command seed (held out from every demo)")
    p.add_argument("-w", "--workspace", help="workspace folder (default: experiment_workspace, or experiment_quick)")
    p.add_argument("--trials", type=int, help="override: trials per method and eval task")
    p.add_argument("--workers", type=int, help="override: processes recording / evaluating in parallel")
    p.add_argument("--methods", help=f"override: comma-separated rows ({', '.join(protocol_rows())})")
    return p


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    try:
        cfg = config_of_args(args)
    except GhostError as exc:
        print(f"experiment: error: {exc}")
        return 2
    exp = Experiment(cfg)
    try:
        print(exp.run())
    except GhostError as exc:
        print(f"experiment: error: {exc}")
        return 2
    except KeyboardInterrupt as exc:
        print(interrupted_line(exp, exc, sys.argv[1:] if argv is None else list(argv)), file=sys.stderr)
        return 130
    return 0


def config_of_args(args: argparse.Namespace) -> ExperimentConfig:
    """The command line's config: the protocol's (``--quick`` sizes), then the overrides."""
    cfg = ExperimentConfig.of_protocol(args.protocol, args.quick)
    methods = tuple(m.strip() for m in args.methods.split(",")) if args.methods else None
    over = {k: v for k, v in (("workspace", args.workspace), ("trials", args.trials), ("workers", args.workers),
                              ("methods", methods)) if v}
    if args.eval_seed is not None:  # 0 is a seed
        over["eval_seed"] = args.eval_seed
    return cfg.with_overrides(over, "experiment config")


def interrupted_line(exp: Experiment, exc: KeyboardInterrupt, argv: list[str]) -> str:
    """Ctrl-C in one line: what the workspace keeps (finished stages and runs, the recordings) and the rerun."""
    import shlex

    done = sorted(p.stem for p in exp.state.glob("*.json") if p.stem != "config") if exp.state.is_dir() else []
    kept = f"finished: {', '.join(done)}" if done else "no stage finished yet"
    found = getattr(exc, "finished", None)
    if found is not None:  # sim.record.RecordingInterrupted: the recordings of this call
        kept += f"; this call recorded {len(found)} demo(s), {len(exc.incomplete)} left incomplete"  # type: ignore[attr-defined]
    cmd = shlex.join(["python", "-m", "training.eval.experiment", *argv])
    return f"experiment: interrupted; {exp.ws} keeps what is done ({kept}); resume with `{cmd}`"


if __name__ == "__main__":
    raise SystemExit(main())
