"""Throughput of every learner, compiled and as plain Python, measured in the same run."""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import time
from typing import Any

from ..system import QueueSystem
from .registry import ALGORITHMS
from .runner import Run, run_seeds, warm_up

PAPER = {"buffer": 12, "batch": 5, "max_tx": 5, "alpha": 0.4, "lam": 1.0}

_PLAIN = r"""
import json, os, sys, time
os.environ["NUMBA_DISABLE_JIT"] = "1"
import numpy as np
from qgreedyucb import QueueSystem
from qgreedyucb.learn import Run
system, names, steps, repeats = json.loads(sys.argv[1])
mdp = QueueSystem(**system).mdp()
out = {}
for name in names:
    rates = []
    for rep in range(repeats):
        run = Run(mdp, name, steps=steps, seed=rep, optimal=(0.0, np.zeros(mdp.n_states)))
        t = time.perf_counter()
        with np.errstate(over="ignore"):
            run.run()
        rates.append(steps / (time.perf_counter() - t))
    out[name] = sorted(rates)[len(rates) // 2]
print(json.dumps(out))
"""


def plain_python_rates(names: list[str], steps: int, repeats: int = 3) -> dict[str, float]:
    """Steps per second of the same learners with Numba disabled (a child process)."""
    proc = subprocess.run(
        [sys.executable, "-c", _PLAIN, json.dumps([PAPER, names, steps, repeats])],
        capture_output=True, text=True, check=True, env=dict(os.environ))
    return {k: float(v) for k, v in json.loads(proc.stdout).items()}


def compiled_rate(name: str, steps: int, repeats: int = 3) -> float:
    """Median steps per second of one compiled run on the paper's B=12 system, one core."""
    mdp = QueueSystem(**PAPER).mdp()  # type: ignore[arg-type]
    warm_up(name)
    rates = []
    for rep in range(repeats):
        run = Run(mdp, name, steps=steps, seed=rep, optimal=(0.0, mdp.greedy(mdp.reward)))
        start = time.perf_counter()
        run.run()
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


def bench(steps: int = 10_000_000, python_steps: int = 20_000, repeats: int = 3,
          progress: Any = None) -> dict[str, Any]:
    """Measure every learner; returns ``{"algorithms": [...], "parallel": {...}}``."""
    names = list(ALGORITHMS)
    plain = plain_python_rates(names, python_steps, repeats)
    rows = []
    for name in names:
        rate = compiled_rate(name, steps, repeats)
        rows.append({"algorithm": name, "steps_per_second": rate,
                     "python_steps_per_second": plain[name],
                     "speedup": rate / plain[name], "steps": steps,
                     "python_steps": python_steps})
        if progress is not None:
            progress(name)
    parallel = parallel_rates("qgreedyucb", steps)
    parallel["speedup"] = parallel["workers_2"] / parallel["workers_1"]
    return {"system": PAPER, "repeats": repeats, "algorithms": rows,
            "parallel": {"algorithm": "qgreedyucb", **parallel}}
