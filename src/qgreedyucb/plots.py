"""Figures. Every function draws estimates it is given (no statistics here) on ``ax``, or on
a new :class:`matplotlib.figure.Figure` when ``ax`` is None, and returns the axes, as
rliable's plotting functions do. Nothing here touches pyplot or the global backend.

Data contract: a *band* is ``(t, mean, low, high)``, four arrays of the same length (a
learning curve with its pointwise confidence interval); ``curves`` maps a label to a band.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from .io import atomic_path

if TYPE_CHECKING:
    from matplotlib.axes import Axes

    from .solve.tradeoff import ThresholdPoint, Vertex

Band = tuple[Any, Any, Any, Any]


def new_figure(size: tuple[float, float] = (6.0, 4.2)) -> Any:
    """A new figure with constrained layout that belongs to no pyplot state (closed by
    garbage collection), on an Agg canvas: its layout, its checks and its draws share one
    renderer and so the measured sizes of its texts."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=size, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def new_axes(size: tuple[float, float] = (6.0, 4.2)) -> Axes:
    """Axes on a :func:`new_figure`."""
    return new_figure(size).add_subplot()


def _axes(ax: Axes | None) -> Axes:
    return new_axes() if ax is None else ax


def _figure(ax: Axes) -> Any:
    fig = ax.get_figure(root=True)
    if fig is None:
        raise ValueError("ax: these axes belong to no figure")
    return fig


# The toolkit's figures are one axes each, laid out by fixed margins (inches: left, bottom,
# right, top; the top's first value without a title, the second with one): constrained
# layout's two measuring passes cost more than drawing the figure. What is drawn is then
# checked to lie on the canvas; where it does not, the figure is laid out by its own engine.
MARGINS = (0.88, 0.56, 0.16, (0.12, 0.36))
SUPERSCRIPT = str.maketrans("0123456789-", "⁰¹²³⁴⁵⁶⁷⁸⁹⁻")


def plain_label(label: str) -> str:
    """A log axis's mathtext tick label as plain text: ``$\\mathdefault{10^{-3}}$`` is
    ``10⁻³``, ``$\\mathdefault{2\\times10^{4}}$`` is ``2×10⁴``; anything else as it is."""
    head, tail = "$\\mathdefault{", "}$"
    if not (label.startswith(head) and label.endswith(tail)):
        return label
    import re

    text = label[len(head) : -len(tail)].replace("\\times", "×")
    text = re.sub(r"\^\{(-?\d+)\}", lambda m: m.group(1).translate(SUPERSCRIPT), text)
    return text.replace("-", "−")


def _plain_log_labels(fig: Any) -> None:
    """Log and symlog axes labelled in plain text, not mathtext (parsing mathtext was a
    fifth of a figure's time): matplotlib's own log formatter, its output rewritten."""
    from matplotlib.ticker import LogFormatterSciNotation

    class Plain(LogFormatterSciNotation):
        def __call__(self, x: float, pos: int | None = None) -> str:
            return plain_label(super().__call__(x, pos))

    for ax in fig.axes:
        for axis in (ax.xaxis, ax.yaxis):
            for get, set_ in (
                (axis.get_major_formatter, axis.set_major_formatter),
                (axis.get_minor_formatter, axis.set_minor_formatter),
            ):
                f = get()
                if type(f) is LogFormatterSciNotation:
                    base, linthresh = getattr(f, "_base"), getattr(f, "_linthresh")  # noqa: B009
                    set_(Plain(base, f.labelOnlyBase, f.minor_thresholds, linthresh))


def _fixed_margins(fig: Any) -> Any:
    """Lay a constrained figure of one subplot out by :data:`MARGINS`, with no layout
    engine (a figure with one is drawn twice a save); its engine, to go back to, or None
    where the figure is left to its own engine."""
    from matplotlib.layout_engine import ConstrainedLayoutEngine

    engine = fig.get_layout_engine()
    if not isinstance(engine, ConstrainedLayoutEngine) or len(fig.axes) != 1:
        return None
    (ax,) = fig.axes
    if ax.get_subplotspec() is None or not _unset_layout(fig):
        return None
    width, height = fig.get_size_inches()
    left, bottom, right, (top, titled) = MARGINS
    top = titled if ax.get_title() else top
    ax.set_position(
        (left / width, bottom / height, 1 - (left + right) / width, 1 - (bottom + top) / height)
    )
    ax.set_in_layout(True)  # set_position took it out of the engine's layout: put it back
    return engine


def _unset_layout(fig: Any) -> bool:
    """Remove the layout engine of ``fig`` (False where matplotlib's settings put one
    back: ``figure.autolayout`` or ``figure.constrained_layout.use``)."""
    engine = fig.get_layout_engine()
    fig.set_layout_engine(None)
    if fig.get_layout_engine() is None:
        return True
    fig.set_layout_engine(engine)
    return False


def on_canvas(fig: Any) -> bool:
    """Whether everything drawn on ``fig`` lies on its canvas (to a point)."""
    box = fig.get_tightbbox()
    w, h = fig.get_size_inches()
    slack = 1 / 72
    return bool(
        box.x0 >= -slack and box.y0 >= -slack and box.x1 <= w + slack and box.y1 <= h + slack
    )


def save(ax: Axes, path: str | os.PathLike[str], dpi: int = 130) -> Path:
    """Write the figure of ``ax`` atomically; the format follows the file's extension.

    A constrained figure of one subplot is drawn with fixed margins (:data:`MARGINS`) and
    checked to lie on the canvas (:func:`on_canvas`), laid out by constrained layout where
    it does not; log axes get plain-text labels (:func:`plain_label`). The figure is drawn
    at ``dpi`` (and keeps it), so that its checks measure with the renderer that drew it."""
    path = Path(path)
    fig = _figure(ax)
    fmt = path.suffix.lstrip(".").lower() or None
    fig.set_dpi(dpi)
    _plain_log_labels(fig)
    engine = _fixed_margins(fig)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=dpi, format=fmt)
        if engine is not None and not on_canvas(fig):
            fig.set_layout_engine(engine)
            engine = None
            fig.savefig(tmp, dpi=dpi, format=fmt)
    if engine is not None:
        fig.set_layout_engine(engine)
    return path


def save_figure(ax: Axes, stem: str | os.PathLike[str]) -> list[Path]:
    """Save the figure of ``ax`` as ``stem.png`` and ``stem.svg`` (atomically); the SVG
    keeps the PNG's layout, drawn once with no layout engine."""
    stem = Path(stem)
    # labels hold dots: build the names by hand, not with with_suffix
    paths = [save(ax, stem.parent / (stem.name + ".png"))]
    fig = _figure(ax)
    engine = fig.get_layout_engine()
    if not _unset_layout(fig):
        fig.set_layout_engine("none")
    try:
        paths.append(save(ax, stem.parent / (stem.name + ".svg")))
    finally:
        fig.set_layout_engine(engine)
    return paths


def tradeoff_plot(
    vertices: Sequence[Vertex],
    points: Sequence[ThresholdPoint] = (),
    *,
    title: str | None = None,
    marked: Sequence[tuple[str, float, float]] = (),
    ax: Axes | None = None,
) -> Axes:
    """The delay-power plane (paper Fig. 2): threshold policies and the optimal curve.

    Args:
        vertices: corners of the optimal curve (from :func:`tradeoff_curve`).
        points: threshold policies' (power, cost), drawn as ``o`` markers.
        title: the title (e.g. :meth:`QueueSystem.title`).
        marked: extra labelled points ``(label, power, delay)``, e.g. a learner's policy.
        ax: axes to draw on.
    """
    ax = _axes(ax)
    if points:
        ax.plot(
            [p.power for p in points],
            [p.cost for p in points],
            "o",
            mfc="none",
            color="0.45",
            ms=5,
            label="threshold policies",
        )
    ax.plot(
        [v.power for v in vertices],
        [v.cost for v in vertices],
        "-",
        color="C3",
        lw=2,
        marker="s",
        ms=4,
        label="optimal trade-off",
    )
    for label, power, delay in marked:
        ax.plot([power], [delay], "*", ms=12, label=label)
    ax.set_xlabel("average power")
    ax.set_ylabel("average delay (slots)")
    if title:
        ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend()
    return ax


def curves_plot(
    curves: Mapping[str, Band],
    *,
    xlabel: str = "time slot t",
    ylabel: str = "",
    logx: bool = True,
    symlogy: bool = False,
    title: str | None = None,
    ax: Axes | None = None,
) -> Axes:
    """One line per label with its shaded band."""
    ax = _axes(ax)
    for i, (label, (t, mean, low, high)) in enumerate(curves.items()):
        ax.plot(t, mean, color=f"C{i}", label=label)
        ax.fill_between(t, low, high, color=f"C{i}", alpha=0.25, lw=0)
    if logx:
        ax.set_xscale("log")
    if symlogy:
        ax.set_yscale("symlog", linthresh=1.0)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    if title:
        ax.set_title(title)
    ax.grid(alpha=0.3)
    if curves:
        ax.legend(fontsize=8)
    return ax


def average_reward_plot(
    curves: Mapping[str, Band],
    *,
    optimal_gain: float | None = None,
    title: str | None = None,
    ax: Axes | None = None,
) -> Axes:
    """Running average reward against time (log axis) per learner, and the exact optimal gain
    (paper Fig. 4)."""
    ax = curves_plot(curves, ylabel="average reward", title=title, ax=ax)
    if optimal_gain is not None:
        ax.axhline(optimal_gain, color="k", ls="--", lw=1, label=f"optimal (PI) {optimal_gain:.4f}")
        ax.set_ylim(optimal_gain * 1.6, optimal_gain * 0.9)
        ax.legend(fontsize=8)
    return ax


def regret_plot(
    curves: Mapping[str, Band],
    *,
    loglog: bool = False,
    ylabel: str = "cumulative regret",
    title: str | None = None,
    ax: Axes | None = None,
) -> Axes:
    """Cumulative regret against time per learner; linear axes (paper Fig. 5) or log-log."""
    return curves_plot(curves, ylabel=ylabel, logx=loglog, symlogy=loglog, title=title, ax=ax)


def phase_plot(
    curves: Mapping[str, Band],
    phases: Sequence[Mapping[str, Any]],
    *,
    title: str | None = None,
    ax: Axes | None = None,
) -> Axes:
    """Traffic in phases: one band per label (the average reward since the phase began),
    each phase shaded and its optimal gain drawn as a dashed segment."""
    ax = _axes(ax)
    for i, p in enumerate(phases):
        start, end = p["start"], p["start"] + p["steps"]
        if i % 2:
            ax.axvspan(start, end, color="0.92", lw=0)
        ax.hlines(
            p["optimal_gain"],
            start,
            end,
            colors="k",
            linestyles="--",
            lw=1,
            label="phase optimum" if i == 0 else "_nolegend_",
        )
        ax.annotate(
            f"α = {p['alpha']:g}",
            (start, p["optimal_gain"]),
            textcoords="offset points",
            xytext=(4, 4),
            fontsize=8,
        )
    import numpy as np

    boundaries = [p["start"] for p in phases[1:]]
    for i, (label, band) in enumerate(curves.items()):
        t, mean, low, high = (np.asarray(x, dtype=float) for x in band)
        cut = np.flatnonzero(np.isin(t, boundaries)) + 1  # no line across a change
        t, mean, low, high = (np.insert(x, cut, np.nan) for x in (t, mean, low, high))
        ax.plot(t, mean, color=f"C{i}", lw=1, label=label)
        ax.fill_between(t, low, high, color=f"C{i}", alpha=0.2, lw=0)
    gains = [p["optimal_gain"] for p in phases]
    ax.set_ylim(min(gains) - 1.5, max(gains) + 0.8)
    ax.set_xlabel("time slot t")
    ax.set_ylabel("average reward since the phase began")
    if title:
        ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=2, loc="lower left")
    return ax


def policy_plot(
    policies: Mapping[str, Sequence[int]],
    *,
    optimal_policy: Sequence[int] | None = None,
    title: str | None = None,
    ax: Axes | None = None,
) -> Axes:
    """Policies as staircases beside the exact optimum (paper Fig. 3); ``policies`` maps a
    label (e.g. "qgreedyucb: 4/5 seeds") to a policy, drawn slightly offset."""
    import numpy as np

    ax = _axes(ax)
    if optimal_policy is not None:
        ax.step(
            np.arange(len(optimal_policy)),
            optimal_policy,
            where="mid",
            color="k",
            lw=4,
            alpha=0.35,
            label="policy iteration (exact)",
        )
    for i, (label, policy) in enumerate(policies.items()):
        ax.step(
            np.arange(len(policy)),
            np.asarray(policy) + 0.04 * (i + 1),
            where="mid",
            color=f"C{i}",
            label=label,
        )
    ax.set_xlabel("queue length q")
    ax.set_ylabel("packets sent c(q)")
    if title:
        ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return ax


def sweep_policy_plot(
    policies: Mapping[float, Sequence[int]], *, parameter: str = "α", ax: Axes | None = None
) -> Axes:
    """Optimal policies for each value of a swept parameter (paper Fig. 6a)."""
    return policy_plot({f"{parameter} = {v:g}": p for v, p in sorted(policies.items())}, ax=ax)


def sweep_reward_plot(
    curves: Mapping[float, tuple[Any, Any, Any, Any, float]],
    *,
    parameter: str = "α",
    algorithm: str = "qgreedyucb",
    ax: Axes | None = None,
) -> Axes:
    """Average reward curves of one learner for each value of a swept parameter, with each
    exact optimal gain dashed (paper Fig. 6b). ``curves[value] = (t, mean, low, high, g*)``."""
    ordered = sorted(curves.items())
    ax = curves_plot(
        {f"{parameter} = {v:g} (g* = {c[4]:.3f})": c[:4] for v, c in ordered},
        ylabel=f"average reward of {algorithm}",
        ax=ax,
    )
    for i, (_, c) in enumerate(ordered):
        ax.axhline(c[4], color=f"C{i}", ls="--", lw=0.8)
    return ax


def history_plot(
    numbers: Sequence[int],
    values: Sequence[float],
    pruned: Sequence[tuple[int, float]] = (),
    *,
    ylabel: str = "objective",
    title: str | None = None,
    ax: Axes | None = None,
) -> Axes:
    """A tuning study's history: each complete trial's value, the best so far, and each
    pruned trial at the value it was stopped at (log scale)."""
    ax = _axes(ax)
    if pruned:
        at, value = zip(*pruned, strict=True)
        ax.scatter(at, value, s=10, color="0.7", label="pruned (value then)")
    ax.scatter(numbers, values, s=14, color="C0", label="complete")
    best = [min(values[: i + 1]) for i in range(len(values))]
    ax.step(numbers, best, where="post", color="C3", label="best so far")
    ax.set_yscale("log")
    ax.set_xlabel("trial")
    ax.set_ylabel(ylabel)
    if title:
        ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return ax


def importance_plot(
    importances: Mapping[str, float], *, title: str | None = None, ax: Axes | None = None
) -> Axes:
    """Parameter importances as horizontal bars, the largest on top."""
    ax = _axes(ax)
    names = list(importances)[::-1]
    ax.barh(names, [importances[n] for n in names], color="C0")
    ax.set_xlabel("importance (share of the objective's variance)")
    if title:
        ax.set_title(title)
    ax.grid(alpha=0.3, axis="x")
    return ax
