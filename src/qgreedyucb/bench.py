"""Throughput of every learner, compiled and as plain Python, measured in the same run."""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import time
from dataclasses import dataclass, field
from typing import Any

from .learn.common import STEP_RULES
from .learn.constrained import BudgetSettings
from .learn.registry import ALGORITHMS, constrained_learners, make_settings
from .learn.runner import Run, run_seeds, warm_up
from .system import QueueSystem

PAPER = {"buffer": 12, "batch": 5, "max_tx": 5, "alpha": 0.4, "lam": 1.0}
BUDGET: dict[str, Any] = {"power_budget": 6.0}  # the constrained forms' rows: E = 6

_PLAIN = r"""
import json, os, sys, time
os.environ["NUMBA_DISABLE_JIT"] = "1"
import numpy as np
from qgreedyucb import QueueSystem
from qgreedyucb.learn import Run, make_settings
from qgreedyucb.learn.constrained import BudgetSettings
system, rows, steps, repeats, budget = json.loads(sys.argv[1])
mdp = QueueSystem(**system).mdp()
out = {}
for label, name, settings, constrained in rows:
    b = BudgetSettings(**budget) if constrained else None
    rates = []
    for rep in range(repeats):
        run = Run(mdp, name, make_settings(name, **settings), steps=steps, seed=rep,
                  optimal=(0.0, np.zeros(mdp.n_states)), budget=b)
        t = time.perf_counter()
        with np.errstate(over="ignore"):
            run.advance()
        rates.append(steps / (time.perf_counter() - t))
    out[label] = sorted(rates)[len(rates) // 2]
print(json.dumps(out))
"""


@dataclass(frozen=True)
class Row:
    """One row of the bench: a learner with settings, in its constrained form or not."""

    name: str
    settings: dict[str, Any] = field(default_factory=dict)
    budget: bool = False

    @property
    def label(self) -> str:
        """``qgreedyucb``, ``qgreedyucb step=power`` or ``qgreedyucb under E=6``."""
        words = [self.name, *(f"{k}={v}" for k, v in self.settings.items())]
        if self.budget:
            words.append(f"under E={BUDGET['power_budget']:g}")
        return " ".join(words)


def rows_of_bench() -> list[Row]:
    """Every learner at its defaults; each step-size rule but the default for the two paper
    learners that the step-size study tunes; every constrained form."""
    rows = [Row(n) for n in ALGORITHMS]
    rows += [Row(n, {"step": r}) for n in ("qgreedyucb", "qlearning") for r in STEP_RULES[1:]]
    return rows + [Row(n, budget=True) for n in constrained_learners()]


def plain_python_rates(rows: list[Row], steps: int, repeats: int = 3) -> dict[str, float]:
    """Steps per second of the same learners with Numba disabled (a child process)."""
    spec = [[r.label, r.name, r.settings, r.budget] for r in rows]
    proc = subprocess.run(
        [sys.executable, "-c", _PLAIN, json.dumps([PAPER, spec, steps, repeats, BUDGET])],
        capture_output=True,
        text=True,
        check=True,
        env=dict(os.environ),
    )
    return {k: float(v) for k, v in json.loads(proc.stdout).items()}


def compiled_rate(row: Row, steps: int, repeats: int = 3) -> float:
    """Median steps per second of one compiled run of ``row`` on the paper's B=12 system, one
    core (a constrained form under :data:`BUDGET`; its time includes any re-planning between
    chunks, as a user waits for it)."""
    mdp = QueueSystem(**PAPER).mdp()  # type: ignore[arg-type]
    b = BudgetSettings(**BUDGET) if row.budget else None
    settings = make_settings(row.name, **row.settings)
    warm_up(row.name, row.budget, False, settings.choice_items())
    rates = []
    for rep in range(repeats):
        run = Run(
            mdp,
            row.name,
            settings,
            steps=steps,
            seed=rep,
            optimal=(0.0, mdp.greedy(mdp.reward)),
            budget=b,
        )
        start = time.perf_counter()
        run.advance()
        rates.append(steps / (time.perf_counter() - start))
    return statistics.median(rates)


def parallel_rates(name: str, steps: int, workers: int = 2) -> dict[str, float]:
    """Aggregate steps per second of ``workers`` seeds on 1 worker and on ``workers``."""
    mdp = QueueSystem(**PAPER).mdp()  # type: ignore[arg-type]
    out = {}
    for w in (1, workers):
        start = time.perf_counter()
        run_seeds(mdp, name, steps=steps, seeds=range(workers), workers=w)
        out[f"workers_{w}"] = workers * steps / (time.perf_counter() - start)
    return out


USERS_N = 1000  # the many-user rows: this many copies of the paper's system
USERS_SHARE = 0.95  # under a budget of this share of their unconstrained total power


def users_rates(slots: int, python_slots: int, repeats: int = 3) -> list[dict[str, Any]]:
    """User-slots per second of every user's learner (:mod:`.users.learners`) at N =
    :data:`USERS_N` copies of the paper's system under one shared multiplier, pooled and
    not, compiled and through the loop's own Python source (one core, median of
    ``repeats``)."""
    from .users.exact import solve_decomposed
    from .users.learning import LearnSetup, TableLearner
    from .users.system import MultiUserSystem

    user = QueueSystem(**{**PAPER, "overflow": "drop"})  # type: ignore[arg-type]
    system = MultiUserSystem((user,) * USERS_N)
    budget = USERS_SHARE * solve_decomposed(system).power
    out = []
    for name in ("qgreedyucb", "qlearning"):
        for pool in (False, True):
            setup = LearnSetup(system, name, power_budget=budget, pool=pool)
            rates = []
            for rep in range(repeats):
                learner = TableLearner(setup, rep)
                learner.advance(1)  # compiles
                start = time.perf_counter()
                learner.advance(1 + slots)
                rates.append(USERS_N * slots / (time.perf_counter() - start))
            plain = _plain_users_rate(name, pool, budget, python_slots)
            rate = statistics.median(rates)
            out.append({"algorithm": name, "pool": pool, "n_users": USERS_N,
                        "user_slots_per_second": rate, "python_user_slots_per_second": plain,
                        "speedup": rate / plain, "slots": slots})  # fmt: skip
    return out


_PLAIN_USERS = r"""
import json, os, sys, time
os.environ["NUMBA_DISABLE_JIT"] = "1"
from qgreedyucb import QueueSystem
from qgreedyucb.users.learning import LearnSetup, TableLearner
from qgreedyucb.users.system import MultiUserSystem
system, n, name, pool, budget, slots = json.loads(sys.argv[1])
users = MultiUserSystem((QueueSystem(**system, overflow="drop"),) * n)
learner = TableLearner(LearnSetup(users, name, power_budget=budget, pool=pool), 0)
t = time.perf_counter()
learner.advance(slots)
out = n * slots / (time.perf_counter() - t)
print(json.dumps(out))
"""


def _plain_users_rate(name: str, pool: bool, budget: float, slots: int) -> float:
    """User-slots per second of the many-user loop with Numba disabled (a child process)."""
    args = [PAPER, USERS_N, name, pool, budget, slots]
    proc = subprocess.run([sys.executable, "-c", _PLAIN_USERS, json.dumps(args)],
                          capture_output=True, text=True, check=True,
                          env=dict(os.environ))  # fmt: skip
    return float(json.loads(proc.stdout))


def bench(
    steps: int = 10_000_000, python_steps: int = 20_000, repeats: int = 3, progress: Any = None
) -> dict[str, Any]:
    """Measure every row of :func:`rows_of_bench`; returns ``{"algorithms": [...],
    "parallel": {...}}``."""
    rows = rows_of_bench()
    plain = plain_python_rates(rows, python_steps, repeats)
    out = []
    for row in rows:
        rate = compiled_rate(row, steps, repeats)
        out.append(
            {
                "algorithm": row.label,
                "learner": row.name,
                "settings": row.settings,
                "steps_per_second": rate,
                "python_steps_per_second": plain[row.label],
                "speedup": rate / plain[row.label],
                "steps": steps,
                "python_steps": python_steps,
                "budget": {**BUDGET, "multiplier_rule": BudgetSettings(**BUDGET).multiplier_rule}
                if row.budget
                else None,
            }
        )
        if progress is not None:
            progress(row.label)
    parallel = parallel_rates("qgreedyucb", steps)
    parallel["speedup"] = parallel["workers_2"] / parallel["workers_1"]
    users = users_rates(max(1, steps // USERS_N), max(1, python_steps // USERS_N), repeats)
    if progress is not None:
        progress(f"{USERS_N} users")
    return {
        "system": PAPER,
        "repeats": repeats,
        "algorithms": out,
        "users": users,
        "parallel": {"algorithm": "qgreedyucb", **parallel},
    }
