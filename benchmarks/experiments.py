"""Overhead of the experiment machinery against calling the learners directly.

    python benchmarks/experiments.py [--seeds 8] [--steps 1e7] [--json]

The experiment is the reproduction's ``paper_b12.toml`` cut to ``--seeds`` seeds (8 learners x 8
seeds = 64 runs of 10^7 steps by default; ``--seeds 25``: the 200 runs of docs/guides/ray.md).
"direct" calls the learner for every run, one after the other in this process
(``qgreedyucb.learn.Run``), and divides the total by the workers: the wall time of a perfect
split with no machinery at all. "local" and "ray" run the experiment into a fresh results
folder (figures off), including solving each system and writing every run. "ray, new cluster"
includes starting the local cluster; "ray, running cluster" is the next experiment of the same
process, which joins the session the first one left up (as the experiments of ``reproduce
--backend ray`` do, and as joining a cluster with ``--address`` does). The session's shutdown
is timed apart. Each case runs its own block of seeds (the same learners, other seeds), so
that no process starts with the exact evaluations of another case's runs (a forked worker
inherits this process's; a running cluster's workers keep the first Ray case's: the policies
a run meets are evaluated exactly once a process, about 0.25 s a run of qgreedyucb or
qlearning). Wall times, one repeat each; beside them, each backend's runs' own loop time
(their steps at the rate each measured, over the workers): what the runs themselves took,
so that the rest is the machinery's (and a slower loop under a backend shows there).
"""

from __future__ import annotations

import argparse
import json
import shutil
import tempfile
import time
import tomllib
from importlib import resources
from pathlib import Path
from typing import Any

from qgreedyucb import caches
from qgreedyucb.experiments import parse_experiment, run_experiment
from qgreedyucb.experiments.store import ResultStore
from qgreedyucb.learn import Run, make_settings
from qgreedyucb.solve import policy_iteration


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=8)
    parser.add_argument("--steps", type=float, default=1e7)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--no-ray", action="store_true")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    paper = resources.files("qgreedyucb.studies.paper").joinpath("experiments", "paper_b12.toml")
    data = tomllib.loads(paper.read_text())

    def experiment(block: int) -> Any:
        """The experiment on its own block of seeds: the runs of one case are not the
        runs of another, whose exact evaluations a process (a forked worker, a running
        cluster's worker) would otherwise still hold."""
        data["run"].update(steps=int(args.steps), seeds=args.seeds, seed=block * args.seeds)
        return parse_experiment(data, "paper_b12.toml")

    exp = experiment(0)
    mdp = exp.runs[0].queue().mdp()
    sol = policy_iteration(mdp)
    for spec in exp.runs:  # compile every learner before timing
        Run(mdp, spec.algorithm, steps=10, optimal=(sol.gain, sol.greedy)).advance()
    start = time.perf_counter()
    for spec in exp.runs:
        Run(
            mdp,
            spec.algorithm,
            make_settings(spec.algorithm, **spec.settings),
            steps=spec.steps,
            seed=spec.seed,
            optimal=(sol.gain, sol.greedy),
        ).advance().trace()
    times = {"direct": (time.perf_counter() - start) / args.workers}
    loop: dict[str, float] = {}  # each backend's runs' own loop time (their measured rates)
    ray_tmp = tempfile.mkdtemp(prefix="qr", dir="/tmp")  # short: Ray's socket paths
    cases = [("local", "local")] + (
        [] if args.no_ray else [("ray", "ray, new cluster"), ("ray", "ray, running cluster")]
    )
    for block, (backend, label) in enumerate(cases, 1):
        out = Path(tempfile.mkdtemp(prefix="qbench"))
        caches.clear()  # nothing of the direct runs left in this process (forked workers)
        try:
            start = time.perf_counter()
            done = run_experiment(
                experiment(block),
                out,
                backend=backend,
                workers=args.workers,
                progress=False,
                temp_dir=ray_tmp if backend == "ray" else None,
            )
            times[label] = time.perf_counter() - start
            store = ResultStore(out)
            summaries = [store.summary(run_id) for run_id in done.computed]
            loop[label] = (
                sum(int(x["steps"]) / float(x["steps_per_second"]) for x in summaries)
                / args.workers
            )
        finally:
            shutil.rmtree(out, ignore_errors=True)
    shutdown = None
    if not args.no_ray:
        import ray

        start = time.perf_counter()
        ray.shutdown()
        shutdown = time.perf_counter() - start
        shutil.rmtree(ray_tmp, ignore_errors=True)
    result = {
        "runs": len(exp.runs),
        "steps": int(args.steps),
        "workers": args.workers,
        "seconds": times,
        "loop_seconds": loop,
        "ray_shutdown_seconds": shutdown,
        "overhead": {k: v / times["direct"] - 1 for k, v in times.items() if k != "direct"},
    }
    if args.json:
        print(json.dumps(result))
        return
    print(f"{len(exp.runs)} runs of {int(args.steps):,} steps, {args.workers} workers")
    print(
        "| how | wall (s) | overhead vs direct | vs local | the runs' own loop time / workers (s) |"
    )
    print("|---|---|---|---|---|")
    for k, v in times.items():
        over = "—" if k == "direct" else f"{result['overhead'][k]:+.1%}"
        vs_local = "—" if k in ("direct", "local") else f"{v / times['local'] - 1:+.1%}"
        own = f"{loop[k]:.1f}" if k in loop else "—"
        print(f"| {k} | {v:.1f} | {over} | {vs_local} | {own} |")
    if shutdown is not None:
        print(f"then ray.shutdown(): {shutdown:.1f} s (at the end of the process)")


if __name__ == "__main__":
    main()
