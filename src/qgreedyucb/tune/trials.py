"""A tuning study's trials: the setup they share, the objectives, the storage, one trial's
runs (ordinary runs in the results store, reported at the decades for pruning) and a worker's
loop of trials.

A trial runs its learner from every tuning seed, decade by decade (10**3, 10**4, ... and the
horizon), and reports the objective's mean over the seeds at each, so Optuna's pruner can stop
a hopeless trial early. A finished run is written to the results store under its run id; a
pruned trial's runs are written too, as the runs of the length they reached (a run to 10**5
slots is exactly the first 10**5 slots of a longer one), so nothing computed is lost and a
trial with the same settings later reads them instead of running them again.
"""

from __future__ import annotations

import json
import math
import os
import socket
import time
import warnings
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import QGreedyUCBError
from ..experiments.backends import start_run
from ..experiments.spec import RunSpec
from ..experiments.store import ResultStore
from ..learn.config import LearnerConfig
from ..learn.runner import Run, Trace
from ..parallel import tick
from .space import Space

OBJECTIVES = ("coupled_regret", "converged_at", "final_gap")
OBJECTIVE_HELP = {
    "coupled_regret": "the coupled regret at the horizon (the exact optimal policy on the "
    "same arrivals minus the learner's rewards)",
    "converged_at": "the slot after which the greedy policy stays optimal (a seed that never "
    "gets there counts as twice the horizon)",
    "final_gap": "g* minus the exact gain of the greedy policy at the horizon",
}
FIRST_REPORT = 1000  # the first decade a trial reports (earlier ones say little)
TOL = 1e-9  # a greedy policy is optimal when its gain is within TOL (1 + |g*|) of g*


@dataclass(frozen=True)
class TuneSetup:
    """What every trial of a study shares: the system (as a run spec holds it), the learner,
    the settings fixed on the command line, the space, the horizon, the tuning and held-out
    seeds and the objective. A study keeps its setup; resuming it with another is refused."""

    system: dict[str, Any]
    algorithm: str
    fixed: dict[str, Any]
    space: list[str]
    steps: int
    seeds: list[int]
    held_out: list[int]
    objective: str
    checkpoints_per_decade: int = 20

    def to_json(self) -> str:
        """The setup as the study's user attribute holds it."""
        return json.dumps(asdict(self), sort_keys=True)

    def spec(self, settings: dict[str, Any], seed: int, steps: int | None = None) -> RunSpec:
        """The run of these learner settings (flat, as :meth:`LearnerConfig.to_flat`) from
        ``seed`` (``steps``: a shorter run)."""
        return RunSpec(
            system=self.system,
            algorithm=self.algorithm,
            settings=settings,
            steps=self.steps if steps is None else steps,
            seed=seed,
            checkpoints_per_decade=self.checkpoints_per_decade,
        )

    def flat(self, values: dict[str, Any]) -> dict[str, Any]:
        """A trial's flat settings: the fixed ones with the trial's values, as a run spec
        holds them (checked: a combination the settings refuse raises here)."""
        config = LearnerConfig.from_flat(self.algorithm, {**self.fixed, **values})
        flat = config.to_flat()
        if "power_budget" in self.fixed:  # a budget from the phases: as the spec names it
            flat["power_budget"] = self.fixed["power_budget"]
        return flat

    @property
    def reports(self) -> list[int]:
        """The slots a trial reports at: each power of ten from :data:`FIRST_REPORT` below
        the horizon, and the horizon."""
        out = []
        t = FIRST_REPORT
        while t < self.steps:
            out.append(t)
            t *= 10
        return [*out, self.steps]


def objective_value(
    objective: str, curve: dict[str, np.ndarray], until: int, horizon: int
) -> float:
    """One run's objective from its checkpoints up to slot ``until`` (``curve``: ``t``,
    ``coupled_regret``, ``gap`` and ``optimal`` per checkpoint)."""
    upto = curve["t"] <= until
    if objective == "coupled_regret":
        return float(curve["coupled_regret"][upto][-1])
    if objective == "final_gap":
        return float(curve["gap"][upto][-1])
    optimal = curve["optimal"][upto]
    if not optimal[-1]:
        return 2.0 * horizon
    bad = np.flatnonzero(~optimal)
    return float(curve["t"][upto][bad[-1] + 1] if bad.size else curve["t"][0])


def curve_of_trace(trace: Trace) -> dict[str, np.ndarray]:
    """The checkpoints an objective reads, from a run's trace."""
    gap = trace.policy_regret
    return {
        "t": trace.t,
        "coupled_regret": trace.coupled_regret,
        "gap": gap,
        "optimal": gap <= TOL * (1.0 + np.abs(trace.optimal_gain)),
    }


def curve_of_stored(store: ResultStore, run_id: str) -> dict[str, np.ndarray]:
    """The same checkpoints, from a run in the results store."""
    table = store.trace_table(run_id)
    best = float(store.summary(run_id)["optimal_gain"])
    gap = best - table["greedy_gain"].to_numpy()
    return {
        "t": table["t"].to_numpy(),
        "coupled_regret": table["coupled_regret"].to_numpy(),
        "gap": gap,
        "optimal": gap <= TOL * (1.0 + abs(best)),
    }


def stored_length(store: ResultStore, setup: TuneSetup, flat: dict[str, Any], seed: int) -> int:
    """The longest stored run of these settings from ``seed`` at a report slot (0: none)."""
    for steps in reversed(setup.reports):
        if store.check(setup.spec(flat, seed, steps).id) is None:
            return steps
    return 0


class TrialRuns:
    """One trial's runs, one per tuning seed: read from the store where they are there and
    long enough, else run (and written to the store when they stop)."""

    def __init__(
        self, setup: TuneSetup, flat: dict[str, Any], store: ResultStore, optimal: Any
    ) -> None:
        self.setup, self.flat, self.store = setup, flat, store
        self.stored: dict[int, dict[str, np.ndarray]] = {}
        self.live: dict[int, Run] = {}
        self.reached: dict[int, int] = {}
        for seed in setup.seeds:
            length = stored_length(store, setup, flat, seed)
            if length:
                spec = setup.spec(flat, seed, length)
                self.stored[seed], self.reached[seed] = curve_of_stored(store, spec.id), length
        self.optimal = optimal

    def _live(self, seed: int) -> Run:
        if seed not in self.live:
            spec = self.setup.spec(self.flat, seed)
            self.live[seed] = start_run(spec, self.optimal)
        return self.live[seed]

    def value(self, until: int) -> float:
        """The objective's mean over the seeds at slot ``until`` (running what is needed)."""
        values = []
        for seed in self.setup.seeds:
            if self.reached.get(seed, 0) >= until and seed not in self.live:
                curve = self.stored[seed]
            else:
                run = self._live(seed)
                before = run.t
                run.advance(until=until)
                tick(run.t - before)
                curve = curve_of_trace(run.trace())
            values.append(objective_value(self.setup.objective, curve, until, self.setup.steps))
        return float(np.mean(values))

    def keep(self, until: int) -> list[str]:
        """Write every live run that reached ``until`` and is not stored that long yet, as
        the run of ``until`` slots; returns the run ids of the trial's seeds at that length."""
        ids = []
        for seed in self.setup.seeds:
            spec = self.setup.spec(self.flat, seed, until)
            run = self.live.get(seed)
            if run is not None and run.t >= until and self.reached.get(seed, 0) < until:
                trace = run.trace()
                if self.setup.system.get("alpha_schedule") is None or until == self.setup.steps:
                    self.store.write(spec, replace(trace, steps=until))
            ids.append(spec.id)
        return ids

    def skipped(self, until: int) -> int:
        """The steps a trial stopped at ``until`` will not run (for the progress bar)."""
        return sum(self.setup.steps - max(until, self.reached.get(s, 0)) for s in self.setup.seeds)


# --- the storage ---------------------------------------------------------------------------

HEARTBEAT = 60  # seconds between a running trial's heartbeats (RDB storages)


def storage_url(url: str | None, out: Path) -> str:
    """The study's storage: ``url``, or SQLite in the output folder."""
    return url if url is not None else f"sqlite:///{(out / 'study.db').resolve()}"


def open_storage(url: str) -> Any:
    """Optuna's storage at ``url``: an RDB URL (SQLite, PostgreSQL, MySQL; running trials send
    heartbeats, and a trial whose process died is failed and retried) or ``journal:FILE``
    (Optuna's journal file). One line naming the URL when it cannot be opened."""
    import optuna
    from optuna.storages import RDBStorage, RetryHeartbeatStaleTrialCallback

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
            if url.startswith("journal:"):
                from optuna.storages.journal import JournalFileBackend, JournalStorage

                path = Path(url.removeprefix("journal:")).expanduser()
                if not path.parent.is_dir():
                    raise FileNotFoundError(f"no folder {path.parent}")
                return JournalStorage(JournalFileBackend(str(path)))
            kwargs: dict[str, Any] = {}
            if url.startswith("sqlite:"):
                kwargs["engine_kwargs"] = {"connect_args": {"timeout": 60}}
            for attempt in range(CREATE_ATTEMPTS):
                try:
                    return RDBStorage(
                        url,
                        heartbeat_interval=HEARTBEAT,
                        grace_period=3 * HEARTBEAT,
                        heartbeat_stale_trial_callback=RetryHeartbeatStaleTrialCallback(3),
                        **kwargs,
                    )
                except Exception as exc:  # two processes creating one database's tables
                    if attempt + 1 == CREATE_ATTEMPTS or not _a_race(exc):
                        raise
                    time.sleep(0.2 * (attempt + 1))
    except Exception as exc:  # SQLAlchemy's and the file system's errors, by their text
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise QGreedyUCBError(
            f"--storage={url!r}: cannot be opened ({type(exc).__name__}: {first[:200]}); give "
            "an Optuna storage URL (sqlite:///study.db, postgresql://user@host/db, ...) or "
            "journal:FILE"
        ) from None


CREATE_ATTEMPTS = 5


def _a_race(exc: Exception) -> bool:
    """Whether opening an RDB storage failed because another process was creating the same
    tables at that moment (worth trying again), not because the URL is wrong."""
    text = str(exc)
    return type(exc).__name__ in ("IntegrityError", "OperationalError") and (
        "UNIQUE constraint" in text or "already exists" in text or "locked" in text
    )


def close_storage(storage: Any) -> None:
    """Let go of an RDB storage's connections (before forking workers)."""
    engine = getattr(storage, "engine", None)
    if engine is not None:
        engine.dispose()


def recover(study: Any) -> int:
    """Fail the running trials of this host whose process is gone (a killed ``tune``) and
    queue their settings again; returns how many. A trial is its process's from its first
    line (``host`` and ``pid``); one killed before that line (Optuna samples a trial after
    it is running) is an orphan when every worker the study has known is of this host and
    gone (:func:`_enrol`). Trials of other hosts are left to the storage's heartbeat."""
    from optuna.storages import RetryHeartbeatStaleTrialCallback
    from optuna.trial import TrialState

    host = socket.gethostname()
    workers = [key.split(":", 2)[1:] for key in study.user_attrs if key.startswith("worker:")]
    all_gone = bool(workers) and all(h == host and not _alive(int(pid)) for h, pid in workers)
    n = 0
    for trial in study.get_trials(deepcopy=False, states=(TrialState.RUNNING,)):
        attrs = trial.user_attrs
        if "host" not in attrs:
            if not all_gone:
                continue
        elif attrs["host"] != host or _alive(int(attrs.get("pid", 0))):
            continue
        study._storage.set_trial_state_values(trial._trial_id, state=TrialState.FAIL)
        failed = study._storage.get_trial(trial._trial_id)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            RetryHeartbeatStaleTrialCallback(max_retry=3)(study, failed)
        n += 1
    return n


def _enrol(study: Any) -> None:
    """Record this worker (host and pid) in the study before it runs a trial (see
    :func:`recover`)."""
    study.set_user_attr(f"worker:{socket.gethostname()}:{os.getpid()}", True)


def _alive(pid: int) -> bool:
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


# --- one trial, and a worker's trials ---------------------------------------------------------


def evaluate(trial: Any, setup: TuneSetup, space: Space, store: ResultStore, optimal: Any) -> float:
    """Run one trial: its settings from the space, its runs decade by decade, reported for
    pruning; the objective's mean over the tuning seeds at the horizon."""
    import optuna

    from .space import base_settings

    trial.set_user_attr("host", socket.gethostname())
    trial.set_user_attr("pid", os.getpid())
    values = space.suggest(trial, base_settings(setup.algorithm, setup.fixed))
    flat = setup.flat(values)
    runs = TrialRuns(setup, flat, store, optimal)
    value = math.nan
    for until in setup.reports:
        value = runs.value(until)
        trial.report(value, until)
        if until < setup.steps and trial.should_prune():
            trial.set_user_attr("runs", runs.keep(until))
            trial.set_user_attr("pruned_at", until)
            tick(runs.skipped(until))
            raise optuna.TrialPruned()
    trial.set_user_attr("runs", runs.keep(setup.steps))
    return value


def finished(study: Any) -> int:
    """The trials in the study that ended: complete or pruned."""
    from optuna.trial import TrialState

    return len(study.get_trials(deepcopy=False, states=(TrialState.COMPLETE, TrialState.PRUNED)))


def running(study: Any) -> int:
    """The trials running now (in any process)."""
    from optuna.trial import TrialState

    return len(study.get_trials(deepcopy=False, states=(TrialState.RUNNING,)))


MAX_FAILURES = 3  # trials in a row that raise before a worker gives up


def work(args: tuple[Any, ...]) -> int:
    """A worker's loop: trials until the study holds ``target`` ended or running ones;
    returns the trials this worker ended (complete or pruned)."""
    import optuna
    from optuna.trial import TrialState

    setup, space, url, name, out, optimal, target, seed = args
    optuna.logging.set_verbosity(optuna.logging.ERROR)
    storage = open_storage(url)
    study = optuna.load_study(
        study_name=name,
        storage=storage,
        sampler=optuna.samplers.TPESampler(seed=seed),
        pruner=make_pruner(),
    )
    _enrol(study)
    store = ResultStore(Path(out) / "results")
    last: list[Any] = []
    errors: list[QGreedyUCBError] = []

    def objective(trial: Any) -> float:
        last[:] = [trial._trial_id]
        try:
            return evaluate(trial, setup, space, store, optimal)
        except QGreedyUCBError as exc:
            errors[:] = [exc]
            raise

    ended = failures = 0
    while finished(study) + running(study) < target:
        study.optimize(objective, n_trials=1, catch=(QGreedyUCBError,))
        state = storage.get_trial(last[0]).state if last else TrialState.FAIL
        if state == TrialState.FAIL:
            failures += 1
            if failures >= MAX_FAILURES:
                raise QGreedyUCBError(
                    f"{failures} trials in a row failed; the last: {errors[-1] if errors else '?'}"
                )
            continue
        failures = 0
        ended += 1
    close_storage(storage)
    return ended


def make_pruner(startup: int = 5, warmup: int = 10 * FIRST_REPORT) -> Any:
    """The median rule on the learning curve: a trial stops at a decade where its objective
    is worse than the median of the completed trials' there, once ``startup`` trials have
    completed, from slot ``warmup`` on (at 10**3 the coupled regret says little of what
    follows).

    Optuna's own ``MedianPruner`` compares a trial's *best* value so far with the others',
    which for a cumulative objective (the coupled regret only grows) is its first report, so
    it would prune nothing after the first decade; this one compares the value at the decade
    itself."""
    import optuna
    from optuna.trial import TrialState

    class CurvePruner(optuna.pruners.BasePruner):
        def prune(self, study: Any, trial: Any) -> bool:
            step = trial.last_step
            if step is None or step < warmup:
                return False
            done = study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))
            others = [t.intermediate_values[step] for t in done if step in t.intermediate_values]
            if len(done) < startup or not others:
                return False
            return bool(trial.intermediate_values[step] > float(np.median(others)))

    return CurvePruner()
