"""Throughput of every learner, compiled and as plain Python, measured in the same run."""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import time
from typing import Any

from .learn.constrained import BudgetSettings
from .learn.registry import ALGORITHMS, constrained_learners
from .learn.runner import Run, run_seeds, warm_up
from .system import QueueSystem

PAPER = {"buffer": 12, "batch": 5, "max_tx": 5, "alpha": 0.4, "lam": 1.0}
BUDGET: dict[str, Any] = {"power_budget": 6.0}  # the constrained forms' rows: E = 6

_PLAIN = r"""
import json, os, sys, time
os.environ["NUMBA_DISABLE_JIT"] = "1"
import numpy as np
from qgreedyucb import QueueSystem
from qgreedyucb.learn import Run
from qgreedyucb.learn.constrained import BudgetSettings
system, names, steps, repeats, budget = json.loads(sys.argv[1])
mdp = QueueSystem(**system).mdp()
out = {}
for label in names:
    name, _, rule = label.partition(" under ")
    b = BudgetSettings(**budget) if rule else None
    rates = []
    for rep in range(repeats):
        run = Run(mdp, name, steps=steps, seed=rep, optimal=(0.0, np.zeros(mdp.n_states)),
                  budget=b)
        t = time.perf_counter()
        with np.errstate(over="ignore"):
            run.advance()
        rates.append(steps / (time.perf_counter() - t))
    out[label] = sorted(rates)[len(rates) // 2]
print(json.dumps(out))
"""


def plain_python_rates(names: list[str], steps: int, repeats: int = 3) -> dict[str, float]:
    """Steps per second of the same learners with Numba disabled (a child process)."""
    proc = subprocess.run(
        [sys.executable, "-c", _PLAIN, json.dumps([PAPER, names, steps, repeats, BUDGET])],
        capture_output=True,
        text=True,
        check=True,
        env=dict(os.environ),
    )
    return {k: float(v) for k, v in json.loads(proc.stdout).items()}


def budget_label(name: str) -> str:
    """The bench's name for a learner's constrained form."""
    return f"{name} under E={BUDGET['power_budget']:g}"


def compiled_rate(name: str, steps: int, repeats: int = 3, budget: bool = False) -> float:
    """Median steps per second of one compiled run on the paper's B=12 system, one core
    (``budget``: the learner's constrained form under :data:`BUDGET`; its time includes
    any re-planning between chunks, as a user waits for it)."""
    mdp = QueueSystem(**PAPER).mdp()  # type: ignore[arg-type]
    warm_up(name, budget)
    b = BudgetSettings(**BUDGET) if budget else None
    rates = []
    for rep in range(repeats):
        run = Run(mdp, name, steps=steps, seed=rep, optimal=(0.0, mdp.greedy(mdp.reward)), budget=b)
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


def bench(
    steps: int = 10_000_000, python_steps: int = 20_000, repeats: int = 3, progress: Any = None
) -> dict[str, Any]:
    """Measure every learner; returns ``{"algorithms": [...], "parallel": {...}}``."""
    names = list(ALGORITHMS)
    constrained = constrained_learners()
    labels = names + [budget_label(n) for n in constrained]
    plain = plain_python_rates(labels, python_steps, repeats)
    rows = []
    for name, budget in [(n, False) for n in names] + [(n, True) for n in constrained]:
        label = budget_label(name) if budget else name
        rate = compiled_rate(name, steps, repeats, budget)
        rows.append(
            {
                "algorithm": label,
                "steps_per_second": rate,
                "python_steps_per_second": plain[label],
                "speedup": rate / plain[label],
                "steps": steps,
                "python_steps": python_steps,
                "budget": {**BUDGET, "multiplier_rule": BudgetSettings(**BUDGET).multiplier_rule}
                if budget
                else None,
            }
        )
        if progress is not None:
            progress(label)
    parallel = parallel_rates("qgreedyucb", steps)
    parallel["speedup"] = parallel["workers_2"] / parallel["workers_1"]
    return {
        "system": PAPER,
        "repeats": repeats,
        "algorithms": rows,
        "parallel": {"algorithm": "qgreedyucb", **parallel},
    }
