"""Statistics across seeds: means with bootstrap intervals, and paired comparisons.

Data contract: ``runs`` and ``checkpoints`` as returned by :func:`load_results` (one row per
run; one row per run and checkpoint). A *group* (column ``group``) is every run that agrees
in everything but the seed: system, learner, settings, steps, checkpoints; its seeds are its
samples, and nothing else is ever averaged together. A *pairing* (column ``pairing``) is the
runs on the same system with the same steps and checkpoints: learners of one pairing with the
same seed see the same arrivals, so their differences are paired.
"""

from __future__ import annotations

import math
import warnings
from typing import Any

import numpy as np

DESCRIBE = ["system", "algorithm", "variant", "settings", "steps"]  # readable group columns


def bootstrap_ci(
    values: Any, confidence: float = 0.95, n_resamples: int = 4999, seed: int = 0
) -> tuple[float, float, float]:
    """Mean and a bootstrap confidence interval (BCa, percentile if BCa is undefined).

    A single value or identical values give a zero-width interval at the mean.

    Example:
        >>> bootstrap_ci([1.0, 1.0, 1.0])
        (1.0, 1.0, 1.0)
    """
    from scipy import stats  # here: a process that only runs learners never needs it

    x = np.asarray(values, dtype=float)
    x = x[np.isfinite(x)]
    if x.size == 0:
        return math.nan, math.nan, math.nan
    mean = float(x.mean())
    if x.size == 1 or np.all(x == x[0]):
        return mean, mean, mean
    for method in ("BCa", "percentile"):
        with warnings.catch_warnings():
            # BCa is undefined for some resamples of few distinct values; the percentile
            # fallback below handles that case.
            warnings.simplefilter("ignore", stats.DegenerateDataWarning)
            res = stats.bootstrap(
                (x,),
                np.mean,
                confidence_level=confidence,
                n_resamples=n_resamples,
                method=method,
                rng=np.random.default_rng(seed),
            )
        low, high = float(res.confidence_interval.low), float(res.confidence_interval.high)
        if math.isfinite(low) and math.isfinite(high):
            return mean, low, high
    return mean, math.nan, math.nan


def bootstrap_band(
    matrix: Any, confidence: float = 0.95, n_resamples: int = 999, seed: int = 0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Column means of a (seeds, T) matrix with percentile bootstrap bands, vectorised."""
    m = np.asarray(matrix, dtype=float)
    mean = m.mean(axis=0)
    if m.shape[0] < 2:
        return mean, mean.copy(), mean.copy()
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, m.shape[0], size=(n_resamples, m.shape[0]))
    boots = m[idx].mean(axis=1)
    alpha = (1 - confidence) / 2
    low, high = np.quantile(boots, [alpha, 1 - alpha], axis=0)
    return mean, low, high


# The two cumulative regrets: t g* - sum r (the paper's), and against the optimal policy run
# on the same arrivals (no arrival noise).
REGRETS = ("regret", "coupled_regret")


def decades(steps: int) -> list[int]:
    """Powers of ten up to ``steps``, from 10**2, and ``steps`` itself."""
    out = [10**k for k in range(2, int(math.log10(steps)) + 1)]
    return out if out and out[-1] == steps else [*out, steps]


def summarize(runs: Any, checkpoints: Any, confidence: float = 0.95) -> Any:
    """Per group: mean and interval of the final average reward, the policy regret, the
    fraction of seeds whose final greedy policy is optimal, the step of convergence (over the
    seeds that converged), and the cumulative regret (``regret``, t g* - sum r, and
    ``coupled_regret``, against the optimal policy on the same arrivals) at every decade and
    at the last step.

    Returns:
        A long DataFrame: ``group, system, algorithm, variant, settings, steps, metric, t, n,
        mean, low, high``.
    """
    import pandas as pd

    rows = []
    for group, g in runs.groupby("group", sort=False):
        first = g.iloc[0]
        head = {"group": group, **{k: first[k] for k in DESCRIBE}}
        steps = int(first["steps"])

        def add(metric: str, t: int, values: Any, head: dict[str, Any] = head) -> None:
            mean, low, high = bootstrap_ci(values, confidence)
            n = int(np.isfinite(np.asarray(values, dtype=float)).sum())
            rows.append(
                {**head, "metric": metric, "t": t, "n": n, "mean": mean, "low": low, "high": high}
            )

        add("final_average_reward", steps, g["final_average_reward"])
        add("policy_regret", steps, g["policy_regret"])
        add("fraction_optimal", steps, g["optimal"].astype(float))
        add("converged_at", steps, g["converged_at"].dropna().astype(float))
        cp = checkpoints[checkpoints["id"].isin(g["id"])]
        for measure in REGRETS:
            if measure not in cp.columns:
                continue
            for t in decades(steps):
                add(measure, t, cp.loc[cp["t"] == t, measure])
        add("optimal_gain", steps, g["optimal_gain"])
    columns = ["group", *DESCRIBE, "metric", "t", "n", "mean", "low", "high"]
    return pd.DataFrame(rows, columns=columns)


def paired_regret(
    runs: Any,
    checkpoints: Any,
    target: str = "qgreedyucb",
    confidence: float = 0.95,
    measures: tuple[str, ...] = REGRETS,
) -> Any:
    """Regret of ``target`` against each other algorithm on the same systems and seeds.

    For each regret measure of ``measures`` found in ``checkpoints`` and every decade t:
    ``reduction = 1 - mean(R_target) / mean(R_baseline)`` (the relative regret reduction;
    0.12 is "12% less regret"), with a paired bootstrap interval over seeds,
    and the mean paired difference ``R_baseline - R_target`` with its interval.

    Only runs of one pairing (same system, steps and checkpoints) are compared, and within
    it variant by variant (``variant`` column of :func:`load_results`), seed by seed.

    Returns:
        DataFrame: ``system, target, baseline, measure, t, n, reduction, reduction_low,
        reduction_high, difference, difference_low, difference_high``. On the same seeds the
        difference is the same for both measures (the optimal policy's rewards cancel); the
        reduction is not: its denominator, the baseline's coupled regret, has no arrival
        noise.
    """
    import pandas as pd

    rows = []
    for measure in (m for m in measures if m in checkpoints.columns):
        for _, g in runs.groupby("pairing", sort=False):
            system = str(g["system"].iloc[0])
            mine_all = g[g["algorithm"] == target]
            for target_variant, mine in mine_all.groupby("variant", sort=False):
                others = g[g["algorithm"] != target]
                for baseline, other in others.groupby("variant", sort=False):
                    rows += _paired_rows(
                        system,
                        str(target_variant),
                        str(baseline),
                        mine,
                        other,
                        checkpoints,
                        confidence,
                        measure,
                    )
    return pd.DataFrame(rows, columns=PAIRED_COLUMNS)


PAIRED_COLUMNS = [
    "system",
    "target",
    "baseline",
    "measure",
    "t",
    "n",
    "reduction",
    "reduction_low",
    "reduction_high",
    "difference",
    "difference_low",
    "difference_high",
]


def _paired_rows(
    system: str,
    target: str,
    baseline: str,
    mine: Any,
    other: Any,
    checkpoints: Any,
    confidence: float,
    measure: str = "regret",
) -> list[dict[str, Any]]:
    rows: list[dict[str, Any]] = []
    seeds = sorted(set(mine["seed"]) & set(other["seed"]))
    if not seeds:
        return rows
    steps = int(min(mine["steps"].max(), other["steps"].max()))
    id_t = mine.set_index("seed").loc[seeds, "id"]
    id_b = other.set_index("seed").loc[seeds, "id"]
    for t in decades(steps):
        at_t = checkpoints[checkpoints["t"] == t].set_index("id")[measure]
        r_t = at_t.reindex(id_t.values).to_numpy(float)
        r_b = at_t.reindex(id_b.values).to_numpy(float)
        ok = np.isfinite(r_t) & np.isfinite(r_b)
        r_t, r_b = r_t[ok], r_b[ok]
        if r_t.size == 0:
            continue
        red, red_lo, red_hi = paired_ratio_ci(r_t, r_b, confidence)
        diff, diff_lo, diff_hi = bootstrap_ci(r_b - r_t, confidence)
        rows.append(
            {
                "system": system,
                "target": target,
                "baseline": baseline,
                "measure": measure,
                "t": t,
                "n": int(r_t.size),
                "reduction": red,
                "reduction_low": red_lo,
                "reduction_high": red_hi,
                "difference": diff,
                "difference_low": diff_lo,
                "difference_high": diff_hi,
            }
        )
    return rows


def paired_ratio_ci(
    a: Any, b: Any, confidence: float = 0.95, n_resamples: int = 4999, seed: int = 0
) -> tuple[float, float, float]:
    """``1 - mean(a) / mean(b)`` and a paired percentile bootstrap interval over samples."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    value = float(1.0 - a.mean() / b.mean()) if b.mean() != 0 else math.nan
    if a.size < 2:
        return value, value, value
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, a.size, size=(n_resamples, a.size))
    with np.errstate(divide="ignore", invalid="ignore"):
        boots = 1.0 - a[idx].mean(axis=1) / b[idx].mean(axis=1)
    boots = boots[np.isfinite(boots)]
    if boots.size == 0:
        return value, math.nan, math.nan
    alpha = (1 - confidence) / 2
    low, high = np.quantile(boots, [alpha, 1 - alpha])
    return value, float(low), float(high)
