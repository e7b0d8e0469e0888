"""Changing traffic: does a learner adapt? Every learner, plain and adaptive, on one schedule.

``qgreedyucb traffic --full`` runs the shipped experiment ``changing_traffic.toml``: the paper's
B=12, M=5, C=5 (lam = 1) with alpha 0.3, 0.5, 0.4 for 3·10⁶ slots each, every model-free
learner and ``certainty`` with ``adapt`` none, window and restart, 10 seeds; and tabulates per
learner and variant:

- per phase, how many seeds are back on the phase's optimal policy for good within 10⁵ slots
  of its start, and the median ``recovered_after`` (n/a when fewer than half the seeds
  recover by the phase's end);
- the total coupled regret against the phase-wise optimal policy on the same arrivals (mean
  [95% bootstrap interval]) and, for an adaptive variant, on how many seeds it is below the
  plain learner's (same arrivals: paired by seed);
- the speed.

Results go to a resumable store (``OUT/results``); the table to ``traffic.md``, ``.csv``,
``.json``; the figure (the average reward since each phase began against the phase-wise
optimum) to ``OUT/figures``.
"""

from __future__ import annotations

import json
import tomllib
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import QGreedyUCBError
from ..experiments.figures import phase_figure
from ..experiments.spec import parse_experiment
from ..experiments.store import load_results
from ..io import atomic_path, write_json_atomic, write_text_atomic
from .base import Study, StudyResult, interval_of, interval_text

FILE = "changing_traffic.toml"
LEARNERS = ("qgreedyucb", "qlearning", "arl", "rlearning", "differential", "certainty")
VARIANTS = ("none", "window", "restart")
MODES: dict[str, dict[str, Any]] = {
    "quick": {"seeds": 3, "scale": 0.1},
    "full": {"seeds": 10, "scale": 1.0},
}
RECOVERY = 10**5  # the target: back on the phase's optimum within this many slots
REPORT_LEARNERS = ["qgreedyucb", "qlearning", "certainty"]


def shipped() -> dict[str, Any]:
    """The shipped experiment file, as a table."""
    text = (
        resources.files("qgreedyucb.studies.paper")
        .joinpath("experiments", FILE)
        .read_text(encoding="utf-8")
    )
    return tomllib.loads(text)


def experiment(
    seeds: int | None = None,
    scale: float = 1.0,
    learners: list[str] | None = None,
    variants: list[str] | None = None,
    name: str = "changing_traffic",
) -> Any:
    """The shipped experiment, optionally with fewer seeds, phases shortened by ``scale``
    (0.1: 3·10⁵ slots a phase), or a subset of the learners and variants."""
    data = shipped()
    for n in learners or []:
        if n not in LEARNERS:
            raise QGreedyUCBError(
                f"learners: {n!r} is not in the traffic study; allowed: " + ", ".join(LEARNERS)
            )
    for v in variants or []:
        if v not in VARIANTS:
            raise QGreedyUCBError(f"variants: {v!r} unknown; allowed: " + ", ".join(VARIANTS))
    if not 0 < scale <= 1:
        raise QGreedyUCBError(f"scale={scale!r}: must lie in (0, 1]")
    schedule = [
        [p[0], max(1, round(p[1] * scale)), *p[2:]] for p in data["system"]["alpha_schedule"]
    ]
    data["system"]["alpha_schedule"] = schedule
    data["run"]["steps"] = sum(p[1] for p in schedule)
    if seeds is not None:
        data["run"]["seeds"] = seeds
    tables = []
    for table in data["algorithms"]:
        if learners is not None and table["name"] not in learners:
            continue
        if variants is not None:
            table = {**table, "adapt": [v for v in table["adapt"] if v in variants]}
            if not table["adapt"]:
                continue
        tables.append(table)
    data["algorithms"] = tables
    data["name"] = name
    return parse_experiment(data, name)


def _adapt(settings: str) -> str:
    return json.loads(settings).get("adapt", "none")


def table(runs: Any) -> list[dict[str, Any]]:
    """One row per (learner, adapt variant), in the study's order."""
    runs = runs[runs["phases"].notna()].copy()
    runs["adapt"] = [_adapt(s) for s in runs["settings"]]
    plain = {
        (r["algorithm"], r["seed"]): r["coupled_regret"]
        for _, r in runs[runs["adapt"] == "none"].iterrows()
    }
    rows = []
    for (algorithm, adapt), g in runs.groupby(["algorithm", "adapt"], sort=False):
        phases = g["phases"].iloc[0]
        per_phase = []
        for i, p in enumerate(phases):
            rec = [ph[i]["recovered_after"] for ph in g["phases"]]
            got = [r for r in rec if r is not None]
            per_phase.append(
                {
                    "alpha": p["alpha"],
                    "steps": p["steps"],
                    "within": sum(1 for r in got if r <= RECOVERY),
                    "recovered": len(got),
                    "median": float(np.median(got)) if len(got) * 2 >= len(rec) else None,
                    "coupled_regret": float(
                        np.mean([ph[i]["coupled_regret"] for ph in g["phases"]])
                    ),
                }
            )
        total = g["coupled_regret"].to_numpy(float)
        row: dict[str, Any] = {
            "learner": algorithm,
            "adapt": adapt,
            "seeds": len(g),
            "steps": int(g["steps"].min()),
            "phases": per_phase,
            "coupled_regret": interval_of(total),
            "steps_per_second": float(g["steps_per_second"].median()),
        }
        if adapt != "none":
            pairs = [
                (c, plain.get((algorithm, s)))
                for c, s in zip(g["coupled_regret"], g["seed"], strict=True)
            ]
            known = [(c, p) for c, p in pairs if p is not None]
            row["lower_than_plain"] = sum(1 for c, p in known if c < p)
            row["paired_seeds"] = len(known)
        rows.append(row)
    order = {n: i for i, n in enumerate(LEARNERS)}
    vorder = {v: i for i, v in enumerate(VARIANTS)}
    rows.sort(key=lambda r: (order.get(r["learner"], 99), vorder.get(r["adapt"], 99)))
    return rows


def header(rows: list[dict[str, Any]]) -> list[str]:
    """The traffic table's header: one column a phase."""
    phases = rows[0]["phases"] if rows else []
    return (
        ["learner", "adapt"]
        + [f"α={p['alpha']:g}: back within 1e5 (median)" for p in phases]
        + ["total coupled regret [95% CI]", "below plain", "M steps/s"]
    )


def cells(rows: list[dict[str, Any]]) -> list[list[str]]:
    """The traffic table's cells, one row a learner and adaptation."""
    out = []
    for r in rows:
        line = [r["learner"], r["adapt"]]
        for p in r["phases"]:
            median = "n/a" if p["median"] is None else f"{p['median']:.3g}"
            line.append(f"{p['within']}/{r['seeds']} ({median})")
        below = f"{r['lower_than_plain']}/{r['paired_seeds']}" if "lower_than_plain" in r else "-"
        line += [interval_text(r["coupled_regret"]), below, f"{r['steps_per_second'] / 1e6:.3g}"]
        out.append(line)
    return out


def to_markdown(rows: list[dict[str, Any]]) -> str:
    """The traffic study's rows as its Markdown table."""
    head = header(rows)
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    lines += ["| " + " | ".join(c) + " |" for c in cells(rows)]
    return "\n".join(lines) + "\n"


def verdict(rows: list[dict[str, Any]]) -> str:
    """Whether plain Q-greedyUCB adapts, and what the adaptive variants and certainty do,
    in numbers."""

    def find(learner: str, adapt: str) -> dict[str, Any] | None:
        return next((r for r in rows if r["learner"] == learner and r["adapt"] == adapt), None)

    parts = []
    plain = find("qgreedyucb", "none")
    if plain is not None:
        back = ", ".join(f"{p['recovered']}/{plain['seeds']}" for p in plain["phases"])
        parts.append(
            f"Plain Q-greedyUCB is back on the phase's optimal policy for good by "
            f"the end of the phases in {back} seeds (phase by phase) and within 10⁵ "
            f"slots in {', '.join(str(p['within']) for p in plain['phases'])}; its "
            f"total coupled regret is {interval_text(plain['coupled_regret'])}."
        )
        for adapt in ("window", "restart"):
            r = find("qgreedyucb", adapt)
            if r is not None:
                parts.append(
                    f"With adapt={adapt}: {interval_text(r['coupled_regret'])}, "
                    f"lower than plain on {r['lower_than_plain']} of {r['paired_seeds']} "
                    "seeds."
                )
    for adapt in ("restart", "window"):
        c = find("certainty", adapt)
        if c is not None:
            within = [p["within"] for p in c["phases"]]
            parts.append(
                f"Certainty with adapt={adapt} is back on each phase's optimum "
                f"within 10⁵ slots in {', '.join(map(str, within))} of {c['seeds']} "
                f"seeds (total coupled regret {interval_text(c['coupled_regret'])})."
            )
    return " ".join(parts)


def write_traffic(
    out: Path, results: Path, exp: Any, figure_dir: Path | None = None
) -> tuple[list[dict[str, Any]], list[Path]]:
    """The table (``traffic.md``, ``.csv``, ``.json`` in ``out``) and the figure of the runs
    of ``exp`` found in ``results``."""
    import pandas as pd

    runs, checkpoints = load_results(results, ids=[r.id for r in exp.runs])
    rows = table(runs)
    schedule = ", ".join(f"α={p['alpha']:g} for {p['steps']:.0e}" for p in rows[0]["phases"])
    text = (
        "# Changing traffic\n\n"
        f"B=12, M=5, C=5, λ=1; {schedule} slots; {rows[0]['seeds']} seeds. 'back within "
        "1e5': seeds whose greedy policy is the phase's optimum for good within 10⁵ slots "
        "of the phase's start (median recovered_after over the seeds that recover); total "
        "coupled regret against the phase-wise optimal policy on the same arrivals; "
        "'below plain': seeds on which the adaptive variant's is below the plain "
        "learner's.\n\n" + to_markdown(rows) + "\n" + verdict(rows) + "\n"
    )
    write_text_atomic(out / "traffic.md", text)
    write_json_atomic(out / "traffic.json", {"rows": rows, "verdict": verdict(rows)})
    with atomic_path(out / "traffic.csv") as tmp:
        pd.json_normalize(rows).to_csv(tmp, index=False)
    figure_dir = figure_dir or out / "figures"
    shown = runs[runs["algorithm"].isin(["qgreedyucb", "certainty"])]
    written = (
        phase_figure(
            shown, checkpoints, figure_dir, title="changing traffic: Q-greedyUCB and certainty"
        )
        if len(shown)
        else []
    )
    return rows, written


class TrafficStudy(Study):
    """Changing traffic: every learner, plain and adaptive, on the shipped schedule."""

    name = "traffic"
    modes = MODES
    choices = ("learners", "variants")

    def plan(
        self, mode: str, *, steps: int | None = None, seeds: int | None = None, **choices: Any
    ) -> list[Any]:
        """The shipped schedule's length is the study's (``steps`` is refused); learners,
        variants: subsets."""
        learners, variants = self.chosen(choices).values()
        if steps is not None:
            raise QGreedyUCBError(
                "steps: the traffic study's length is its schedule's; allowed: a mode"
            )
        sizes = self.mode(mode)
        return [
            experiment(
                sizes["seeds"] if seeds is None else seeds, sizes["scale"], learners, variants
            )
        ]

    def write(
        self, out: Path, results: Path, experiments: list[Any], figure_dir: Path | None = None
    ) -> tuple[list[dict[str, Any]], list[Path]]:
        return write_traffic(out, results, experiments[0], figure_dir)

    def to_markdown(self, rows: list[dict[str, Any]]) -> str:
        return to_markdown(rows)

    def verdict(self, rows: list[dict[str, Any]]) -> str | None:
        return verdict(rows)


STUDY = TrafficStudy()


def run_traffic(out: str | Path = "traffic", **kwargs: Any) -> StudyResult:
    """Run the traffic study into ``out`` (resumable) and write its table and figure
    (:meth:`.Study.run`: ``mode`` ``"quick"``, 3 seeds and phases of 3·10⁵ slots, or
    ``"full"``, 10 seeds and the shipped 3·10⁶; ``learners``, ``variants`` narrow them)."""
    return STUDY.run(out, **kwargs)
