"""The paper's claims, one function each, read against exact answers and the results store.

Each ``claim_*`` function takes what it needs (the exact answers, the learned
:class:`Evidence`, a study's table rows) and returns a :class:`Claim`: what the paper says,
what is measured here, and a verdict with its reason. Thresholds are named constants; the
only literal numbers are the paper's own printed values (:data:`PAPER`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from ...experiments import (
    paired_regret,
    summarize,
)
from ...solve import policy_iteration
from ...system import QueueSystem
from .. import budget as powerbudget
from ..base import interval_text

PAPER_ALGORITHMS = ("qgreedyucb", "qlearning", "arl")

# The paper's printed values (Section 5 and the abstract): the only numbers written here.
PAPER = {
    "gain_b12": -7.64,
    "gain_b10": -5.6,
    "reduction": 0.12,
    "flat_after": 10**6,
}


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
        """The evidence of a results folder's runs and checkpoints (statistics and paired
        comparisons computed unless given)."""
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
        """The systems of the runs, in order of first appearance."""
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
    """The paper's optimal average reward of B=12, M=5, C=5, against policy iteration's."""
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
    """The paper's optimal average reward of B=10, M=5, C=4, under every overflow rule and the
    nearest valid system."""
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
    """Whether the learned policies are the optimum's (Fig. 3), seed by seed."""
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
    """Whether Q-greedyUCB's coupled regret is almost flat after 10^6 steps (Fig. 5)."""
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
    """Whether Q-greedyUCB's coupled regret is below Q-learning's and ARL's on the same seeds."""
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
    """Whether the regret reduction is 'up to 12%', at every decade and by every measure."""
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
    """Whether the optimal rate and the average cost rise with alpha (Fig. 6), from exact
    solutions."""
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
    steps = int(plain.get("steps") or sum(p.get("steps", 0) for p in plain["phases"]))
    if seeds < MIN_SEEDS or steps < MIN_STEPS:
        return Claim(
            text,
            ADAPT_PAPER,
            measured,
            NOT_ENOUGH,
            f"{seeds} seeds of {steps:.0e} steps; a verdict needs {MIN_SEEDS} seeds of "
            f"{MIN_STEPS:.0e}",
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


def claims_rows(claims: list[Claim]) -> list[list[str]]:
    """The claims as table rows: claim, paper, measured, verdict and why."""
    return [[c.claim, c.paper, c.measured, f"{c.verdict}: {c.why}"] for c in claims]


CLAIM_HEADER = ["claim", "paper", "measured here (mean [95% CI] over seeds)", "verdict"]
