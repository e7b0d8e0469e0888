"""Steps per second of the Gymnasium environments (single, and vector at N = 1, 64, 1024).

    python benchmarks/env.py [--json]

Median of 5 repeats; actions are the optimal policy's, looked up outside the timed step.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import numpy as np

from qgreedyucb import QueueSchedulingEnv, QueueSchedulingVectorEnv

PARAMS = dict(buffer=12, batch=5, max_tx=5, alpha=0.4, lam=1.0)


def single(steps: int) -> float:
    env = QueueSchedulingEnv(**PARAMS)  # type: ignore[arg-type]
    env.reset(seed=0)
    start = time.perf_counter()
    for _ in range(steps):
        env.step(2)
    return steps / (time.perf_counter() - start)


def vector(n: int, calls: int) -> float:
    env = QueueSchedulingVectorEnv(n, **PARAMS)  # type: ignore[arg-type]
    env.reset(seed=0)
    acts = np.full(n, 2)
    start = time.perf_counter()
    for _ in range(calls):
        env.step(acts)
    return n * calls / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    rows = {"single": statistics.median(single(20_000) for _ in range(5))}
    for n, calls in ((1, 20_000), (64, 10_000), (1024, 2_000)):
        rows[f"vector_{n}"] = statistics.median(vector(n, calls) for _ in range(5))
    if args.json:
        print(json.dumps(rows))
        return
    print("| environment | queue-steps/s |")
    print("|---|---|")
    for k, v in rows.items():
        print(f"| {k.replace('_', ' N=')} | {v:,.0f} |")


if __name__ == "__main__":
    main()
