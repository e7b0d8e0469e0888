"""Experiment files (TOML) and the runs they expand to.

An experiment file has three tables::

    name = "paper-fig4"                  # optional
    description = "..."                  # optional

    [system]                             # the options of `qgreedyucb solve`
    buffer = 12
    batch = 5
    max_tx = 5
    alpha = [0.3, 0.4]                   # any value may be a list: lists are crossed
    # alpha_schedule = "0.3:3e6,0.5:3e6" # traffic in phases, in place of alpha
    # arrivals = "0:0.6,5:0.4"           # any batch law, in place of batch and alpha;
    # channel_gains = [1.0, 0.5]         # a Markov channel (lists of numbers or rows, or
    # channel_matrix = "0.9,0.1;0.3,0.7" # the command line's text; a list of texts sweeps)
    lam = 1.0

    [[algorithms]]
    name = "qgreedyucb"
    sigma = [0.5, 1.0]                   # a setting may be a list too

    [[algorithms]]
    name = "qlearning"
    power_budget = [6, 7]                # problem P1: the learner's constrained form
    multiplier_rule = "pid"              # and the other budget settings (learn/constrained.py)

    [[algorithms]]
    name = "certainty"
    adapt = ["none", "restart"]          # adapting to changing traffic (adapt.py)

    [run]
    steps = 10_000_000
    seeds = 10                           # seeds seed, seed+1, ...
    seed = 0
    checkpoints_per_decade = 20

Everything is validated before any run starts; an error names the file and the key path,
e.g. ``paper.toml: algorithms[1].sigma: must be > 0, got -1``.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..errors import QGreedyUCBError
from ..learn.config import LearnerConfig, known_keys
from ..learn.constrained import BUDGET_KEYS, budget_target
from ..learn.phases import (
    build_phases,
    has_budgets,
    parse_schedule,
    schedule_label,
    schedule_steps,
)
from ..learn.registry import ALGORITHMS, constrained_learners
from ..learn.runner import MAX_CHECKPOINTS_PER_DECADE, MAX_SEEDS, MAX_STEPS
from ..system import QueueSystem

SCHEDULE_KEY = "alpha_schedule"  # traffic in phases, in place of alpha (learn/phases.py)
SYSTEM_KEYS = (*QueueSystem.keys(), SCHEDULE_KEY)
# the general system's keys: text as on the command line, or lists of numbers or of rows;
# a list of texts sweeps them
GENERAL_KEYS = ("arrivals", "arrival_matrix", "channel_gains", "channel_matrix")
RUN_KEYS = ("steps", "seeds", "seed", "checkpoints_per_decade")
TOP_KEYS = ("name", "description", "system", "algorithms", "run")
MAX_RUNS = 10**6  # runs one file may expand to


class ExperimentError(QGreedyUCBError):
    """An experiment file that cannot be run; the message names the file and key path."""


def _digest(content: dict[str, Any]) -> str:
    text = json.dumps(content, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:16]


@dataclass(frozen=True)
class RunSpec:
    """One run: a system, a learner with its settings, a length and a seed.

    ``id`` is a hash of exactly these fields, so the same run in two files is the same run.
    """

    system: dict[str, Any]
    algorithm: str
    settings: dict[str, Any]
    steps: int
    seed: int
    checkpoints_per_decade: int = 20
    id: str = field(init=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "id", _digest(self.content()))

    def content(self) -> dict[str, Any]:
        """Everything that defines the run, as hashed into its id."""
        return {
            "system": self.system,
            "algorithm": self.algorithm,
            "settings": self.settings,
            "steps": self.steps,
            "seed": self.seed,
            "checkpoints_per_decade": self.checkpoints_per_decade,
        }

    def queue(self) -> QueueSystem:
        """The system (with traffic in phases: the first phase's)."""
        system = dict(self.system)
        schedule = system.pop(SCHEDULE_KEY, None)
        if schedule is not None:
            system["alpha"] = schedule[0][0]
        return QueueSystem(**system)

    @property
    def schedule(self) -> list[tuple[Any, ...]] | None:
        """The traffic's phases ``(alpha, steps)``, or None for a fixed alpha."""
        value = self.system.get(SCHEDULE_KEY)
        return (
            None
            if value is None
            else [(float(p[0]), int(p[1]), *([float(p[2])] if len(p) > 2 else [])) for p in value]
        )

    def phases(self) -> list[Any] | None:
        """The phases' systems (:func:`.learn.phases.build_phases`), or None."""
        schedule = self.schedule
        return None if schedule is None else build_phases(self.queue(), schedule)

    def config(self) -> LearnerConfig:
        """The learner's whole configuration (settings, budget, adaptation)."""
        return LearnerConfig.from_flat(self.algorithm, self.settings)

    def learner(self) -> tuple[Any, Any]:
        """The learner's settings and its budget settings (None without a budget)."""
        config = self.config()
        return config.settings, config.budget

    def adapt(self) -> Any:
        """The learner's adapt settings (None when it does not adapt)."""
        return self.config().adapt

    @property
    def name(self) -> str:
        """Readable name, e.g. ``B12-M5-C5-a0.4-lam1_qgreedyucb_seed3``."""
        return f"{self.label}_{self.algorithm}_seed{self.seed}"

    @property
    def label(self) -> str:
        """The system's label (with the power budget in place of lam for a budget run, and
        every phase's alpha, and budget, for traffic in phases:
        ``B12-M5-C5-a0.3-0.5-0.4-lam1``, ``B12-M5-C5-a0.4-0.4-E6-7``)."""
        budget = self.settings.get("power_budget")
        schedule = self.schedule
        if schedule is None:
            return self.queue().label(budget)
        return schedule_label(self.queue(), schedule, budget)

    @property
    def group_id(self) -> str:
        """Hash of everything but the seed: the runs of one group differ only in their seed
        (their statistics are taken across seeds)."""
        content = {k: v for k, v in self.content().items() if k != "seed"}
        return _digest(content)

    @property
    def pairing_id(self) -> str:
        """Hash of the system, steps and checkpoints (and the power budget, which sets what a
        reward is): runs with the same pairing and seed see the same arrivals and are scored
        alike, so learners can be compared seed by seed."""
        content: dict[str, Any] = {
            "system": self.system,
            "steps": self.steps,
            "checkpoints_per_decade": self.checkpoints_per_decade,
        }
        if "power_budget" in self.settings:
            content["power_budget"] = self.settings["power_budget"]
        return _digest(content)

    def to_json(self) -> dict[str, Any]:
        """The spec as ``spec.json`` holds it: its id, its name and its content."""
        return {"id": self.id, "name": self.name, **self.content()}

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> RunSpec:
        """The spec that ``spec.json`` holds (its id is checked against its content)."""
        spec = cls(
            system=data["system"],
            algorithm=data["algorithm"],
            settings=data["settings"],
            steps=int(data["steps"]),
            seed=int(data["seed"]),
            checkpoints_per_decade=int(data["checkpoints_per_decade"]),
        )
        if "id" in data and data["id"] != spec.id:
            raise QGreedyUCBError(f"spec id {data['id']!r} does not match its content ({spec.id})")
        return spec


@dataclass(frozen=True)
class Experiment:
    """A validated experiment: its name and the runs it expands to."""

    name: str
    description: str
    runs: tuple[RunSpec, ...]
    source: str = ""
    duplicates: int = 0  # runs the file asked for more than once (computed once)

    @property
    def systems(self) -> list[dict[str, Any]]:
        """The distinct systems of the experiment's runs, in order of first appearance."""
        seen: dict[str, dict[str, Any]] = {}
        for r in self.runs:
            seen.setdefault(json.dumps(r.system, sort_keys=True), r.system)
        return list(seen.values())


def _cross(
    table: dict[str, Any],
    where: str,
    list_valued: tuple[str, ...] = (),
    text_swept: tuple[str, ...] = (),
) -> list[dict[str, Any]]:
    """All combinations of a table whose values may be lists (keys in ``list_valued`` take a
    list as a single value unless it is a list of lists; keys in ``text_swept`` take any
    value as a single value unless it is a list of texts)."""
    keys, choices = [], []
    for key, value in table.items():
        if key in text_swept:
            many = isinstance(value, list) and value and all(isinstance(v, str) for v in value)
            options = value if many else [value]
        elif key in list_valued:
            many = isinstance(value, list) and value and all(isinstance(v, list) for v in value)
            options = value if many else [value]
        else:
            options = value if isinstance(value, list) else [value]
        if isinstance(options, list) and not options:
            raise ExperimentError(f"{where}.{key}: an empty list sweeps nothing")
        keys.append(key)
        choices.append(options)
    return [dict(zip(keys, combo, strict=True)) for combo in itertools.product(*choices)]


def _number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def _count(path: str, value: Any, minimum: int, maximum: int) -> int:
    allowed = f"must be a whole number from {minimum} to {maximum:.6g}, got {value!r}"
    if (
        isinstance(value, bool)
        or not isinstance(value, int | float)
        or (isinstance(value, float) and not (math.isfinite(value) and value.is_integer()))
    ):
        raise ExperimentError(f"{path}: {allowed}")
    if not minimum <= value <= maximum:
        raise ExperimentError(f"{path}: {allowed}")
    return int(value)


def _fail(where: str, key: str, exc: ValueError) -> ExperimentError:
    text = str(exc)
    # "sigma=-1.0: must be ..." becomes "algorithms[1].sigma: must be ..., got -1.0"; a value
    # with its own ": " (a table, a list, a text) is left whole, not cut inside it
    simple = re.match(r"^(\w+)=('[^':]*'|\"[^\":]*\"|[^:{}\[\]'\"]*): (.+)$", text, re.DOTALL)
    if simple:
        name, value, rest = simple.groups()
        return ExperimentError(f"{where}.{name}: {rest}, got {value}")
    return ExperimentError(f"{where}.{key}: {text}" if key else f"{where}: {text}")


def parse_experiment(data: dict[str, Any], source: str = "<experiment>") -> Experiment:
    """Validate an experiment table (as loaded from TOML) and expand it into runs."""
    try:
        return _parse(data, source)
    except ExperimentError as exc:
        raise ExperimentError(f"{source}: {exc}") from None


def _parse(data: dict[str, Any], source: str) -> Experiment:
    name, description = _head(data, source)
    systems = _systems(data["system"])
    learners = _learners(data["algorithms"], _phase_budget(systems))
    steps, seeds, seed0, per_decade = _run_table(data["run"], len(systems), len(learners))
    runs: dict[str, RunSpec] = {}
    asked = 0
    targets: dict[tuple[str, float], Any] = {}  # budgets checked once per system
    for q, schedule in systems:
        _check_pairs(q, schedule, learners, steps, targets)
        described = q.as_dict()
        if schedule is not None:
            del described["alpha"]
            described[SCHEDULE_KEY] = [list(p) for p in schedule]
        for _, config in learners:
            for seed in range(seed0, seed0 + seeds):
                settings = config.to_flat()
                if has_budgets(schedule):  # the first phase's: the label and the pairing
                    settings["power_budget"] = float(schedule[0][2])  # type: ignore[index]
                spec = RunSpec(
                    system=described,
                    algorithm=config.algorithm,
                    settings=settings,
                    steps=steps,
                    seed=seed,
                    checkpoints_per_decade=per_decade,
                )
                runs.setdefault(spec.id, spec)
                asked += 1
    return Experiment(
        name=name,
        description=description,
        runs=tuple(runs.values()),
        source=source,
        duplicates=asked - len(runs),
    )


def _head(data: dict[str, Any], source: str) -> tuple[str, str]:
    """The file's top keys checked; its name and description."""
    for key in data:
        if key not in TOP_KEYS:
            raise ExperimentError(f"{key}: unknown key; allowed: {', '.join(TOP_KEYS)}")
    for key in ("system", "algorithms", "run"):
        if key not in data:
            raise ExperimentError(f"{key}: missing")
    name = data.get("name", Path(source).stem)
    if not isinstance(name, str):
        raise ExperimentError(f"name: must be a string, got {name!r}")
    description = data.get("description", "")
    if not isinstance(description, str):
        raise ExperimentError(f"description: must be a string, got {description!r}")
    return name, description


def _schedules(system: dict[str, Any]) -> list[list[tuple[Any, ...]] | None]:
    """The ``alpha_schedule`` values of the system table (taken out of it), or ``[None]``."""
    if SCHEDULE_KEY not in system:
        return [None]
    value = system.pop(SCHEDULE_KEY)
    if "alpha" in system:
        raise ExperimentError(f"system.{SCHEDULE_KEY}: takes the place of alpha; give one of them")
    if "arrivals" in system:
        raise ExperimentError(
            f"system.{SCHEDULE_KEY}: changes alpha, the rate of the "
            "paper's Bernoulli batches; allowed with batch and alpha, "
            "not with arrivals"
        )
    many = isinstance(value, list) and value and all(isinstance(v, str) for v in value)
    try:
        return [parse_schedule(v) for v in (value if many else [value])]
    except QGreedyUCBError as exc:
        raise ExperimentError(f"system.{exc}") from None


def _systems(system: Any) -> list[tuple[QueueSystem, list[tuple[Any, ...]] | None]]:
    """The system table checked and crossed: every system, with its traffic schedule."""
    if not isinstance(system, dict):
        raise ExperimentError("system: must be a table")
    for key in system:
        if key not in SYSTEM_KEYS:
            raise ExperimentError(f"system.{key}: unknown key; allowed: {', '.join(SYSTEM_KEYS)}")
    power = system.get("power", [])
    if not (
        isinstance(power, list)
        and all(_number(v) or (isinstance(v, list) and all(map(_number, v))) for v in power)
    ):
        raise ExperimentError(
            f"system.power: must be a list of C+1 numbers (the cost of "
            f"sending 0..C packets) or a list of such lists, got "
            f"{system['power']!r}"
        )
    system = dict(system)
    schedules = _schedules(system)
    if schedules != [None]:
        system["alpha"] = 1.0  # checked per phase below
    systems: list[tuple[QueueSystem, list[tuple[Any, ...]] | None]] = []
    for combo in _cross(system, "system", list_valued=("power",), text_swept=GENERAL_KEYS):
        for schedule in schedules:
            try:
                q = QueueSystem(**{**combo, "alpha": schedule[0][0]} if schedule else combo)
                if schedule:
                    build_phases(q, schedule)
            except (TypeError, ValueError) as exc:
                raise _fail("system", "", ValueError(str(exc))) from None
            systems.append((q, schedule))
    return systems


def _phase_budget(systems: list[tuple[QueueSystem, Any]]) -> float | None:
    """With schedules whose phases carry power budgets, the first one (the learners then take
    theirs from the phases); None without. Schedules with and without budgets are not mixed."""
    with_budgets = [has_budgets(schedule) for _, schedule in systems]
    if any(with_budgets) and not all(with_budgets):
        raise ExperimentError(
            f"system.{SCHEDULE_KEY}: either every schedule's phases carry power budgets "
            "(alpha, steps, power_budget) or none does"
        )
    return float(systems[0][1][0][2]) if with_budgets[0] else None


def _learners(algos: Any, phase_budget: float | None = None) -> list[tuple[int, LearnerConfig]]:
    """The ``[[algorithms]]`` tables checked and crossed: every learner configuration, with
    the index of its table. ``phase_budget``: the phases carry power budgets, so a learner
    takes its budget from them (it must not give ``power_budget``, which would have no
    effect) and is checked with this one."""
    if not isinstance(algos, list) or not algos or not all(isinstance(a, dict) for a in algos):
        raise ExperimentError("algorithms: must be one or more [[algorithms]] tables")
    out: list[tuple[int, LearnerConfig]] = []
    for i, table in enumerate(algos):
        where = f"algorithms[{i}]"
        algo = table.get("name")
        if algo is None:
            raise ExperimentError(f"{where}.name: missing; allowed: {', '.join(ALGORITHMS)}")
        if algo not in ALGORITHMS:
            raise ExperimentError(
                f"{where}.name: unknown algorithm {algo!r}; allowed: " + ", ".join(ALGORITHMS)
            )
        values = {k: v for k, v in table.items() if k != "name"}
        if phase_budget is not None:
            if "power_budget" in values:
                raise ExperimentError(
                    f"{where}.power_budget: has no effect, the system's {SCHEDULE_KEY} phases "
                    "carry their own budgets; drop it (or the phases' budgets)"
                )
            if algo not in constrained_learners():
                raise ExperimentError(
                    f"{where}: the system's {SCHEDULE_KEY} phases carry power budgets, and "
                    f"{algo} has no constrained form; allowed: " + ", ".join(constrained_learners())
                )
            values["power_budget"] = phase_budget
        known = known_keys(algo)
        for key in values:
            if key in BUDGET_KEYS and key not in known:  # as the command line says it
                raise ExperimentError(
                    f"{where}.{key}: {algo} has no constrained form; allowed with a budget: "
                    + ", ".join(constrained_learners())
                )
            if key not in known:
                raise ExperimentError(
                    f"{where}.{key}: unknown setting of {algo}; allowed: " + ", ".join(known)
                )
        for combo in _cross(values, where):
            try:
                out.append((i, LearnerConfig.from_flat(algo, combo)))
            except (TypeError, ValueError) as exc:
                raise _fail(where, "", ValueError(str(exc))) from None
    return out


def _run_table(run: Any, n_systems: int, n_learners: int) -> tuple[int, int, int, int]:
    """The ``[run]`` table checked: steps, seeds, the first seed, checkpoints per decade (and
    the number of runs the file expands to, at most :data:`MAX_RUNS`)."""
    if not isinstance(run, dict):
        raise ExperimentError("run: must be a table")
    for key in run:
        if key not in RUN_KEYS:
            raise ExperimentError(f"run.{key}: unknown key; allowed: {', '.join(RUN_KEYS)}")
    if "steps" not in run:
        raise ExperimentError("run.steps: missing")
    steps = _count("run.steps", run["steps"], 1, MAX_STEPS)
    seeds = _count("run.seeds", run.get("seeds", 1), 1, MAX_SEEDS)
    seed0 = _count("run.seed", run.get("seed", 0), 0, 2**63 - 1 - seeds)
    per_decade = _count(
        "run.checkpoints_per_decade",
        run.get("checkpoints_per_decade", 20),
        1,
        MAX_CHECKPOINTS_PER_DECADE,
    )
    total = n_systems * n_learners * seeds
    if total > MAX_RUNS:
        raise ExperimentError(
            f"the file asks for {total:,} runs ({n_systems} systems x "
            f"{n_learners} learner settings x {seeds} seeds); "
            f"allowed: at most {MAX_RUNS:,}"
        )
    return steps, seeds, seed0, per_decade


def _check_pairs(
    q: QueueSystem,
    schedule: list[tuple[Any, ...]] | None,
    learners: list[tuple[int, LearnerConfig]],
    steps: int,
    targets: dict[tuple[str, float], Any],
) -> None:
    """Every learner configuration against one system: its state settings, its budget (each
    budget solved once per system, in ``targets``) and the schedule's length and budgets."""
    mdp = q.mdp()
    if schedule is not None:
        total = schedule_steps(schedule)
        if steps < total:
            raise ExperimentError(
                f"run.steps: {steps} is shorter than the "
                f"system.{SCHEDULE_KEY} ({total} steps); allowed: "
                f">= {total}"
            )
    for i, config in learners:
        try:
            config.check_system(mdp)
            if config.budget is None:
                continue
            checks: list[tuple[Any, Any]] = [(mdp, config.budget.power_budget)]
            if schedule is not None:  # every phase meets its budget, or the one budget
                own = has_budgets(schedule)
                checks = [
                    (p.mdp, p.power_budget if own else config.budget.power_budget)
                    for p in build_phases(q, schedule)
                ]
            for phase_mdp, E in checks:
                which = (phase_mdp.name, float(E))  # the name says the system
                if which not in targets:
                    targets[which] = budget_target(phase_mdp, E)
        except ValueError as exc:
            raise _fail(f"algorithms[{i}]", "", exc) from None


def load_experiment(path: str | Path) -> Experiment:
    """Read and validate an experiment file.

    Raises:
        ExperimentError: unreadable TOML, an unknown key, a wrong type or value; the message
            starts with the file name and the key path.
    """
    data = read_experiment_file(path)
    if "users" in data:
        raise ExperimentError(
            f"{path}: a file of many users ([[users]]); read it with "
            "qgreedyucb.users.sweep.parse_users_experiment, run it with 'qgreedyucb run'"
        )
    return parse_experiment(data, str(path))


def read_experiment_file(path: str | Path) -> dict[str, Any]:
    """An experiment file's TOML, as a table.

    Raises:
        ExperimentError: no such file, a folder, not UTF-8, not valid TOML.
    """
    path = Path(path)
    try:
        return tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ExperimentError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise ExperimentError(f"{path}: is a folder, not an experiment file") from None
    except UnicodeDecodeError as exc:
        raise ExperimentError(
            f"{path}: not UTF-8 text ({exc.reason} at byte {exc.start}); TOML files are UTF-8"
        ) from None
    except tomllib.TOMLDecodeError as exc:
        raise ExperimentError(f"{path}: not valid TOML: {exc}") from None
