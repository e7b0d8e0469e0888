"""One process pool for the whole toolkit (seeds of ``learn``, runs of ``run`` and
``reproduce``).

Work functions report progress by calling :func:`tick` with the steps they just did; the
caller's ``progress`` callback receives the sum, whether the work runs in this process or in
forked workers (a shared counter polled a few times a second).
"""

from __future__ import annotations

import multiprocessing as mp
import os
import sys
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from typing import Any, TypeVar

from threadpoolctl import threadpool_limits

from .errors import QGreedyUCBError

T = TypeVar("T")
_REPORT: Callable[[int], None] | None = None


def default_workers() -> int:
    """The cores this process may use."""
    return (
        len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    )


def check_workers(workers: int | None) -> int:
    """``workers`` as a count of processes (default: every usable core)."""
    if workers is None:
        return default_workers()
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise QGreedyUCBError(f"workers={workers!r}: must be an integer >= 1")
    return workers


def _context() -> Any:
    """Fork where it is safe (workers inherit what ``warm`` compiled); spawn when this process
    holds a Ray session, whose threads a forked child must not inherit, or cannot fork."""
    ray = sys.modules.get("ray")
    ray_up = ray is not None and bool(getattr(ray, "is_initialized", lambda: False)())
    if "fork" in mp.get_all_start_methods() and not ray_up:
        return mp.get_context("fork")
    return mp.get_context("spawn")


def tick(n: int) -> None:
    """Report ``n`` steps of progress from inside a work function."""
    if _REPORT is not None:
        _REPORT(n)


def die_with_parent(parent: int) -> None:
    """Make this process end when ``parent`` does, however it ends (a SIGKILL included), so
    that no worker outlives its command holding the results folder's lock: on Linux the
    kernel's parent-death signal (``PR_SET_PDEATHSIG``), elsewhere a thread that watches the
    parent's pid. A parent already gone ends this process now."""
    import signal

    armed = False
    if sys.platform.startswith("linux"):
        try:
            import ctypes

            libc = ctypes.CDLL(None, use_errno=True)
            armed = libc.prctl(1, int(signal.SIGKILL), 0, 0, 0) == 0  # 1: PR_SET_PDEATHSIG
        except (OSError, AttributeError):
            armed = False
    if os.getppid() != parent:  # it died before the signal was armed
        os._exit(1)
    if not armed:
        import threading
        import time

        def watch() -> None:
            while os.getppid() == parent:
                time.sleep(0.5)
            os._exit(1)

        threading.Thread(target=watch, daemon=True, name="qgreedyucb-parent-watch").start()


def init_worker(counter: Any, parent: int | None = None) -> None:
    """Initialiser of every worker process: it dies with its parent (:func:`die_with_parent`),
    reports progress to the shared counter and uses one BLAS thread (BLAS threads of two
    workers fight each other on two cores)."""
    global _REPORT

    if parent is not None:
        die_with_parent(parent)

    def report(n: int) -> None:
        with counter.get_lock():
            counter.value += n

    _REPORT = report
    threadpool_limits(1)


def map_unordered(
    fn: Callable[[Any], T],
    tasks: Sequence[Any],
    *,
    workers: int | None = None,
    progress: Callable[[int], None] | None = None,
    warm: Callable[[], None] | None = None,
) -> Iterator[tuple[int, T]]:
    """Yield ``(index, fn(tasks[index]))`` as the tasks finish.

    One worker (or one task) runs in this process; more fork a pool (``warm`` is called
    first, so what it compiles is inherited by every worker).
    """
    global _REPORT
    n_workers = check_workers(workers)
    if n_workers == 1 or len(tasks) <= 1:
        saved, _REPORT = _REPORT, progress
        try:
            for i, task in enumerate(tasks):
                yield i, fn(task)
        finally:
            _REPORT = saved
        return
    if warm is not None:
        warm()
    ctx = _context()
    counter = ctx.Value("q", 0)
    with ProcessPoolExecutor(
        min(n_workers, len(tasks)),
        mp_context=ctx,
        initializer=init_worker,
        initargs=(counter, os.getpid()),
    ) as pool:
        futures = {pool.submit(fn, task): i for i, task in enumerate(tasks)}
        pending = set(futures)
        reported = 0
        while pending:
            done, pending = wait(pending, timeout=0.25, return_when=FIRST_COMPLETED)
            if progress is not None:
                now = counter.value
                progress(now - reported)
                reported = now
            for fut in done:
                yield futures[fut], fut.result()
