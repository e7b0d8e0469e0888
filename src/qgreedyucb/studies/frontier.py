"""The frontier: every learner on the paper's two systems and a larger one, by coupled regret.

``qgreedyucb frontier --full`` runs each learner (the paper's three, the two extra
average-reward baselines, the two that use the known queue structure and the three generic
ones with regret guarantees) with its default settings, 20 seeds of 10**7 steps, on

- the paper's B=12, M=5, C=5, alpha=0.4 (Figs. 3-5 b),
- the paper's B=10, M=5, C=4, alpha=0.4 under overflow='drop' (Figs. 3-5 a),
- a larger B=50, M=5, C=8, alpha=0.5,

and tabulates the coupled regret (against the exact optimal policy on the same arrivals) at
10**4 ... 10**7 steps with 95% bootstrap intervals, its log-log slope over the last two
decades (1 is linear regret, 0.5 a square-root law, 0 a bounded one), the share of seeds whose
final policy is optimal, and the learner's speed. Results go to a resumable results store
(``OUT/results``); the table to ``frontier.md``, ``frontier.csv`` and ``frontier.json``; one
log-log figure per system to ``OUT/figures``.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import QGreedyUCBError
from ..experiments.figures import bands
from ..experiments.spec import parse_experiment
from ..experiments.store import load_results
from ..io import atomic_path, write_json_atomic, write_text_atomic
from ..system import QueueSystem
from .base import Study, StudyResult, interval_of, interval_text, size_of

# Each learner with its family (the table's grouping), in the table's order.
LEARNERS: dict[str, str] = {
    "qgreedyucb": "paper",
    "qlearning": "paper",
    "arl": "paper",
    "rlearning": "average-reward baseline",
    "differential": "average-reward baseline",
    "certainty": "uses the known structure",
    "pds": "uses the known structure",
    "ucrl2": "generic, regret guarantee",
    "psrl": "generic, regret guarantee",
    "optimistic_q": "generic, regret guarantee",
}
SYSTEMS: dict[str, dict[str, Any]] = {
    "B12": {"buffer": 12, "batch": 5, "max_tx": 5, "alpha": 0.4, "lam": 1.0},
    "B10-drop": {
        "buffer": 10,
        "batch": 5,
        "max_tx": 4,
        "alpha": 0.4,
        "lam": 1.0,
        "overflow": "drop",
    },
    "B50": {"buffer": 50, "batch": 5, "max_tx": 8, "alpha": 0.5, "lam": 1.0},
}
MODES = {"quick": {"steps": 10**6, "seeds": 5}, "full": {"steps": 10**7, "seeds": 20}}
SLOPE_DECADES = 2  # the slope is read over the last two decades of the run
FIGURE_FLOOR = 10.0  # the figures' symlog axis shows coupled regret down to -10


def experiments(
    steps: int,
    seeds: int,
    systems: dict[str, dict[str, Any]] | None = None,
    learners: list[str] | None = None,
) -> list[Any]:
    """One experiment per system, every learner with its default settings."""
    names = list(LEARNERS) if learners is None else learners
    unknown = [n for n in names if n not in LEARNERS]
    if unknown:
        raise QGreedyUCBError(
            f"learners: {unknown[0]!r} is not on the frontier; allowed: " + ", ".join(LEARNERS)
        )
    out = []
    for key, system in (SYSTEMS if systems is None else systems).items():
        out.append(
            parse_experiment(
                {
                    "name": f"frontier_{key}",
                    "description": f"frontier on {key}",
                    "system": dict(system),
                    "algorithms": [{"name": n} for n in names],
                    "run": {"steps": steps, "seeds": seeds, "checkpoints_per_decade": 20},
                },
                f"frontier:{key}",
            )
        )
    return out


def slope(t: np.ndarray, regret: np.ndarray) -> float:
    """``d log R / d log t`` between ``t[0]`` and ``t[-1]`` (NaN unless both are > 0)."""
    if regret[0] <= 0 or regret[-1] <= 0:
        return math.nan
    return float(math.log(regret[-1] / regret[0]) / math.log(t[-1] / t[0]))


def table(
    runs: Any, checkpoints: Any, confidence: float = 0.95, by: str = "algorithm", first: int = 4
) -> list[dict[str, Any]]:
    """One row per (system, learner): coupled regret at each decade from ``10**first``
    (mean, interval), the slope over the last decades with a bootstrap interval over seeds,
    the share of seeds ending optimal, and the median steps per second (``by``: the runs'
    column that names the learner; ``"variant"`` tells settings apart)."""
    rows = []
    for (system, learner), g in runs.groupby(["system", by], sort=False):
        algorithm = str(g["algorithm"].iloc[0])
        steps = int(g["steps"].min())
        cp = checkpoints[checkpoints["id"].isin(g["id"])]
        decades = [10**k for k in range(first, int(math.log10(steps)) + 1)]
        row: dict[str, Any] = {
            "system": system,
            "learner": learner,
            "family": LEARNERS.get(algorithm, ""),
            "seeds": len(g),
            "steps": steps,
        }
        at: dict[int, np.ndarray] = {}
        for t in decades:
            values = (
                cp[cp["t"] == t].set_index("id")["coupled_regret"].reindex(g["id"]).to_numpy(float)
            )
            at[t] = values
            row[f"R@{t:.0e}"] = interval_of(values, confidence)
        if len(decades) > SLOPE_DECADES:
            t0, t1 = decades[-1 - SLOPE_DECADES], decades[-1]
            value = slope(np.array([t0, t1]), np.array([at[t0].mean(), at[t1].mean()]))
            rng = np.random.default_rng(0)
            idx = rng.integers(0, len(g), size=(1999, len(g)))
            with np.errstate(divide="ignore", invalid="ignore"):
                ratio = at[t1][idx].mean(axis=1) / at[t0][idx].mean(axis=1)
                boots = np.log(ratio[(ratio > 0) & np.isfinite(ratio)]) / math.log(t1 / t0)
            tail = (1 - confidence) / 2
            low, high = np.quantile(boots, [tail, 1 - tail]) if boots.size else (math.nan, math.nan)
            row["slope"] = {
                "mean": value,
                "low": float(low),
                "high": float(high),
                "from": t0,
                "to": t1,
            }
        row["optimal"] = float(g["optimal"].mean())
        row["steps_per_second"] = float(g["steps_per_second"].median())
        rows.append(row)
    if by == "algorithm":
        order = {name: i for i, name in enumerate(LEARNERS)}
        labels = [QueueSystem(**system).label() for system in SYSTEMS.values()]
        seen = labels + [x for x in dict.fromkeys(runs["system"]) if x not in labels]
        rows.sort(key=lambda r: (seen.index(r["system"]), order.get(r["learner"], len(order))))
    return rows


def system_tables(rows: list[dict[str, Any]]) -> list[tuple[str, list[str], list[list[str]]]]:
    """The table, one ``(title, header, cells)`` per system."""
    out = []
    for system in dict.fromkeys(r["system"] for r in rows):
        mine = [r for r in rows if r["system"] == system]
        decades = [k for k in mine[0] if k.startswith("R@")]
        head = (
            ["learner", "family"]
            + [f"coupled regret at {k[2:]}" for k in decades]
            + ["slope", "optimal", "M steps/s"]
        )
        cells = []
        for r in mine:
            line = [r["learner"], r["family"]] + [interval_text(r[k]) for k in decades]
            line += [
                interval_text(r["slope"], "{:.2f}") if "slope" in r else "n/a",
                f"{r['optimal']:.0%}",
                f"{r['steps_per_second'] / 1e6:.3g}",
            ]
            cells.append(line)
        title = f"{system} ({mine[0]['seeds']} seeds, {mine[0]['steps']:.0e} steps)"
        out.append((title, head, cells))
    return out


def to_markdown(rows: list[dict[str, Any]]) -> str:
    """The table as Markdown, one block per system."""
    out = []
    for title, head, cells in system_tables(rows):
        out += [f"**{title}**", "", "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        out += ["| " + " | ".join(line) + " |" for line in cells]
        out.append("")
    return "\n".join(out)


def figures(runs: Any, checkpoints: Any, out: Path) -> list[Path]:
    """One log-log figure of coupled regret per system, every learner with its band."""
    from .. import plots

    written: list[Path] = []
    for system, g in runs.groupby("system", sort=False):
        curves = bands(checkpoints, g, "coupled_regret")
        ax = plots.regret_plot(
            curves,
            loglog=True,
            title=f"{system}: where Q-greedyUCB stands",
            ylabel="coupled regret (optimal policy, same arrivals)",
        )
        low, high = ax.get_ylim()
        ax.set_ylim(max(low, -FIGURE_FLOOR), high)  # early luck below 0 is not the story
        ax.legend(loc="upper left", fontsize=7)
        written += plots.save_figure(ax, out / f"frontier_{system}")
    return written


def write_frontier(
    out: Path,
    results: Path,
    exps: list[Any],
    steps: int,
    seeds: int,
    figure_dir: Path | None = None,
) -> tuple[list[dict[str, Any]], list[Path]]:
    """The table (``frontier.md``, ``.csv``, ``.json`` in ``out``) and figures of the runs of
    ``exps`` found in ``results``."""
    import pandas as pd

    runs, checkpoints = load_results(results, ids=[r.id for e in exps for r in e.runs])
    rows = table(runs, checkpoints)
    text = (
        "# The frontier: coupled regret of every learner\n\n"
        f"{steps:.0e} steps, {seeds} seeds, default settings; coupled regret = rewards of "
        "the exact optimal policy on the same arrivals minus the learner's; mean [95% "
        "bootstrap interval over seeds]; slope = d log R / d log t over the last "
        f"{SLOPE_DECADES} decades.\n\n" + to_markdown(rows)
    )
    write_text_atomic(out / "frontier.md", text)
    write_json_atomic(out / "frontier.json", {"steps": steps, "seeds": seeds, "rows": rows})
    with atomic_path(out / "frontier.csv") as tmp:
        pd.json_normalize(rows).to_csv(tmp, index=False)
    written = figures(runs, checkpoints, figure_dir or out / "figures")
    return rows, written


def chosen_systems(keys: list[str] | None) -> dict[str, dict[str, Any]]:
    """The systems of :data:`SYSTEMS` a study's ``systems`` choice names (None: all), or an
    error naming the allowed keys."""
    for key in keys or []:
        if key not in SYSTEMS:
            raise QGreedyUCBError(f"systems: {key!r} unknown; allowed: {', '.join(SYSTEMS)}")
    return {k: SYSTEMS[k] for k in (list(SYSTEMS) if keys is None else keys)}


class FrontierStudy(Study):
    """Every learner on the paper's two systems and B=50, by coupled regret."""

    name = "frontier"
    modes = MODES
    choices = ("systems", "learners")

    def plan(
        self, mode: str, *, steps: int | None = None, seeds: int | None = None, **choices: Any
    ) -> list[Any]:
        """systems: keys of :data:`SYSTEMS` (default: all three); learners: names in
        :data:`LEARNERS` (default: all)."""
        systems, learners = self.chosen(choices).values()
        sizes = self.mode(mode)
        n_steps = sizes["steps"] if steps is None else steps
        n_seeds = sizes["seeds"] if seeds is None else seeds
        return experiments(n_steps, n_seeds, chosen_systems(systems), learners)

    def write(
        self, out: Path, results: Path, experiments: list[Any], figure_dir: Path | None = None
    ) -> tuple[list[dict[str, Any]], list[Path]]:
        return write_frontier(out, results, experiments, *size_of(experiments), figure_dir)

    def to_markdown(self, rows: list[dict[str, Any]]) -> str:
        return to_markdown(rows)


STUDY = FrontierStudy()


def run_frontier(out: str | Path = "frontier", **kwargs: Any) -> StudyResult:
    """Run the frontier into ``out`` (resumable: finished runs are kept) and write its table
    and figures (:meth:`.Study.run`: ``mode`` ``"quick"``, 10**6 steps and 5 seeds, or
    ``"full"``, 10**7 and 20; ``steps``, ``seeds`` override them; ``systems``, ``learners``
    narrow them)."""
    return STUDY.run(out, **kwargs)
