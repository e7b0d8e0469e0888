"""Train sb3-contrib's MaskablePPO on the queue and compare it with the exact optimum.

pip install "qgreedyucb[sb3]"      # CPU-only PyTorch is enough
python examples/maskable_ppo.py --timesteps 50000
"""

from __future__ import annotations

import argparse

import gymnasium as gym
import numpy as np

import qgreedyucb
from qgreedyucb import QueueSystem, evaluate, policy_iteration


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--timesteps", type=int, default=50_000)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    try:
        from sb3_contrib import MaskablePPO
    except ImportError:
        raise SystemExit(
            "this example needs the sb3 extra: pip install 'qgreedyucb[sb3]'"
        ) from None

    params = dict(buffer=12, batch=5, max_tx=5, alpha=0.4, lam=1.0)
    env = gym.make(qgreedyucb.ENV_ID, max_episode_steps=1000, **params)
    model = MaskablePPO(
        "MlpPolicy",
        gym.wrappers.TransformObservation(
            env,
            lambda o: np.eye(13, dtype=np.float32)[o],
            gym.spaces.Box(0.0, 1.0, (13,), np.float32),
        ),
        seed=args.seed,
        verbose=0,
    )
    model.learn(total_timesteps=args.timesteps)
    mdp = QueueSystem(**params).mdp()  # type: ignore[arg-type]
    masks = mdp.valid
    learned = np.array(
        [
            int(
                model.predict(
                    np.eye(13, dtype=np.float32)[q], action_masks=masks[q], deterministic=True
                )[0]
            )
            for q in range(13)
        ]
    )
    best = policy_iteration(mdp)
    gain = evaluate(mdp, learned).gain
    print(
        f"MaskablePPO after {args.timesteps} steps: policy {learned.tolist()}, "
        f"exact gain {gain:.6f}"
    )
    print(
        f"exact optimum: policy {best.greedy.tolist()}, gain {best.gain:.6f}; "
        f"gap {best.gain - gain:.6f}"
    )


if __name__ == "__main__":
    main()
