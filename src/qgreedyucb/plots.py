"""Figures. Every function takes ``ax=None`` (a new figure) and returns the axes."""

from __future__ import annotations

import os
from collections.abc import Sequence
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
