"""Q-greedyUCB's compiled loop against the same loop in plain C, in the same run.

    python benchmarks/c_loop.py [--steps 1e7] [--repeats 7] [--json]

Builds ``benchmarks/c_loop.c`` with the system's C compiler (``cc -O2``; skipped with a
message when there is none), checks that it gives the same numbers as the toolkit's loop from
the same seed (the reward sums, the shadow's, the final Q), then times both on the paper's
B=12, M=5, C=5, alpha=0.4 system, interleaved, one repeat after the other, and reports the
medians and their ratio (toolkit / C; 1 is as fast as C). Pin it to one core for stable
numbers: ``taskset -c 1 python benchmarks/c_loop.py``.
"""

from __future__ import annotations

import argparse
import ctypes
import json
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from qgreedyucb import QueueSystem
from qgreedyucb.learn import Run
from qgreedyucb.learn.kernel import policy_rows, valid_lists
from qgreedyucb.learn.rng import seed_streams
from qgreedyucb.solve import policy_iteration

HERE = Path(__file__).parent


def build() -> ctypes.CDLL | None:
    """The C loop as a shared library, or None (with a message) without a C compiler."""
    cc = shutil.which("cc") or shutil.which("gcc") or shutil.which("clang")
    if cc is None:
        print("c_loop: no C compiler (cc, gcc, clang) found; skipped", file=sys.stderr)
        return None
    out = Path(tempfile.mkdtemp(prefix="qgreedyucb-c")) / "c_loop.so"
    subprocess.run(
        [cc, "-O2", "-shared", "-fPIC", "-o", str(out), str(HERE / "c_loop.c"), "-lm"], check=True
    )
    lib = ctypes.CDLL(str(out))
    lib.advance.restype = ctypes.c_double
    return lib


def _ptr(a: np.ndarray) -> ctypes.c_void_p:
    return ctypes.c_void_p(a.ctypes.data)


class CRun:
    """One Q-greedyUCB run of the C loop, set up as :class:`qgreedyucb.learn.Run` sets up
    the compiled one (same arrays, same streams)."""

    def __init__(self, lib: ctypes.CDLL, mdp, optimal: tuple[float, np.ndarray], seed: int) -> None:
        self.lib = lib
        S, A = mdp.valid.shape
        self.S, self.A, self.K = S, A, mdp.next_state.shape[2]
        valid, n_valid = valid_lists(mdp.valid)
        self.valid, self.n_valid = valid.astype(np.int64), n_valid.astype(np.int64)
        self.next_state = np.ascontiguousarray(mdp.next_state, dtype=np.int64)
        self.next_prob = np.ascontiguousarray(mdp.next_prob)
        self.next_reward = np.ascontiguousarray(mdp.next_reward)
        shadow_next, _, shadow_reward = policy_rows(mdp, np.asarray(optimal[1], np.int64))
        self.shadow_next = np.ascontiguousarray(shadow_next, dtype=np.int64)
        self.shadow_reward = np.ascontiguousarray(shadow_reward)
        self.Q, self.Qhat = np.zeros((S, A)), np.zeros((S, A))
        self.counts = np.zeros((S, A), dtype=np.int64)
        self.env_rng, self.agent_rng = (np.ascontiguousarray(x) for x in seed_streams(seed))
        self.s = ctypes.c_long(int(mdp.start_state))
        self.s_shadow = ctypes.c_long(int(mdp.start_state))
        self.t = 0
        self.reward_sum = 0.0
        self.shadow_sum = 0.0

    def run(self, steps: int) -> None:
        shadow = ctypes.c_double(0.0)
        total = self.lib.advance(
            ctypes.c_long(steps),
            ctypes.c_long(self.t),
            ctypes.byref(self.s),
            ctypes.byref(self.s_shadow),
            _ptr(self.next_state),
            _ptr(self.next_prob),
            _ptr(self.next_reward),
            _ptr(self.valid),
            _ptr(self.n_valid),
            _ptr(self.shadow_next),
            _ptr(self.shadow_reward),
            _ptr(self.Q),
            _ptr(self.Qhat),
            _ptr(self.counts),
            ctypes.c_long(self.S),
            ctypes.c_long(self.A),
            ctypes.c_long(self.K),
            ctypes.c_double(1.0),
            ctypes.c_double(0.01),
            ctypes.c_double(1.0),
            ctypes.c_double(1.0),
            _ptr(self.agent_rng),
            _ptr(self.env_rng),
            ctypes.byref(shadow),
        )
        self.t += steps
        self.reward_sum += total
        self.shadow_sum += shadow.value


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=float, default=1e7)
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    lib = build()
    if lib is None:
        return
    steps = int(args.steps)
    mdp = QueueSystem(12, 5, 5, 0.4).mdp()
    sol = policy_iteration(mdp)
    optimal = (sol.gain, sol.greedy)
    # the same numbers from the same seed: one chunk each (chunking changes only rounding)
    check = Run(mdp, "qgreedyucb", steps=10**5, seed=3, optimal=optimal)
    check._loop(10**5)
    c = CRun(lib, mdp, optimal, 3)
    c.run(10**5)
    same = (
        check.state["reward_sum"] == c.reward_sum
        and check.state["shadow_sum"] == c.shadow_sum
        and np.array_equal(check.state["Q"], c.Q)
    )
    rates: dict[str, list[float]] = {"qgreedyucb": [], "c": []}
    Run(mdp, "qgreedyucb", steps=10, optimal=optimal).advance()  # compile
    for rep in range(args.repeats):
        run = Run(mdp, "qgreedyucb", steps=steps, seed=rep, optimal=optimal)
        start = time.perf_counter()
        run.advance()
        rates["qgreedyucb"].append(steps / (time.perf_counter() - start))
        c = CRun(lib, mdp, optimal, rep)
        start = time.perf_counter()
        c.run(steps)
        rates["c"].append(steps / (time.perf_counter() - start))
    med = {k: statistics.median(v) for k, v in rates.items()}
    result = {
        "steps": steps,
        "repeats": args.repeats,
        "same_numbers": bool(same),
        "qgreedyucb_steps_per_second": med["qgreedyucb"],
        "c_steps_per_second": med["c"],
        "ratio": med["qgreedyucb"] / med["c"],
    }
    if args.json:
        print(json.dumps(result))
        return
    print(f"same numbers from the same seed: {same}")
    print(
        f"qgreedyucb {med['qgreedyucb'] / 1e6:.1f} M steps/s, plain C {med['c'] / 1e6:.1f} "
        f"M steps/s (median of {args.repeats}): ratio {result['ratio']:.2f}"
    )


if __name__ == "__main__":
    main()
