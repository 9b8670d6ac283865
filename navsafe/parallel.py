"""One function to map work over tokens: sequential, a process pool (default), or Ray.

Results are yielded as they complete (not in input order), so callers can persist each one at
once and a killed run loses only what was in flight.

A worker process that dies (a segfault in an agent, ``os._exit``, the OOM killer) does not end
the run: the items that were in flight in the broken pool are run again one at a time, each in a
fresh process; an item whose process dies again is handed to ``on_crash(item, reason)``, whose
return value is yielded as its result (``"worker crashed: exit code 3"``). The rest goes on in a
new pool.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from typing import Any, TypeVar

from navsafe.errors import NavsafeError

T = TypeVar("T")
R = TypeVar("R")

BACKENDS = ("sequential", "process", "ray")
CrashHandler = Callable[[Any, str], Any]


class WorkerCrash(ChildProcessError):
    """A worker process died on an item and no ``on_crash`` handler was given (an ``OSError``: the
    machine's trouble, such as memory, said in one line at the CLI)."""


def default_workers() -> int:
    return max(1, (os.cpu_count() or 1))


def map_tokens(
    func: Callable[[T], R],
    items: Sequence[T],
    backend: str = "process",
    workers: int | None = None,
    initializer: Callable[..., None] | None = None,
    initargs: tuple[Any, ...] = (),
    on_crash: CrashHandler | None = None,
) -> Iterator[R]:
    """Apply ``func`` to every item and yield the results as they complete.

    ``func`` and ``initializer`` must be picklable (module-level) for the process and Ray
    backends; ``initializer(*initargs)`` runs once per worker (e.g. to build a loader and an agent),
    not at all for no items.
    With ``workers == 1`` or a single item, the process backend runs in-process (where a crash is
    the caller's own). ``on_crash(item, reason)`` gives the result of an item whose worker died
    twice; without it such an item raises :class:`WorkerCrash`.
    """
    if backend not in BACKENDS:
        raise NavsafeError(f"unknown backend {backend!r}; choose one of {', '.join(BACKENDS)}")
    workers = workers or default_workers()
    if workers < 1:
        raise NavsafeError(f"workers must be >= 1, got {workers}")
    if not items:  # nothing to do: no worker, no initializer (which may build a loader or load an agent)
        return
    if backend == "sequential" or (backend == "process" and (workers == 1 or len(items) <= 1)):
        if initializer is not None:
            initializer(*initargs)
        for item in items:
            yield func(item)
        return
    if backend == "process":
        yield from _process_pool(func, items, workers, initializer, initargs, on_crash)
        return
    yield from _ray(func, items, workers, initializer, initargs)


#: Heavy modules a worker would import again on start (seconds each: torch about 3, scipy.signal
#: about 2); the fork server imports those the parent has imported, once, before forking workers.
PRELOAD_IF_LOADED = ("numpy", "pandas", "pyarrow.parquet", "scipy.signal", "shapely", "torch", "torchvision")


def _context(*functions: Callable[..., Any] | None):
    """Worker processes are forked from a fork server (never from this process, which may hold
    threads: torch, BLAS), which has imported :data:`PRELOAD_IF_LOADED` modules this process uses
    and the modules of ``functions``: a new pool starts in a fraction of a second instead of each
    worker importing torch and scipy again. Where there is no fork server (Windows), spawn. The
    fork server's module list is fixed when it starts (the first pool of this process)."""
    import multiprocessing as mp
    import sys

    if "forkserver" not in mp.get_all_start_methods():
        return mp.get_context("spawn")
    ctx = mp.get_context("forkserver")
    preload = [m for m in PRELOAD_IF_LOADED if m in sys.modules]
    preload += [f.__module__ for f in functions if f is not None and f.__module__ not in ("__main__", None)]
    ctx.set_forkserver_preload(list(dict.fromkeys(preload)))
    return ctx


def _in_parent_environment(env: dict[str, str], initializer: Callable[..., None] | None, *initargs: Any) -> None:
    """A worker's start: the parent's environment as it is now (a forked worker would otherwise
    see the fork server's, from when it started), then the caller's initializer."""
    os.environ.clear()
    os.environ.update(env)
    if initializer is not None:
        initializer(*initargs)


def _process_pool(func, items, workers, initializer, initargs, on_crash) -> Iterator[Any]:
    queue = list(items)[::-1]  # pop() from the end keeps input order
    while queue:
        in_flight: dict[Any, Any] = {}
        broken = False
        with ProcessPoolExecutor(max_workers=workers, mp_context=_context(func, initializer),
                                 initializer=_in_parent_environment,
                                 initargs=(dict(os.environ), initializer, *initargs)) as pool:
            while queue and len(in_flight) < 4 * workers:  # a bounded number of futures in flight
                item = queue.pop()
                in_flight[pool.submit(func, item)] = item
            while in_flight:
                done, _ = wait(in_flight, return_when=FIRST_COMPLETED)
                for fut in done:
                    try:
                        result = fut.result()
                    except BrokenProcessPool:
                        broken = True
                        break
                    in_flight.pop(fut)
                    yield result
                    if queue:
                        item = queue.pop()
                        in_flight[pool.submit(func, item)] = item
                if broken:
                    break
        if broken:  # the pool is gone: every item it held runs alone, in a process of its own
            for item in in_flight.values():
                yield _isolated(func, item, initializer, initargs, on_crash)


def _isolated(func, item, initializer, initargs, on_crash) -> Any:
    ctx = _context(func, initializer)
    parent, child = ctx.Pipe(duplex=False)
    proc = ctx.Process(target=_run_one, args=(func, item, initializer, initargs, dict(os.environ), child), daemon=True)
    proc.start()
    child.close()
    try:
        result = parent.recv()
    except EOFError:
        result = None
    proc.join()
    if result is not None and result[0] == "ok":
        return result[1]
    if result is not None:  # the function raised: that is its own error, not a crash
        raise result[1]
    reason = f"worker crashed: exit code {proc.exitcode}"
    if on_crash is None:
        raise WorkerCrash(f"{reason} on {item!r}")
    return on_crash(item, reason)


def _run_one(func, item, initializer, initargs, env, conn) -> None:
    try:
        _in_parent_environment(env, initializer, *initargs)
        conn.send(("ok", func(item)))
    except BaseException as exc:  # noqa: BLE001 - sent back to the parent to raise there
        conn.send(("raised", exc))
    finally:
        conn.close()


def _ray_runtime_env() -> dict[str, Any]:
    """Ray workers import this checkout's packages: its root on their PYTHONPATH (an installed
    navsafe needs nothing; a cluster whose nodes lack it needs the package installed there)."""
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    path = os.pathsep.join(p for p in (root, os.environ.get("PYTHONPATH", "")) if p)
    return {"env_vars": {"PYTHONPATH": path}}


class _RayWorker:
    """One Ray actor: ``initializer(*initargs)`` once, then ``func`` per item (per-worker state such
    as a loaded agent or scene loader lives as long as the actor)."""

    def __init__(self, func, initializer, initargs) -> None:
        self.func = func
        if initializer is not None:
            initializer(*initargs)

    def run(self, item):
        return self.func(item)


def _ray(func, items, workers, initializer, initargs) -> Iterator[Any]:
    """Items over a pool of Ray actors, results as they complete. Without ``RAY_ADDRESS`` a local
    Ray of ``workers`` CPUs is started for the call; with it, the running cluster is used and the
    pool has one actor per CPU of the cluster."""
    try:
        import ray
    except ImportError:
        raise NavsafeError("backend 'ray' needs the optional extra: pip install 'navsafe[ray]'") from None
    started = False
    address = os.environ.get("RAY_ADDRESS")
    if not ray.is_initialized():
        if address:  # a running cluster (`ray start --head` ...): its resources, not ours, set the parallelism
            ray.init(address=address, log_to_driver=False, runtime_env=_ray_runtime_env())
        else:  # a local instance of `workers` CPUs, for this call only
            ray.init(address="local", num_cpus=workers, include_dashboard=False, log_to_driver=False,
                     runtime_env=_ray_runtime_env())
        started = True
    try:
        cpus = int(ray.cluster_resources().get("CPU", workers)) if address else workers
        n_actors = max(1, min(len(items), cpus))
        actor_cls = ray.remote(num_cpus=1)(_RayWorker)
        actors = [actor_cls.remote(func, initializer, initargs) for _ in range(n_actors)]
        pending: dict[Any, Any] = {}  # ref -> actor
        queue = list(items)
        queue.reverse()
        for actor in actors:
            if queue:
                pending[actor.run.remote(queue.pop())] = actor
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1)
            actor = pending.pop(done[0])
            if queue:
                pending[actor.run.remote(queue.pop())] = actor
            yield ray.get(done[0])
    finally:
        if started:
            ray.shutdown()
