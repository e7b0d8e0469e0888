"""All figures of a results folder: statistics here, drawing in :mod:`qgreedyucb.plots`."""

from __future__ import annotations

import json
import re
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

from .. import plots
from ..learn.registry import ALGORITHMS
from ..parallel import map_unordered
from ..solve import evaluate, threshold_policies, tradeoff_curve
from ..solve.tradeoff import count_threshold_policies
from ..system import QueueSystem
from .aggregate import bootstrap_band
from .store import ResultStore, load_results

SYSTEM_FIELDS = tuple(k for k in QueueSystem.keys() if k != "power")
MAX_MARKED_POLICIES = 5000  # threshold points drawn on a delay-power figure, at most


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9.-]+", "_", text)


def learner_label(variant: str) -> str:
    """A learner variant's label, marked when the paper does not compare against it."""
    algo = ALGORITHMS.get(variant.split("(")[0])
    return variant if algo is None or algo.in_paper else f"{variant} (not in paper)"


def _groups(runs: Any) -> list[tuple[str, Any]]:
    """Runs per learner variant, the paper's learners first, in the registry's order."""
    order = list(ALGORITHMS)
    groups = [(str(k), g) for k, g in runs.groupby("variant", sort=False)]
    return sorted(
        groups,
        key=lambda kg: (
            order.index(kg[1]["algorithm"].iloc[0])
            if kg[1]["algorithm"].iloc[0] in order
            else len(order),
            kg[0],
        ),
    )


def bands(
    checkpoints: Any, runs: Any, column: str, *, with_seeds: bool = False
) -> dict[str, plots.Band]:
    """Per learner variant: the mean of ``column`` over seeds at every checkpoint and its 95%
    bootstrap band, as :func:`plots.curves_plot` draws them."""
    out: dict[str, plots.Band] = {}
    for variant, g in _groups(runs):
        cp = checkpoints[checkpoints["id"].isin(g["id"])]
        wide = cp.pivot_table(index="id", columns="t", values=column).dropna(axis=1)
        m = wide.to_numpy(float)
        label = learner_label(variant) + (f" ({m.shape[0]} seeds)" if with_seeds else "")
        out[label] = (np.asarray(wide.columns, dtype=float), *bootstrap_band(m))
    return out


def final_policies(runs: Any) -> dict[str, list[int]]:
    """Per learner variant: its most common final greedy policy, labelled with how many seeds
    ended on it."""
    out = {}
    for variant, g in _groups(runs):
        policy, n = Counter(tuple(p) for p in g["greedy"]).most_common(1)[0]
        out[f"{learner_label(variant)}: {n}/{len(g)} seeds"] = list(policy)
    return out


# The regret figures: file prefix (the checkpoint column) and y-axis label.
REGRET_LABELS = {
    "regret": "cumulative regret t g* - sum r",
    "coupled_regret": "coupled regret (optimal policy, same arrivals)",
}


def plot_results(
    root: str | Path,
    out: str | Path | None = None,
    runs: Any = None,
    checkpoints: Any = None,
    *,
    workers: int | None = None,
) -> list[Path]:
    """Draw every figure for the results in ``root`` into ``out`` (default ``root/figures``).

    Per system (and run length): average reward (Fig. 4), both regrets (``regret_*``:
    t g* - sum r as in Fig. 5; ``coupled_regret_*``: against the optimal policy on the same
    arrivals) linear and log-log,
    final policies (Fig. 3), and the delay-power plane with each learner's most common final
    policy. Per group of systems that differ only in alpha: the optimal policies and the
    learners' average reward curves for each alpha (Fig. 6).

    The systems are drawn in parallel, one task per queue system (its labels share one
    trade-off curve and one list of threshold policies), on ``workers`` processes (default:
    every usable core); the files and their order do not depend on ``workers``.

    Returns:
        The files written (PNG and SVG of each figure).
    """
    if runs is None or checkpoints is None:
        runs, checkpoints = load_results(root)
    work = figure_tasks(root, out, runs, checkpoints)
    done = dict(map_unordered(draw_task, work, workers=workers))
    return [path for i in range(len(work)) for path in done[i]]


def figure_tasks(
    root: str | Path, out: str | Path | None, runs: Any, checkpoints: Any
) -> list[tuple[Any, ...]]:
    """The tasks of :func:`plot_results` (each for :func:`draw_task`, in any process): one
    per queue system (its labels in the order they come), and one for the alpha sweeps."""
    if runs.empty:
        return []
    store = ResultStore(root)
    out = Path(out) if out is not None else Path(root) / "figures"
    tasks: dict[str, list[tuple[str, Any]]] = {}
    for label, g in runs.groupby("system", sort=False):
        spec = store.spec(g["id"].iloc[0])
        key = json.dumps(spec.queue().as_dict(), sort_keys=True, default=str)
        tasks.setdefault(key, []).append((str(label), spec))
    work: list[tuple[Any, ...]] = []
    for labels in tasks.values():
        g = runs[runs["system"].isin([label for label, _ in labels])]
        work.append(("system", labels, g, checkpoints[checkpoints["id"].isin(g["id"])], out))
    work.append(("sweeps", runs, checkpoints, out))
    return work


def draw_task(task: tuple[Any, ...]) -> list[Path]:
    """Draw one task of :func:`figure_tasks`; the files written."""
    if task[0] == "sweeps":
        return _alpha_sweeps(*task[1:])
    _, labels, runs, checkpoints, out = task
    written: list[Path] = []
    curve: Any = None
    for label, spec in labels:
        g = runs[runs["system"] == label]
        system = spec.queue()
        if spec.schedule is not None:
            written += phase_figure(g, checkpoints, out)
            continue
        gain = float(g["optimal_gain"].iloc[0])
        slug = _slug(label)
        title = system.title()
        written += plots.save_figure(
            plots.average_reward_plot(
                bands(checkpoints, g, "average_reward", with_seeds=True),
                optimal_gain=gain,
                title=title,
            ),
            out / f"average_reward_{slug}",
        )
        for measure, ylabel in REGRET_LABELS.items():
            if measure not in checkpoints.columns:
                continue
            regret = bands(checkpoints, g, measure)
            written += plots.save_figure(
                plots.regret_plot(regret, ylabel=ylabel, title=title), out / f"{measure}_{slug}"
            )
            written += plots.save_figure(
                plots.regret_plot(regret, loglog=True, ylabel=ylabel, title=title),
                out / f"{measure}_loglog_{slug}",
            )
        written += plots.save_figure(
            plots.policy_plot(
                final_policies(g), optimal_policy=list(g["optimal_policy"].iloc[0]), title=title
            ),
            out / f"policy_{slug}",
        )
        mdp = system.mdp()
        if count_threshold_policies(mdp) <= MAX_MARKED_POLICIES:
            marked = []
            for variant, ga in _groups(g):
                common = Counter(tuple(p) for p in ga["greedy"]).most_common(1)[0][0]
                sol = evaluate(mdp, np.asarray(common))
                marked.append((f"{variant} final policy", sol.power, sol.cost))
            if curve is None:  # the same queue system for every label of the task
                curve = (tradeoff_curve(mdp), threshold_policies(mdp))
            ax = plots.tradeoff_plot(*curve, title=title, marked=marked)
            written += plots.save_figure(ax, out / f"tradeoff_{slug}")
    return written


PHASE_FIGURE_FROM = 1000  # the phase figure starts each phase's curves this many slots in


def phase_figure(runs: Any, checkpoints: Any, out: Path, title: str | None = None) -> list[Path]:
    """Traffic in phases (runs of one system label): each learner's average reward since
    the current phase began (mean over seeds, 95% band), against each phase's optimal gain,
    the phases shaded."""
    import pandas as pd

    phases = runs["phases"].iloc[0]
    label = str(runs["system"].iloc[0])
    starts = np.array([p["start"] for p in phases])
    curves = {}
    for variant, g in _groups(runs):
        cp = checkpoints[checkpoints["id"].isin(g["id"])]
        rows = []
        for run_id, one in cp.groupby("id", sort=False):
            t = one["t"].to_numpy()
            total = one["average_reward"].to_numpy() * t
            at = dict(zip(t.tolist(), total.tolist(), strict=True))
            phase = (np.searchsorted(starts, t, side="left") - 1).clip(0)
            begin = starts[phase]
            since = total - np.array([at.get(int(b), 0.0) for b in begin])
            keep = t - begin >= PHASE_FIGURE_FROM  # a few slots' average is only noise
            rows.append(pd.DataFrame({"t": t[keep], "value": (since / (t - begin))[keep]}))
        stats = pd.concat(rows).groupby("t")["value"].agg(["mean", "std", "count"])
        half = 1.96 * stats["std"].fillna(0.0) / np.sqrt(stats["count"])
        curves[variant] = (
            stats.index.to_numpy(),
            stats["mean"].to_numpy(),
            (stats["mean"] - half).to_numpy(),
            (stats["mean"] + half).to_numpy(),
        )
    ax = plots.phase_plot(curves, phases, title=title or f"{label}: traffic in phases")
    return plots.save_figure(ax, out / f"phases_{_slug(label)}")


def _alpha_sweeps(runs: Any, checkpoints: Any, out: Path) -> list[Path]:
    written: list[Path] = []
    if "system.alpha" not in runs:
        return written
    runs = runs[runs["system.alpha"].notna()]
    others = [f"system.{k}" for k in SYSTEM_FIELDS if k != "alpha" and f"system.{k}" in runs]
    for _, g in runs.groupby([*others, "steps", "checkpoints_per_decade"], sort=False):
        alphas = sorted(set(g["system.alpha"]))
        if len(alphas) < 2:
            continue
        first = g.iloc[0]
        slug = _slug(
            f"B{first['system.buffer']}-M{first['system.batch']}-"
            f"C{first['system.max_tx']}-lam{first['system.lam']:g}"
        )
        policies = {
            float(a): list(g[g["system.alpha"] == a].iloc[0]["optimal_policy"]) for a in alphas
        }
        written += plots.save_figure(
            plots.sweep_policy_plot(policies), out / f"sweep_alpha_policy_{slug}"
        )
        for variant, ga in _groups(g):
            curves: dict[float, tuple[Any, Any, Any, Any, float]] = {}
            for a in alphas:
                sub = ga[ga["system.alpha"] == a]
                if sub.empty:
                    continue
                ((t, mean, low, high),) = bands(checkpoints, sub, "average_reward").values()
                curves[float(a)] = (t, mean, low, high, float(sub["optimal_gain"].iloc[0]))
            if len(curves) < 2:
                continue
            written += plots.save_figure(
                plots.sweep_reward_plot(curves, algorithm=variant),
                out / f"sweep_alpha_reward_{_slug(variant)}_{slug}",
            )
    return written
