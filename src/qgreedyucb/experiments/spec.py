"""Experiment files (TOML) and the runs they expand to.

An experiment file has three tables::

    name = "paper-fig4"                  # optional
    description = "..."                  # optional

    [system]                             # the options of `qgreedyucb solve`
    buffer = 12
    batch = 5
    max_tx = 5
    alpha = [0.3, 0.4]                   # any value may be a list: lists are crossed
    lam = 1.0

    [[algorithms]]
    name = "qgreedyucb"
    sigma = [0.5, 1.0]                   # a setting may be a list too

    [[algorithms]]
    name = "qlearning"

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
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import tomllib

from ..learn.registry import ALGORITHMS, make_settings
from ..system import QueueSystem

SYSTEM_KEYS = ("buffer", "batch", "max_tx", "alpha", "lam", "power", "overflow",
               "drop_penalty")
RUN_KEYS = ("steps", "seeds", "seed", "checkpoints_per_decade")
TOP_KEYS = ("name", "description", "system", "algorithms", "run")


class ExperimentError(ValueError):
    """An experiment file that cannot be run; the message names the file and key path."""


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
        object.__setattr__(self, "id", hashlib.sha256(self.canonical().encode()).hexdigest()[:16])

    def content(self) -> dict[str, Any]:
        return {"system": self.system, "algorithm": self.algorithm, "settings": self.settings,
                "steps": self.steps, "seed": self.seed,
                "checkpoints_per_decade": self.checkpoints_per_decade}

    def canonical(self) -> str:
        return json.dumps(self.content(), sort_keys=True, separators=(",", ":"))

    def queue(self) -> QueueSystem:
        return QueueSystem(**self.system)

    @property
    def name(self) -> str:
        """Readable name, e.g. ``B12-M5-C5-a0.4-lam1_qgreedyucb_seed3``."""
        return f"{self.queue().label()}_{self.algorithm}_seed{self.seed}"

    @property
    def group(self) -> tuple[str, str, str]:
        """(system label, algorithm, settings) that seeds of the same setting share."""
        return (self.queue().label(), self.algorithm,
                json.dumps(self.settings, sort_keys=True))

    def to_json(self) -> dict[str, Any]:
        return {"id": self.id, "name": self.name, **self.content()}

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> RunSpec:
        spec = cls(system=data["system"], algorithm=data["algorithm"],
                   settings=data["settings"], steps=int(data["steps"]), seed=int(data["seed"]),
                   checkpoints_per_decade=int(data["checkpoints_per_decade"]))
        if "id" in data and data["id"] != spec.id:
            raise ValueError(f"spec id {data['id']!r} does not match its content ({spec.id})")
        return spec


@dataclass(frozen=True)
class Experiment:
    """A validated experiment: its name and the runs it expands to."""

    name: str
    description: str
    runs: tuple[RunSpec, ...]
    source: str = ""

    @property
    def systems(self) -> list[dict[str, Any]]:
        seen: dict[str, dict[str, Any]] = {}
        for r in self.runs:
            seen.setdefault(json.dumps(r.system, sort_keys=True), r.system)
        return list(seen.values())


def _cross(table: dict[str, Any], where: str, list_valued: tuple[str, ...] = ()
           ) -> list[dict[str, Any]]:
    """All combinations of a table whose values may be lists (keys in ``list_valued`` take a
    list as a single value unless it is a list of lists)."""
    keys, choices = [], []
    for key, value in table.items():
        if key in list_valued:
            many = isinstance(value, list) and value and all(isinstance(v, list) for v in value)
            options = value if many else [value]
        else:
            options = value if isinstance(value, list) else [value]
        if isinstance(options, list) and not options:
            raise ExperimentError(f"{where}.{key}: an empty list sweeps nothing")
        keys.append(key)
        choices.append(options)
    return [dict(zip(keys, combo, strict=True)) for combo in itertools.product(*choices)]


def _count(path: str, value: Any, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int | float) or (
            isinstance(value, float) and not (math.isfinite(value) and value.is_integer())):
        raise ExperimentError(f"{path}: must be a whole number >= {minimum}, got {value!r}")
    if value < minimum:
        raise ExperimentError(f"{path}: must be a whole number >= {minimum}, got {value!r}")
    return int(value)


def _fail(where: str, key: str, exc: ValueError) -> ExperimentError:
    text = str(exc)
    head, _, rest = text.partition(": ")
    # "sigma=-1.0: must be ..." becomes "algorithms[1].sigma: must be ..., got -1.0"
    if "=" in head and rest:
        name, _, value = head.partition("=")
        return ExperimentError(f"{where}.{name}: {rest}, got {value}")
    return ExperimentError(f"{where}.{key}: {text}" if key else f"{where}: {text}")


def parse_experiment(data: dict[str, Any], source: str = "<experiment>") -> Experiment:
    """Validate an experiment table (as loaded from TOML) and expand it into runs."""
    try:
        return _parse(data, source)
    except ExperimentError as exc:
        raise ExperimentError(f"{source}: {exc}") from None


def _parse(data: dict[str, Any], source: str) -> Experiment:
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

    system = data["system"]
    if not isinstance(system, dict):
        raise ExperimentError("system: must be a table")
    for key in system:
        if key not in SYSTEM_KEYS:
            raise ExperimentError(f"system.{key}: unknown key; allowed: {', '.join(SYSTEM_KEYS)}")
    systems = []
    for combo in _cross(system, "system", list_valued=("power",)):
        try:
            q = QueueSystem(**combo)
        except (TypeError, ValueError) as exc:
            raise _fail("system", "", ValueError(str(exc))) from None
        systems.append(q.as_dict())

    algos = data["algorithms"]
    if not isinstance(algos, list) or not algos or not all(isinstance(a, dict) for a in algos):
        raise ExperimentError("algorithms: must be one or more [[algorithms]] tables")
    algorithm_runs: list[tuple[int, str, dict[str, Any]]] = []
    for i, table in enumerate(algos):
        where = f"algorithms[{i}]"
        algo = table.get("name")
        if algo is None:
            raise ExperimentError(f"{where}.name: missing; allowed: {', '.join(ALGORITHMS)}")
        if algo not in ALGORITHMS:
            raise ExperimentError(f"{where}.name: unknown algorithm {algo!r}; allowed: "
                                  + ", ".join(ALGORITHMS))
        values = {k: v for k, v in table.items() if k != "name"}
        known = set(ALGORITHMS[algo].settings.__dataclass_fields__)
        for key in values:
            if key not in known:
                raise ExperimentError(f"{where}.{key}: unknown setting of {algo}; allowed: "
                                      + ", ".join(sorted(known)))
        for combo in _cross(values, where):
            try:
                settings = make_settings(algo, **combo)
            except (TypeError, ValueError) as exc:
                raise _fail(where, "", ValueError(str(exc))) from None
            algorithm_runs.append((i, algo, settings.as_dict()))

    run = data["run"]
    if not isinstance(run, dict):
        raise ExperimentError("run: must be a table")
    for key in run:
        if key not in RUN_KEYS:
            raise ExperimentError(f"run.{key}: unknown key; allowed: {', '.join(RUN_KEYS)}")
    if "steps" not in run:
        raise ExperimentError("run.steps: missing")
    steps = _count("run.steps", run["steps"], 1)
    seeds = _count("run.seeds", run.get("seeds", 1), 1)
    seed0 = _count("run.seed", run.get("seed", 0), 0)
    per_decade = _count("run.checkpoints_per_decade", run.get("checkpoints_per_decade", 20), 1)

    runs = []
    for sys_dict in systems:
        n_states = int(sys_dict["buffer"]) + 1
        for i, algo, chosen in algorithm_runs:
            for key in ("reference", "ref_state"):
                if key in chosen and chosen[key] >= n_states:
                    raise ExperimentError(
                        f"algorithms[{i}].{key}: must be a state of the system, "
                        f"0..{n_states - 1}, got {chosen[key]}")
            for seed in range(seed0, seed0 + seeds):
                runs.append(RunSpec(system=sys_dict, algorithm=algo, settings=chosen,
                                    steps=steps, seed=seed, checkpoints_per_decade=per_decade))
    return Experiment(name=name, description=description, runs=tuple(runs), source=source)


def load_experiment(path: str | Path) -> Experiment:
    """Read and validate an experiment file.

    Raises:
        ExperimentError: unreadable TOML, an unknown key, a wrong type or value; the message
            starts with the file name and the key path.
    """
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ExperimentError(f"{path}: no such file") from None
    except tomllib.TOMLDecodeError as exc:
        raise ExperimentError(f"{path}: not valid TOML: {exc}") from None
    return parse_experiment(data, str(path))
