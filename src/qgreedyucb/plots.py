"""Figures. Every function takes ``ax=None`` (a new figure) and returns the axes."""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from matplotlib.axes import Axes

    from .solve.tradeoff import ThresholdPoint, Vertex
    from .system import QueueSystem


def _axes(ax: Axes | None, size: tuple[float, float] = (6.0, 4.2)) -> Axes:
    if ax is not None:
        return ax
    import matplotlib

    if os.environ.get("MPLBACKEND") is None:
        matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    _, new = plt.subplots(figsize=size, layout="constrained")
    return new


def save(ax: Axes, path: str | os.PathLike[str], **kwargs: Any) -> Path:
    """Write the figure of ``ax`` atomically (temporary name, then rename) and close it."""
    import matplotlib.pyplot as plt

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.tmp{path.suffix}")
    fig = ax.get_figure(root=True)
    assert fig is not None
    fig.savefig(tmp, dpi=kwargs.pop("dpi", 130), **kwargs)
    os.replace(tmp, path)
    plt.close(fig)
    return path


def tradeoff_plot(
    vertices: Sequence[Vertex],
    points: Sequence[ThresholdPoint] = (),
    *,
    system: QueueSystem | None = None,
    marked: Sequence[tuple[str, float, float]] = (),
    ax: Axes | None = None,
) -> Axes:
    """The delay-power plane (paper Fig. 2): threshold policies and the optimal curve.

    Args:
        vertices: corners of the optimal curve (from :func:`tradeoff_curve`).
        points: every threshold policy's (power, delay), drawn as ``o`` markers.
        system: used for the title.
        marked: extra labelled points ``(label, power, delay)``, e.g. a learner's policy.
        ax: axes to draw on.
    """
    ax = _axes(ax)
    if points:
        ax.plot([p.power for p in points], [p.delay for p in points], "o", mfc="none",
                color="0.45", ms=5, label="threshold policies")
    ax.plot([v.power for v in vertices], [v.delay for v in vertices], "-", color="C3", lw=2,
            marker="s", ms=4, label="optimal trade-off")
    for label, power, delay in marked:
        ax.plot([power], [delay], "*", ms=12, label=label)
    ax.set_xlabel("average power")
    ax.set_ylabel("average delay (slots)")
    if system is not None:
        ax.set_title(f"B={system.buffer}, M={system.batch}, C={system.max_tx}, "
                     f"α={system.alpha:g}")
    ax.grid(alpha=0.3)
    ax.legend()
    return ax


# --- learning curves and policies (results of experiments) -----------------------------------

def _groups(runs: Any) -> list[tuple[str, Any]]:
    """Runs per learner variant, the paper's learners first, in the registry's order."""
    from .learn.registry import ALGORITHMS

    order = list(ALGORITHMS)
    key = "variant" if "variant" in runs else "algorithm"
    groups = [(str(k), g) for k, g in runs.groupby(key, sort=False)]
    return sorted(groups, key=lambda kg: (order.index(kg[0].split("(")[0])
                                          if kg[0].split("(")[0] in order else len(order),
                                          kg[0]))


def _curves(checkpoints: Any, runs: Any, column: str) -> dict[str, tuple[Any, Any]]:
    """Per algorithm: checkpoint steps and a (seeds, T) matrix of ``column``."""
    import numpy as np

    out = {}
    for algorithm, g in _groups(runs):
        cp = checkpoints[checkpoints["id"].isin(g["id"])]
        wide = cp.pivot_table(index="id", columns="t", values=column)
        wide = wide.dropna(axis=1)
        out[str(algorithm)] = (np.asarray(wide.columns, dtype=float), wide.to_numpy(float))
    return out


def _label(algorithm: str) -> str:
    from .learn.registry import ALGORITHMS

    algo = ALGORITHMS.get(algorithm.split("(")[0])
    return algorithm if algo is None or algo.in_paper else f"{algorithm} (not in paper)"


def average_reward_plot(checkpoints: Any, runs: Any, *, optimal_gain: float | None = None,
                        title: str | None = None, ax: Axes | None = None) -> Axes:
    """Running average reward against time (log axis), mean and 95% band per algorithm, and
    the exact optimal gain (paper Fig. 4)."""
    from .experiments.aggregate import bootstrap_band

    ax = _axes(ax)
    for i, (algorithm, (t, m)) in enumerate(_curves(checkpoints, runs, "average_reward").items()):
        mean, low, high = bootstrap_band(m)
        ax.plot(t, mean, color=f"C{i}", label=f"{_label(algorithm)} ({m.shape[0]} seeds)")
        ax.fill_between(t, low, high, color=f"C{i}", alpha=0.25, lw=0)
    if optimal_gain is not None:
        ax.axhline(optimal_gain, color="k", ls="--", lw=1, label=f"optimal (PI) {optimal_gain:.4f}")
        ax.set_ylim(optimal_gain * 1.6, optimal_gain * 0.9)
    ax.set_xscale("log")
    ax.set_xlabel("time slot t")
    ax.set_ylabel("average reward")
    if title:
        ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return ax


def regret_plot(checkpoints: Any, runs: Any, *, loglog: bool = False, title: str | None = None,
                ax: Axes | None = None) -> Axes:
    """Cumulative regret ``t g* - sum of rewards`` against time, mean and 95% band per
    algorithm; linear axes (paper Fig. 5) or log-log."""
    from .experiments.aggregate import bootstrap_band

    ax = _axes(ax)
    for i, (algorithm, (t, m)) in enumerate(_curves(checkpoints, runs, "regret").items()):
        mean, low, high = bootstrap_band(m)
        ax.plot(t, mean, color=f"C{i}", label=_label(algorithm))
        ax.fill_between(t, low, high, color=f"C{i}", alpha=0.25, lw=0)
    if loglog:
        ax.set_xscale("log")
        ax.set_yscale("symlog", linthresh=1.0)
    ax.set_xlabel("time slot t")
    ax.set_ylabel("cumulative regret")
    if title:
        ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return ax


def policy_plot(runs: Any, *, optimal_policy: Sequence[int] | None = None,
                title: str | None = None, ax: Axes | None = None) -> Axes:
    """Final greedy policies beside the exact optimum, as staircases (paper Fig. 3).

    Each algorithm's most common final policy is drawn, with how many seeds ended on it.
    """
    from collections import Counter

    import numpy as np

    ax = _axes(ax)
    if optimal_policy is not None:
        q = np.arange(len(optimal_policy))
        ax.step(q, optimal_policy, where="mid", color="k", lw=4, alpha=0.35,
                label="policy iteration (exact)")
    for i, (algorithm, g) in enumerate(_groups(runs)):
        counts = Counter(tuple(p) for p in g["greedy"])
        policy, n = counts.most_common(1)[0]
        q = np.arange(len(policy))
        ax.step(q, np.asarray(policy) + 0.04 * (i + 1), where="mid", color=f"C{i}",
                label=f"{_label(str(algorithm))}: {n}/{len(g)} seeds")
    ax.set_xlabel("queue length q")
    ax.set_ylabel("packets sent c(q)")
    if title:
        ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return ax


def sweep_policy_plot(policies: Mapping[float, Sequence[int]], *, parameter: str = "α",
                      ax: Axes | None = None) -> Axes:
    """Optimal policies for each value of a swept parameter (paper Fig. 6a)."""
    import numpy as np

    ax = _axes(ax)
    for i, (value, policy) in enumerate(sorted(policies.items())):
        ax.step(np.arange(len(policy)), policy, where="mid", color=f"C{i}",
                label=f"{parameter} = {value:g}")
    ax.set_xlabel("queue length q")
    ax.set_ylabel("packets sent c(q)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return ax


def sweep_reward_plot(curves: dict[float, tuple[Any, Any, float]], *, parameter: str = "α",
                      algorithm: str = "qgreedyucb", ax: Axes | None = None) -> Axes:
    """Average reward curves of one learner for each value of a swept parameter, with each
    exact optimal gain dashed (paper Fig. 6b). ``curves[value] = (t, (seeds, T), g*)``."""
    from .experiments.aggregate import bootstrap_band

    ax = _axes(ax)
    for i, (value, (t, m, gain)) in enumerate(sorted(curves.items())):
        mean, low, high = bootstrap_band(m)
        ax.plot(t, mean, color=f"C{i}", label=f"{parameter} = {value:g} (g* = {gain:.3f})")
        ax.fill_between(t, low, high, color=f"C{i}", alpha=0.25, lw=0)
        ax.axhline(gain, color=f"C{i}", ls="--", lw=0.8)
    ax.set_xscale("log")
    ax.set_xlabel("time slot t")
    ax.set_ylabel(f"average reward of {algorithm}")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return ax


def save_figure(ax: Axes, stem: str | os.PathLike[str]) -> list[Path]:
    """Save the figure of ``ax`` as ``stem.png`` and ``stem.svg`` (atomically)."""
    import matplotlib.pyplot as plt

    stem = Path(stem)
    fig = ax.get_figure(root=True)
    assert fig is not None
    paths = []
    for suffix in (".png", ".svg"):
        path = stem.parent / (stem.name + suffix)  # labels hold dots: no with_suffix
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.stem}.tmp{suffix}")
        fig.savefig(tmp, dpi=130)
        os.replace(tmp, path)
        paths.append(path)
    plt.close(fig)
    return paths
