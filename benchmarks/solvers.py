"""Wall time of the exact solvers against pymdptoolbox, measured in the same run.

    python benchmarks/solvers.py [--quick] [--json]

Prints a table: solve time (median of repeats) of policy iteration, relative value iteration
and the LP at B = 10, 100, 1000, 10000 with C = 5 and 50 (M = 5, alpha = 0.4, lam = 1), beside
pymdptoolbox's RelativeValueIteration on the same system (sparse matrices, same tolerance), and
the trade-off curve at B = 10, 100, 1000 (and 10000 by "auto" alone) by each method: "auto" (the
default), the corner walk, the dichotomic search, and that search with every solve by
``policy_iteration`` on a re-weighted MDP (as it was before the search kept its corners'
biases), and the general system: policy iteration (and the
model's build) with a 4-state Markov channel, and with 2 arrival states besides, at
B = 100, 1000, 10000. Each case runs in its own process with one BLAS thread.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys

CASE = r"""
import json, os, statistics, sys, time, warnings
import numpy as np
warnings.simplefilter("ignore")
from qgreedyucb import QueueSystem, policy_iteration, relative_value_iteration, linear_program
from qgreedyucb.solve import tradeoff_curve
what, B, C, repeats, budget = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4]), float(sys.argv[5])
CHANNEL = dict(channel_gains="1,0.8,0.5,0.3", channel_matrix="0.7,0.1,0.1,0.1;0.1,0.7,0.1,0.1;0.1,0.1,0.7,0.1;0.1,0.1,0.1,0.7")
MARKOV = dict(arrivals="0:0.9,5:0.1;0:0.3,5:0.7", arrival_matrix="0.95,0.05;0.1,0.9")
if what.startswith("general"):
    kw = CHANNEL if what == "general" else {**CHANNEL, **MARKOV}
    system = QueueSystem(B, max_tx=C, **({"batch": 5, "alpha": 0.4} if what == "general" else {}), **kw)
    t = time.perf_counter(); mdp = system.mdp(); build = time.perf_counter() - t
else:
    mdp = QueueSystem(B, 5, C, 0.4, 1.0).mdp()
def timed(fn):
    times, out = [], None
    for _ in range(repeats):
        t = time.perf_counter(); out = fn(); times.append(time.perf_counter() - t)
        if sum(times) > budget: break
    return statistics.median(times), out
res = {}
if what == "pi":
    t, s = timed(lambda: policy_iteration(mdp)); res = dict(seconds=t, gain=s.gain, iterations=s.iterations, converged=s.converged)
elif what == "rvi":
    t, s = timed(lambda: relative_value_iteration(mdp, max_iter=20000)); res = dict(seconds=t, gain=s.gain, iterations=s.iterations, converged=s.converged)
elif what == "lp":
    t, s = timed(lambda: linear_program(mdp)); res = dict(seconds=t, gain=s.gain, converged=s.converged)
elif what.startswith("general"):
    t, s = timed(lambda: policy_iteration(mdp)); res = dict(seconds=t, build=build, states=mdp.n_states, gain=s.gain, iterations=s.iterations, converged=s.converged)
elif what.startswith("tradeoff"):
    method = what.split("-")[1]
    if method == "pi":  # the search with its light solver disabled: policy_iteration per solve
        from qgreedyucb.solve import tradeoff
        def off(self, policy):
            raise tradeoff._FastPathFailed("benchmark: disabled")
        tradeoff._Lean.evaluate = off
    t, v = timed(lambda: tradeoff_curve(mdp, method="dichotomic" if method == "pi" else method))
    res = dict(seconds=t, vertices=len(v))
elif what == "mdptoolbox":
    import scipy.sparse as sp
    import mdptoolbox.mdp as mt
    S, A = mdp.valid.shape
    P, R = [], np.where(mdp.valid, mdp.reward, -1e6)
    for a in range(A):
        rows, cols, vals = [], [], []
        for k in range(mdp.next_state.shape[2]):
            ok = mdp.valid[:, a] & (mdp.next_prob[:, a, k] > 0)
            rows.append(np.flatnonzero(ok)); cols.append(mdp.next_state[ok, a, k]); vals.append(mdp.next_prob[ok, a, k])
        bad = np.flatnonzero(~mdp.valid[:, a])
        rows.append(bad); cols.append(bad); vals.append(np.ones(len(bad)))
        P.append(sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(S, S)))
    def run():
        m = mt.RelativeValueIteration(P, R, epsilon=1e-10, max_iter=20000); m.run(); return m
    t, m = timed(run)
    from qgreedyucb import evaluate
    res = dict(seconds=t, gain=evaluate(mdp, np.array(m.policy)).gain, iterations=m.iter)
print(json.dumps(res))
"""


TRADEOFF = {
    "auto": "auto (default)",
    "walk": "corner walk",
    "dichotomic": "search",
    "pi": "search, PI per solve",
}


def run_case(what: str, B: int, C: int, repeats: int, budget: float, timeout: float) -> dict:
    env = dict(os.environ, OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1", MKL_NUM_THREADS="1")
    try:
        out = subprocess.run(
            [sys.executable, "-c", CASE, what, str(B), str(C), str(repeats), str(budget)],
            capture_output=True,
            text=True,
            env=env,
            timeout=timeout,
            check=True,
        )
    except subprocess.TimeoutExpired:
        return {"seconds": None, "note": f"over {timeout:.0f} s"}
    except subprocess.CalledProcessError as exc:
        return {"seconds": None, "note": exc.stderr.strip().splitlines()[-1][:80]}
    return json.loads(out.stdout)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="B up to 1000 only")
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--timeout", type=float, default=300.0)
    parser.add_argument(
        "--only", choices=("solve", "tradeoff", "general"), help="run one of the three tables"
    )
    args = parser.parse_args()
    sizes = [10, 100, 1000] if args.quick else [10, 100, 1000, 10000]
    rows = []
    for C in (5, 50) if args.only in (None, "solve") else ():
        for B in sizes:
            row = {"B": B, "C": C}
            for what in ("pi", "rvi", "lp", "mdptoolbox"):
                row[what] = run_case(what, B, C, 5, 10.0, args.timeout)
                print(f"  B={B} C={C} {what}: {row[what]}", file=sys.stderr)
            rows.append(row)
    curve = []
    for C in (5, 50) if args.only in (None, "tradeoff") else ():
        for B in [10, 100, 1000] + ([] if args.quick else [10000]):
            row = {"B": B, "C": C}
            for method in TRADEOFF:
                if B == 10000 and method != "auto":
                    continue  # only the default fits the timeout there
                row[method] = run_case(f"tradeoff-{method}", B, C, 3, 30.0, args.timeout)
                print(f"  tradeoff B={B} C={C} {method}: {row[method]}", file=sys.stderr)
            curve.append(row)
    general = []
    for what in ("general", "general-markov") if args.only in (None, "general") else ():
        for B in [100, 1000] if args.quick else [100, 1000, 10000]:
            general.append(
                {"B": B, "C": 8, "what": what, **run_case(what, B, 8, 3, 20.0, args.timeout)}
            )
            print(f"  {what} B={B}: {general[-1]}", file=sys.stderr)
    if args.json:
        print(json.dumps({"solve": rows, "tradeoff": curve, "general": general}))
        return

    def fmt(r: dict) -> str:
        return "—" if r.get("seconds") is None else f"{r['seconds']:.4f}"

    if rows:
        print("| B | C | PI (s) | RVI (s) | LP (s) | pymdptoolbox RVI (s) | PI speed-up |")
        print("|---|---|---|---|---|---|---|")
    for r in rows:
        sp = (
            r["mdptoolbox"]["seconds"] / r["pi"]["seconds"]
            if r["mdptoolbox"].get("seconds") and r["pi"].get("seconds")
            else None
        )
        print(
            f"| {r['B']} | {r['C']} | {fmt(r['pi'])} | {fmt(r['rvi'])} | {fmt(r['lp'])} | "
            f"{fmt(r['mdptoolbox'])} | {'—' if sp is None else f'{sp:.0f}×'} |"
        )
    if curve:
        print(
            "\n| B | C | "
            + " | ".join(f"{TRADEOFF[m]} (s)" for m in TRADEOFF)
            + " | vertices (auto / search / walk) |"
        )
        print("|---|---|" + "---|" * (len(TRADEOFF) + 1))
    for r in curve:
        cells = " | ".join(fmt(r.get(m, {})) for m in TRADEOFF)
        counts = " / ".join(
            str(r.get(m, {}).get("vertices", "—")) for m in ("auto", "dichotomic", "walk")
        )
        print(f"| {r['B']} | {r['C']} | {cells} | {counts} |")
    if general:
        print("\n| system | B | states | build (s) | PI (s) | PI iterations |")
        print("|---|---|---|---|---|---|")
    for r in general:
        name = "4-state channel" if r["what"] == "general" else "4-state channel, 2 arrival states"
        build = "—" if r.get("build") is None else f"{r['build']:.3f}"
        print(
            f"| {name} | {r['B']} | {r.get('states', '—')} | {build} | {fmt(r)} | "
            f"{r.get('iterations', '—')} |"
        )


if __name__ == "__main__":
    main()
