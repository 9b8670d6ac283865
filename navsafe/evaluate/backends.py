"""One function to map work over tokens: sequential, a process pool (default), or Ray.

Results are yielded as they complete (not in input order), so callers can persist each one at
once and a killed run loses only what was in flight.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from typing import Any, TypeVar

T = TypeVar("T")
R = TypeVar("R")

BACKENDS = ("sequential", "process", "ray")


def default_workers() -> int:
    return max(1, (os.cpu_count() or 1))


def map_tokens(
    func: Callable[[T], R],
    items: Sequence[T],
    backend: str = "process",
    workers: int | None = None,
    initializer: Callable[..., None] | None = None,
    initargs: tuple[Any, ...] = (),
) -> Iterator[R]:
    """Apply ``func`` to every item and yield the results as they complete.

    ``func`` and ``initializer`` must be picklable (module-level) for the process and Ray
    backends; ``initializer(*initargs)`` runs once per worker (e.g. to build a loader and an agent).
    With ``workers == 1`` or a single item, the process backend runs in-process.
    """
    if backend not in BACKENDS:
        raise ValueError(f"unknown backend {backend!r}; choose one of {', '.join(BACKENDS)}")
    workers = workers or default_workers()
    if backend == "sequential" or (backend == "process" and (workers == 1 or len(items) <= 1)):
        if initializer is not None:
            initializer(*initargs)
        for item in items:
            yield func(item)
        return
    if backend == "process":
        yield from _process_pool(func, items, workers, initializer, initargs)
        return
    yield from _ray(func, items, workers, initializer, initargs)


def _process_pool(func, items, workers, initializer, initargs) -> Iterator[Any]:
    import multiprocessing as mp

    ctx = mp.get_context("spawn")  # no fork of a process that may hold threads (torch, BLAS)
    with ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=initializer, initargs=initargs) as pool:
        pending = set()
        it = iter(items)
        for item in it:  # keep a bounded number of futures in flight
            pending.add(pool.submit(func, item))
            if len(pending) >= 4 * workers:
                break
        while pending:
            done, pending = wait(pending, return_when=FIRST_COMPLETED)
            for fut in done:
                yield fut.result()
                nxt = next(it, _SENTINEL)
                if nxt is not _SENTINEL:
                    pending.add(pool.submit(func, nxt))


_SENTINEL = object()


def _ray(func, items, workers, initializer, initargs) -> Iterator[Any]:
    try:
        import ray
    except ImportError:
        raise ValueError("backend 'ray' needs the optional extra: pip install 'navsafe[ray]'") from None
    started = False
    if not ray.is_initialized():
        ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False)
        started = True
    try:
        @ray.remote
        def _task(item):
            global _RAY_WORKER_READY
            if initializer is not None and not globals().get("_RAY_WORKER_READY"):
                initializer(*initargs)
                _RAY_WORKER_READY = True
            return func(item)

        refs = [_task.remote(item) for item in items]
        while refs:
            done, refs = ray.wait(refs, num_returns=1)
            yield ray.get(done[0])
    finally:
        if started:
            ray.shutdown()
