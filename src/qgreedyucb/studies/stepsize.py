"""Step sizes: the paper's open question ("the impact of the step size on convergence speed"),
answered by measurement.

``qgreedyucb stepsize --full`` runs Q-greedyUCB and Q-learning with each step-size rule
(:data:`VARIANTS`: the paper's harmonic ``phi/(k+1)`` at three scales, ``power`` at two
exponents, ``constant`` and the ``global`` clock at two scales each), 20 seeds of 10**7 slots,
on the frontier's three systems (the paper's two and B=50), and tabulates for each: the
coupled regret at each decade with 95% bootstrap intervals, its log-log slope over the last
two decades (the empirical rate: 1 is linear regret, 0 bounded), the share of seeds whose
greedy policy ends optimal for good and the median slot after which it stays so, and the final
greedy gap ``g* - g(greedy)``. The verdict answers the question in a sentence per system and
learner: which rule learns fastest, and whether the paper's ``1/(k+1)`` is a good choice.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from ..errors import QGreedyUCBError
from ..experiments.figures import bands
from ..experiments.spec import parse_experiment
from ..experiments.store import load_results
from ..io import atomic_path, write_json_atomic, write_text_atomic
from ..learn.common import StepSettings
from ..system import QueueSystem
from .base import Study, interval_of, interval_text, size_of
from .frontier import FIGURE_FLOOR, SYSTEMS, chosen_systems, table

LEARNERS = ("qgreedyucb", "qlearning")
# Each variant: the settings that differ from the defaults (the first is the paper's 1/(k+1)).
VARIANTS: tuple[dict[str, Any], ...] = (
    {},
    {"phi": 0.5},
    {"phi": 2.0},
    {"step": "power", "omega": 0.6},
    {"step": "power", "omega": 0.8},
    {"step": "constant", "phi": 0.01},
    {"step": "constant", "phi": 0.1},
    {"step": "global", "phi": 10.0},
    {"step": "global", "phi": 100.0},
)
# The reproduction's share (its report's section): the paper's rule, the best of the others
# on the paper's systems in the full study, and one of each other rule.
REPORT_VARIANTS: tuple[dict[str, Any], ...] = (
    {},
    {"phi": 2.0},
    {"step": "power", "omega": 0.6},
    {"step": "power", "omega": 0.8},
    {"step": "constant", "phi": 0.01},
)
MODES = {"quick": {"steps": 10**6, "seeds": 5}, "full": {"steps": 10**7, "seeds": 20}}
FIRST_DECADE = 3  # the table's first column: 10**3 slots


def variant_name(settings: dict[str, Any]) -> str:
    """A variant's short name: ``1/(k+1)``, ``harmonic phi=2``, ``power omega=0.6``, ..."""
    if not settings:
        return "1/(k+1) (paper)"
    rule = settings.get("step", "harmonic")
    shown = dict(settings)
    if rule == "power":  # its exponent always, at the default too
        shown.setdefault("omega", StepSettings().omega)
    rest = ", ".join(f"{k}={v:g}" for k, v in shown.items() if k != "step")
    return f"{rule} {rest}".strip()


def experiments(
    steps: int,
    seeds: int,
    systems: dict[str, dict[str, Any]] | None = None,
    learners: list[str] | None = None,
    variants: tuple[dict[str, Any], ...] = VARIANTS,
) -> list[Any]:
    """One experiment per system: each learner with each step-size variant."""
    names = list(LEARNERS) if learners is None else learners
    for n in names:
        if n not in LEARNERS:
            raise QGreedyUCBError(f"learners: {n!r}: allowed: {', '.join(LEARNERS)}")
    return [
        parse_experiment(
            {
                "name": f"stepsize_{key}",
                "description": f"step-size rules on {key}",
                "system": dict(system),
                "algorithms": [{"name": n, **v} for n in names for v in variants],
                "run": {"steps": steps, "seeds": seeds, "checkpoints_per_decade": 20},
            },
            f"stepsize:{key}",
        )
        for key, system in (SYSTEMS if systems is None else systems).items()
    ]


def rows_of(runs: Any, checkpoints: Any) -> list[dict[str, Any]]:
    """The frontier's columns per (system, learner, variant), and the convergence columns:
    the share of seeds optimal for good at the end, the median slot they got there, and the
    final greedy gap with its interval."""
    rows = table(runs, checkpoints, by="variant", first=FIRST_DECADE)
    for row in rows:
        g = runs[(runs["system"] == row["system"]) & (runs["variant"] == row["learner"])]
        settings = _settings_of(g)
        row["algorithm"] = str(g["algorithm"].iloc[0])
        row["rule"] = variant_name(settings)
        row["settings"] = settings
        converged = g["converged_at"].dropna().astype(float)
        row["converged"] = len(converged) / len(g)
        row["converged_at"] = float(converged.median()) if len(converged) else math.nan
        row["gap"] = interval_of(g["policy_regret"].to_numpy(float))
    return sorted(rows, key=_order)


def _order(row: dict[str, Any]) -> tuple[int, int, int]:
    """Systems as :data:`SYSTEMS`, learners as :data:`LEARNERS`, rules as :data:`VARIANTS`."""
    systems = [QueueSystem(**s).label() for s in SYSTEMS.values()]
    names = [variant_name(v) for v in VARIANTS]
    return (
        systems.index(row["system"]) if row["system"] in systems else len(systems),
        LEARNERS.index(row["algorithm"]) if row["algorithm"] in LEARNERS else len(LEARNERS),
        names.index(row["rule"]) if row["rule"] in names else len(names),
    )


def _settings_of(g: Any) -> dict[str, Any]:
    """The variant's settings that differ from the learner's defaults."""
    import json

    from ..learn.registry import make_settings

    algorithm = str(g["algorithm"].iloc[0])
    given = json.loads(g["settings"].iloc[0])
    defaults = make_settings(algorithm).as_dict()
    return {k: v for k, v in given.items() if defaults.get(k) != v}


def system_tables(rows: list[dict[str, Any]]) -> list[tuple[str, list[str], list[list[str]]]]:
    """The table, one ``(title, header, cells)`` per system and learner."""
    out = []
    for system in dict.fromkeys(r["system"] for r in rows):
        for learner in dict.fromkeys(r["algorithm"] for r in rows if r["system"] == system):
            mine = [r for r in rows if r["system"] == system and r["algorithm"] == learner]
            decades = [k for k in mine[0] if k.startswith("R@")]
            head = (
                ["step size"]
                + [f"coupled regret at {k[2:]}" for k in decades]
                + ["slope", "optimal for good", "median slot", "final gap"]
            )
            cells = []
            for r in mine:
                line = [r["rule"]] + [interval_text(r[k]) for k in decades]
                line += [
                    interval_text(r["slope"], "{:.2f}") if "slope" in r else "n/a",
                    f"{r['converged']:.0%}",
                    f"{r['converged_at']:.3g}" if math.isfinite(r["converged_at"]) else "-",
                    interval_text(r["gap"], "{:.3g}"),
                ]
                cells.append(line)
            title = f"{system}, {learner} ({mine[0]['seeds']} seeds, {mine[0]['steps']:.0e} steps)"
            out.append((title, head, cells))
    return out


def to_markdown(rows: list[dict[str, Any]]) -> str:
    """One block per system and learner."""
    out: list[str] = []
    for title, head, cells in system_tables(rows):
        out += [f"**{title}**", "", "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        out += ["| " + " | ".join(line) + " |" for line in cells]
        out.append("")
    return "\n".join(out)


def answers(rows: list[dict[str, Any]]) -> list[str]:
    """The paper's question answered, one sentence per system and learner: the variant with
    the least final coupled regret, how the rate depends on the rule, and whether 1/(k+1) is
    a good choice (its interval meets the best one's)."""
    out = []
    for system in dict.fromkeys(r["system"] for r in rows):
        for learner in dict.fromkeys(r["algorithm"] for r in rows if r["system"] == system):
            mine = [r for r in rows if r["system"] == system and r["algorithm"] == learner]
            last = [k for k in mine[0] if k.startswith("R@")][-1]
            best = min(mine, key=lambda r: r[last]["mean"])
            paper = next((r for r in mine if not r["settings"]), None)
            if paper is None:
                continue
            slopes = [r["slope"]["mean"] for r in mine if "slope" in r]
            rate = (
                f"the slopes run from {min(slopes):.2f} to {max(slopes):.2f}"
                if slopes and all(math.isfinite(x) for x in slopes)
                else "the slopes are not all defined"
            )
            if best is paper or paper[last]["low"] <= best[last]["high"]:
                judged = (
                    "1/(k+1) is as good as the best rule measured (their intervals meet)"
                    if best is not paper
                    else "1/(k+1) is the best rule measured"
                )
            else:
                cut = 1 - best[last]["mean"] / paper[last]["mean"]
                judged = (
                    f"1/(k+1) is not the best: {best['rule']} has {cut:.0%} less coupled "
                    f"regret at {last[2:]}"
                )
            out.append(
                f"{system}, {learner}: least coupled regret at {last[2:]} with {best['rule']} "
                f"({interval_text(best[last])}; paper's {interval_text(paper[last])}); "
                f"{rate}; optimal for good in {best['converged']:.0%} of seeds against "
                f"{paper['converged']:.0%}; {judged}."
            )
    return out


def figures(runs: Any, checkpoints: Any, out: Path) -> list[Path]:
    """One log-log figure of coupled regret per system and learner, a band per rule."""
    from .. import plots

    written: list[Path] = []
    names = [variant_name(v) for v in VARIANTS]
    for (system, algorithm), g in runs.groupby(["system", "algorithm"], sort=False):
        curves = {}
        for _, sub in g.groupby("variant", sort=False):  # one band a rule, named as the table
            ((_, band),) = bands(checkpoints, sub, "coupled_regret").items()
            curves[variant_name(_settings_of(sub))] = band
        order = sorted(curves, key=lambda k: names.index(k) if k in names else len(names))
        curves = {k: curves[k] for k in order}
        ax = plots.regret_plot(
            curves,
            loglog=True,
            title=f"{system}, {algorithm}: step-size rules",
            ylabel="coupled regret (optimal policy, same arrivals)",
        )
        low, high = ax.get_ylim()
        ax.set_ylim(max(low, -FIGURE_FLOOR), high)
        ax.set_xlim(left=10)  # the first slots say nothing of the rules
        ax.legend(loc="upper left", fontsize=7)
        written += plots.save_figure(ax, out / f"stepsize_{system}_{algorithm}")
    return written


def write_stepsize(
    out: Path, results: Path, exps: list[Any], figure_dir: Path | None = None
) -> tuple[list[dict[str, Any]], list[Path]]:
    """The table (``stepsize.md``, ``.csv``, ``.json`` in ``out``) and figures of the runs
    of ``exps`` found in ``results``."""
    import pandas as pd

    steps, seeds = size_of(exps)
    runs, checkpoints = load_results(results, ids=[r.id for e in exps for r in e.runs])
    rows = rows_of(runs, checkpoints)
    said = answers(rows)
    text = (
        "# Step sizes: the paper's open question, measured\n\n"
        f"{steps:.0e} steps, {seeds} seeds; coupled regret = rewards of the exact optimal "
        "policy on the same arrivals minus the learner's; mean [95% bootstrap interval over "
        "seeds]; slope = d log R / d log t over the last two decades; optimal for good = the "
        "seeds whose greedy policy is optimal from some checkpoint to the end, median slot = "
        "the median of those checkpoints; final gap = g* - g(final greedy policy).\n\n"
        + to_markdown(rows)
        + "\n"
        + "\n".join(f"- {line}" for line in said)
        + "\n"
    )
    write_text_atomic(out / "stepsize.md", text)
    write_json_atomic(
        out / "stepsize.json", {"steps": steps, "seeds": seeds, "rows": rows, "answers": said}
    )
    with atomic_path(out / "stepsize.csv") as tmp:
        pd.json_normalize(rows).to_csv(tmp, index=False)
    return rows, figures(runs, checkpoints, figure_dir or out / "figures")


class StepSizeStudy(Study):
    """Q-greedyUCB and Q-learning under every step-size rule on the frontier's systems."""

    name = "stepsize"
    modes = MODES
    choices = ("systems", "learners")

    def plan(
        self, mode: str, *, steps: int | None = None, seeds: int | None = None, **choices: Any
    ) -> list[Any]:
        """systems: keys of the frontier's SYSTEMS (default: all three); learners: of
        :data:`LEARNERS` (default: both)."""
        systems, learners = self.chosen(choices).values()
        sizes = self.mode(mode)
        return experiments(
            sizes["steps"] if steps is None else steps,
            sizes["seeds"] if seeds is None else seeds,
            chosen_systems(systems),
            learners,
        )

    def write(
        self, out: Path, results: Path, experiments: list[Any], figure_dir: Path | None = None
    ) -> tuple[list[dict[str, Any]], list[Path]]:
        return write_stepsize(out, results, experiments, figure_dir)

    def to_markdown(self, rows: list[dict[str, Any]]) -> str:
        return to_markdown(rows)

    def verdict(self, rows: list[dict[str, Any]]) -> str | None:
        return "\n".join(answers(rows))


STUDY = StepSizeStudy()
