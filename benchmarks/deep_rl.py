"""Deep RL against the optimum and the tabular learners on a large system.

    pip install "qgreedyucb[sb3]"
    python benchmarks/deep_rl.py [--steps 2e5] [--seeds 2] [--json]

The system: B = 200, M = 5, C = 8, alpha = 0.4, a 2-state channel (gains 1 and 0.5,
transition matrix 0.9,0.1;0.2,0.8): 402 states. Stable-Baselines3's DQN and sb3-contrib's
MaskablePPO train on the Gymnasium environment (features q/B and the channel one-hot,
:mod:`qgreedyucb.integrations.sb3`) for ``--steps`` slots each, with their default settings; their
final greedy policies are evaluated exactly. Beside them: Q-greedyUCB, Q-learning and
certainty equivalence, given the same number of slots and 10**7. Prints a table of the gain
gap to the optimum, training slots and wall time (median over seeds; one CPU thread each).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time

SYSTEM = dict(
    buffer=200,
    batch=5,
    max_tx=8,
    alpha=0.4,
    channel_gains="1,0.5",
    channel_matrix="0.9,0.1;0.2,0.8",
)
TABULAR = ("qgreedyucb", "qlearning", "certainty")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=float, default=2e5, help="training slots per agent")
    parser.add_argument("--seeds", type=int, default=2)
    parser.add_argument("--long", type=float, default=1e7, help="the tabular learners' longer run")
    parser.add_argument("--gamma", type=float, default=0.99, help="the agents' discount")
    parser.add_argument(
        "--reward-scale", type=float, default=1.0, help="rewards times this while the agents train"
    )
    parser.add_argument("--skip-tabular", action="store_true")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    from qgreedyucb import QueueSystem
    from qgreedyucb.integrations.sb3 import AGENTS, train
    from qgreedyucb.learn import run
    from qgreedyucb.solve import policy_iteration

    system = QueueSystem(**SYSTEM)  # type: ignore[arg-type]
    mdp = system.mdp()
    best = policy_iteration(mdp).gain
    steps = int(args.steps)
    rows = []
    for agent in AGENTS:
        results = []
        for seed in range(args.seeds):
            r = train(
                agent, system, steps, seed=seed, gamma=args.gamma, reward_scale=args.reward_scale
            )
            print(f"  {agent} seed {seed}: gap {r.gap:.2%}, {r.seconds:.0f} s", file=sys.stderr)
            results.append((r.gap, r.seconds))
        rows.append(
            {
                "learner": agent,
                "steps": steps,
                "gaps": [g for g, _ in results],
                "seconds": statistics.median(s for _, s in results),
            }
        )
    for algo in () if args.skip_tabular else TABULAR:
        for n in (steps, int(args.long)):
            results = []
            for seed in range(args.seeds):
                t = time.perf_counter()
                trace = run(mdp, algo, steps=n, seed=seed)
                results.append(
                    ((best - trace.greedy_gain[-1]) / abs(best), time.perf_counter() - t)
                )
            print(f"  {algo} {n:.0e}: gaps {[f'{g:.2%}' for g, _ in results]}", file=sys.stderr)
            rows.append(
                {
                    "learner": algo,
                    "steps": n,
                    "gaps": [g for g, _ in results],
                    "seconds": statistics.median(s for _, s in results),
                }
            )
    if args.json:
        print(json.dumps({"system": system.as_dict(), "optimal_gain": best, "rows": rows}))
        return
    print(
        f"{system.label()}: {mdp.n_states} states, optimal gain {best:.4f}; agents: gamma "
        f"{args.gamma:g}, rewards x {args.reward_scale:g}"
    )
    print()
    print("| learner | training slots | gain gap to the optimum (per seed) | wall time (s) |")
    print("|---|---|---|---|")
    for r in rows:
        gaps = ", ".join(f"{g:.2%}" for g in r["gaps"])
        print(f"| {r['learner']} | {r['steps']:.0e} | {gaps} | {r['seconds']:.1f} |")


if __name__ == "__main__":
    main()
