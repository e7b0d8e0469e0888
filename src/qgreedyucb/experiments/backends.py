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

from ..errors import QGreedyUCBError
from ..learn.kernel import cache_dir
from ..learn.registry import get_algorithm
from ..learn.runner import Run, Trace, warm_up
from ..parallel import check_workers, map_unordered, tick
from .spec import RunSpec

Optimal = tuple[float, list[int]]
BACKENDS = ("local", "ray")


def start_run(spec: RunSpec, optimal: Optimal) -> Run:
    """The run of ``spec`` at step 0 (``optimal``: its exact optimum, :func:`.optimal_for`)."""
    mdp = spec.queue().mdp()
    settings, budget = spec.learner()
    phases = spec.phases()
    return Run(
        mdp if phases is None else phases[0].mdp,
        spec.algorithm,
        settings,
        steps=spec.steps,
        seed=spec.seed,
        checkpoints_per_decade=spec.checkpoints_per_decade,
        optimal=(optimal[0], np.asarray(optimal[1])),
        budget=budget,
        adapt=spec.adapt(),
        phases=phases,
    )


def execute(
    spec: RunSpec, optimal: Optimal, progress: Callable[[int], None] | None = None
) -> tuple[Trace, float]:
    """Compute one run; returns its trace and wall time in seconds."""
    start = time.perf_counter()
    run = start_run(spec, optimal)
    run.advance(progress)
    return run.trace(), time.perf_counter() - start


def _local_task(args: tuple[RunSpec, Optimal]) -> tuple[str, Trace, float]:
    spec, optimal = args
    trace, wall = execute(spec, optimal, tick)
    return spec.id, trace, wall


class LocalBackend:
    """The toolkit's process pool over the local cores (:mod:`qgreedyucb.parallel`).

    Args:
        workers: processes (default: the cores this process may use).
    """

    name = "local"

    def __init__(self, workers: int | None = None) -> None:
        self.workers = check_workers(workers)

    def map(
        self, tasks: list[tuple[RunSpec, Optimal]], progress: Callable[[int], None] | None = None
    ) -> Iterator[tuple[str, Trace, float]]:
        """Yield ``(run id, trace, wall seconds)`` as runs finish (any order)."""

        def warm() -> None:
            warm_loops([spec for spec, _ in tasks], self.workers)

        for _, result in map_unordered(
            _local_task, tasks, workers=self.workers, progress=progress, warm=warm
        ):
            yield result


def warm_loops(specs: list[RunSpec], workers: int) -> int:
    """Compile the distinct loops of ``specs`` in this process, so that the workers forked
    after it inherit them; where there are several and more than one worker, they are first
    compiled in parallel into the machine's loop cache (one a worker; a loop found there is
    only read), then read here. Returns how many distinct loops there are."""
    from ..solve.evaluate import warm_averages

    warm_averages()  # every run scores the policies it records by this kernel
    loops = sorted({_loop_of(spec) for spec in specs})
    if len(loops) > 1 and workers > 1 and cache_dir() is not None:
        for _ in map_unordered(_warm_task, loops, workers=workers):
            pass
    for loop in loops:
        warm_up(*loop)
    return len(loops)


def _loop_of(spec: RunSpec) -> tuple[str, bool, bool, tuple[tuple[str, str], ...]]:
    """What a run's compiled loop depends on: the learner, its form (budget, adapt) and, in
    a model-free learner's plain form, its choices (:meth:`.Settings.choice_items`)."""
    settings, budget = spec.learner()
    adapt = spec.adapt() is not None
    own = budget is None and not adapt and get_algorithm(spec.algorithm).kernels is not None
    return (spec.algorithm, budget is not None, adapt, settings.choice_items() if own else ())


def _warm_task(loop: tuple[str, bool, bool, tuple[tuple[str, str], ...]]) -> None:
    warm_up(*loop)


def _ray_task(spec_json: dict[str, Any], optimal: Optimal) -> tuple[str, Trace, float]:
    spec = RunSpec.from_json(spec_json)
    trace, wall = execute(spec, optimal)
    return spec.id, trace, wall


class RayBackend:
    """Runs as Ray tasks, one CPU each.

    The Ray session this backend starts (a local cluster, or the connection to ``address``)
    stays up for the rest of the process, so the next experiment (``reproduce`` runs seven)
    reuses it instead of paying Ray's start-up and shutdown again (about 2.4 s and 1.1 s for
    a local cluster on a 2-core machine); Ray stops it when the process exits, and
    ``ray.shutdown()`` stops it sooner. A backend with other settings restarts the session
    this module started; a session started by the caller is used as it is and never stopped.

    Args:
        address: a cluster to join (``ray.init(address=...)``); None starts a local one.
        workers: CPUs of the local cluster (ignored when joining one).
        temp_dir: Ray's session folder for a local cluster.
    """

    name = "ray"

    def __init__(
        self, address: str | None = None, workers: int | None = None, temp_dir: str | None = None
    ) -> None:
        try:
            import ray
        except ImportError:
            raise QGreedyUCBError(
                "backend='ray' needs Ray: pip install 'qgreedyucb[ray]'"
            ) from None
        self.ray = ray
        if address is not None and address != "auto":
            _check_reachable(address)
        self.address = address
        self.workers = workers
        self.temp_dir = temp_dir

    def init_kwargs(self) -> dict[str, Any]:
        """The arguments of ``ray.init`` for this backend's session."""
        kwargs: dict[str, Any] = {
            "include_dashboard": False,
            "log_to_driver": False,
            "configure_logging": False,
        }
        if self.address:
            kwargs["address"] = self.address
        else:
            if self.workers is not None:
                kwargs["num_cpus"] = self.workers
            if self.temp_dir is not None:
                kwargs["_temp_dir"] = self.temp_dir
        return kwargs

    def start(self) -> None:
        """Start (or reuse) the Ray session of :meth:`init_kwargs`."""
        ray = self.ray
        kwargs = self.init_kwargs()
        if ray.is_initialized():
            ours = bool(_STARTED) and _STARTED[0] == _session(ray)
            if not ours:
                _STARTED.clear()  # the caller's session: used as it is, never stopped
                return
            if _STARTED[1] == kwargs:
                return
            ray.shutdown()  # ours, for other settings
        _STARTED.clear()
        ray.init(**kwargs)
        _STARTED.extend([_session(ray), kwargs])

    def map(
        self, tasks: list[tuple[RunSpec, Optimal]], progress: Callable[[int], None] | None = None
    ) -> Iterator[tuple[str, Trace, float]]:
        """Yield ``(run id, trace, wall seconds)`` as runs finish (any order)."""
        ray = self.ray
        self.start()
        remote = ray.remote(num_cpus=1)(_ray_task)
        steps = {spec.id: spec.steps for spec, _ in tasks}
        pending = [remote.remote(spec.to_json(), optimal) for spec, optimal in tasks]
        try:
            while pending:
                done, pending = ray.wait(pending, num_returns=1)
                for ref in done:
                    run_id, trace, wall = ray.get(ref)
                    if progress is not None:
                        progress(steps[run_id])
                    yield run_id, trace, wall
        finally:
            for ref in pending:  # stopped early (an error, Ctrl-C): nothing left running
                ray.cancel(ref, force=True)


_STARTED: list[Any] = []  # the session this module started (_session) and its ray.init arguments


def _session(ray: Any) -> tuple[str, str]:
    """Which Ray session this process is in: its node (new with each local cluster) and job."""
    context = ray.get_runtime_context()
    return context.get_node_id(), context.get_job_id()


RAY_CONNECT_TIMEOUT = 10.0  # seconds to wait for a cluster's address to answer


def _check_reachable(address: str) -> None:
    """Refuse, within :data:`RAY_CONNECT_TIMEOUT`, an address where nothing listens or where
    what answers is not a Ray cluster (Ray itself would retry for minutes, or for ever)."""

    hostport = address.split("://", 1)[-1]
    host, sep, port = hostport.rpartition(":")
    if not sep or not port.isdigit() or not host:
        raise QGreedyUCBError(
            f"address={address!r}: must be HOST:PORT (or ray://HOST:PORT, or 'auto')"
        )
    try:
        speaks = _speaks_grpc(host.strip("[]"), int(port), RAY_CONNECT_TIMEOUT)
    except OSError as exc:
        raise QGreedyUCBError(
            f"address={address!r}: no Ray cluster answers there within "
            f"{RAY_CONNECT_TIMEOUT:g} s ({exc.strerror or exc})"
        ) from None
    if not speaks:
        raise QGreedyUCBError(
            f"address={address!r}: something answers there, but not a Ray cluster (it does "
            "not speak gRPC, the protocol of Ray's head node and client server); give the "
            "head's GCS address (ray start --head prints it) or ray://HOST:10001"
        )


# HTTP/2's client connection preface and an empty SETTINGS frame (RFC 9113, 3.4)
_HTTP2_PREFACE = b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n" + bytes([0, 0, 0, 4, 0, 0, 0, 0, 0])


def _speaks_grpc(host: str, port: int, timeout: float) -> bool:
    """Whether the server at ``host:port`` answers HTTP/2's preface with its own SETTINGS
    frame, as every gRPC server (Ray's GCS and its client server) must, within ``timeout``:
    an HTTP/1 server, a database or a silent socket does not. Ray itself would retry such an
    address for ever, printing its log."""
    import socket
    import time

    head = b""
    with socket.create_connection((host, port), timeout=timeout) as sock:
        sock.sendall(_HTTP2_PREFACE)
        deadline = time.monotonic() + timeout
        while len(head) < 9 and time.monotonic() < deadline:
            try:
                chunk = sock.recv(9 - len(head))
            except OSError:  # a timeout or a reset: not a gRPC server
                break
            if not chunk:
                break
            head += chunk
    return len(head) == 9 and head[3] == 0x04  # a frame header whose type is SETTINGS


def make_backend(
    name: str,
    *,
    workers: int | None = None,
    address: str | None = None,
    temp_dir: str | None = None,
) -> LocalBackend | RayBackend:
    """The backend of that name: ``local`` (a process pool) or ``ray`` (a local cluster, or the one
    at ``address``)."""
    if name == "local":
        if address is not None:
            raise QGreedyUCBError("address: only the ray backend joins a cluster")
        return LocalBackend(workers)
    if name == "ray":
        return RayBackend(address, workers, temp_dir)
    raise QGreedyUCBError(f"backend={name!r}: unknown; allowed: {', '.join(BACKENDS)}")


def map_calls(
    fn: Callable[[Any], Any],
    tasks: list[Any],
    *,
    backend: str = "local",
    workers: int | None = None,
    address: str | None = None,
    progress: Callable[[int], None] | None = None,
    sizes: list[int] | None = None,
) -> Iterator[tuple[int, Any]]:
    """Yield ``(index, fn(tasks[index]))`` as calls finish: local processes (``workers``;
    one runs here) or Ray tasks of one CPU each (a local cluster, or the one at
    ``address``). ``fn`` must be a module-level function. ``progress`` gets what ``fn``
    reports with :func:`~qgreedyucb.parallel.tick` (locally), or each task's ``sizes`` entry
    when it ends (on Ray)."""
    chosen = make_backend(backend, workers=workers, address=address)
    if isinstance(chosen, LocalBackend):
        yield from map_unordered(fn, tasks, workers=workers, progress=progress)
        return
    ray = chosen.ray
    chosen.start()
    remote = ray.remote(num_cpus=1)(fn)
    refs = {remote.remote(task): i for i, task in enumerate(tasks)}
    pending = list(refs)
    try:
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            for ref in done:
                if progress is not None and sizes is not None:
                    progress(sizes[refs[ref]])
                yield refs[ref], ray.get(ref)
    finally:
        for ref in pending:
            ray.cancel(ref, force=True)
