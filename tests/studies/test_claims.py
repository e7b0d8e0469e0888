"""Every verdict of the paper's claims on synthetic evidence: each branch, each threshold on
both sides. (One tiny reproduction end to end is in test_report.py.)"""

from __future__ import annotations

from typing import Any

import pandas as pd
import pytest

from qgreedyucb.studies import budget as budget_study
from qgreedyucb.studies.paper import claims as C

SYSTEM = "B12-M5-C5-a0.4-lam1"
ENOUGH = {"steps": 10**7, "seeds": 20}


def evidence(
    summary: list[dict[str, Any]] | None = None,
    paired: list[dict[str, Any]] | None = None,
    area: list[dict[str, Any]] | None = None,
    runs: list[dict[str, Any]] | None = None,
    steps: int = ENOUGH["steps"],
    seeds: int = ENOUGH["seeds"],
) -> C.Evidence:
    """An Evidence made of the rows the claims read (the columns of summarize and
    paired_regret)."""
    runs = runs or [
        {"system": SYSTEM, "variant": a, "algorithm": a, "greedy": [0], "optimal_policy": [0]}
        for a in C.PAPER_ALGORITHMS
    ]
    summary_cols = ["system", "variant", "metric", "t", "mean", "low", "high", "n"]
    paired_cols = ["system", "baseline", "measure", "t", "reduction"]
    paired_cols += ["reduction_low", "reduction_high"]
    return C.Evidence(
        runs=pd.DataFrame(runs),
        checkpoints=None,
        summary=pd.DataFrame(summary or [], columns=summary_cols),
        paired=pd.DataFrame(paired or [], columns=paired_cols),
        paired_area=pd.DataFrame(area or [], columns=paired_cols),
        steps=steps,
        seeds=seeds,
    )


def stat(variant: str, metric: str, t: int, mean: float, **kw: Any) -> dict[str, Any]:
    return {
        "system": SYSTEM,
        "variant": variant,
        "metric": metric,
        "t": t,
        "mean": mean,
        "low": kw.get("low", mean),
        "high": kw.get("high", mean),
        "n": 20,
    }


def pair(baseline: str, measure: str, t: int, reduction: float, low: float, high: float) -> dict:
    return {
        "system": SYSTEM,
        "baseline": baseline,
        "measure": measure,
        "t": t,
        "reduction": reduction,
        "reduction_low": low,
        "reduction_high": high,
    }


# --- exact claims ----------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("gain", "verdict"),
    [
        (-7.64, "reproduced"),
        (-7.6499, "reproduced"),
        (-7.6501, "not reproduced"),
        (-7.6301, "reproduced"),
        (-7.6299, "not reproduced"),
    ],
)
def test_optimum_b12_reads_the_paper_to_its_two_decimals(gain: float, verdict: str) -> None:
    claim = C.claim_optimum_b12({"b12": {"gain": gain, "policy": [0, 1]}})
    assert claim.verdict == verdict and f"{gain:.6f}" in claim.measured


@pytest.mark.parametrize(
    ("drop", "reject", "verdict", "why"),
    [
        (-5.62, -7.0, "reproduced", "overflow='drop'"),
        (-7.0, -5.58, "reproduced", "overflow='reject'"),
        (-5.651, -5.549, "not reproduced", "suggests a typo in M"),
        (-5.649, -7.0, "reproduced", "overflow='drop'"),
    ],
)
def test_optimum_b10_is_matched_by_an_overflow_rule_or_not(
    drop: float, reject: float, verdict: str, why: str
) -> None:
    exact = {"b10_drop": {"gain": drop}, "b10_reject": {"gain": reject}, "b10_m4": {"gain": -5.6}}
    claim = C.claim_optimum_b10(exact)
    assert claim.verdict == verdict and why in claim.why


@pytest.mark.parametrize(
    ("policies", "verdict"),
    [([[0, 1, 2], [0, 1, 2]], "reproduced"), ([[0, 1, 2], [0, 2, 1]], "not reproduced")],
)
def test_alpha_sweep_needs_policies_rising_with_alpha(policies: list, verdict: str) -> None:
    sweep = {
        "0.3": {"policy": policies[0], "gain": -3.0},
        "0.4": {"policy": policies[1], "gain": -4.0},
    }
    assert C.claim_alpha_sweep({"alpha_sweep": sweep}).verdict == verdict
    falling = {k: {**v, "gain": -v["gain"]} for k, v in sweep.items()}  # cost falls
    assert C.claim_alpha_sweep({"alpha_sweep": falling}).verdict == "not reproduced"


# --- learning claims: not enough data overrides the numbers ----------------------------------


@pytest.mark.parametrize(
    ("steps", "seeds", "short"),
    [
        (10**7, C.MIN_SEEDS, False),
        (10**7, C.MIN_SEEDS - 1, True),
        (C.MIN_STEPS, 20, False),
        (C.MIN_STEPS - 1, 20, True),
    ],
)
def test_a_learning_verdict_needs_five_seeds_and_a_million_steps(
    steps: int, seeds: int, short: bool
) -> None:
    ev = evidence(
        summary=[stat(a, "fraction_optimal", steps, 1.0) for a in C.PAPER_ALGORITHMS],
        steps=steps,
        seeds=seeds,
    )
    claim = C.claim_policies_overlap(ev)
    assert claim.verdict == (C.NOT_ENOUGH if short else "reproduced")


@pytest.mark.parametrize(
    ("share", "verdict"),
    [(1.0, "reproduced"), (C.MIN_OPTIMAL_FRACTION, "reproduced"), (0.79, "not reproduced")],
)
def test_policies_overlap_at_the_share_threshold(share: float, verdict: str) -> None:
    summary = [stat(a, "fraction_optimal", 10**7, 1.0) for a in ("qlearning", "arl")]
    summary.append(stat("qgreedyucb", "fraction_optimal", 10**7, share))
    claim = C.claim_policies_overlap(evidence(summary=summary))
    assert claim.verdict == verdict
    assert f"qgreedyucb: {share:.0%} optimal (100% identical)" in claim.measured


@pytest.mark.parametrize(
    ("at_end", "verdict"), [(125.0, "reproduced"), (125.1, "not reproduced"), (90.0, "reproduced")]
)
def test_regret_flat_reads_the_growth_after_a_million(at_end: float, verdict: str) -> None:
    summary = [
        stat("qgreedyucb", "coupled_regret", 10**6, 100.0),
        stat("qgreedyucb", "coupled_regret", 10**7, at_end),
        stat("qlearning", "coupled_regret", 10**6, 100.0),
        stat("qlearning", "coupled_regret", 10**7, 300.0),
    ]
    claim = C.claim_regret_flat(evidence(summary=summary), SYSTEM)
    assert claim is not None and claim.verdict == verdict
    assert "(Q-learning +200%)" in claim.measured


def test_regret_flat_needs_a_checkpoint_at_a_million_and_one_after() -> None:
    only = [stat("qgreedyucb", "coupled_regret", 10**6, 100.0)]
    assert C.claim_regret_flat(evidence(summary=only), SYSTEM) is None
    before = [stat("qgreedyucb", "coupled_regret", 10**5, 100.0)]
    assert C.claim_regret_flat(evidence(summary=before), SYSTEM) is None


@pytest.mark.parametrize(
    ("low", "verdict"), [(0.01, "reproduced"), (0.0, "not reproduced"), (-0.2, "not reproduced")]
)
def test_regret_lower_needs_every_interval_above_zero(low: float, verdict: str) -> None:
    paired = [
        pair("qlearning", "coupled_regret", 10**7, 0.5, 0.4, 0.6),
        pair("arl", "coupled_regret", 10**7, 0.3, low, 0.6),
        pair("arl", "coupled_regret", 10**6, 0.3, -1.0, 0.6),  # not the last checkpoint
    ]
    claim = C.claim_regret_lower(evidence(paired=paired), SYSTEM)
    assert claim is not None and claim.verdict == verdict
    assert C.claim_regret_lower(evidence(), SYSTEM) is None


@pytest.mark.parametrize(
    ("intervals", "verdict"),
    [
        (((0.10, 0.14), (0.05, 0.13)), "reproduced"),
        (((0.10, 0.14), (0.13, 0.20)), "ambiguous"),
        (((0.121, 0.20), (0.01, 0.119)), "not reproduced"),
        (((0.12, 0.12), (0.12, 0.2)), "reproduced"),  # the bounds are inside
    ],
)
def test_up_to_12_reads_the_largest_reduction_against_each_baseline(
    intervals: tuple, verdict: str
) -> None:
    paired = []
    for base, (low, high) in zip(("qlearning", "arl"), intervals, strict=True):
        mid = (low + high) / 2
        paired.append(pair(base, "regret", 10**6, mid, low, high))
        paired.append(pair(base, "regret", 10**7, mid - 0.5, low - 0.5, high - 0.5))
        paired.append(pair(base, "regret", 10**3, 0.9, 0.9, 0.9))  # before UP_TO_FROM: unread
    claim = C.claim_up_to_12(evidence(paired=paired), SYSTEM)
    assert claim is not None and claim.verdict == verdict
    short = C.claim_up_to_12(evidence(paired=paired, seeds=2), SYSTEM)
    assert short is not None and short.verdict == C.NOT_ENOUGH


@pytest.mark.parametrize(
    ("arl", "verdict"), [(-7.90, "reproduced"), (-7.92, "reproduced"), (-7.9201, "not reproduced")]
)
def test_arl_like_qlearning_names_the_closest_variant(arl: float, verdict: str) -> None:
    runs = [
        {"system": SYSTEM, "variant": "arl", "algorithm": "arl"},
        {"system": SYSTEM, "variant": "arl(pin=off)", "algorithm": "arl"},
    ]
    summary = [
        stat("qlearning", "final_average_reward", 10**7, -7.90),
        stat("arl", "final_average_reward", 10**7, arl),
        stat("arl(pin=off)", "final_average_reward", 10**7, -8.5),
    ]
    claim = C.claim_arl_like_qlearning(evidence(summary=summary, runs=runs), SYSTEM)
    assert claim is not None and claim.verdict == verdict
    assert claim.measured.startswith("arl:")  # the closest first


# --- the studies' claims ---------------------------------------------------------------------


def budget_row(E: float, delay: float, power: float, worst: float, seeds: int = 20) -> dict:
    row = {
        "learner": "qgreedyucb",
        "rule": "pid",
        "power_budget": E,
        "seeds": seeds,
        "steps": 10**7,
        "delay_excess": {"mean": delay, "low": delay, "high": delay, "worst": delay},
        "power_excess": {"mean": power, "low": power, "high": power, "worst": worst},
    }
    row["meets"] = budget_study.meets(row)
    return row


@pytest.mark.parametrize(
    ("delay", "power", "worst", "verdict"),
    [
        (0.02, 0.005, 0.01, "reproduced"),
        (0.0201, 0.0, 0.0, "not reproduced"),
        (0.0, 0.0051, 0.0051, "not reproduced"),
        (0.0, 0.0, 0.0101, "not reproduced"),
        (-0.02, -0.005, -0.01, "reproduced"),
    ],
)
def test_budget_claim_at_its_targets(
    delay: float, power: float, worst: float, verdict: str
) -> None:
    rows = [budget_row(6.0, delay, power, worst), budget_row(7.0, 0.0, 0.0, 0.0)]
    claim = C.claim_budget(rows)
    assert claim is not None and claim.verdict == verdict
    few = C.claim_budget([budget_row(6.0, 0.0, 0.0, 0.0, seeds=C.MIN_SEEDS - 1)])
    assert few is not None and few.verdict == C.NOT_ENOUGH
    assert C.claim_budget(None) is None and C.claim_budget([]) is None


def traffic_row(recovered: list[int], seeds: int = 10, steps: int = 9 * 10**6) -> dict:
    return {
        "learner": "qgreedyucb",
        "adapt": "none",
        "seeds": seeds,
        "steps": steps,
        "phases": [
            {"alpha": a, "recovered": r, "within": r}
            for a, r in zip((0.3, 0.5, 0.4), recovered, strict=True)
        ],
        "coupled_regret": {"mean": 1.0, "low": 1.0, "high": 1.0},
    }


@pytest.mark.parametrize(
    ("recovered", "verdict"),
    [([10, 10, 10], "reproduced"), ([8, 8, 8], "reproduced"), ([10, 7, 10], "not reproduced")],
)
def test_adapts_needs_most_seeds_back_in_every_phase(recovered: list[int], verdict: str) -> None:
    claim = C.claim_adapts([traffic_row(recovered)])
    assert claim is not None and claim.verdict == verdict
    few = C.claim_adapts([traffic_row([3, 3, 3], seeds=C.MIN_SEEDS - 1)])
    assert few is not None and few.verdict == C.NOT_ENOUGH
    # enough seeds of short runs (reproduce --seeds 5 --steps 2e4): no verdict either
    short = C.claim_adapts([traffic_row(recovered, steps=C.MIN_STEPS - 1)])
    assert short is not None and short.verdict == C.NOT_ENOUGH and "1e+06" in short.why
    assert C.claim_adapts([]) is None
