"""Where a reproduction's time goes: each part against the simulation's lower bound.

    python benchmarks/reproduction.py [--mode quick|full] [--cold] [--read OUT] [--json]

Runs ``qgreedyucb reproduce --MODE`` into a fresh folder and prints its ``timing.json`` as a
table: each part's wall time and, for a simulation part, the runs it computed, their steps and
its lower bound (the runs' loop time, each at the rate it measured, over the workers). Below
it: the whole, the bound, and the share of the whole that is not simulation, next to the 15%
aimed at. ``--cold`` runs it twice, first on an empty loop cache (a temporary
``QGREEDYUCB_CACHE_DIR``: every loop compiled), then on that cache warm, and prints both.
``--read OUT`` prints the timing of a reproduction already in ``OUT``.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

AIM = 0.15  # what is not simulation, of the whole


def run(mode: str, cache: str | None) -> dict:
    """One reproduction into a fresh folder; its timing.json."""
    out = Path(tempfile.mkdtemp(prefix="qrepro"))
    env = dict(os.environ)
    if cache is not None:
        env["QGREEDYUCB_CACHE_DIR"] = cache
    try:
        subprocess.run(
            [sys.executable, "-m", "qgreedyucb", "reproduce", f"--{mode}", "--out", str(out)],
            check=True,
            env=env,
            stdout=subprocess.DEVNULL,
        )
        return json.loads((out / "timing.json").read_text())
    finally:
        shutil.rmtree(out, ignore_errors=True)


def table(timing: dict, label: str) -> str:
    """The timing as a markdown table, with the non-simulation share."""
    from qgreedyucb.studies.paper.document import TIMING_COLUMNS, timing_bounds, timing_row

    lines = [
        f"{label}: {timing['seconds']:.1f} s",
        "",
        "| " + " | ".join(TIMING_COLUMNS) + " |",
        "|---" * len(TIMING_COLUMNS) + "|",
    ]
    lines += ["| " + " | ".join(timing_row(p)) + " |" for p in timing["parts"]]
    bound, simulated = timing_bounds(timing["parts"])
    lines.append(
        f"| **whole** | **{timing['seconds']:.1f}** | | | **{bound:.1f}** | **{simulated:.1f}** |"
    )
    share, rest = (1.0 - b / timing["seconds"] for b in (bound, simulated))
    lines += [
        "",
        f"not the learners' loops: {share:.0%} of the whole (aim: under {AIM:.0%}); not "
        f"simulation at all (the many-user runs' reference rule and scores counted): {rest:.0%}",
    ]
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--mode", choices=("quick", "full"), default="quick")
    parser.add_argument("--cold", action="store_true", help="an empty loop cache first")
    parser.add_argument("--read", metavar="OUT", help="print the timing of OUT/timing.json")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    if args.read:
        timings = {"read": json.loads((Path(args.read) / "timing.json").read_text())}
    elif args.cold:
        cache = tempfile.mkdtemp(prefix="qcache")
        try:
            timings = {"cold": run(args.mode, cache), "warm": run(args.mode, cache)}
        finally:
            shutil.rmtree(cache, ignore_errors=True)
    else:
        timings = {"warm": run(args.mode, None)}
    if args.json:
        print(json.dumps(timings))
        return
    for label, timing in timings.items():
        print(table(timing, f"reproduce --{args.mode}, {label} loop cache"))
        print()


if __name__ == "__main__":
    main()
