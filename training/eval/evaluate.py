"""``ghost eval``: N trials of a method per task on held-out seeds, in a process pool or on a Ray
cluster (:mod:`ghost_logs.executors`), resumable.

Rollouts go to ``<workspace>/episodes/rollouts/<label>-<tag>/<task>_<trial>_s<seed>.mcap``; the
tag names the method, its checkpoints and the rollout config, so rerunning the same command
finds its finished rollouts and runs only the missing ones, while a new checkpoint or setting
starts a fresh folder. The workspace is indexed at the end, so ``ghost report`` sees them.

A workspace on object storage (``-w s3://bucket/prefix``) gets its rollouts under its own
``episodes/rollouts/``: each is written in the workspace's local cache folder, uploaded when
closed (:func:`ghost_logs.storage.publish`, whole or not at all, as ``ghost sim record`` does) and
the local copy dropped; a rerun finds the finished ones with one listing of the remote folder.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

from tqdm import tqdm

from ghost_logs import storage
from ghost_logs.errors import TrainingError
from ghost_logs.executors import ExecutorSpec, Task, open_executor
from ghost_logs.workspace import Workspace
from training.eval.config import EvalSpec
from training.eval.runner import RolloutJob, RolloutResult, run_rollout
from training.eval.seeds import check_held_out, eval_seeds


@dataclass
class EvalSummary:
    results: list[RolloutResult]
    resumed: int          # rollouts found finished and not run again
    folder: Path | str    # the rollouts' folder (its URL in a workspace on object storage)

    @property
    def success_rate(self) -> float:
        return sum(r.success for r in self.results) / max(len(self.results), 1)


def _finished(path: Path | str, job: RolloutJob) -> RolloutResult | None:
    """The result of a rollout already on disk (or uploaded: ``path`` a URL), or None when it must
    run (missing or unreadable)."""
    if isinstance(path, Path) and not path.is_file():
        return None
    from ghost_logs.log.reader import EpisodeReader

    try:
        with EpisodeReader(path) as r:
            rec = r.record
    except Exception:  # noqa: BLE001 - an unreadable leftover is rerun (the rerun replaces it)
        if isinstance(path, Path):
            path.unlink(missing_ok=True)
        return None
    o = rec.outcome
    return RolloutResult(str(path), job.task, job.seed, bool(o.success), o.steps_completed, o.steps_total,
                         rec.num_steps, o.failure_reason)


def plan_jobs(spec: EvalSpec, tasks: list[str], trials: int, seed: int, workspace: str | Path) -> tuple[list[RolloutJob], Path]:
    """The jobs of one evaluation (validated: tasks, runs, held-out seeds)."""
    from sim.tasks import get_task
    from training.eval.learned import build_policy

    for t in tasks:
        get_task(t)
    if not tasks:
        raise TrainingError("give at least one --task")
    ws = storage.location(workspace)
    seeds = eval_seeds(seed, trials)
    check_held_out(ws, seeds)
    # Load the policy once here: a wrong run id fails now, once, not in every worker.
    policy = build_policy(spec.method, spec.runs, str(ws), spec.rollout)
    tag = spec.tag(policy.checkpoint)
    folder = Workspace.of(ws).rollouts_dir / f"{spec.label}-{tag}"
    jobs = [
        RolloutJob(method=spec.method, task=task, seed=s, trial=i, path=str(folder / f"{task}_{i:04d}_s{s}.mcap"),
                   label=spec.label, tag=tag, runs=dict(spec.runs), workspace=str(ws), cfg=spec.rollout)
        for task in tasks for i, s in enumerate(seeds)
    ]
    return jobs, folder


class _Uploads:
    """A remote workspace's rollouts: where each local file goes (its URL), which are there already."""

    def __init__(self, workspace: str | Path, folder: Path) -> None:
        ws = Workspace.of(storage.location(workspace))
        self.folder: Path | str = folder
        self.listed: dict[str, storage.Stat] = {}
        self.root, self.remote = ws.root, ws.remote
        if self.remote:
            self.folder = self.url(folder)
            self.listed = storage.list_files(self.folder, ".mcap")  # one listing, not a request per trial

    def url(self, local: Path) -> str:
        return str(storage.join(self.remote or "", local.relative_to(self.root).as_posix()))

    def finished(self, job: RolloutJob) -> RolloutResult | None:
        """The job's finished rollout: uploaded, or left locally by an upload that did not happen."""
        local = Path(job.path)
        if self.remote and self.url(local) in self.listed:
            return _finished(self.url(local), job)
        done = _finished(local, job)
        return self.publish(done) if done is not None else None

    def publish(self, r: RolloutResult) -> RolloutResult:
        """Upload a closed rollout and drop the local copy (remote workspace; else ``r`` unchanged)."""
        if not self.remote:
            return r
        local = Path(r.path)
        storage.publish(local, self.url(local))
        local.unlink()
        return replace(r, path=self.url(local))


def _absolute(job: RolloutJob) -> RolloutJob:
    ws = job.workspace if storage.is_url(job.workspace) else str(Path(job.workspace).absolute())
    return replace(job, path=str(Path(job.path).absolute()), workspace=ws)


def evaluate(spec: EvalSpec, tasks: list[str], trials: int, seed: int, workspace: str | Path, *,
             workers: int | ExecutorSpec = 1, progress: bool = True, index: bool = True) -> EvalSummary:
    """Run (or resume) the evaluation and index the workspace; returns every trial's result.
    ``workers``: rollout processes on this machine, or an :class:`ExecutorSpec` of where to run
    them (ray: on a Ray cluster, as many at once as it has CPUs; the workspace a folder every node sees)."""
    executor, workers = (workers, 1) if isinstance(workers, ExecutorSpec) else (None, workers)
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise TrainingError(f"workers must be a positive integer, got {workers!r}")
    jobs, folder = plan_jobs(spec, tasks, trials, seed, workspace)
    uploads = _Uploads(workspace, folder)
    results: dict[int, RolloutResult] = {}
    todo: list[tuple[int, RolloutJob]] = []
    for i, job in enumerate(jobs):
        done = uploads.finished(job)
        if done is None:
            todo.append((i, job))
        else:
            results[i] = done
    resumed = len(results)
    bar = tqdm(total=len(jobs), initial=resumed, desc=f"eval {spec.label}", unit="trial", disable=not progress)

    def tick(i: int, r: RolloutResult) -> None:
        results[i] = r = uploads.publish(r)
        ok = sum(x.success for x in results.values())
        bar.set_postfix_str(f"success {ok}/{len(results)} = {100 * ok / len(results):.0f}%", refresh=False)
        bar.update()

    # Workers get absolute paths: a Ray worker's folder need not be this one's.
    tasks = [Task(job.path, run_rollout, (_absolute(job),)) for _, job in todo]
    try:
        with open_executor(executor, workers if len(todo) > 1 else 1) as ex:
            for k, r in ex.run(tasks):
                i, job = todo[k]
                tick(i, replace(r, path=job.path))
    finally:
        bar.close()
        if index:
            from ghost_logs.catalog.indexer import index_workspace

            index_workspace(workspace)
    return EvalSummary([results[i] for i in sorted(results)], resumed, uploads.folder)
