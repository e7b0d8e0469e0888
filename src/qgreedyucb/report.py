"""The paper reproduction: run Section 5's experiments, put each claim beside what we measure.

``qgreedyucb reproduce`` runs the experiment files shipped in ``experiments/`` through the
experiments machinery (so a killed reproduction resumes), solves the exact problems, draws the
figures and writes ``report.md`` and a self-contained ``report.html``. Every exact number in
the report comes from the solvers and every learned one from the results store; the only
literals are the paper's own printed values.
"""

from __future__ import annotations

import base64
import html
import math
import time
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import tomllib

from . import plots
from .experiments import (
    load_results,
    paired_regret,
    parse_experiment,
    plot_results,
    run_experiment,
    summarize,
)
from .experiments.run import write_tables
from .experiments.store import versions, write_json_atomic
from .solve import evaluate, policy_iteration, threshold_policies, tradeoff_curve
from .system import QueueSystem

PAPER_FILES = ("paper_b12.toml", "paper_b10_drop.toml", "paper_fig6_alpha.toml")
PAPER_ALGORITHMS = ("qgreedyucb", "qlearning", "arl")
MODES = {"quick": {"steps": 10_000_000, "seeds": 5}, "full": {"steps": 10_000_000, "seeds": 20}}

# The paper's printed values (Section 5 and the abstract): the only numbers written here.
PAPER = {
    "gain_b12": -7.64,
    "gain_b10": -5.6,
    "reduction": 0.12,
    "flat_after": 10**6,
}


def paper_experiment(name: str, steps: int | None = None, seeds: int | None = None) -> Any:
    """One of the shipped paper experiment files, optionally cut to ``steps`` and ``seeds``."""
    text = resources.files("qgreedyucb").joinpath("paper", name).read_text()
    data = tomllib.loads(text)
    if steps is not None:
        data["run"]["steps"] = int(steps)
    if seeds is not None:
        data["run"]["seeds"] = int(seeds)
    return parse_experiment(data, f"experiments/{name}")


# --- exact answers ---------------------------------------------------------------------------

def exact_answers() -> dict[str, Any]:
    """Every exact number the report quotes, from the solvers."""
    def solved(**kw: Any) -> dict[str, Any]:
        system = QueueSystem(alpha=kw.pop("alpha", 0.4), lam=1.0, **kw)
        sol = policy_iteration(system.mdp())
        return {"system": system.label(), "gain": sol.gain, "policy": sol.greedy.tolist(),
                "delay": sol.delay, "power": sol.power, "drops": sol.drops}

    out: dict[str, Any] = {
        "b12": solved(buffer=12, batch=5, max_tx=5),
        "b10_drop": solved(buffer=10, batch=5, max_tx=4, overflow="drop"),
        "b10_reject": solved(buffer=10, batch=5, max_tx=4, overflow="reject"),
        "b10_m4": solved(buffer=10, batch=4, max_tx=4),
        "b6": solved(buffer=6, batch=3, max_tx=3),
    }
    try:
        QueueSystem(buffer=10, batch=5, max_tx=4, alpha=0.4)
        out["b10_error"] = "accepted"
    except ValueError as exc:
        out["b10_error"] = str(exc)
    out["alpha_sweep"] = {f"{a:g}": solved(buffer=10, batch=5, max_tx=4, overflow="drop",
                                           alpha=a) for a in (0.3, 0.4, 0.5, 0.6, 0.7)}
    return out


# --- claims ---------------------------------------------------------------------------------

@dataclass
class Claim:
    claim: str
    paper: str
    measured: str
    verdict: str  # "reproduced", "not reproduced" or "ambiguous"
    why: str


def _ci(mean: float, low: float, high: float, fmt: str = "{:.3g}") -> str:
    if not math.isfinite(low) or low == high:
        return fmt.format(mean)
    return f"{fmt.format(mean)} [{fmt.format(low)}, {fmt.format(high)}]"


def _pct(mean: float, low: float, high: float) -> str:
    return _ci(100 * mean, 100 * low, 100 * high, "{:+.1f}%")


def area_regret(checkpoints: Any, runs: Any) -> Any:
    """The paper's Fig. 5 reading of regret: the area between the optimal gain and the
    running average reward curve, on the log-time axis the figures use,
    ``sum (g* - avg(t)) * d log10 t``, per run and decade.

    Returns:
        DataFrame ``id, t, regret`` shaped like the checkpoints (``regret`` is this area).
    """
    import pandas as pd

    parts = []
    gains = runs.set_index("id")["optimal_gain"]
    for run_id, g in checkpoints.groupby("id", sort=False):
        g = g.sort_values("t")
        gap = gains[run_id] - g["average_reward"].to_numpy(float)
        logt = np.log10(g["t"].to_numpy(float))
        area = np.concatenate([[0.0], np.cumsum(0.5 * (gap[1:] + gap[:-1]) * np.diff(logt))])
        parts.append(pd.DataFrame({"id": run_id, "t": g["t"].to_numpy(), "regret": area}))
    return pd.concat(parts, ignore_index=True)


def build_claims(exact: dict[str, Any], runs: Any, checkpoints: Any) -> list[Claim]:
    """The claims table. Pure: exact numbers from ``exact``, learned ones from the results."""
    claims: list[Claim] = []
    g12 = exact["b12"]["gain"]
    ok = round(g12, 2) == PAPER["gain_b12"] or abs(g12 - PAPER["gain_b12"]) < 0.01
    claims.append(Claim(
        "Optimal average reward, B=12, M=5, C=5", f"{PAPER['gain_b12']}",
        f"{g12:.6f} (policy iteration; policy {','.join(map(str, exact['b12']['policy']))})",
        "reproduced" if ok else "not reproduced",
        "agrees to the paper's two decimals (the paper truncates)" if ok else
        "differs beyond the paper's rounding"))
    g10d, g10r, g10m4 = (exact["b10_drop"]["gain"], exact["b10_reject"]["gain"],
                         exact["b10_m4"]["gain"])
    near = [name for name, g in (("drop", g10d), ("reject", g10r))
            if abs(g - PAPER["gain_b10"]) < 0.05]
    claims.append(Claim(
        "Optimal average reward, B=10, M=5, C=4", f"{PAPER['gain_b10']}",
        f"not defined under Eq. (2) (C < M: no valid action at q=10); overflow='drop' "
        f"{g10d:.4f}, 'reject' {g10r:.4f}; the nearest valid system B=10, M=4, C=4 gives "
        f"{g10m4:.4f}",
        "reproduced" if near else "not reproduced",
        f"matched by overflow={near[0]!r}" if near else
        "no overflow rule gives the printed value; B=10, M=4, C=4 is within "
        f"{abs(g10m4 - PAPER['gain_b10']):.3f} of it, which suggests a typo in M"))

    summary = summarize(runs, checkpoints)
    by = summary.set_index(["system", "algorithm", "metric"])
    systems = list(dict.fromkeys(runs["system"]))
    lines, all_ok = [], True
    for system in systems:
        for algo in PAPER_ALGORITHMS:
            key = (system, algo, "fraction_optimal")
            if key not in by.index:
                continue
            row = by.loc[key]
            row = row.iloc[0] if hasattr(row, "iloc") and row.ndim > 1 else row
            sub = runs[(runs["system"] == system) & (runs["algorithm"] == algo)]
            exact_match = float(np.mean([list(p) == list(o) for p, o in
                                         zip(sub["greedy"], sub["optimal_policy"],
                                             strict=True)]))
            lines.append(f"{system} {algo}: {row['mean']:.0%} optimal "
                         f"({exact_match:.0%} identical)")
            all_ok &= bool(row["mean"] >= 0.8)
    claims.append(Claim(
        "Learned policies overlap policy iteration's (Fig. 3)", "all three learners, both "
        "systems", "; ".join(lines), "reproduced" if all_ok else "not reproduced",
        "share of seeds whose final greedy policy has the optimal gain (and is identical); "
        "verdict: at least 80% for every learner" if all_ok else
        "some learner ends on a suboptimal policy in more than 20% of seeds"))

    paired = paired_regret(runs, checkpoints)
    area_cp = area_regret(checkpoints, runs)
    paired_area = paired_regret(runs, area_cp)
    for system in systems:
        reg = summary[(summary["system"] == system) & (summary["algorithm"] == "qgreedyucb")
                      & (summary["metric"] == "regret")].set_index("t")
        if reg.empty:
            continue
        flat = PAPER["flat_after"]
        last = int(reg.index.max())
        if flat in reg.index and last > flat:
            r1, r2 = reg.loc[flat, "mean"], reg.loc[last, "mean"]
            growth = (r2 - r1) / abs(r1) if r1 else math.inf
            ql = summary[(summary["system"] == system) & (summary["algorithm"] == "qlearning")
                         & (summary["metric"] == "regret")].set_index("t")
            ql_growth = ((ql.loc[last, "mean"] - ql.loc[flat, "mean"]) / abs(ql.loc[flat, "mean"])
                         if flat in ql.index and last in ql.index else math.nan)
            claims.append(Claim(
                f"Q-greedyUCB's regret is almost flat after about 10^6 steps ({system})",
                "regret ~ 0 after 10^6 (Fig. 5)",
                f"regret {r1:.4g} at 10^6, {r2:.4g} at {last:.0e}: growth {growth:+.0%} "
                f"(Q-learning {ql_growth:+.0%})",
                "reproduced" if growth <= 0.25 else "not reproduced",
                "verdict: the regret grows by at most 25% between 10^6 and the end" if
                growth <= 0.25 else "the regret keeps growing after 10^6 steps"))
        rows_lower, lower_ok = [], True
        for base in ("qlearning", "arl"):
            p = paired[(paired["system"] == system) & (paired["baseline"] == base)]
            if p.empty:
                continue
            end = p[p["t"] == p["t"].max()].iloc[0]
            reduction = _pct(end["reduction"], end["reduction_low"], end["reduction_high"])
            rows_lower.append(f"vs {base} at t={int(end['t']):.0e}: {reduction}")
            lower_ok &= bool(end["reduction_low"] > 0)
        if rows_lower:
            claims.append(Claim(
                f"Q-greedyUCB's regret is lower than Q-learning's and ARL's ({system})",
                "lower (Figs. 4-5)", "; ".join(rows_lower),
                "reproduced" if lower_ok else "not reproduced",
                "relative regret reduction 1 - R_ucb/R_baseline over the same seeds, 95% "
                "paired bootstrap interval above 0" if lower_ok else
                "the interval of some reduction reaches 0 or below"))
        detail, contains = [], []
        for base in ("qlearning", "arl"):
            for label, frame in (("t g* - sum r", paired), ("area", paired_area)):
                p = frame[(frame["system"] == system) & (frame["baseline"] == base)
                          & (frame["t"] >= 10**4)]
                if p.empty:
                    continue
                detail.append(f"{base}, {label}: " + ", ".join(
                    f"t={int(r['t']):.0e} "
                    + _pct(r["reduction"], r["reduction_low"], r["reduction_high"])
                    for _, r in p.iterrows()))
                if label == "area":
                    continue
                top = p.loc[p["reduction"].idxmax()]  # "up to": the largest reduction
                contains.append(bool(top["reduction_low"] <= PAPER["reduction"]
                                     <= top["reduction_high"]))
        if detail:
            if contains and all(contains):
                verdict, why = "reproduced", ("the largest reduction against each baseline "
                                              "has 12% inside its interval")
            elif contains and not any(contains):
                verdict, why = "not reproduced", (
                    "the largest reduction against each baseline excludes 12%; the paper "
                    "does not define the figure: Fig. 5 shades the area between the running "
                    "average reward and g* ('area' rows, log-time axis), the text defines "
                    "regret as t g* minus the reward sum")
            else:
                verdict, why = "ambiguous", ("12% is inside the interval against one "
                                             "baseline only")
            claims.append(Claim(f"Regret reduced \"by up to 12%\" ({system})", "up to 12%",
                                "; ".join(detail), verdict, why))

    sweep = exact["alpha_sweep"]
    alphas = sorted(sweep, key=float)
    pols = np.array([sweep[a]["policy"] for a in alphas])
    gains = np.array([sweep[a]["gain"] for a in alphas])
    rate_up = bool(np.all(np.diff(pols, axis=0) >= 0))
    cost_up = bool(np.all(np.diff(gains) < 0))
    claims.append(Claim(
        "Optimal rate and average cost rise with alpha (Fig. 6)", "both rise",
        "gains " + ", ".join(f"α={a}: {sweep[a]['gain']:.3f}" for a in alphas)
        + f"; policies pointwise nondecreasing in α: {rate_up}",
        "reproduced" if rate_up and cost_up else "not reproduced",
        "exact solutions of B=10, M=5, C=4 under overflow='drop'"))
    return claims


# --- report ---------------------------------------------------------------------------------

def _md_table(header: list[str], rows: list[list[str]]) -> str:
    def cell(x: str) -> str:
        return str(x).replace("|", "\\|")

    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(cell(x) for x in r) + " |" for r in rows]
    return "\n".join(lines)


def _html_table(header: list[str], rows: list[list[str]]) -> str:
    head = "".join(f"<th>{html.escape(h)}</th>" for h in header)
    body = "".join("<tr>" + "".join(f"<td>{html.escape(str(c))}</td>" for c in r) + "</tr>"
                   for r in rows)
    return f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"


@dataclass
class Reproduction:
    out: Path
    claims: list[Claim]
    figures: dict[str, Path]
    seconds: float

    @property
    def report_md(self) -> Path:
        return self.out / "report.md"

    @property
    def report_html(self) -> Path:
        return self.out / "report.html"


def claims_rows(claims: list[Claim]) -> list[list[str]]:
    return [[c.claim, c.paper, c.measured, f"{c.verdict}: {c.why}"] for c in claims]


CLAIM_HEADER = ["claim", "paper", "measured here (mean [95% CI] over seeds)", "verdict"]


def reproduce(out: str | Path = "reproduction", *, mode: str = "quick",
              steps: int | None = None, seeds: int | None = None, backend: str = "local",
              workers: int | None = None, progress: bool = True) -> Reproduction:
    """Run the paper's experiments into ``out`` and write the report.

    Args:
        mode: ``"quick"`` (10^7 steps, 5 seeds) or ``"full"`` (10^7 steps, 20 seeds).
        steps, seeds: override the mode (a tiny reproduction for tests).
    """
    if mode not in MODES:
        raise ValueError(f"mode={mode!r}: allowed: {', '.join(MODES)}")
    start = time.perf_counter()
    out = Path(out)
    results = out / "results"
    n_steps = MODES[mode]["steps"] if steps is None else steps
    n_seeds = MODES[mode]["seeds"] if seeds is None else seeds
    experiments = [paper_experiment(name, n_steps, n_seeds) for name in PAPER_FILES]
    for exp in experiments:
        run_experiment(exp, results, backend=backend, workers=workers, progress=progress)
    wanted = {r.id for e in experiments for r in e.runs}
    runs, checkpoints = load_results(results)
    runs = runs[runs["id"].isin(wanted)].reset_index(drop=True)
    checkpoints = checkpoints[checkpoints["id"].isin(wanted)].reset_index(drop=True)
    exact = exact_answers()
    main_runs = runs[runs["system"].isin([exact["b12"]["system"], exact["b10_drop"]["system"]])]
    main_cp = checkpoints[checkpoints["id"].isin(main_runs["id"])]
    claims = build_claims(exact, main_runs, main_cp)

    figdir = out / "figures"
    figures: dict[str, Path] = {}
    b6 = QueueSystem(6, 3, 3, 0.4, 1.0).mdp()
    opt6 = evaluate(b6, exact["b6"]["policy"])
    ax = plots.tradeoff_plot(tradeoff_curve(b6), threshold_policies(b6),
                             system=QueueSystem(6, 3, 3, 0.4, 1.0),
                             marked=[("λ = 1 optimum", opt6.power, opt6.delay)])
    figures["fig2_tradeoff"] = plots.save_figure(ax, figdir / "fig2_tradeoff")[0]
    for path in plot_results(results, figdir, runs=runs, checkpoints=checkpoints):
        if path.suffix == ".png":
            figures[path.stem] = path
    summary, _ = write_tables(out, runs, checkpoints)
    seconds = time.perf_counter() - start
    rep = Reproduction(out, claims, figures, seconds)
    _write_reports(rep, exact, experiments, mode, n_steps, n_seeds, summary)
    write_json_atomic(out / "claims.json", [c.__dict__ for c in claims])
    return rep


def _write_reports(rep: Reproduction, exact: dict[str, Any], experiments: list[Any],
                   mode: str, steps: int, seeds: int, summary: Any) -> None:
    ver = versions()
    settings_rows = [[e.name, e.description, str(len(e.runs))] for e in experiments]
    exact_rows = [[k, v["system"], f"{v['gain']:.6f}", ",".join(map(str, v["policy"])),
                   f"{v['delay']:.4f}", f"{v['power']:.4f}"]
                  for k, v in exact.items() if isinstance(v, dict) and "gain" in v]
    stats = summary[summary["metric"].isin(["final_average_reward", "fraction_optimal",
                                            "policy_regret"])]
    stat_rows = [[r["system"], r["variant"], r["metric"], str(r["n"]),
                  _ci(r["mean"], r["low"], r["high"], "{:.4g}")] for _, r in stats.iterrows()]
    order = ["fig2_tradeoff", *sorted(k for k in rep.figures if k != "fig2_tradeoff")]
    notes = [
        "Regret is `t·g* − Σ rewards` (realised) unless a row says 'area'; g* comes from "
        "policy iteration.",
        "R-learning and Differential Q-learning are extra rows, not in the paper.",
        f"B=10, M=5, C=4 under the paper's own constraint: {exact['b10_error']}",
        "Overflow rule for B=10, M=5, C=4 here: 'drop' (send C, lose what does not fit; "
        f"free). 'reject' gives {exact['b10_reject']['gain']:.4f}.",
        "Learners: sigma=1, delta=0.01, epsilon=0.01, step size 1/(k+1) with k the pair's "
        "visit count; reference state 0; random tie-breaking (see README, Learners).",
    ]
    md = [f"# Reproduction of Zhao, Lee, Chen: Q-greedyUCB ({mode})", "",
          f"{steps:,} steps a run, {seeds} seeds (seeds 0..{seeds - 1}); wall time "
          f"{rep.seconds:.0f} s. Regenerate with `qgreedyucb reproduce --{mode}`.", "",
          "## Claims", "", _md_table(CLAIM_HEADER, claims_rows(rep.claims)), "",
          "## Notes", ""] + [f"- {n}" for n in notes] + [
          "", "## Exact solutions (policy iteration)", "",
          _md_table(["case", "system", "gain", "policy", "delay", "power"], exact_rows), "",
          "## Learned results", "",
          _md_table(["system", "learner", "metric", "seeds", "mean [95% CI]"], stat_rows), "",
          "## Figures", ""]
    for key in order:
        md += [f"### {key}", "", f"![{key}](figures/{rep.figures[key].name})", ""]
    md += ["## Experiments", "", _md_table(["file", "description", "runs"], settings_rows), "",
           "## Software", "", _md_table(["package", "version"],
                                        [[k, str(v)] for k, v in ver.items()]), ""]
    rep.report_md.write_text("\n".join(md))

    def img(path: Path) -> str:
        data = base64.b64encode(path.read_bytes()).decode()
        return f'<img alt="{html.escape(path.stem)}" src="data:image/png;base64,{data}">'

    parts = [f"<h1>Reproduction of Zhao, Lee, Chen: Q-greedyUCB ({mode})</h1>",
             f"<p>{steps:,} steps a run, {seeds} seeds; wall time {rep.seconds:.0f} s.</p>",
             "<h2>Claims</h2>", _html_table(CLAIM_HEADER, claims_rows(rep.claims)),
             "<h2>Notes</h2><ul>" + "".join(f"<li>{html.escape(n)}</li>" for n in notes)
             + "</ul>", "<h2>Exact solutions (policy iteration)</h2>",
             _html_table(["case", "system", "gain", "policy", "delay", "power"], exact_rows),
             "<h2>Learned results</h2>",
             _html_table(["system", "learner", "metric", "seeds", "mean [95% CI]"], stat_rows),
             "<h2>Figures</h2>"]
    for key in order:
        parts += [f"<h3>{html.escape(key)}</h3>", img(rep.figures[key])]
    parts += ["<h2>Experiments</h2>",
              _html_table(["file", "description", "runs"], settings_rows),
              "<h2>Software</h2>",
              _html_table(["package", "version"], [[k, str(v)] for k, v in ver.items()])]
    style = ("body{font-family:sans-serif;max-width:1100px;margin:auto}"
             "table{border-collapse:collapse;margin:1em 0}td,th{border:1px solid #ccc;"
             "padding:4px 8px;vertical-align:top;font-size:90%}img{max-width:100%}")
    rep.report_html.write_text(f"<!doctype html><html><head><meta charset='utf-8'>"
                               f"<title>qgreedyucb reproduction</title><style>{style}</style>"
                               f"</head><body>{''.join(parts)}</body></html>")
