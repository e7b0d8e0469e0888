"""Experiment files of many users: a ``[[users]]`` table list, swept and stored like any run.

A file::

    name = "downlink"

    [[users]]            # each user's keys, as --users (B, M, C or their long names, ...)
    B = 8
    M = 3
    alpha = 0.3
    C = 3
    drop_penalty = 5

    [[users]]
    B = 6
    M = 2
    alpha = 0.4
    C = 2
    drop_penalty = 5

    [shared]             # what the users share; any value may be a list (lists are crossed)
    copies = [5, 50, 500]         # the users list repeated: N = copies x len(users)
    capacity_per_user = [1.0, 0.8]  # C_tot = round(this x N); or capacity = C_tot
    lam = 0.5                       # or power_budget_per_user (P1: E = this x N)

    [run]
    policies = ["index", "index:marginal", "index:longest"]
    steps = 10_000
    burn_in = 1_000      # slots played from empty before the counted ones
    seeds = 2

expands into one run per (point, policy, seed), each stored as ``users/<id>.json`` the
moment it finishes (atomically; a rerun skips the runs already there, ``force`` redoes
them), then the table (``users.md``, ``users.csv``, ``users.json``: the cost per user with
its interval over seeds, beside the relaxation bound or the exact decomposition) and the
figures (the cost per user against N for each policy with the bound; under budgets the
delay-power curve of the whole system, exact, with the simulated points).
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import math
import sys
import time
from dataclasses import dataclass
from itertools import product
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import QGreedyUCBError
from ..experiments.spec import ExperimentError
from ..io import write_json_atomic, write_text_atomic
from .system import MAX_USERS, SHORT, USER_KEYS, MultiUserSystem, user_system

SIMULATOR_VERSION = 1  # bump when a stored run's numbers would change
TOP_KEYS = ("name", "description", "users", "shared", "run")
SHARED_KEYS = ("copies", "capacity", "capacity_per_user", "lam", "power_budget_per_user")
RUN_KEYS = ("policies", "steps", "burn_in", "seeds", "seed")
MAX_POINTS = 10_000


@dataclass(frozen=True)
class UsersRun:
    """One simulation: the users (their keys), the couplings, the policy, the seed."""

    users: tuple[tuple[tuple[str, Any], ...], ...]
    copies: int
    capacity: int | None
    lam: float
    power_budget: float | None
    policy: str
    steps: int
    seed: int
    burn_in: int = 0

    @property
    def id(self) -> str:
        """A digest of everything that makes the run's numbers."""
        text = json.dumps({**self.content(), "version": SIMULATOR_VERSION}, sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    def content(self) -> dict[str, Any]:
        """The run as its stored file holds it."""
        return {
            "users": [dict(u) for u in self.users],
            "copies": self.copies,
            "capacity": self.capacity,
            "lam": self.lam,
            "power_budget": self.power_budget,
            "policy": self.policy,
            "steps": self.steps,
            "burn_in": self.burn_in,
            "seed": self.seed,
        }

    def point(self) -> tuple[Any, ...]:
        """What the table groups the seeds by."""
        return (self.copies, self.capacity, self.lam, self.power_budget, self.policy)

    def system(self) -> MultiUserSystem:
        """The run's multi-user system."""
        pairs = [user_system(i, dict(u)) for i, u in enumerate(self.users * self.copies)]
        return MultiUserSystem(
            tuple(u for u, _ in pairs),
            tuple(w for _, w in pairs),
            capacity=self.capacity,
            lam=self.lam,
        )


@dataclass(frozen=True)
class UsersExperiment:
    """A users file expanded into its runs."""

    name: str
    description: str
    runs: tuple[UsersRun, ...]
    source: str


def is_users_file(data: dict[str, Any]) -> bool:
    """Whether a loaded experiment file is a users file (it has ``[[users]]``)."""
    return "users" in data


def _listed(value: Any) -> list[Any]:
    return list(value) if isinstance(value, list) else [value]


def _users(value: Any) -> tuple[tuple[tuple[str, Any], ...], ...]:
    if not isinstance(value, list) or not value or not all(isinstance(u, dict) for u in value):
        raise ExperimentError(
            "users: give a [[users]] table per user (an empty or non-table list is not one)"
        )
    out = []
    for i, user in enumerate(value):
        keys = {}
        for key, v in user.items():
            long = SHORT.get(key, key)
            if long not in USER_KEYS:
                raise ExperimentError(
                    f"users[{i}].{key}: unknown key; allowed: B, M, C, "
                    + ", ".join(k for k in USER_KEYS if k not in ("buffer", "batch", "max_tx"))
                )
            if long in keys:
                raise ExperimentError(f"users[{i}].{key}: given twice ({long})")
            keys[long] = v
        try:
            user_system(i, keys)
        except QGreedyUCBError as exc:
            raise ExperimentError(f"users[{i}]: {exc}") from None
        out.append(tuple(sorted(keys.items())))
    return tuple(out)


def _number(where: str, value: Any, whole: bool = False, positive: bool = False) -> Any:
    ok = isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)
    if whole:
        ok = ok and float(value).is_integer()
    if not ok or value < 0 or (positive and value <= 0):
        kind = "a whole number" if whole else "a finite number"
        bound = "> 0" if positive else ">= 0"
        raise ExperimentError(f"{where}={value!r}: must be {kind} {bound}")
    return int(value) if whole else float(value)


def parse_users_experiment(data: dict[str, Any], source: str = "<users>") -> UsersExperiment:
    """Validate a users file (as loaded from TOML) and expand it into runs."""
    try:
        return _parse(data, source)
    except ExperimentError as exc:
        raise ExperimentError(f"{source}: {exc}") from None


def _parse(data: dict[str, Any], source: str) -> UsersExperiment:
    for key in data:
        if key not in TOP_KEYS:
            raise ExperimentError(f"{key}: unknown key; allowed: {', '.join(TOP_KEYS)}")
    name = data.get("name", Path(source).stem)
    description = data.get("description", "")
    if not isinstance(name, str) or not isinstance(description, str):
        raise ExperimentError("name, description: must be strings")
    users = _users(data["users"])
    shared, run = _table(data, "shared", SHARED_KEYS), _table(data, "run", RUN_KEYS)
    copies, caps, (per_user,), lams, budgets = _shared(shared, len(users))
    policies, steps, burn_in, seeds = _run_settings(run)
    runs = []
    for c, cap, lam, budget, policy in product(copies, caps, lams, budgets, policies):
        n = c * len(users)
        capacity = None if cap is None else (round(cap * n) if per_user else int(cap))
        _check_policy(policy, capacity, budget)
        for seed in seeds:
            runs.append(
                UsersRun(
                    users=users,
                    copies=c,
                    capacity=capacity,
                    lam=1.0 if budget is not None else lam,
                    power_budget=None if budget is None else budget * n,
                    policy=policy,
                    steps=steps,
                    seed=seed,
                    burn_in=burn_in,
                )
            )
    if len({r.point() for r in runs}) > MAX_POINTS:
        raise ExperimentError(f"the file expands to more than {MAX_POINTS:,} points")
    return UsersExperiment(name, description, tuple(runs), source)


def _table(data: dict[str, Any], where: str, allowed: tuple[str, ...]) -> dict[str, Any]:
    table = data.get(where, {})
    if not isinstance(table, dict):
        raise ExperimentError(f"{where}: must be a table")
    for key in table:
        if key not in allowed:
            raise ExperimentError(f"{where}.{key}: unknown key; allowed: {', '.join(allowed)}")
    return table


def _shared(shared: dict[str, Any], n_users: int) -> tuple[list[Any], ...]:
    """The ``[shared]`` axes: copies, capacities (and whether per user), prices, budgets."""
    if "capacity" in shared and "capacity_per_user" in shared:
        raise ExperimentError("shared: give capacity or capacity_per_user, not both")
    if "power_budget_per_user" in shared and "lam" in shared:
        raise ExperimentError(
            "shared: give lam (problem P2) or power_budget_per_user (P1), not both: under a "
            "budget power is weighed by lambda*"
        )
    copies = [_number("shared.copies", c, whole=True, positive=True) for c in
              _listed(shared.get("copies", 1))]  # fmt: skip
    for c in copies:
        if c * n_users > MAX_USERS:
            raise ExperimentError(
                f"shared.copies={c}: {c * n_users:,} users; allowed: at most {MAX_USERS:,}"
            )
    per_user = "capacity_per_user" in shared
    caps = _listed(shared.get("capacity_per_user" if per_user else "capacity", [None]))
    caps = [None if c is None else _number("shared.capacity", c, whole=not per_user) for c in caps]
    lams = [_number("shared.lam", x) for x in _listed(shared.get("lam", 1.0))]
    budgets = [
        _number("shared.power_budget_per_user", b, positive=True)
        for b in _listed(shared.get("power_budget_per_user", [None]))
        if b is not None
    ] or [None]
    return copies, caps, [per_user], lams, budgets


def _run_settings(run: dict[str, Any]) -> tuple[list[str], int, int, range]:
    """The ``[run]`` table: the policies, the slots, the burn-in and the seeds."""
    from .run import SIM_POLICIES
    from .simulator import MAX_SLOTS

    policies = _listed(run.get("policies", ["index"]))
    for p in policies:
        if not isinstance(p, str) or p.partition(":")[0] not in SIM_POLICIES:
            raise ExperimentError(
                f"run.policies: {p!r}: unknown; allowed: index, index:NAME, decompose, joint"
            )
    steps = _number("run.steps", run.get("steps", 10_000), whole=True, positive=True)
    burn_in = _number("run.burn_in", run.get("burn_in", 0), whole=True)
    seeds = _number("run.seeds", run.get("seeds", 2), whole=True, positive=True)
    seed0 = _number("run.seed", run.get("seed", 0), whole=True)
    for key, value in (("steps", steps), ("burn_in", burn_in)):
        if value > MAX_SLOTS:
            raise ExperimentError(f"run.{key}={value:,}: allowed: at most {MAX_SLOTS:,}")
    return policies, steps, burn_in, range(seed0, seed0 + seeds)


def _check_policy(policy: str, capacity: int | None, budget: float | None) -> None:
    if policy.startswith("index") and capacity is None:
        raise ExperimentError(
            f"run.policies: {policy!r} allocates a capacity; give shared.capacity or "
            "shared.capacity_per_user"
        )
    if policy == "decompose" and capacity is not None:
        raise ExperimentError(
            "run.policies: 'decompose' is exact for a power budget alone; a capacity "
            "couples the users in every slot; allowed with a capacity: index, joint"
        )


# ------------------------------------------------------------------ running and storing


def _run_task(run: UsersRun) -> dict[str, Any]:
    """One run, as its stored record."""
    from .run import simulate

    result = simulate(
        run.system(),
        run.policy,
        steps=run.steps,
        seeds=(run.seed,),
        power_budget=run.power_budget,
        burn_in=run.burn_in,
    )
    out = result.to_dict()
    return {
        "id": run.id,
        "run": run.content(),
        "cost_per_user": out["cost_per_user"]["mean"],
        **{f"{k}_per_user": out[f"{k}_per_user"]["mean"] for k in ("delay", "drops", "power")},
        "sent_per_user": out["sent_per_user"]["mean"],
        "users": out["users"],
        "seconds": result.seconds,
        "policy_name": result.policy,
        "price": result.price,
    }


def run_users_experiment(
    experiment: UsersExperiment,
    out: str | Path,
    *,
    backend: str = "local",
    workers: int | None = None,
    address: str | None = None,
    force: bool = False,
    progress: bool = True,
) -> dict[str, Any]:
    """Run what is not stored yet (everything with ``force``) into ``out/users``, then write
    the table and the figures; returns what was computed and skipped, and the rows."""
    from tqdm import tqdm

    from ..experiments.backends import map_calls
    from .run import warm

    root = Path(out)
    store = root / "users"
    store.mkdir(parents=True, exist_ok=True)
    todo = [r for r in experiment.runs if force or not _stored(store / f"{r.id}.json", r)]
    skipped = len(experiment.runs) - len(todo)
    bar = tqdm(
        total=sum(r.steps + r.burn_in for r in todo),
        desc="users",
        unit="slot",
        unit_scale=True,
        file=sys.stderr,
        disable=not (progress and todo),
        dynamic_ncols=True,
    )
    start = time.perf_counter()
    try:
        if todo:
            warm()
        for i, record in map_calls(
            _run_task, todo, backend=backend, workers=workers, address=address
        ):
            write_json_atomic(store / f"{todo[i].id}.json", record)
            bar.update(todo[i].steps + todo[i].burn_in)
    finally:
        bar.close()
    rows = users_table(experiment, store)
    return {
        "computed": len(todo),
        "skipped": skipped,
        "seconds": time.perf_counter() - start,
        "rows": rows,
    }


def _stored(path: Path, run: UsersRun) -> bool:
    """Whether a complete record of ``run`` is stored (a broken one is redone)."""
    try:
        data = json.loads(path.read_text())
    except (FileNotFoundError, json.JSONDecodeError, UnicodeDecodeError):
        return False
    return isinstance(data, dict) and data.get("run") == run.content()


def _reference(run: UsersRun) -> tuple[str, float | None]:
    """What the point's cost is read against: the relaxation bound under a capacity, the
    exact decomposition without one; per user."""
    from .exact import solve_decomposed
    from .index import solve_bound

    system = run.system()
    if run.capacity is not None:
        return "bound", solve_bound(system, run.power_budget).cost / system.n_users
    return "exact", solve_decomposed(system, run.power_budget).cost / system.n_users


def users_table(experiment: UsersExperiment, store: Path) -> list[dict[str, Any]]:
    """A row per point: N, the couplings, the policy, the cost per user (mean over seeds and
    its interval), its parts, the reference (bound or exact) and the gap to it."""
    from ..studies.base import interval_of

    groups: dict[tuple[Any, ...], list[UsersRun]] = {}
    for r in experiment.runs:
        groups.setdefault(r.point(), []).append(r)
    references: dict[tuple[Any, ...], tuple[str, float | None]] = {}
    rows = []
    for point, runs in groups.items():
        records = [json.loads((store / f"{r.id}.json").read_text()) for r in runs]
        first = runs[0]
        n = first.copies * len(first.users)
        key = point[:4]
        if key not in references:
            references[key] = _reference(first)
        kind, ref = references[key]
        cost = interval_of([rec["cost_per_user"] for rec in records])
        rows.append(
            {
                "users": n,
                "capacity": first.capacity,
                "capacity_per_user": None if first.capacity is None else first.capacity / n,
                "lam": first.lam,
                "power_budget_per_user": None
                if first.power_budget is None
                else first.power_budget / n,
                "policy": records[0]["policy_name"],
                "seeds": len(records),
                "steps": first.steps,
                "cost_per_user": cost,
                **{
                    f"{k}_per_user": float(np.mean([rec[f"{k}_per_user"] for rec in records]))
                    for k in ("delay", "drops", "power", "sent")
                },
                "reference": kind,
                "reference_per_user": ref,
                "gap": None if not ref else cost["mean"] / ref - 1.0,
            }
        )
    return rows


def table_markdown(rows: list[dict[str, Any]]) -> str:
    """The rows as a Markdown table."""
    from ..studies.base import interval_text

    head = (
        "| N | C_tot/N | lam or E/N | policy | cost per user [95% CI] | delay | drops | power "
        "| reference | gap |"
    )
    lines = [head, "|" + "---|" * 10]
    for r in rows:
        share = "" if r["capacity_per_user"] is None else f"{r['capacity_per_user']:.3g}"
        price = (
            f"E/N={r['power_budget_per_user']:.4g}"
            if r["power_budget_per_user"] is not None
            else f"lam={r['lam']:g}"
        )
        ref = f"{r['reference']} {r['reference_per_user']:.5g}" if r["reference_per_user"] else ""
        gap = "" if r["gap"] is None else f"{r['gap']:+.2%}"
        lines.append(
            f"| {r['users']:,} | {share} | {price} | {r['policy']} | "
            f"{interval_text(r['cost_per_user'], '{:.5g}')} | {r['delay_per_user']:.4g} | "
            f"{r['drops_per_user']:.4g} | {r['power_per_user']:.4g} | {ref} | {gap} |"
        )
    return "\n".join(lines) + "\n"


def write_users_tables(root: Path, rows: list[dict[str, Any]]) -> list[Path]:
    """``users.md``, ``users.csv`` and ``users.json`` in ``root`` (atomically)."""
    write_text_atomic(root / "users.md", table_markdown(rows))
    buffer = io.StringIO()
    flat = [
        {
            **{k: v for k, v in r.items() if k != "cost_per_user"},
            "cost_per_user": r["cost_per_user"]["mean"],
            "cost_low": r["cost_per_user"]["low"],
            "cost_high": r["cost_per_user"]["high"],
        }
        for r in rows
    ]
    if flat:
        writer = csv.DictWriter(buffer, fieldnames=list(flat[0]))
        writer.writeheader()
        writer.writerows(flat)
    write_text_atomic(root / "users.csv", buffer.getvalue())
    write_json_atomic(root / "users.json", rows)
    return [root / "users.md", root / "users.csv", root / "users.json"]


def users_figures(
    root: Path, experiment: UsersExperiment, rows: list[dict[str, Any]]
) -> list[Path]:
    """The cost per user against N for each policy with the bound (one panel per capacity
    share and price), and under budgets the delay-power curve of the whole system."""
    from .figures import cost_against_users, delay_power_curve

    written = []
    if any(r["capacity"] is not None for r in rows):
        written += cost_against_users(rows, root / "cost_per_user.png")
    if any(r["power_budget_per_user"] is not None for r in rows):
        written += delay_power_curve(experiment, rows, root / "delay_power.png")
    return written


def is_users_folder(root: str | Path) -> bool:
    """Whether ``root`` is a results folder of many users (its manifest says so)."""
    from ..experiments.store import read_manifest

    manifest = read_manifest(root)
    return manifest is not None and manifest.get("kind") == "users"


def load_users_folder(root: str | Path) -> tuple[UsersExperiment, list[dict[str, Any]], int]:
    """The runs stored in a users folder (as an experiment), their table, and how many
    stored files could not be read (left as they are; ``run`` redoes them)."""
    store = Path(root) / "users"
    runs, broken = [], 0
    for path in sorted(store.glob("*.json")):
        try:
            record = json.loads(path.read_text())
            content = record["run"]
            run = UsersRun(
                users=tuple(tuple(sorted(u.items())) for u in content["users"]),
                copies=content["copies"],
                capacity=content["capacity"],
                lam=content["lam"],
                power_budget=content["power_budget"],
                policy=content["policy"],
                steps=content["steps"],
                seed=content["seed"],
                burn_in=content.get("burn_in", 0),
            )
        except (json.JSONDecodeError, UnicodeDecodeError, KeyError, TypeError):
            broken += 1
            continue
        if run.id != path.stem:
            broken += 1
            continue
        runs.append(run)
    runs.sort(key=lambda r: (r.copies, -1 if r.capacity is None else r.capacity, r.lam,
                             -1.0 if r.power_budget is None else r.power_budget, r.policy,
                             r.seed))  # fmt: skip
    experiment = UsersExperiment(Path(root).name, "", tuple(runs), str(root))
    return experiment, users_table(experiment, store), broken
