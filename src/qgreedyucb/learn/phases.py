"""Traffic that changes: a run's arrival rate follows phases.

A schedule is a list of phases ``(alpha, steps)``, written ``"0.3:3e6,0.5:3e6,0.4:3e6"`` on
the command line (``--alpha-schedule``, in place of ``--alpha``) and as
``alpha_schedule = [[0.3, 3e6], [0.5, 3e6], [0.4, 3e6]]`` in an experiment file's
``[system]`` table. Each phase is the same queue with its own alpha, a :class:`TabularMDP` of
the same states and actions; the runner switches the loop's arrays at the phase boundaries
(chunk boundaries: the learner's state is kept) and solves each phase's optimum once.

A phase's reward uses that phase's alpha in the delay term, ``-(q/(alpha M) + lam e(c))``,
so the reward stays the true delay (Little's law) in every phase. The coupled regret follows
the phase-wise optimal policy on the same arrivals; ``recovered_after`` is how long after a
phase begins the learner's greedy policy becomes the phase's optimum and stays so to the
phase's end.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any

from ..errors import QGreedyUCBError

if TYPE_CHECKING:
    from ..mdp import TabularMDP
    from ..system import QueueSystem

MAX_PHASES = 10_000


@dataclass(frozen=True, eq=False)
class Phase:
    """One phase of a run: its system, its length and what it is called."""

    mdp: TabularMDP
    steps: int
    alpha: float


def _phase_error(i: int, text: str) -> QGreedyUCBError:
    return QGreedyUCBError(f"alpha_schedule: phase {i + 1}: {text}")


def check_phase(i: int, alpha: Any, steps: Any) -> tuple[float, int]:
    """One phase as ``(alpha, steps)``, or a one-line error naming it and its value."""
    if isinstance(alpha, bool) or not isinstance(alpha, int | float) or not (
            math.isfinite(alpha) and 0.0 < alpha <= 1.0):
        raise _phase_error(i, f"alpha={alpha!r}: must lie in (0, 1]")
    if isinstance(steps, bool) or not isinstance(steps, int | float) or not (
            math.isfinite(steps) and float(steps).is_integer() and steps >= 1):
        raise _phase_error(i, f"steps={steps!r}: must be a whole number >= 1")
    return float(alpha), int(steps)


def parse_schedule(value: Any) -> list[tuple[float, int]]:
    """A schedule from its text (``"0.3:3e6,0.5:3e6"``) or a list of ``[alpha, steps]``
    pairs (or ``{alpha=..., steps=...}`` tables), checked phase by phase."""
    phases: list[tuple[float, int]] = []
    if isinstance(value, str):
        parts = [p.strip() for p in value.split(",")]
        if not value.strip() or not parts:
            raise QGreedyUCBError(f"alpha_schedule={value!r}: give phases alpha:steps "
                                  "separated by commas, e.g. 0.3:3e6,0.5:3e6")
        for i, part in enumerate(parts):
            head, sep, tail = part.partition(":")
            if not sep:
                raise _phase_error(i, f"{part!r}: must be alpha:steps, e.g. 0.3:3e6")
            try:
                alpha, steps = float(head), float(tail)
            except ValueError:
                raise _phase_error(i, f"{part!r}: alpha and steps must be numbers, e.g. "
                                      "0.3:3e6") from None
            phases.append(check_phase(i, alpha, steps))
    elif isinstance(value, list | tuple) and value:
        for i, item in enumerate(value):
            if isinstance(item, dict):
                unknown = sorted(set(item) - {"alpha", "steps"})
                if unknown or set(item) != {"alpha", "steps"}:
                    raise _phase_error(i, f"{item!r}: a phase has exactly the keys alpha "
                                          "and steps")
                phases.append(check_phase(i, item["alpha"], item["steps"]))
            elif isinstance(item, list | tuple) and len(item) == 2:
                phases.append(check_phase(i, item[0], item[1]))
            else:
                raise _phase_error(i, f"{item!r}: must be [alpha, steps]")
    else:
        raise QGreedyUCBError(f"alpha_schedule={value!r}: must be a list of [alpha, steps] "
                              "phases or a string like '0.3:3e6,0.5:3e6'")
    if len(phases) > MAX_PHASES:
        raise QGreedyUCBError(f"alpha_schedule: {len(phases)} phases; allowed: at most "
                              f"{MAX_PHASES}")
    return phases


def schedule_text(phases: list[tuple[float, int]]) -> str:
    """The schedule as it is written on the command line."""
    return ",".join(f"{a:g}:{n:g}" for a, n in phases)


def build_phases(system: QueueSystem, schedule: list[tuple[float, int]]) -> list[Phase]:
    """The phases of ``system`` under ``schedule`` (each the system with the phase's alpha;
    an alpha the system refuses is reported with its phase)."""
    out = []
    for i, (alpha, steps) in enumerate(schedule):
        try:
            mdp = replace(system, alpha=alpha).mdp()
        except QGreedyUCBError as exc:
            raise _phase_error(i, str(exc)) from None
        out.append(Phase(mdp, steps, alpha))
    return out


def check_steps(steps: int, schedule: list[tuple[float, int]]) -> None:
    """Refuse a run shorter than its schedule (a longer one stays in the last phase)."""
    total = sum(n for _, n in schedule)
    if steps < total:
        raise QGreedyUCBError(f"steps={steps!r}: shorter than the alpha_schedule "
                              f"({total:,} steps in {len(schedule)} phases); allowed: steps "
                              f">= {total}")
