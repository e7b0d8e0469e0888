"""User-slots per second of the many-user simulator against a plain NumPy loop of the same
policy, in the same run (N = 10^5 users of the issue's pair of systems, capacity 0.9 N).

    python benchmarks/users.py [--users 100000] [--slots 10000] [--numpy-slots 50] [--json]

The compiled kernel runs the full size once per seed (2 seeds, on 1 worker and on 2: the
numbers must be equal); the NumPy loop, vectorised over the users, runs ``--numpy-slots``
slots (median of 3) and is checked equal to the kernel over those slots.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import numpy as np

from qgreedyucb.cli.users import system_of
from qgreedyucb.users.run import rule_for, simulate
from qgreedyucb.users.simulator import plant_of, simulate_numpy, simulate_once

PAIR = "B=8,M=3,alpha=0.3,C=3,drop_penalty=5; B=6,M=2,alpha=0.4,C=2,drop_penalty=5"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--users", type=int, default=100_000)
    parser.add_argument("--slots", type=int, default=10_000)
    parser.add_argument("--numpy-slots", type=int, default=50)
    parser.add_argument("--policy", default="index")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    n = args.users
    system = system_of(PAIR, n // 2, int(0.9 * n), 0.5)
    simulate(system, args.policy, steps=2, seeds=(0,))  # compile
    one = simulate(system, args.policy, steps=args.slots, seeds=(0, 1), workers=1)
    two = simulate(system, args.policy, steps=args.slots, seeds=(0, 1), workers=2)
    same = all(np.array_equal(getattr(one, k), getattr(two, k)) for k in ("cost", "sent"))
    rule, _ = rule_for(system, args.policy)
    plant = plant_of(system)
    rates, equal = [], True
    for _ in range(3):
        t0 = time.perf_counter()
        ref = simulate_numpy(plant, rule, args.numpy_slots, 7)
        rates.append(n * args.numpy_slots / (time.perf_counter() - t0))
    got = simulate_once(plant, rule, args.numpy_slots, 7)
    equal = all(np.array_equal(a, b) for a, b in zip(got, ref, strict=True))
    row = {
        "users": n,
        "slots": args.slots,
        "policy": one.policy,
        "compiled_user_slots_per_second_1_worker": one.user_slots_per_second,
        "compiled_user_slots_per_second_2_workers": two.user_slots_per_second,
        "seconds_1_worker": one.seconds,
        "numpy_user_slots_per_second": statistics.median(rates),
        "numpy_slots": args.numpy_slots,
        "speedup": one.user_slots_per_second / statistics.median(rates),
        "same_numbers_on_1_and_2_workers": same,
        "numpy_loop_equal": equal,
        "cost_per_user": one.per_user("cost"),
    }
    if args.json:
        print(json.dumps(row))
        return
    print(
        f"{n:,} users x {args.slots:,} slots x 2 seeds, policy {one.policy}: compiled "
        f"{row['compiled_user_slots_per_second_1_worker'] / 1e6:.1f} M user-slots/s on 1 "
        f"worker ({one.seconds:.1f} s), "
        f"{row['compiled_user_slots_per_second_2_workers'] / 1e6:.1f} M on 2; NumPy loop "
        f"{row['numpy_user_slots_per_second'] / 1e6:.2f} M ({row['speedup']:.0f}x); same numbers "
        f"on 1 and 2 workers: {same}; NumPy loop equal: {equal}"
    )


if __name__ == "__main__":
    main()
