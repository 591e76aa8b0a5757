"""Where a command's independent tasks run: in this process, a local process pool (the default),
or a Ray cluster (``--executor ray[=ADDRESS]``; docs/scale.md, Compute on Ray).

One interface, :class:`Executor`: :meth:`~Executor.run` takes :class:`Task` s — a name (what a
failure report says), a module-level function and its arguments — and yields ``(i, result)``, ``i``
the task's position, as tasks complete (or in task order). A task that raises,
or whose worker dies, runs again up to ``retries`` times; then the run stops with an
:class:`~ghost_logs.errors.ExecutorError` naming the task. A :class:`GhostError` the task raises is
its answer (bad input, the same on every attempt): passed on at once, not retried. Tasks run in
this process (``workers == 1`` locally) are not retried: their failure is the command's, as before.

After Ctrl-C, :meth:`~Executor.drain` stops what was not started, lets (local pool) or asks (Ray:
``KeyboardInterrupt`` in the task) running tasks to end, and returns the results that arrived
meanwhile. Ray is imported only by :class:`RayExecutor`.
"""

from __future__ import annotations

import multiprocessing as mp
import os
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from typing import Any

from ghost_logs.errors import ExecutorError, GhostError

EXECUTORS = ("local", "ray")
RAY_ADDRESS_ENV = "GHOST_RAY_ADDRESS"
RAY_NICENESS_ENV = "RAY_worker_niceness"  # read by a raylet as it starts
RAY_REQUIREMENT = "ray==2.60.0"  # pinned in pyproject.toml (the `ray` extra)
DEFAULT_RETRIES = 2
EXECUTOR_HELP = (f"where tasks run: local (this machine's process pool, the default) or ray[=ADDRESS] (a Ray "
                 f"cluster; ADDRESS defaults to ${RAY_ADDRESS_ENV}, else a Ray instance on this machine)")


@dataclass(frozen=True)
class ExecutorSpec:
    """``kind`` local | ray; ``address``: the Ray cluster's (``host:port`` or ``ray://host:port``;
    None: ``$GHOST_RAY_ADDRESS``, else the one ``ray start`` left on this machine, else a new one);
    ``retries``: further attempts of a failed task."""

    kind: str = "local"
    address: str | None = None
    retries: int = DEFAULT_RETRIES

    def __post_init__(self) -> None:
        if self.kind not in EXECUTORS:
            raise ExecutorError(f"--executor {self.kind!r} is not one of local, ray, ray=ADDRESS")
        if self.kind == "local" and self.address is not None:
            raise ExecutorError(f"--executor local={self.address}: only ray takes an address (ray=HOST:PORT)")
        if self.address == "":
            raise ExecutorError("--executor ray=: give the cluster's address (ray=HOST:PORT) or just ray")
        if isinstance(self.retries, bool) or not isinstance(self.retries, int) or self.retries < 0:
            raise ExecutorError(f"retries must be an integer >= 0, got {self.retries!r}")

    @classmethod
    def parse(cls, text: str | None) -> ExecutorSpec:
        """``local``, ``ray`` or ``ray=ADDRESS`` (None: local)."""
        kind, sep, address = (text or "local").partition("=")
        return cls(kind.strip().lower(), address.strip() if sep else None)

    def ray_address(self) -> str | None:
        return self.address or os.environ.get(RAY_ADDRESS_ENV) or None


@dataclass(frozen=True)
class Task:
    """One unit of work: ``fn(*args)`` — ``fn`` a module-level function (workers import it by name)."""

    name: str
    fn: Callable[..., Any]
    args: tuple[Any, ...] = ()


Done = tuple[int, Any]  # (position of the task in the list given to run, its result)
Outcome = tuple[str, Any]  # ("ok", result) | ("raised", exception) | ("broken", exception) | ("died", exception)


class Executor:
    """Runs tasks; use as a context manager (``close`` frees workers). Subclasses give ``_submit``
    and ``_next``; submission, retries, the window and the order live here, once."""

    retries: int = DEFAULT_RETRIES
    slots: int = 1  # tasks that run at once

    def __init__(self) -> None:
        self._running: dict[Any, int] = {}

    def run(self, tasks: Sequence[Task], *, window: int | None = None, ordered: bool = False) -> Iterator[Done]:
        """Yield ``(i, result)`` as tasks complete (``ordered``: in task order). At most ``window``
        tasks are running or finished and held for their turn (None: no bound) — bounds memory
        when results are big."""
        attempts, queue = [0] * len(tasks), deque(range(len(tasks)))
        held: dict[int, Any] = {}
        nxt, limit = 0, window or self._window(len(tasks))
        while queue or self._running:
            # the next task in order always goes (a retried one waits at the queue's head): else the
            # window could fill with later results held for it, and nothing would run
            while queue and (len(self._running) + len(held) < limit or queue[0] <= nxt):
                i = queue.popleft()
                attempts[i] += 1
                self._running[self._submit(tasks[i])] = i
            handle, (what, value) = self._next()
            i = self._running.pop(handle)
            if what == "ok" and not ordered:
                yield i, value
            elif what == "ok":
                held[i] = value
                while nxt in held:
                    yield nxt, held.pop(nxt)
                    nxt += 1
            elif isinstance(value, GhostError):
                raise value  # the task's answer to bad input: the same on every attempt
            elif what == "died" or attempts[i] > self.retries:
                raise self._give_up(tasks[i], attempts[i] if what != "died" else self.retries + 1, value) from value
            else:
                queue.extendleft(reversed(self._recover(i) if what == "broken" else [i]))

    def _window(self, n: int) -> int:
        return n  # all submitted: a local pool queues them itself (and drops the queue on close)

    def _submit(self, task: Task) -> Any:
        raise NotImplementedError

    def _next(self) -> tuple[Any, Outcome]:
        """Wait for one running task to end: its handle and outcome."""
        raise NotImplementedError

    def _recover(self, i: int) -> list[int]:
        """The workers broke under task ``i``: the tasks to run again (``self._running`` emptied)."""
        return [i]

    def drain(self) -> list[Done]:
        """After an interrupt: stop queued tasks, end running ones; the results that arrived meanwhile."""
        return []

    def close(self) -> None:
        pass

    def _settle(self) -> None:
        """The run stopped early (an error): let the running tasks end — their work is kept."""

    def __enter__(self) -> Executor:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, *exc: object) -> None:
        if self._running:
            if exc_type is not None and issubclass(exc_type, KeyboardInterrupt):
                self.drain()
            else:
                self._settle()
        self.close()

    def _give_up(self, task: Task, attempts: int, exc: BaseException) -> ExecutorError:
        what = f"{type(exc).__name__}: {exc}".splitlines()[0][:300]
        return ExecutorError(f"task {task.name} failed {attempts} time(s), the last: {what}; the tasks that finished "
                             "are kept — fix the cause and run the command again")


class InProcess(Executor):
    """Tasks one after another in this process (``workers == 1``: no pool to start)."""

    def run(self, tasks: Sequence[Task], *, window: int | None = None, ordered: bool = False) -> Iterator[Done]:
        for i, t in enumerate(tasks):
            yield i, t.fn(*t.args)


class LocalPool(Executor):
    """A pool of ``workers`` spawned processes (spawn, not fork: each worker makes its own OpenGL
    context and torch threads, and the parent may hold DuckDB or thread state). A worker that
    dies breaks the pool: a new one is started and every unfinished task runs again, each
    charged one attempt."""

    context = mp.get_context("spawn")

    def __init__(self, workers: int, retries: int = DEFAULT_RETRIES, *,
                 initializer: Callable[..., None] | None = None, initargs: tuple[Any, ...] = ()) -> None:
        super().__init__()
        self.slots, self.retries, self._init = workers, retries, (initializer, initargs)
        self._pool: ProcessPoolExecutor | None = None
        self._new_pool()

    def _new_pool(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
        self._pool = ProcessPoolExecutor(max_workers=self.slots, mp_context=self.context,
                                         initializer=self._init[0], initargs=self._init[1])

    def _submit(self, task: Task) -> Future[Any]:
        assert self._pool is not None
        return self._pool.submit(task.fn, *task.args)

    def _next(self) -> tuple[Any, Outcome]:
        f = next(iter(wait(list(self._running), return_when=FIRST_COMPLETED)[0]))
        exc = f.exception()
        if exc is None:
            return f, ("ok", f.result())
        return f, ("broken" if isinstance(exc, BrokenProcessPool) else "raised", exc)

    def _recover(self, i: int) -> list[int]:
        again = sorted([i, *self._running.values()])
        self._running.clear()
        self._new_pool()
        return again

    def drain(self) -> list[Done]:
        assert self._pool is not None
        self._pool.shutdown(wait=True, cancel_futures=True)
        out = [(i, f.result()) for f, i in self._running.items()
               if f.done() and not f.cancelled() and f.exception() is None]
        self._running.clear()
        return out

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None


def _call(fn: Callable[..., Any], args: tuple[Any, ...]) -> Any:
    return fn(*args)


class RayExecutor(Executor):
    """Tasks as Ray tasks of one CPU each on the cluster at ``spec``'s address; this process is the
    driver. A worker that dies is retried by Ray itself (``max_retries``), a task that raises by
    :meth:`Executor.run`; both up to ``retries`` times. Joins a Ray already initialised in this
    process (and leaves it running), else connects — or starts one — and disconnects on ``close``."""

    def __init__(self, spec: ExecutorSpec) -> None:
        super().__init__()
        self.ray = import_ray()
        self.retries = spec.retries
        self._owner = False
        if not self.ray.is_initialized():
            _connect(self.ray, spec.ray_address())
            self._owner = True
        self.slots = max(1, int(self.ray.cluster_resources().get("CPU", 1)))
        self._remote = self.ray.remote(num_cpus=1, max_retries=spec.retries)(_call)

    def _window(self, n: int) -> int:
        return self.slots  # no queue on the cluster: what is submitted runs, so a stop drops nothing running

    def _submit(self, task: Task) -> Any:
        return self._remote.options(name=_ray_name(task.name)).remote(task.fn, task.args)

    def _next(self) -> tuple[Any, Outcome]:
        from ray.exceptions import RayError, RayTaskError

        ref = self.ray.wait(list(self._running), num_returns=1)[0][0]
        try:
            return ref, ("ok", self.ray.get(ref))
        except RayTaskError as exc:  # the task raised: its own exception is exc.cause
            return ref, ("raised", exc.cause if isinstance(exc.cause, BaseException) else exc)
        except RayError as exc:  # its worker died on every attempt Ray made
            return ref, ("died", exc)

    def drain(self) -> list[Done]:
        """Queued tasks are dropped, running ones get KeyboardInterrupt (an episode writer closes its
        file as incomplete); what finished is returned."""
        for ref in self._running:
            self.ray.cancel(ref, force=False)
        out = []
        for ref, i in self._running.items():
            try:
                out.append((i, self.ray.get(ref)))
            except (self.ray.exceptions.RayError, KeyboardInterrupt):
                continue
        self._running.clear()
        return out

    def _settle(self) -> None:
        self.ray.wait(list(self._running), num_returns=len(self._running))
        self._running.clear()

    def close(self) -> None:
        if self._owner and self.ray.is_initialized():
            self.ray.shutdown()


def _ray_name(name: str) -> str:
    return os.path.basename(name)[:100] or "task"


def import_ray() -> Any:
    try:
        import ray
    except ModuleNotFoundError:
        raise ExecutorError(f"--executor ray needs Ray, which is not installed in this environment; install it "
                            f"(pip install '{RAY_REQUIREMENT}') or run with --executor local") from None
    return ray


def _connect(ray: Any, address: str | None) -> None:
    where = address or "this machine"
    hint = (f"start one there with `ray start --head` and pass its address (--executor ray=HOST:PORT or "
            f"${RAY_ADDRESS_ENV})")
    _probe(address, hint)
    # A Ray instance started here runs its workers at this process's priority, as a local pool's
    # are (Ray's default lowers them by 15, which on a loaded machine halves their share of CPU).
    os.environ.setdefault(RAY_NICENESS_ENV, "0")
    try:
        ray.init(address=address, logging_level="WARNING", log_to_driver=True)
    except (ConnectionError, TimeoutError, RuntimeError, ValueError) as exc:
        raise ExecutorError(f"--executor ray: cannot reach a Ray cluster at {where} "
                            f"({str(exc).splitlines()[0][:200]}); {hint}") from None


def _probe(address: str | None, hint: str, timeout_s: float = 5.0) -> None:
    """Fail in seconds when nothing listens at ``host:port`` (Ray itself retries for a minute or more)."""
    import socket

    host, sep, port = (address or "").removeprefix("ray://").rpartition(":")
    if not sep or not port.isdigit():
        return  # "auto", "local" or none: Ray finds (or starts) the cluster itself
    try:
        socket.create_connection((host or "127.0.0.1", int(port)), timeout=timeout_s).close()
    except OSError as exc:
        raise ExecutorError(f"--executor ray={address}: nothing answers there ({exc.strerror or exc}); {hint}") from None


def open_executor(spec: ExecutorSpec | None, workers: int = 1, *, initializer: Callable[..., None] | None = None,
                  initargs: tuple[Any, ...] = ()) -> Executor:
    """The executor ``spec`` asks for: Ray, else a local pool of ``workers`` (in this process for 1).
    ``initializer(*initargs)`` runs once in each local pool worker."""
    spec = spec or ExecutorSpec()
    if spec.kind == "ray":
        return RayExecutor(spec)
    if workers <= 1:
        return InProcess()
    return LocalPool(workers, spec.retries, initializer=initializer, initargs=initargs)
