"""Where runs execute: local processes (default) or a Ray cluster (extra ``qgreedyucb[ray]``).

A backend only computes traces; the caller writes them to the store as they arrive, so a run
is on disk as soon as it is done. Results are identical on every backend and worker count:
each run depends on its spec alone.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np

from ..learn import runner
from ..learn.registry import make_settings
from ..learn.runner import Run, Trace
from .spec import RunSpec

Optimal = tuple[float, list[int]]
BACKENDS = ("local", "ray")


def execute(spec: RunSpec, optimal: Optimal,
            progress: Callable[[int], None] | None = None) -> tuple[Trace, float]:
    """Compute one run; returns its trace and wall time in seconds."""
    start = time.perf_counter()
    mdp = spec.queue().mdp()
    run = Run(mdp, spec.algorithm, make_settings(spec.algorithm, **spec.settings),
              steps=spec.steps, seed=spec.seed,
              checkpoints_per_decade=spec.checkpoints_per_decade,
              optimal=(optimal[0], np.asarray(optimal[1])))
    run.run(progress)
    return run.trace(), time.perf_counter() - start


def _local_task(args: tuple[RunSpec, Optimal]) -> tuple[str, Trace, float]:
    spec, optimal = args
    trace, wall = execute(spec, optimal, runner._tick)
    return spec.id, trace, wall


class LocalBackend:
    """A process pool over the local cores.

    Args:
        workers: processes (default: the cores this process may use).
    """

    name = "local"

    def __init__(self, workers: int | None = None) -> None:
        self.workers = runner.default_workers() if workers is None else int(workers)
        if self.workers < 1:
            raise ValueError(f"workers={workers!r}: must be an integer >= 1")

    def map(self, tasks: list[tuple[RunSpec, Optimal]],
            progress: Callable[[int], None] | None = None
            ) -> Iterator[tuple[str, Trace, float]]:
        """Yield ``(run id, trace, wall seconds)`` as runs finish (any order)."""
        if self.workers == 1 or len(tasks) <= 1:
            for spec, optimal in tasks:
                trace, wall = execute(spec, optimal, progress)
                yield spec.id, trace, wall
            return
        import multiprocessing as mp
        from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

        for name in sorted({spec.algorithm for spec, _ in tasks}):
            runner.warm_up(name)  # compiled before the fork, inherited by the workers
        ctx = mp.get_context("fork") if "fork" in mp.get_all_start_methods() \
            else mp.get_context()
        counter = ctx.Value("q", 0)
        with ProcessPoolExecutor(min(self.workers, len(tasks)), mp_context=ctx,
                                 initializer=runner._init_worker,
                                 initargs=(counter,)) as pool:
            pending = {pool.submit(_local_task, task) for task in tasks}
            reported = 0
            while pending:
                done, pending = wait(pending, timeout=0.25, return_when=FIRST_COMPLETED)
                if progress is not None:
                    now = counter.value
                    progress(now - reported)
                    reported = now
                for fut in done:
                    yield fut.result()


def _ray_task(spec_json: dict[str, Any], optimal: Optimal) -> tuple[str, Trace, float]:
    spec = RunSpec.from_json(spec_json)
    trace, wall = execute(spec, optimal)
    return spec.id, trace, wall


class RayBackend:
    """Runs as Ray tasks, one CPU each.

    Args:
        address: a cluster to join (``ray.init(address=...)``); None starts a local one.
        workers: CPUs of the local cluster (ignored when joining one).
        temp_dir: Ray's session folder for a local cluster.
    """

    name = "ray"

    def __init__(self, address: str | None = None, workers: int | None = None,
                 temp_dir: str | None = None) -> None:
        try:
            import ray
        except ImportError:
            raise ValueError("backend='ray' needs Ray: pip install 'qgreedyucb[ray]'") from None
        self.ray = ray
        self.address = address
        self.workers = workers
        self.temp_dir = temp_dir

    def map(self, tasks: list[tuple[RunSpec, Optimal]],
            progress: Callable[[int], None] | None = None
            ) -> Iterator[tuple[str, Trace, float]]:
        ray = self.ray
        started = not ray.is_initialized()
        if started:
            kwargs: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False,
                                      "configure_logging": False}
            if self.address:
                kwargs["address"] = self.address
            else:
                if self.workers is not None:
                    kwargs["num_cpus"] = self.workers
                if self.temp_dir is not None:
                    kwargs["_temp_dir"] = self.temp_dir
            ray.init(**kwargs)
        try:
            remote = ray.remote(num_cpus=1)(_ray_task)
            steps = {spec.id: spec.steps for spec, _ in tasks}
            pending = [remote.remote(spec.to_json(), optimal) for spec, optimal in tasks]
            while pending:
                done, pending = ray.wait(pending, num_returns=1)
                for ref in done:
                    run_id, trace, wall = ray.get(ref)
                    if progress is not None:
                        progress(steps[run_id])
                    yield run_id, trace, wall
        finally:
            if started:
                ray.shutdown()


def make_backend(name: str, *, workers: int | None = None, address: str | None = None,
                 temp_dir: str | None = None) -> LocalBackend | RayBackend:
    if name == "local":
        if address is not None:
            raise ValueError("address: only the ray backend joins a cluster")
        return LocalBackend(workers)
    if name == "ray":
        return RayBackend(address, workers, temp_dir)
    raise ValueError(f"backend={name!r}: unknown; allowed: {', '.join(BACKENDS)}")


