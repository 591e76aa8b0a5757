"""``ghost sim record``: write demonstration episodes, one MCAP file per episode.

Episode seeds derive from the command's ``seed``: episode ``i`` gets
``np.random.SeedSequence(seed).spawn(N)[i].generate_state(1)[0]`` (a uint32), so the same command
writes the same episodes, and asking for more episodes keeps the first ones unchanged. Log time
is simulation time and the record keeps only the date, so the same command writes the same bytes
(on the same day); the episode id is a uuid5 of the task, embodiment, seed and every setting that
changes the data (``sim.info``).

A workspace on object storage (``s3://bucket/prefix``) is recorded into its local cache folder and
each finished episode is uploaded (:func:`ghost_logs.storage.publish`: whole or not at all); an
upload that fails stops the command with one line, the episode kept locally.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
from tqdm import tqdm

from ghost_logs import storage
from ghost_logs.errors import SimError
from ghost_logs.executors import ExecutorSpec, LocalPool, Task, open_executor
from ghost_logs.workspace import Workspace
from sim.config import EpisodeConfig, check_seed
from sim.episode import check_recovery, run_episode
from sim.model import EMBODIMENTS
from sim.tasks import get_task


@dataclass(frozen=True)
class RecordedEpisode:
    path: Path
    task: str
    embodiment: str
    seed: int
    num_steps: int
    success: bool
    steps_completed: int
    failure_reason: str


def episode_seeds(seed: int, episodes: int) -> list[int]:
    """Seeds of ``episodes`` episodes derived from one command seed (prefix-stable)."""
    seed = check_seed(seed)
    return [int(c.generate_state(1)[0]) for c in np.random.SeedSequence(seed).spawn(episodes)]


def episode_path(workspace: Path, task: str, embodiment: str, seed: int, index: int) -> Path:
    return Workspace.of(workspace).episodes_dir / f"{task}_{embodiment}_s{seed}_{index:04d}.mcap"


def record_one(task: str, embodiment: str, seed: int, path: str | Path, cfg: EpisodeConfig,
               overwrite: bool = False) -> RecordedEpisode:
    """Worker: a plain function of (task, seed, config) that writes one episode file."""
    r = run_episode(task, seed, embodiment, cfg, path, overwrite=overwrite)
    return RecordedEpisode(Path(path), task, embodiment, seed, r.num_steps, bool(r.outcome.success),
                           r.outcome.steps_completed, r.outcome.failure_reason)


def _star(args: tuple) -> RecordedEpisode:
    return record_one(*args)


@dataclass(frozen=True)
class RecordJob:
    """One ``ghost sim record`` job: ``episodes`` demonstrations of ``task`` by ``embodiment`` from the
    command seed ``seed`` into ``workspace/episodes/``; ``workers`` > 1 records in a process pool,
    ``executor`` ray on a Ray cluster (:mod:`ghost_logs.executors`; the same episodes either way).

    ``width`` / ``height`` (pixels), ``layout`` (``default`` | ``paper``), ``miss_prob`` and
    ``dart_noise_m`` (``RecoveryConfig``: recovery demonstrations) override ``config``'s.
    ``overwrite`` replaces complete episodes; an *incomplete* one (an interrupted recording) is
    always recorded again, the old file kept until the new one is finished. ``resume`` keeps the
    complete ones and records the rest (after a stopped or failed run: the same seeds, so the
    same episodes as one uninterrupted run).
    """

    task: str
    embodiment: str
    episodes: int
    seed: int
    workspace: str | Path
    workers: int = 1
    width: int | None = None
    height: int | None = None
    config: EpisodeConfig | None = None
    overwrite: bool = False
    layout: str | None = None
    miss_prob: float | None = None
    dart_noise_m: float | None = None
    executor: ExecutorSpec | None = None
    resume: bool = False

    def __post_init__(self) -> None:
        if self.resume and self.overwrite:
            raise SimError("--resume keeps complete episodes and --overwrite replaces them; give one of the two")
        get_task(self.task)  # validates the name, listing the valid ones
        if self.embodiment not in EMBODIMENTS:
            raise SimError(f"embodiment {self.embodiment!r} is not valid; choose one of {', '.join(EMBODIMENTS)}")
        check_recovery(self.episode_config().recovery, self.embodiment)
        for what in ("episodes", "workers"):
            n = getattr(self, what)
            if isinstance(n, bool) or not isinstance(n, int) or n < 1:
                raise SimError(f"{what} must be a positive integer, got {n!r}")
        check_seed(self.seed)

    def episode_config(self) -> EpisodeConfig:
        cfg = self.config or EpisodeConfig()
        if self.layout is not None:
            cfg = replace(cfg, layout=self.layout)  # validated by EpisodeConfig
        if self.miss_prob is not None or self.dart_noise_m is not None:
            rec = cfg.recovery
            cfg = replace(cfg, recovery=replace(  # validated by RecoveryConfig
                rec, miss_prob=rec.miss_prob if self.miss_prob is None else self.miss_prob,
                dart_noise_m=rec.dart_noise_m if self.dart_noise_m is None else self.dart_noise_m))
        if self.width is not None or self.height is not None:
            cfg = replace(cfg, scene=replace(cfg.scene, width=self.width or cfg.scene.width,
                                             height=self.height or cfg.scene.height))
        return cfg

    def paths(self) -> list[Path]:
        return [episode_path(Path(self.workspace), self.task, self.embodiment, self.seed, i)
                for i in range(self.episodes)]


def record_episodes(job: RecordJob, *, progress: bool = True) -> list[Path] | list[str]:
    """Record ``job``'s demonstrations; returns the paths (URLs for a remote workspace) in episode order."""
    ws = Workspace.of(job.workspace)
    if ws.remote:
        return _record_remote(job, ws, progress)
    cfg = job.episode_config()
    paths = job.paths()
    kept = {p for p in paths if job.resume and _is_complete(p)}
    replace_paths = _paths_to_replace([p for p in paths if p not in kept], job.overwrite)
    Workspace.of(job.workspace).episodes_dir.mkdir(parents=True, exist_ok=True)
    jobs = [(job.task, job.embodiment, s, p, cfg, p in replace_paths)
            for s, p in zip(episode_seeds(job.seed, job.episodes), paths, strict=True) if p not in kept]
    bar = tqdm(total=job.episodes, initial=len(kept), desc=f"{job.task} ({job.embodiment})", unit="ep",
               disable=not progress)
    done: list[RecordedEpisode] = []
    try:
        _run_jobs(jobs, job, done, bar)
    except KeyboardInterrupt:
        bar.close()
        finished = {r.path for r in done}
        raise RecordingInterrupted(sorted(finished), _incomplete(paths, finished)) from None
    finally:
        bar.close()
    recorded = {r.path for r in done}
    return [p for p in paths if p in kept or p in recorded]


def _is_complete(path: Path) -> bool:
    from ghost_logs.errors import GhostError
    from ghost_logs.log.reader import EpisodeReader

    try:
        with EpisodeReader(path) as r:
            return r.record.status == "complete"
    except GhostError:  # missing, or not an episode: recorded (or refused) as without --resume
        return False


def _record_remote(job: RecordJob, ws: Workspace, progress: bool) -> list[str]:
    """Record into the workspace's local cache folder, then upload each episode and drop the local copy."""
    assert ws.remote is not None
    urls = [str(storage.join(ws.remote, p.relative_to(ws.root).as_posix())) for p in replace(job, workspace=ws.root).paths()]
    existing = [] if job.overwrite else [u for u in urls if storage.stat(u) is not None]
    if existing:
        raise SimError(f"{existing[0]} already exists ({len(existing)} of {len(urls)} objects); pass --overwrite "
                       "or use another --seed/--workspace")
    local = record_episodes(replace(job, workspace=ws.root, overwrite=True, resume=False), progress=progress)
    for p, url in zip(local, urls, strict=True):
        storage.publish(Path(p), url)
        Path(p).unlink()
    return urls


def _paths_to_replace(paths: list[Path], overwrite: bool) -> set[Path]:
    """The existing files of ``paths`` that this job records again: all with ``overwrite``, else the
    ones a failed recording left (incomplete or empty); a complete episode is refused."""
    existing = [p for p in paths if p.exists()]
    if overwrite:
        return set(existing)
    complete = [p for p in existing if not _left_by_a_failed_recording(p)]
    if complete:
        raise SimError(f"{complete[0]} already exists ({len(complete)} of {len(paths)} files); pass --overwrite "
                       "or use another --seed/--workspace")
    return set(existing)


def _left_by_a_failed_recording(path: Path) -> bool:
    from ghost_logs.errors import GhostError
    from ghost_logs.log.reader import EpisodeReader

    if path.stat().st_size == 0:
        return True
    try:
        with EpisodeReader(path) as r:
            return r.record.status == "incomplete"
    except GhostError:  # not an episode we can read: not ours to replace silently
        return False


def _run_jobs(jobs: list[tuple], job: RecordJob, done: list[RecordedEpisode], bar: tqdm) -> None:
    """Record ``jobs`` where ``job`` says; ``done`` gets each finished episode (its path as planned)."""
    stop = LocalPool.context.Event()
    # Workers get absolute paths: a Ray worker's folder need not be this one's.
    tasks = [Task(str(j[3]), _pool_job, ((*j[:3], Path(j[3]).absolute(), *j[4:]),)) for j in jobs]
    with open_executor(job.executor, job.workers, initializer=_init_worker, initargs=(stop,)) as ex:
        try:
            for i, r in ex.run(tasks):
                done.append(replace(r, path=jobs[i][3]))
                bar.update()
        except KeyboardInterrupt:
            # Ctrl-C: queued episodes are skipped, running ones end (a worker that got the interrupt
            # too closes its file as incomplete); what finished, also meanwhile, is reported.
            stop.set()
            seen = {r.path for r in done}
            done.extend(replace(r, path=jobs[i][3]) for i, r in ex.drain()
                        if r is not None and jobs[i][3] not in seen)
            raise


# A pool worker's stop flags: the parent's (set on Ctrl-C) and its own (it got the interrupt).
_worker: dict[str, object] = {}


def _init_worker(stop: object) -> None:
    _worker.update(stop=stop, interrupted=False)


def _pool_job(job: tuple) -> RecordedEpisode | None:
    stop = _worker.get("stop")
    if _worker.get("interrupted") or (stop is not None and stop.is_set()):  # type: ignore[attr-defined]
        return None  # the recording was interrupted: do not start another episode
    try:
        return _star(job)
    except KeyboardInterrupt:
        if "stop" in _worker:  # a local pool worker: it starts no further episode
            _worker["interrupted"] = True
        raise


class RecordingInterrupted(KeyboardInterrupt):
    """Ctrl-C during :func:`record_episodes`: what was kept. ``finished``: complete episodes
    written by this call; ``incomplete``: the episodes in progress, closed with their steps so far."""

    def __init__(self, finished: list[Path], incomplete: list[Path]) -> None:
        super().__init__(f"interrupted: kept {len(finished)} finished and {len(incomplete)} incomplete episodes")
        self.finished, self.incomplete = finished, incomplete


def _incomplete(paths: list[Path], finished: set[Path]) -> list[Path]:
    """The episodes of ``paths`` left incomplete (an interrupted re-recording sits beside the old file)."""
    from ghost_logs.errors import GhostError
    from ghost_logs.log.reader import EpisodeReader

    out = []
    for p in paths:
        for q in (p, p.with_name(f"{p.name.removesuffix('.mcap')}.interrupted.mcap")):
            if q in finished or not q.exists():
                continue
            try:
                with EpisodeReader(q) as r:
                    if r.record.status == "incomplete":
                        out.append(q)
            except GhostError:  # unreadable: reported by `ghost logs check`, not claimed here
                continue
    return out
