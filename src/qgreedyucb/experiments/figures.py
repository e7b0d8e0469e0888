"""All figures of a results folder, per system and for swept parameters."""

from __future__ import annotations

import re
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

from .. import plots
from ..solve import evaluate, threshold_policies, tradeoff_curve
from ..solve.tradeoff import count_threshold_policies
from ..system import QueueSystem
from .store import ResultStore, load_results

SYSTEM_FIELDS = ("buffer", "batch", "max_tx", "alpha", "lam", "overflow", "drop_penalty")


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9.-]+", "_", text)


def _system_of(store: ResultStore, run_id: str) -> QueueSystem:
    return store.spec(run_id).queue()


def plot_results(root: str | Path, out: str | Path | None = None,
                 runs: Any = None, checkpoints: Any = None) -> list[Path]:
    """Draw every figure for the results in ``root`` into ``out`` (default ``root/figures``).

    Per system: average reward (Fig. 4), regret linear (Fig. 5) and log-log, final policies
    (Fig. 3), and the delay-power plane with each learner's most common final policy. Per
    group of systems that differ only in alpha: the optimal policies and the learners'
    average reward curves for each alpha (Fig. 6).

    Returns:
        The files written (PNG and SVG of each figure).
    """
    store = ResultStore(root)
    if runs is None or checkpoints is None:
        runs, checkpoints = load_results(root)
    out = Path(out) if out is not None else Path(root) / "figures"
    written: list[Path] = []
    if runs.empty:
        return written
    for label, g in runs.groupby("system", sort=False):
        system = _system_of(store, g["id"].iloc[0])
        gain = float(g["optimal_gain"].iloc[0])
        policy = list(g["optimal_policy"].iloc[0])
        slug = _slug(str(label))
        title = f"B={system.buffer}, M={system.batch}, C={system.max_tx}, α={system.alpha:g}"
        if system.overflow != "error":
            title += f", overflow={system.overflow}"
        written += plots.save_figure(plots.average_reward_plot(
            checkpoints, g, optimal_gain=gain, title=title), out / f"average_reward_{slug}")
        written += plots.save_figure(plots.regret_plot(checkpoints, g, title=title),
                                     out / f"regret_{slug}")
        written += plots.save_figure(plots.regret_plot(checkpoints, g, loglog=True,
                                                       title=title),
                                     out / f"regret_loglog_{slug}")
        written += plots.save_figure(plots.policy_plot(g, optimal_policy=policy, title=title),
                                     out / f"policy_{slug}")
        mdp = system.mdp()
        if count_threshold_policies(mdp) <= 5000 and system.buffer <= 40:
            marked = []
            for algorithm, ga in g.groupby("variant", sort=False):
                common = Counter(tuple(p) for p in ga["greedy"]).most_common(1)[0][0]
                sol = evaluate(mdp, np.asarray(common))
                marked.append((f"{algorithm} final policy", sol.power,
                               sol.delay + mdp.drop_penalty * sol.drops))
            ax = plots.tradeoff_plot(tradeoff_curve(mdp), threshold_policies(mdp),
                                     system=system, marked=marked)
            written += plots.save_figure(ax, out / f"tradeoff_{slug}")
    written += _alpha_sweeps(store, runs, checkpoints, out)
    return written


def _alpha_sweeps(store: ResultStore, runs: Any, checkpoints: Any, out: Path) -> list[Path]:
    written: list[Path] = []
    others = [f"system.{k}" for k in SYSTEM_FIELDS if k != "alpha" and f"system.{k}" in runs]
    for key, g in runs.groupby(others, sort=False):
        alphas = sorted(set(g["system.alpha"]))
        if len(alphas) < 2:
            continue
        first = g.iloc[0]
        slug = _slug(f"B{first['system.buffer']}-M{first['system.batch']}-"
                     f"C{first['system.max_tx']}-lam{first['system.lam']:g}")
        policies = {}
        for a in alphas:
            row = g[g["system.alpha"] == a].iloc[0]
            policies[float(a)] = list(row["optimal_policy"])
        written += plots.save_figure(plots.sweep_policy_plot(policies),
                                     out / f"sweep_alpha_policy_{slug}")
        for algorithm, ga in g.groupby("variant", sort=False):
            curves = {}
            for a in alphas:
                sub = ga[ga["system.alpha"] == a]
                if sub.empty:
                    continue
                cp = checkpoints[checkpoints["id"].isin(sub["id"])]
                wide = cp.pivot_table(index="id", columns="t", values="average_reward")
                wide = wide.dropna(axis=1)
                curves[float(a)] = (np.asarray(wide.columns, float), wide.to_numpy(float),
                                    float(sub["optimal_gain"].iloc[0]))
            if len(curves) < 2:
                continue
            written += plots.save_figure(
                plots.sweep_reward_plot(curves, algorithm=str(algorithm)),
                out / f"sweep_alpha_reward_{_slug(str(algorithm))}_{slug}")
    return written
