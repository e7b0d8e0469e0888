"""Deep RL on a large system (B = 200, a 2-state channel), scored exactly.

    pip install "qgreedyucb[sb3]"      # CPU-only PyTorch is enough
    python examples/deep_rl.py --steps 20000

Trains sb3-contrib's MaskablePPO (it reads the action mask) and Stable-Baselines3's DQN (the
environment sends the nearest valid action in its place) on features of the state (q/B and
the channel state), then evaluates each final greedy policy exactly against the optimum.
benchmarks/deep_rl.py runs the longer comparison with the tabular learners.
"""

from __future__ import annotations

import argparse

from qgreedyucb import QueueSystem
from qgreedyucb.integrations.sb3 import AGENTS, train


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=20_000)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    system = QueueSystem(
        buffer=200,
        batch=5,
        max_tx=8,
        alpha=0.4,
        channel_gains="1,0.5",
        channel_matrix="0.9,0.1;0.2,0.8",
    )
    for agent in AGENTS:
        r = train(agent, system, args.steps, seed=args.seed)
        print(
            f"{agent} after {args.steps} steps ({r.seconds:.0f} s): exact gain {r.gain:.4f}, "
            f"optimum {r.optimal_gain:.4f}, gap {r.gap:.2%}"
        )


if __name__ == "__main__":
    main()
