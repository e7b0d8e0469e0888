"""The loop's speed in this checkout against another one, interleaved, in the same run.

    git worktree add /tmp/before <rev>
    taskset -c 1 python benchmarks/compare.py /tmp/before/src [--learner NAME ...]
        [--budget] [--steps 1e7] [--rounds 3] [--repeats 3] [--json]

Each round runs every learner once with this checkout's ``src`` and once with the other
``src`` (a fresh process each, the other checkout first on the path), ``--repeats`` runs of
``--steps`` on the B=12, M=5, C=5, alpha=0.4 system after one compile; medians over all the
rounds' runs, in M steps/s. Interleaving puts both sides through the same drifts of the
machine's speed, which on a shared machine are larger than most changes worth measuring.
``--budget``: the learners' constrained forms (power budget 6, the default rule) instead.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parents[1] / "src"
LEARNERS = (
    "qgreedyucb",
    "qlearning",
    "arl",
    "rlearning",
    "differential",
    "fixed",
    "certainty",
    "pds",
    "ucrl2",
    "psrl",
    "optimistic_q",
)
BUDGETED = ("qgreedyucb", "qlearning", "arl", "rlearning", "differential", "certainty")

_ONE = r"""
import json, sys, time
from qgreedyucb import QueueSystem
from qgreedyucb.learn import Run
from qgreedyucb.learn.constrained import BudgetSettings
name, steps, repeats, budget = json.loads(sys.argv[1])
mdp = QueueSystem(12, 5, 5, 0.4).mdp()
b = BudgetSettings(power_budget=6.0) if budget else None
Run(mdp, name, steps=1000, budget=b).advance()  # compile (or load from the disk cache)
rates = []
for seed in range(repeats):
    start = time.perf_counter()
    Run(mdp, name, steps=steps, seed=seed, budget=b).advance()
    rates.append(steps / (time.perf_counter() - start))
print(json.dumps(rates))
"""


def rates(src: Path, name: str, steps: int, repeats: int, budget: bool) -> list[float]:
    """Steps per second of ``repeats`` runs of ``name`` with the package in ``src``."""
    env = dict(
        os.environ,
        PYTHONPATH=os.pathsep.join([str(src), *filter(None, [os.environ.get("PYTHONPATH")])]),
    )
    proc = subprocess.run(
        [sys.executable, "-c", _ONE, json.dumps([name, steps, repeats, budget])],
        capture_output=True,
        text=True,
        env=env,
    )
    if proc.returncode != 0:
        raise SystemExit(f"compare: {name} with {src} failed:\n{proc.stderr.strip()}")
    return [float(x) for x in json.loads(proc.stdout)]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("other", type=Path, help="the src folder of the other checkout")
    parser.add_argument("--learner", action="append", help="a learner (default: all)")
    parser.add_argument("--budget", action="store_true", help="the constrained forms")
    parser.add_argument("--steps", type=float, default=1e7)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    if not (args.other / "qgreedyucb").is_dir():
        raise SystemExit(
            f"compare: {args.other}: no qgreedyucb package there (give the src "
            "folder of a checkout)"
        )
    names = args.learner or list(BUDGETED if args.budget else LEARNERS)
    steps = int(args.steps)
    out: dict[str, dict[str, float]] = {}
    for name in names:
        seen: dict[str, list[float]] = {"other": [], "this": []}
        for _ in range(args.rounds):
            seen["other"] += rates(args.other, name, steps, args.repeats, args.budget)
            seen["this"] += rates(HERE, name, steps, args.repeats, args.budget)
        out[name] = {k: statistics.median(v) / 1e6 for k, v in seen.items()}
        if not args.json:
            print(f"  measured {name}", file=sys.stderr)
    if args.json:
        print(
            json.dumps(
                {
                    "steps": steps,
                    "runs": args.rounds * args.repeats,
                    "budget": args.budget,
                    "other": str(args.other),
                    "m_steps_per_second": out,
                }
            )
        )
        return
    print(
        f"M steps/s, median of {args.rounds * args.repeats} runs of {steps:,} steps each, "
        f"interleaved{' (constrained forms, E = 6)' if args.budget else ''}"
    )
    print("| learner | other | this | change |")
    print("|---|---|---|---|")
    for name, r in out.items():
        print(
            f"| {name} | {r['other']:.1f} | {r['this']:.1f} | {r['this'] / r['other'] - 1:+.0%} |"
        )


if __name__ == "__main__":
    main()
