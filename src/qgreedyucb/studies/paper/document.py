"""The report as a document: a list of blocks (heading, paragraph, list, table, image),
written as Markdown and as one self-contained HTML page."""

from __future__ import annotations

import base64
import html
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ...experiments.store import versions
from .. import budget as powerbudget
from .. import frontier, manyusers, stepsize, traffic
from .claims import CLAIM_HEADER, MIN_SEEDS, MIN_STEPS, NOT_ENOUGH, Claim, _ci, claims_rows

CHANGING_TRAFFIC = (
    "The journal version says Q-greedyUCB adapts to changes of the environment. On B=12, "
    "M=5, C=5 the arrival rate goes {schedule} "
    "(`paper/changing_traffic.toml`; each phase's reward has its own α in the delay "
    "term). Every learner runs plain (`adapt=none`), forgetting (`window`: visit counts "
    "capped, Q-greedyUCB's Q-hat relaxing toward Q, certainty's counts discounted) and "
    "restarting on a change detected by a CUSUM on the arrivals (`restart`). 'back within "
    "1e5': seeds whose greedy policy is the phase's optimum for good within 10⁵ slots of the "
    "change (median recovered_after in brackets); coupled regret against the phase-wise "
    "optimal policy on the same arrivals; 'below plain': seeds on which the variant's total is "
    "below the plain learner's. The same study with 10 seeds: `qgreedyucb traffic --full`."
)
UNDER_A_BUDGET = (
    "Problem P1 online: each learner is given the power budget E, not λ, on B=12, M=5, C=5, "
    "α=0.4, and runs in its constrained form (`learn --power-budget E`): the model-free "
    "learners learn a delay table and a power table under one greedy policy on "
    "delay + λ_t·power, λ_t by the default multiplier rule; certainty solves the P1 linear "
    "program of its estimate of α at steps 1, 2, 4, ... and follows its randomised policy. "
    "Excess = average / optimum − 1 at the end of the runs, against D*(E) and λ* of the exact "
    "LP. The whole study, every rule and every model-free learner, 10 seeds of 10⁷ steps: "
    "`qgreedyucb budget --full`."
)
STEP_SIZES = (
    'The paper leaves open "the impact of the step size γ_t on convergence speed". '
    "Q-greedyUCB and Q-learning with the paper's 1/(k+1) and with other step-size rules "
    "(`--step`, `--phi`, `--omega`: harmonic φ/(k+θ), power φ/(k+θ)^ω, constant φ), by "
    "coupled regret, mean [95% bootstrap interval over seeds]; slope over the last two "
    "decades; 'optimal for good': seeds whose greedy policy is optimal from some checkpoint "
    "to the end; final gap g* − g(greedy). Every rule at two settings, and B=50, 20 seeds "
    "of 10⁷ slots: `qgreedyucb stepsize --full`."
)
WHERE_IT_STANDS = (
    "Every learner with its default settings on the paper's two systems, by coupled regret "
    "(the rewards of the exact optimal policy on the same arrivals minus the learner's), "
    "mean [95% bootstrap interval over seeds]; slope: d log R / d log t over the last two "
    "decades (1: linear regret, 0: bounded). 'uses the known structure': learners told the "
    "queue update and the costs, learning only the arrival law (certainty equivalence, "
    "post-decision states); 'generic': learners with regret guarantees that, like the "
    "paper's, see only (s, a, r, s'). `qgreedyucb frontier --full` adds B=50."
)


# --- report ---------------------------------------------------------------------------------

# A report is a list of blocks, written out twice (Markdown and self-contained HTML):
# ("h1" | "h2" | "h3" | "p", text), ("ul", [items]), ("table", header, rows), ("img", name, path).
Block = tuple[Any, ...]


def to_markdown(blocks: list[Block]) -> str:
    """The report's blocks as Markdown."""

    def cell(x: object) -> str:
        return str(x).replace("|", "\\|").replace("\n", " ")

    out: list[str] = []
    for kind, *rest in blocks:
        if kind in ("h1", "h2", "h3"):
            out += ["#" * int(kind[1]) + " " + rest[0], ""]
        elif kind == "p":
            out += [rest[0], ""]
        elif kind == "ul":
            out += [f"- {item}" for item in rest[0]] + [""]
        elif kind == "table":
            header, rows = rest
            out += ["| " + " | ".join(map(cell, header)) + " |", "|" + "---|" * len(header)]
            out += ["| " + " | ".join(map(cell, r)) + " |" for r in rows] + [""]
        elif kind == "img":
            name, path = rest
            out += [f"![{name}](figures/{Path(path).name})", ""]
    return "\n".join(out)


def to_html(blocks: list[Block], title: str) -> str:
    """The report's blocks as one self-contained HTML page (figures inlined)."""
    esc = html.escape
    parts: list[str] = []
    for kind, *rest in blocks:
        if kind in ("h1", "h2", "h3", "p"):
            parts.append(f"<{kind}>{esc(rest[0])}</{kind}>")
        elif kind == "ul":
            parts.append("<ul>" + "".join(f"<li>{esc(i)}</li>" for i in rest[0]) + "</ul>")
        elif kind == "table":
            header, rows = rest
            head = "".join(f"<th>{esc(str(h))}</th>" for h in header)
            body = "".join(
                "<tr>" + "".join(f"<td>{esc(str(c))}</td>" for c in r) + "</tr>" for r in rows
            )
            parts.append(f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>")
        elif kind == "img":
            name, path = rest
            data = base64.b64encode(Path(path).read_bytes()).decode()
            parts.append(f'<img alt="{esc(name)}" src="data:image/png;base64,{data}">')
    style = (
        "body{font-family:sans-serif;max-width:1100px;margin:auto}"
        "table{border-collapse:collapse;margin:1em 0}td,th{border:1px solid #ccc;"
        "padding:4px 8px;vertical-align:top;font-size:90%}img{max-width:100%}"
    )
    return (
        f"<!doctype html><html><head><meta charset='utf-8'><title>{esc(title)}</title>"
        f"<style>{style}</style></head><body>{''.join(parts)}</body></html>"
    )


def report_blocks(
    rep: Reproduction,
    exact: dict[str, Any],
    experiments: list[Any],
    label: str,
    steps: int,
    seeds: int,
    summary: Any,
    frontier_rows: list[dict[str, Any]] | None = None,
    budget_rows: list[dict[str, Any]] | None = None,
    traffic_rows: list[dict[str, Any]] | None = None,
    stepsize_rows: list[dict[str, Any]] | None = None,
    manyusers_rows: list[dict[str, Any]] | None = None,
) -> list[Block]:
    """The report as a document (see :func:`to_markdown` and :func:`to_html`): the claims,
    the notes, the exact and learned results, the studies' sections, the figures, the
    experiments and the software."""
    again = "" if label == "custom" else f" Regenerate with `qgreedyucb reproduce --{label}`."
    blocks: list[Block] = [
        ("h1", f"Reproduction of Zhao, Lee, Chen: Q-greedyUCB ({label})"),
        (
            "p",
            f"{steps:,} steps a run, {seeds} seeds (seeds 0..{seeds - 1}); wall time "
            f"{rep.seconds:.0f} s.{again}",
        ),
        ("h2", "Claims"),
        ("table", CLAIM_HEADER, claims_rows(rep.claims)),
        ("h2", "Notes"),
        ("ul", _notes(exact)),
        ("h2", "Exact solutions (policy iteration)"),
        ("table", ["case", "system", "gain", "policy", "delay", "power"], _exact_rows(exact)),
        ("h2", "Learned results"),
        ("table", ["system", "learner", "metric", "seeds", "mean [95% CI]"], _stat_rows(summary)),
    ]
    blocks += _study_blocks(rep.figures, frontier_rows, budget_rows, traffic_rows)
    blocks += _stepsize_blocks(rep.figures, stepsize_rows)
    blocks += _manyusers_blocks(rep.figures, manyusers_rows)
    blocks += _figure_blocks(rep.figures)
    blocks += _timing_blocks(rep)
    blocks += [
        ("h2", "Experiments"),
        (
            "table",
            ["file", "description", "runs"],
            [[e.name, e.description, str(len(e.runs))] for e in experiments],
        ),
        ("h2", "Software"),
        ("table", ["package", "version"], [[k, str(v)] for k, v in versions().items()]),
    ]
    return blocks


def _exact_rows(exact: dict[str, Any]) -> list[list[str]]:
    return [
        [
            k,
            v["system"],
            f"{v['gain']:.6f}",
            ",".join(map(str, v["policy"])),
            f"{v['delay']:.4f}",
            f"{v['power']:.4f}",
        ]
        for k, v in exact.items()
        if isinstance(v, dict) and "gain" in v
    ]


def _stat_rows(summary: Any) -> list[list[str]]:
    last = summary["t"] == summary["steps"]
    stats = summary[
        summary["metric"].isin(["final_average_reward", "fraction_optimal", "policy_regret"])
        | (summary["metric"].isin(["regret", "coupled_regret"]) & last)
    ]
    return [
        [
            r["system"],
            r["variant"],
            r["metric"],
            str(r["n"]),
            _ci(r["mean"], r["low"], r["high"], "{:.4g}"),
        ]
        for _, r in stats.iterrows()
    ]


def _notes(exact: dict[str, Any]) -> list[str]:
    return [
        "Two regrets: `t·g* − Σ rewards` (the paper's, realised; g* from policy iteration) "
        "and the coupled regret, the rewards of the exact optimal policy run on the same "
        "arrivals minus the learner's. The first carries the arrivals' own noise (the "
        "optimal policy scores about ±3·10⁴ on it after 10⁷ steps on B=12); the second does "
        "not. The 'almost flat' and 'lower' verdicts read the coupled regret; the '12%' "
        "verdict reads the paper's definition; 'area' rows are the area of Fig. 5.",
        f"A learning claim needs at least {MIN_SEEDS} seeds and {MIN_STEPS:.0e} steps per "
        f"run; below that its verdict is '{NOT_ENOUGH}'.",
        "R-learning and Differential Q-learning are extra rows, not in the paper.",
        f"B=10, M=5, C=4 under the paper's own constraint: {exact['b10_error']}",
        "Overflow rule for B=10, M=5, C=4 here: 'drop' (send C, lose what does not fit; "
        f"free). 'reject' gives {exact['b10_reject']['gain']:.4f}.",
        "Learners: sigma=1, delta=0.01, epsilon=0.01, step size 1/(k+1) with k the pair's "
        "visit count; reference state 0; random tie-breaking (see README, Learners).",
    ]


def _study_blocks(
    figures: dict[str, Path],
    frontier_rows: list[dict[str, Any]] | None,
    budget_rows: list[dict[str, Any]] | None,
    traffic_rows: list[dict[str, Any]] | None,
) -> list[Block]:
    """The studies' sections: where Q-greedyUCB stands, a power budget, changing traffic."""
    blocks: list[Block] = []
    if frontier_rows:
        blocks += [("h2", "Where Q-greedyUCB stands"), ("p", WHERE_IT_STANDS)]
        for title, head, cells in frontier.system_tables(frontier_rows):
            blocks += [("h3", title), ("table", head, cells)]
            key = "frontier_" + title.split(" ")[0]
            if key in figures:
                blocks.append(("img", key, figures[key]))
    if budget_rows:
        blocks += [
            ("h2", "Learning under a power budget"),
            ("p", UNDER_A_BUDGET),
            ("table", powerbudget.HEADER, powerbudget.cells(budget_rows)),
            ("p", powerbudget.verdict(budget_rows)),
        ]
        for key in ("budget_delay_power", "budget_multiplier"):
            if key in figures:
                blocks.append(("img", key, figures[key]))
    if traffic_rows:
        blocks += [
            ("h2", "Changing traffic"),
            ("p", CHANGING_TRAFFIC.format(schedule=_schedule_text(traffic_rows))),
            ("table", traffic.header(traffic_rows), traffic.cells(traffic_rows)),
            ("p", traffic.verdict(traffic_rows)),
        ]
        blocks += [("img", key, figures[key]) for key in figures if key.startswith("phases_")]
    return blocks


def _stepsize_blocks(figures: dict[str, Path], rows: list[dict[str, Any]] | None) -> list[Block]:
    """The step-size section: the question answered per system, the tables, the figures."""
    if not rows:
        return []
    blocks: list[Block] = [
        ("h2", "Step sizes: the paper's open question"),
        ("p", STEP_SIZES),
        ("ul", stepsize.answers(rows)),
    ]
    for title, head, cells in stepsize.system_tables(rows):
        blocks += [("h3", title), ("table", head, cells)]
    blocks += [("img", key, figures[key]) for key in figures if key.startswith("stepsize_")]
    return blocks


MANY_USERS = (
    "The paper's introduction motivates one transmitter serving many users under one power "
    "budget. Here every user runs its own learner on its own queue, and one multiplier, "
    "learned from the total power, prices power for all of them; `certainty` estimates each "
    "user's arrival law and follows the exact answer of its estimate. The measuring stick is "
    "exact at any N: the decomposition of the budget (D*(E), λ*), and under a capacity the "
    "index policy and the relaxation bound, each on the same arrivals. The whole study, with "
    "N = 10 to 1000 and pooling: `qgreedyucb manyusers --full`."
)


def _manyusers_blocks(figures: dict[str, Path], rows: list[dict[str, Any]] | None) -> list[Block]:
    """The many-users section: what was run, the verdict, the tables, the figures."""
    if not rows:
        return []
    blocks: list[Block] = [("h2", "Many users"), ("p", MANY_USERS)]
    said = manyusers.verdict(rows)
    if said:
        blocks.append(("p", f"Verdict: {said}"))
    for title, head, cells in manyusers.report_tables(rows):
        blocks += [("p", title), ("table", head, cells)]
    blocks += [("img", key, figures[key]) for key in figures if key.startswith("manyusers_")]
    return blocks


def _schedule_text(rows: list[dict[str, Any]]) -> str:
    """The traffic study's phases as the report says them: their rates and slots, as run
    (a short reproduction cuts the shipped 3·10⁶ slots a phase in proportion)."""
    phases = rows[0]["phases"]
    alphas = ", ".join(f"{p['alpha']:g}" for p in phases)
    lengths = {int(p["steps"]) for p in phases}
    each = (
        f"{lengths.pop():.0e} slots each"
        if len(lengths) == 1
        else "phases of " + ", ".join(f"{int(p['steps']):.0e}" for p in phases) + " slots"
    )
    return f"{alphas} for {each}"


def _timing_blocks(rep: Reproduction) -> list[Block]:
    """Where the wall time went, part by part, against the simulation's lower bound."""
    if not rep.timing:
        return []
    rows = []
    bound, simulated = timing_bounds(rep.timing)
    for r in rep.timing:
        rows.append(timing_row(r))
    rows.append(["whole reproduction", f"{rep.seconds:.1f}", "", "", f"{bound:.1f}",
                 f"{simulated:.1f}"])  # fmt: skip
    share, rest = (1.0 - b / rep.seconds if rep.seconds > 0 else float("nan")
                   for b in (bound, simulated))  # fmt: skip
    return [
        ("h2", "Timing"),
        (
            "p",
            "Wall time of each part; for a simulation part, the runs it computed (runs "
            "already stored are not run again), their steps, and its lower bound: the "
            "runs' loop time (each at the rate it measured) over the workers; beside it, "
            "with the rest of the runs' simulation (a many-user run simulates its reference "
            "rule on the same arrivals and scores its learned rules by simulation; a single "
            "queue's loop steps its optimal policy itself). "
            f"Everything but the learners' loops: {share:.0%} of the whole; everything but "
            f"simulation: {rest:.0%}.",
        ),
        ("table", TIMING_COLUMNS, rows),
    ]


TIMING_COLUMNS = ["part", "seconds", "runs computed", "steps", "simulation bound (s)",
                  "with all simulation (s)"]  # fmt: skip


def timing_row(part: dict[str, Any]) -> list[str]:
    """One part of ``timing.json`` as a row under :data:`TIMING_COLUMNS`."""

    def seconds(key: str) -> str:
        return f"{part[key]:.1f}" if key in part else ""

    return [
        part["part"],
        seconds("seconds"),
        str(part.get("runs", "")),
        f"{part['steps']:.3g}" if "steps" in part else "",
        seconds("bound_seconds"),
        seconds("simulated_bound_seconds"),
    ]


def timing_bounds(parts: list[dict[str, Any]]) -> tuple[float, float]:
    """The whole's two bounds: the learners' loops over the workers, and all simulation."""
    bound = sum(p.get("bound_seconds", 0.0) for p in parts)
    simulated = sum(p.get("simulated_bound_seconds", p.get("bound_seconds", 0.0)) for p in parts)
    return bound, simulated


def _figure_blocks(figures: dict[str, Path]) -> list[Block]:
    """The figures no section showed: the paper's Fig. 2 first, then by name."""
    blocks: list[Block] = [("h2", "Figures")]
    shown = {
        "fig2_tradeoff",
        *(
            k
            for k in figures
            if k.startswith(("frontier_", "budget_", "phases_", "stepsize_", "manyusers_"))
        ),
    }
    for key in ["fig2_tradeoff", *sorted(k for k in figures if k not in shown)]:
        blocks += [("h3", key), ("img", key, figures[key])]
    return blocks


@dataclass
class Reproduction:
    out: Path
    claims: list[Claim]
    figures: dict[str, Path]
    seconds: float
    timing: list[dict[str, Any]] = field(default_factory=list)

    @property
    def report_md(self) -> Path:
        """The report's Markdown file."""
        return self.out / "report.md"

    @property
    def report_html(self) -> Path:
        """The report's HTML file."""
        return self.out / "report.html"
