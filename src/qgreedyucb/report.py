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
import tomllib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from . import frontier, plots, powerbudget, traffic
from .errors import QGreedyUCBError
from .experiments import (
    load_results,
    paired_regret,
    parse_experiment,
    plot_results,
    run_experiment,
    summarize,
)
from .experiments.run import write_tables
from .experiments.store import claim_output, versions
from .experiments.study import interval_text
from .io import write_json_atomic, write_text_atomic
from .learn.constrained import BudgetSettings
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
        return {
            "system": system.label(),
            "gain": sol.gain,
            "policy": sol.greedy.tolist(),
            "delay": sol.delay,
            "power": sol.power,
            "drops": sol.drops,
        }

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
    out["alpha_sweep"] = {
        f"{a:g}": solved(buffer=10, batch=5, max_tx=4, overflow="drop", alpha=a)
        for a in (0.3, 0.4, 0.5, 0.6, 0.7)
    }
    return out


# --- claims ---------------------------------------------------------------------------------
#
# Each claim of the paper is one function below; its verdict thresholds are these constants.

GAIN_TOLERANCE = 0.01  # the paper prints gains to two decimals (and truncates)
B10_MATCH = 0.05  # an overflow rule "gives" -5.6 if within this: half a printed digit
MIN_OPTIMAL_FRACTION = 0.8  # "overlap": at least 4 of 5 seeds end on an optimal policy
MAX_FLAT_GROWTH = 0.25  # "almost flat": regret grows by at most a quarter after 10^6
UP_TO_FROM = 10**4  # "up to 12%" is read from 10^4 on (earlier: the untried-action phase)
MIN_SEEDS = 5  # fewer seeds cannot carry a 95% interval worth a verdict
MIN_STEPS = 10**6  # the paper's learning claims are about 10^6 to 10^7 steps
NOT_ENOUGH = "not enough data"
FRONTIER_SYSTEMS = ("B12", "B10-drop")  # the frontier's systems that are the paper's
TRAFFIC_STEPS = 9_000_000  # the shipped schedule's length; shorter reproductions scale it
CHANGING_TRAFFIC = (
    "The journal version says Q-greedyUCB adapts to changes of the environment. On B=12, "
    "M=5, C=5 the arrival rate goes 0.3, 0.5, 0.4 for 3·10⁶ slots each "
    "(`experiments/changing_traffic.toml`; each phase's reward has its own α in the delay "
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
WHERE_IT_STANDS = (
    "Every learner with its default settings on the paper's two systems, by coupled regret "
    "(the rewards of the exact optimal policy on the same arrivals minus the learner's), "
    "mean [95% bootstrap interval over seeds]; slope: d log R / d log t over the last two "
    "decades (1: linear regret, 0: bounded). 'uses the known structure': learners told the "
    "queue update and the costs, learning only the arrival law (certainty equivalence, "
    "post-decision states); 'generic': learners with regret guarantees that, like the "
    "paper's, see only (s, a, r, s'). `qgreedyucb frontier --full` adds B=50."
)
ARL_MATCH = 0.02  # "extremely similar": final average rewards within what Fig. 4 can show
# Which regret a verdict reads. t g* - sum r (the paper's definition) carries the arrivals' own
# noise: the optimal policy itself scores about +-3e4 on it after 1e7 steps on B=12. The
# coupled regret (against the optimal policy on the same arrivals) does not, so growth and
# ratios are read on it; the "12%" claim is read on the paper's definition, and both shown.
FLAT_MEASURE = "coupled_regret"
LOWER_MEASURE = "coupled_regret"
TWELVE_MEASURE = "regret"
MEASURE_LABELS = {"regret": "t g* - sum r", "coupled_regret": "coupled"}


@dataclass
class Claim:
    claim: str
    paper: str
    measured: str
    verdict: str  # "reproduced", "not reproduced", "ambiguous" or "not enough data"
    why: str


@dataclass
class Evidence:
    """The learned results the claims read, with their statistics computed once."""

    runs: Any
    checkpoints: Any
    summary: Any
    paired: Any
    paired_area: Any
    steps: int
    seeds: int

    @classmethod
    def of(cls, runs: Any, checkpoints: Any, summary: Any = None, paired: Any = None) -> Evidence:
        summary = summarize(runs, checkpoints) if summary is None else summary
        paired = paired_regret(runs, checkpoints) if paired is None else paired
        steps = int(runs["steps"].min()) if len(runs) else 0
        seeds = int(runs.groupby("group")["seed"].nunique().min()) if len(runs) else 0
        return cls(
            runs,
            checkpoints,
            summary,
            paired,
            paired_regret(runs, area_regret(checkpoints, runs)),
            steps,
            seeds,
        )

    @property
    def shortfall(self) -> str | None:
        """Why these results cannot carry a learning verdict, or None."""
        if self.seeds < MIN_SEEDS:
            return f"{self.seeds} seeds per learner; a verdict needs at least {MIN_SEEDS}"
        if self.steps < MIN_STEPS:
            return (
                f"{self.steps:.0e} steps per run; the paper's claims are about "
                f"{MIN_STEPS:.0e} steps and more"
            )
        return None

    def pairs(self, measure: str, frame: Any = None) -> Any:
        """The paired comparisons on one regret measure."""
        p = self.paired if frame is None else frame
        return p[p["measure"] == measure]

    def metric(self, system: str, algorithm: str, metric: str, variant: str | None = None) -> Any:
        """One metric of one learner on one system; with its default settings unless
        ``variant`` names another (a variant's label, as in the results)."""
        s = self.summary
        return s[
            (s["system"] == system)
            & (s["variant"] == (variant or algorithm))
            & (s["metric"] == metric)
        ].set_index("t")

    @property
    def systems(self) -> list[str]:
        return list(dict.fromkeys(self.runs["system"]))


def _ci(mean: float, low: float, high: float, fmt: str = "{:.3g}") -> str:
    if not (math.isfinite(low) and math.isfinite(high)) or low == high:
        return fmt.format(mean)
    return f"{fmt.format(mean)} [{fmt.format(low)}, {fmt.format(high)}]"


def _pct(mean: float, low: float, high: float) -> str:
    return _ci(100 * mean, 100 * low, 100 * high, "{:+.1f}%")


def _judged(ev: Evidence, ok: bool, why_ok: str, why_not: str) -> tuple[str, str]:
    """The verdict of a learning claim: not enough data overrides the numbers."""
    if ev.shortfall:
        return NOT_ENOUGH, ev.shortfall
    return ("reproduced", why_ok) if ok else ("not reproduced", why_not)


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
    if not parts:
        return pd.DataFrame(columns=["id", "t", "regret"])
    return pd.concat(parts, ignore_index=True)


def claim_optimum_b12(exact: dict[str, Any]) -> Claim:
    g12 = exact["b12"]["gain"]
    ok = abs(g12 - PAPER["gain_b12"]) < GAIN_TOLERANCE
    return Claim(
        "Optimal average reward, B=12, M=5, C=5",
        f"{PAPER['gain_b12']}",
        f"{g12:.6f} (policy iteration; policy {','.join(map(str, exact['b12']['policy']))})",
        "reproduced" if ok else "not reproduced",
        "agrees to the paper's two decimals (the paper truncates)"
        if ok
        else "differs beyond the paper's rounding",
    )


def claim_optimum_b10(exact: dict[str, Any]) -> Claim:
    g10d, g10r, g10m4 = (
        exact["b10_drop"]["gain"],
        exact["b10_reject"]["gain"],
        exact["b10_m4"]["gain"],
    )
    near = [
        name
        for name, g in (("drop", g10d), ("reject", g10r))
        if abs(g - PAPER["gain_b10"]) < B10_MATCH
    ]
    return Claim(
        "Optimal average reward, B=10, M=5, C=4",
        f"{PAPER['gain_b10']}",
        f"not defined under Eq. (2) (C < M: no valid action at q=10); overflow='drop' "
        f"{g10d:.4f}, 'reject' {g10r:.4f}; the nearest valid system B=10, M=4, C=4 gives "
        f"{g10m4:.4f}",
        "reproduced" if near else "not reproduced",
        f"matched by overflow={near[0]!r}"
        if near
        else "no overflow rule gives the printed value; B=10, M=4, C=4 is within "
        f"{abs(g10m4 - PAPER['gain_b10']):.3f} of it, which suggests a typo in M",
    )


def claim_policies_overlap(ev: Evidence) -> Claim:
    lines, all_ok = [], True
    for system in ev.systems:
        for algo in PAPER_ALGORITHMS:
            frac = ev.metric(system, algo, "fraction_optimal")
            if frac.empty:
                continue
            sub = ev.runs[(ev.runs["system"] == system) & (ev.runs["variant"] == algo)]
            identical = float(
                np.mean(
                    [
                        list(p) == list(o)
                        for p, o in zip(sub["greedy"], sub["optimal_policy"], strict=True)
                    ]
                )
            )
            share = float(frac["mean"].iloc[0])
            lines.append(f"{system} {algo}: {share:.0%} optimal ({identical:.0%} identical)")
            all_ok &= share >= MIN_OPTIMAL_FRACTION
    verdict, why = _judged(
        ev,
        all_ok,
        "share of seeds whose final greedy policy has the optimal gain (and "
        f"is identical); verdict: at least {MIN_OPTIMAL_FRACTION:.0%} for every "
        "learner",
        f"some learner ends on a suboptimal policy in more than "
        f"{1 - MIN_OPTIMAL_FRACTION:.0%} of seeds",
    )
    return Claim(
        "Learned policies overlap policy iteration's (Fig. 3)",
        "all three learners, both systems",
        "; ".join(lines),
        verdict,
        why,
    )


def claim_regret_flat(ev: Evidence, system: str) -> Claim | None:
    reg = ev.metric(system, "qgreedyucb", FLAT_MEASURE)
    flat, last = PAPER["flat_after"], int(reg.index.max()) if len(reg) else 0
    if reg.empty or flat not in reg.index or last <= flat:
        return None
    r1, r2 = reg.loc[flat, "mean"], reg.loc[last, "mean"]
    growth = (r2 - r1) / abs(r1) if r1 else math.inf
    ql = ev.metric(system, "qlearning", FLAT_MEASURE)
    noisy = ev.metric(system, "qgreedyucb", "regret")
    ql_growth = (
        (ql.loc[last, "mean"] - ql.loc[flat, "mean"]) / abs(ql.loc[flat, "mean"])
        if flat in ql.index and last in ql.index
        else math.nan
    )
    ok = growth <= MAX_FLAT_GROWTH
    verdict, why = _judged(
        ev,
        ok,
        f"verdict: the coupled regret grows by at most "
        f"{MAX_FLAT_GROWTH:.0%} between 10^6 and the end",
        "the coupled regret keeps growing after 10^6 steps",
    )
    why += (
        " (read on the coupled regret, against the optimal policy on the same arrivals: "
        "t g* - sum r carries the arrivals' noise, about +-3e4 at 1e7 steps on B=12)"
    )
    extra = ""
    if flat in noisy.index and last in noisy.index:
        extra = (
            f"; t g* - sum r {noisy.loc[flat, 'mean']:.4g} at 10^6, "
            f"{noisy.loc[last, 'mean']:.4g} at {last:.0e}"
        )
    return Claim(
        f"Q-greedyUCB's regret is almost flat after about 10^6 steps ({system})",
        "regret ~ 0 after 10^6 (Fig. 5)",
        f"coupled regret {r1:.4g} at 10^6, {r2:.4g} at {last:.0e}: growth {growth:+.0%} "
        f"(Q-learning {ql_growth:+.0%}){extra}",
        verdict,
        why,
    )


def claim_regret_lower(ev: Evidence, system: str) -> Claim | None:
    rows, ok = [], True
    for base in ("qlearning", "arl"):
        paired = ev.pairs(LOWER_MEASURE)
        p = paired[(paired["system"] == system) & (paired["baseline"] == base)]
        if p.empty:
            continue
        end = p[p["t"] == p["t"].max()].iloc[0]
        rows.append(
            f"vs {base} at t={int(end['t']):.0e}: "
            + _pct(end["reduction"], end["reduction_low"], end["reduction_high"])
        )
        ok &= bool(end["reduction_low"] > 0)
    if not rows:
        return None
    verdict, why = _judged(
        ev,
        ok,
        "relative reduction of the coupled regret 1 - R_ucb/R_baseline over the "
        "same seeds, 95% paired bootstrap interval above 0 (the coupled regret: its "
        "denominator has no arrival noise)",
        "the interval of some reduction reaches 0 or below",
    )
    return Claim(
        f"Q-greedyUCB's regret is lower than Q-learning's and ARL's ({system})",
        "lower (Figs. 4-5)",
        "; ".join(rows),
        verdict,
        why,
    )


def claim_up_to_12(ev: Evidence, system: str) -> Claim | None:
    detail, contains = [], []
    for base in ("qlearning", "arl"):
        for label, frame in (
            ("t g* - sum r", ev.pairs("regret")),
            ("coupled", ev.pairs("coupled_regret")),
            ("area", ev.pairs("regret", ev.paired_area)),
        ):
            p = frame[
                (frame["system"] == system)
                & (frame["baseline"] == base)
                & (frame["t"] >= UP_TO_FROM)
            ]
            if p.empty:
                continue
            detail.append(
                f"{base}, {label}: "
                + ", ".join(
                    f"t={int(r['t']):.0e} "
                    + _pct(r["reduction"], r["reduction_low"], r["reduction_high"])
                    for _, r in p.iterrows()
                )
            )
            if label == MEASURE_LABELS[TWELVE_MEASURE]:
                top = p.loc[p["reduction"].idxmax()]  # "up to": the largest reduction
                contains.append(
                    bool(top["reduction_low"] <= PAPER["reduction"] <= top["reduction_high"])
                )
    if not detail:
        return None
    if ev.shortfall:
        verdict, why = NOT_ENOUGH, ev.shortfall
    elif all(contains):
        verdict, why = (
            "reproduced",
            ("the largest reduction against each baseline has 12% inside its interval"),
        )
    elif not any(contains):
        verdict, why = (
            "not reproduced",
            (
                "the largest reduction against each baseline excludes 12%; the paper does not "
                "define the figure: Fig. 5 shades the area between the running average reward "
                "and g* ('area' rows, log-time axis), the text defines regret as t g* minus the "
                "reward sum (the verdict reads that one; 'coupled' rows: against the optimal "
                "policy on the same arrivals)"
            ),
        )
    else:
        verdict, why = "ambiguous", "12% is inside the interval against one baseline only"
    return Claim(
        f'Regret reduced "by up to 12%" ({system})', "up to 12%", "; ".join(detail), verdict, why
    )


def claim_arl_like_qlearning(ev: Evidence, system: str) -> Claim | None:
    """Fig. 4: "ARL's curves are extremely similar to Q-learning's". Every ARL variant in the
    results (its reward-rate rule ``rho`` and ``pin``) is set against Q-learning's final
    average reward; the closest is named."""
    ql = ev.metric(system, "qlearning", "final_average_reward")
    variants = ev.runs.loc[
        (ev.runs["system"] == system) & (ev.runs["algorithm"] == "arl"), "variant"
    ].unique()
    if ql.empty or len(variants) == 0:
        return None
    target = float(ql["mean"].iloc[0])
    rows = []
    for v in variants:
        m = ev.metric(system, "arl", "final_average_reward", variant=str(v)).iloc[0]
        rows.append((abs(float(m["mean"]) - target), str(v), m))
    rows.sort(key=lambda x: x[0])
    gap, best, _ = rows[0]
    detail = "; ".join(
        f"{v}: {_ci(m['mean'], m['low'], m['high'], '{:.4f}')} (gap {g:.3f})" for g, v, m in rows
    )
    verdict, why = _judged(
        ev,
        gap <= ARL_MATCH,
        f"closest to Q-learning's final average reward {target:.4f}: {best}, within "
        f"{ARL_MATCH} (the resolution of the paper's Fig. 4)",
        f"closest to Q-learning's final average reward {target:.4f}: {best}, {gap:.3f} away "
        f"(more than {ARL_MATCH}, the resolution of the paper's Fig. 4); no ARL variant tried "
        "(reward-rate rule, pinned pair) gives the paper's ARL curve",
    )
    return Claim(
        f"ARL's curves are extremely similar to Q-learning's ({system})",
        "extremely similar (Fig. 4)",
        detail,
        verdict,
        why,
    )


def claim_alpha_sweep(exact: dict[str, Any]) -> Claim:
    sweep = exact["alpha_sweep"]
    alphas = sorted(sweep, key=float)
    pols = np.array([sweep[a]["policy"] for a in alphas])
    gains = np.array([sweep[a]["gain"] for a in alphas])
    rate_up = bool(np.all(np.diff(pols, axis=0) >= 0))
    cost_up = bool(np.all(np.diff(gains) < 0))
    return Claim(
        "Optimal rate and average cost rise with alpha (Fig. 6)",
        "both rise",
        "gains "
        + ", ".join(f"α={a}: {sweep[a]['gain']:.3f}" for a in alphas)
        + f"; policies pointwise nondecreasing in α: {rate_up}",
        "reproduced" if rate_up and cost_up else "not reproduced",
        "exact solutions of B=10, M=5, C=4 under overflow='drop'",
    )


def claim_budget(rows: list[dict[str, Any]] | None) -> Claim | None:
    """The journal version's claim that Q-greedyUCB learns under a power constraint, read
    against the targets: within 2% of D*(E) in delay and 0.5% of E in power (no seed over
    1%), at every budget of the reproduction."""
    if not rows:
        return None
    mine = powerbudget.claim_rows(rows)
    if not mine:
        return None
    measured = "; ".join(
        f"E={r['power_budget']:g}: delay {powerbudget.percent(r['delay_excess'])}, power "
        f"{powerbudget.percent(r['power_excess'])} (worst seed {r['power_excess']['worst']:+.2%})"
        for r in mine
    )
    seeds, steps = min(r["seeds"] for r in mine), min(r["steps"] for r in mine)
    if seeds < MIN_SEEDS or steps < MIN_STEPS:
        return Claim(
            "Q-greedyUCB learns the least-delay policy under a power budget",
            BUDGET_PAPER,
            measured,
            NOT_ENOUGH,
            f"{seeds} seeds of {steps:.0e} steps; a verdict needs {MIN_SEEDS} "
            f"seeds of {MIN_STEPS:.0e}",
        )
    ok = all(r["meets"] for r in mine)
    rule = mine[0]["rule"]
    why = (
        f"its constrained form (two tables, λ by the {rule} rule) ends within 2% of "
        "D*(E) and 0.5% of E at every budget"
        if ok
        else "at least one budget misses the 2% delay / 0.5% power target"
    )
    return Claim(
        "Q-greedyUCB learns the least-delay policy under a power budget",
        BUDGET_PAPER,
        measured,
        "reproduced" if ok else "not reproduced",
        why,
    )


ADAPT_SHARE = 0.8  # "adapts": back on every phase's optimum for good in this share of seeds
ADAPT_PAPER = "can learn and adapt to the changes of the environment (journal version)"


def claim_adapts(rows: list[dict[str, Any]] | None) -> Claim | None:
    """The journal version's claim that Q-greedyUCB adapts to changes, read on plain
    Q-greedyUCB under the shipped schedule: back on each phase's optimal policy for good by
    the phase's end in at least 80% of seeds."""
    plain = next(
        (r for r in rows or [] if r["learner"] == "qgreedyucb" and r["adapt"] == "none"), None
    )
    if plain is None:
        return None
    seeds = plain["seeds"]
    measured = "; ".join(
        f"α={p['alpha']:g}: back for good in {p['recovered']}/{seeds} seeds "
        f"({p['within']} within 10⁵ slots)"
        for p in plain["phases"]
    )
    measured += f"; total coupled regret {interval_text(plain['coupled_regret'])}"
    text = "Q-greedyUCB adapts to changing traffic"
    if seeds < MIN_SEEDS:
        return Claim(
            text, ADAPT_PAPER, measured, NOT_ENOUGH, f"{seeds} seeds; a verdict needs {MIN_SEEDS}"
        )
    ok = all(p["recovered"] >= ADAPT_SHARE * seeds for p in plain["phases"])
    why = (
        f"its greedy policy returns to each phase's optimum in at least {ADAPT_SHARE:.0%} of seeds"
        if ok
        else f"in some phase fewer than {ADAPT_SHARE:.0%} of seeds return to the phase's "
        "optimal policy for good (its running minimum Q-hat cannot rise and its bonuses "
        "have shrunk); see 'Changing traffic' for the adaptive variants"
    )
    return Claim(text, ADAPT_PAPER, measured, "reproduced" if ok else "not reproduced", why)


BUDGET_PAPER = (
    "learns the optimal scheduling policy under an average power constraint "
    "(journal version; Lagrangian relaxation, λ not given)"
)


def build_claims(
    exact: dict[str, Any],
    runs: Any,
    checkpoints: Any,
    evidence: Evidence | None = None,
    budget_rows: list[dict[str, Any]] | None = None,
    traffic_rows: list[dict[str, Any]] | None = None,
) -> list[Claim]:
    """The claims table. Pure: exact numbers from ``exact``, learned ones from the results
    (``evidence``, when given, holds their statistics already computed)."""
    ev = Evidence.of(runs, checkpoints) if evidence is None else evidence
    claims = [claim_optimum_b12(exact), claim_optimum_b10(exact), claim_policies_overlap(ev)]
    for system in ev.systems:
        for claim in (
            claim_regret_flat,
            claim_regret_lower,
            claim_up_to_12,
            claim_arl_like_qlearning,
        ):
            found = claim(ev, system)
            if found is not None:
                claims.append(found)
    claims.append(claim_alpha_sweep(exact))
    budget = claim_budget(budget_rows)
    if budget is not None:
        claims.append(budget)
    adapts = claim_adapts(traffic_rows)
    if adapts is not None:
        claims.append(adapts)
    return claims


# --- report ---------------------------------------------------------------------------------

# A report is a list of blocks, written out twice (Markdown and self-contained HTML):
# ("h1" | "h2" | "h3" | "p", text), ("ul", [items]), ("table", header, rows), ("img", name, path).
Block = tuple[Any, ...]


def to_markdown(blocks: list[Block]) -> str:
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


def reproduce(
    out: str | Path = "reproduction",
    *,
    mode: str = "quick",
    steps: int | None = None,
    seeds: int | None = None,
    backend: str = "local",
    workers: int | None = None,
    progress: bool = True,
) -> Reproduction:
    """Run the paper's experiments into ``out`` and write the report.

    Args:
        mode: ``"quick"`` (10^7 steps, 5 seeds) or ``"full"`` (10^7 steps, 20 seeds).
        steps, seeds: override the mode (a tiny reproduction for tests); the report then
            says "custom" and the steps and seeds it used.
    """
    if mode not in MODES:
        raise QGreedyUCBError(f"mode={mode!r}: allowed: {', '.join(MODES)}")
    start = time.perf_counter()
    out = Path(out)
    n_steps = MODES[mode]["steps"] if steps is None else steps
    n_seeds = MODES[mode]["seeds"] if seeds is None else seeds
    label = mode if (n_steps, n_seeds) == (MODES[mode]["steps"], MODES[mode]["seeds"]) else "custom"
    experiments = [paper_experiment(name, n_steps, n_seeds) for name in PAPER_FILES]
    with claim_output(out, kind="reproduction"):
        results = out / "results"
        for exp in experiments:
            run_experiment(exp, results, backend=backend, workers=workers, progress=progress)
        frontier_exps = frontier.experiments(
            n_steps, n_seeds, {k: frontier.SYSTEMS[k] for k in FRONTIER_SYSTEMS}
        )
        for exp in frontier_exps:
            run_experiment(exp, results, backend=backend, workers=workers, progress=progress)
        budget_exp = powerbudget.experiment(
            n_steps,
            n_seeds,
            powerbudget.REPORT_LEARNERS,
            [BudgetSettings(power_budget=1.0).multiplier_rule],
            name="budget",
        )
        run_experiment(budget_exp, results, backend=backend, workers=workers, progress=progress)
        traffic_exp = traffic.experiment(
            n_seeds, min(1.0, n_steps / TRAFFIC_STEPS), name="changing_traffic"
        )
        run_experiment(traffic_exp, results, backend=backend, workers=workers, progress=progress)
        runs, checkpoints = load_results(results, ids=[r.id for e in experiments for r in e.runs])
        summary, paired = write_tables(out, runs, checkpoints)
        exact = exact_answers()
        main = runs["system"].isin([exact["b12"]["system"], exact["b10_drop"]["system"]])
        main_runs = runs[main]
        main_cp = checkpoints[checkpoints["id"].isin(main_runs["id"])]
        evidence = Evidence.of(
            main_runs,
            main_cp,
            summary[summary["group"].isin(main_runs["group"])],
            paired[paired["system"].isin(main_runs["system"])],
        )
        budget_rows, budget_figures = powerbudget.write_budget(
            out, results, budget_exp, out / "figures"
        )
        traffic_rows, traffic_figures = traffic.write_traffic(
            out, results, traffic_exp, out / "figures"
        )
        claims = build_claims(exact, main_runs, main_cp, evidence, budget_rows, traffic_rows)

        figdir = out / "figures"
        figures: dict[str, Path] = {}
        b6_system = QueueSystem(6, 3, 3, 0.4, 1.0)
        b6 = b6_system.mdp()
        opt6 = evaluate(b6, exact["b6"]["policy"])
        ax = plots.tradeoff_plot(
            tradeoff_curve(b6),
            threshold_policies(b6),
            title=b6_system.title(),
            marked=[("λ = 1 optimum", opt6.power, opt6.cost)],
        )
        figures["fig2_tradeoff"] = plots.save_figure(ax, figdir / "fig2_tradeoff")[0]
        for path in plot_results(results, figdir, runs=runs, checkpoints=checkpoints):
            if path.suffix == ".png":
                figures[path.stem] = path
        rows, frontier_figures = frontier.write_frontier(
            out, results, frontier_exps, n_steps, n_seeds, figdir
        )
        for path in [*frontier_figures, *budget_figures, *traffic_figures]:
            if path.suffix == ".png":
                figures[path.stem] = path
        rep = Reproduction(out, claims, figures, time.perf_counter() - start)
        blocks = report_blocks(
            rep,
            exact,
            experiments,
            label,
            n_steps,
            n_seeds,
            summary,
            rows,
            budget_rows,
            traffic_rows,
        )
        write_text_atomic(rep.report_md, to_markdown(blocks))
        write_text_atomic(rep.report_html, to_html(blocks, "qgreedyucb reproduction"))
        write_json_atomic(out / "claims.json", [c.__dict__ for c in claims])
    return rep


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
) -> list[Block]:
    """The report as a document (see :func:`to_markdown` and :func:`to_html`)."""
    exact_rows = [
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
    last = summary["t"] == summary["steps"]
    stats = summary[
        summary["metric"].isin(["final_average_reward", "fraction_optimal", "policy_regret"])
        | (summary["metric"].isin(["regret", "coupled_regret"]) & last)
    ]
    stat_rows = [
        [
            r["system"],
            r["variant"],
            r["metric"],
            str(r["n"]),
            _ci(r["mean"], r["low"], r["high"], "{:.4g}"),
        ]
        for _, r in stats.iterrows()
    ]
    notes = [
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
        ("ul", notes),
        ("h2", "Exact solutions (policy iteration)"),
        ("table", ["case", "system", "gain", "policy", "delay", "power"], exact_rows),
        ("h2", "Learned results"),
        ("table", ["system", "learner", "metric", "seeds", "mean [95% CI]"], stat_rows),
    ]
    if frontier_rows:
        blocks += [("h2", "Where Q-greedyUCB stands"), ("p", WHERE_IT_STANDS)]
        for title, head, cells in frontier.system_tables(frontier_rows):
            blocks += [("h3", title), ("table", head, cells)]
            key = "frontier_" + title.split(" ")[0]
            if key in rep.figures:
                blocks.append(("img", key, rep.figures[key]))
    if budget_rows:
        blocks += [
            ("h2", "Learning under a power budget"),
            ("p", UNDER_A_BUDGET),
            ("table", powerbudget.HEADER, powerbudget.cells(budget_rows)),
            ("p", powerbudget.verdict(budget_rows)),
        ]
        for key in ("budget_delay_power", "budget_multiplier"):
            if key in rep.figures:
                blocks.append(("img", key, rep.figures[key]))
    if traffic_rows:
        blocks += [
            ("h2", "Changing traffic"),
            ("p", CHANGING_TRAFFIC),
            ("table", traffic.header(traffic_rows), traffic.cells(traffic_rows)),
            ("p", traffic.verdict(traffic_rows)),
        ]
        for key in rep.figures:
            if key.startswith("phases_"):
                blocks.append(("img", key, rep.figures[key]))
    blocks.append(("h2", "Figures"))
    shown = {
        "fig2_tradeoff",
        *(k for k in rep.figures if k.startswith(("frontier_", "budget_", "phases_"))),
    }
    for key in ["fig2_tradeoff", *sorted(k for k in rep.figures if k not in shown)]:
        blocks += [("h3", key), ("img", key, rep.figures[key])]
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
