"""Traffic that changes: a run's arrival rate follows phases.

A schedule is a list of phases ``(alpha, steps)``, written ``"0.3:3e6,0.5:3e6,0.4:3e6"`` on
the command line (``--alpha-schedule``, in place of ``--alpha``) and as
``alpha_schedule = [[0.3, 3e6], [0.5, 3e6], [0.4, 3e6]]`` in an experiment file's
``[system]`` table. Each phase is the same queue with its own alpha, a :class:`TabularMDP` of
the same states and actions; the runner switches the loop's arrays at the phase boundaries
(chunk boundaries: the learner's state is kept) and solves each phase's optimum once.

Under a power budget (``learn --power-budget``) the budget may change by phase too:
``"0.3:3e6:6,0.5:3e6:7"`` (alpha:steps:budget) or ``[alpha, steps, power_budget]``; each
phase is then scored against its own P1 optimum.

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
    """One phase of a run: its system, its length, its alpha and (when the budget changes
    too) its power budget."""

    mdp: TabularMDP
    steps: int
    alpha: float
    power_budget: float | None = None


def _phase_error(i: int, text: str) -> QGreedyUCBError:
    return QGreedyUCBError(f"alpha_schedule: phase {i + 1}: {text}")


def check_phase(i: int, alpha: Any, steps: Any, budget: Any = None) -> tuple[Any, ...]:
    """One phase as ``(alpha, steps)`` or ``(alpha, steps, power_budget)``, or a one-line
    error naming it and its value."""
    if (
        isinstance(alpha, bool)
        or not isinstance(alpha, int | float)
        or not (math.isfinite(alpha) and 0.0 < alpha <= 1.0)
    ):
        raise _phase_error(i, f"alpha={alpha!r}: must lie in (0, 1]")
    if (
        isinstance(steps, bool)
        or not isinstance(steps, int | float)
        or not (math.isfinite(steps) and float(steps).is_integer() and steps >= 1)
    ):
        raise _phase_error(i, f"steps={steps!r}: must be a whole number >= 1")
    if budget is None:
        return float(alpha), int(steps)
    if (
        isinstance(budget, bool)
        or not isinstance(budget, int | float)
        or not (math.isfinite(budget) and budget >= 0)
    ):
        raise _phase_error(i, f"power_budget={budget!r}: must be a finite number >= 0")
    return float(alpha), int(steps), float(budget)


def parse_schedule(value: Any) -> list[tuple[Any, ...]]:
    """A schedule from its text (``"0.3:3e6,0.5:3e6"``, or ``alpha:steps:budget`` phases
    under a power budget that changes too) or a list of ``[alpha, steps]`` (``[alpha, steps,
    power_budget]``) phases or ``{alpha=..., steps=..., power_budget=...}`` tables, checked
    phase by phase. Either every phase has a budget or none has."""
    phases: list[tuple[Any, ...]] = []
    if isinstance(value, str):
        parts = [p.strip() for p in value.split(",")]
        if not value.strip() or not parts:
            raise QGreedyUCBError(
                f"alpha_schedule={value!r}: give phases alpha:steps "
                "separated by commas, e.g. 0.3:3e6,0.5:3e6"
            )
        for i, part in enumerate(parts):
            fields_ = part.split(":")
            if len(fields_) not in (2, 3):
                raise _phase_error(
                    i, f"{part!r}: must be alpha:steps (or alpha:steps:power_budget), e.g. 0.3:3e6"
                )
            try:
                numbers = [float(x) for x in fields_]
            except ValueError:
                raise _phase_error(
                    i, f"{part!r}: alpha and steps must be numbers, e.g. 0.3:3e6"
                ) from None
            phases.append(check_phase(i, *numbers))
    elif isinstance(value, list | tuple) and value:
        for i, item in enumerate(value):
            if isinstance(item, dict):
                keys = set(item)
                if not {"alpha", "steps"} <= keys <= {"alpha", "steps", "power_budget"}:
                    raise _phase_error(
                        i, f"{item!r}: a phase has the keys alpha and steps (and power_budget)"
                    )
                phases.append(
                    check_phase(i, item["alpha"], item["steps"], item.get("power_budget"))
                )
            elif isinstance(item, list | tuple) and len(item) in (2, 3):
                phases.append(check_phase(i, *item))
            else:
                raise _phase_error(
                    i, f"{item!r}: must be [alpha, steps] or [alpha, steps, power_budget]"
                )
    else:
        raise QGreedyUCBError(
            f"alpha_schedule={value!r}: must be a list of [alpha, steps] "
            "phases or a string like '0.3:3e6,0.5:3e6'"
        )
    if len(phases) > MAX_PHASES:
        raise QGreedyUCBError(
            f"alpha_schedule: {len(phases)} phases; allowed: at most {MAX_PHASES}"
        )
    if len({len(p) for p in phases}) > 1:
        i = next(i for i, p in enumerate(phases) if len(p) != len(phases[0]))
        raise _phase_error(i, "either every phase has a power budget or none has")
    return phases


def has_budgets(schedule: list[tuple[Any, ...]] | None) -> bool:
    """Whether the schedule's phases carry power budgets."""
    return bool(schedule) and len(schedule[0]) == 3  # type: ignore[index]


def schedule_text(phases: list[tuple[Any, ...]]) -> str:
    """The schedule as it is written on the command line."""
    return ",".join(":".join(f"{x:g}" for x in p) for p in phases)


def build_phases(system: QueueSystem, schedule: list[tuple[Any, ...]]) -> list[Phase]:
    """The phases of ``system`` under ``schedule`` (each the system with the phase's alpha;
    an alpha the system refuses is reported with its phase)."""
    if system.arrivals is not None:
        raise QGreedyUCBError(
            "alpha_schedule: changes alpha, the rate of the paper's "
            "Bernoulli batches; allowed with batch (M) and alpha, not with "
            "arrivals"
        )
    out = []
    for i, phase in enumerate(schedule):
        alpha, steps = phase[0], phase[1]
        try:
            mdp = replace(system, alpha=alpha).mdp()
        except QGreedyUCBError as exc:
            raise _phase_error(i, str(exc)) from None
        out.append(Phase(mdp, steps, alpha, phase[2] if len(phase) > 2 else None))
    return out


def schedule_label(
    system: QueueSystem, schedule: list[tuple[Any, ...]], power_budget: float | None = None
) -> str:
    """The system's label with every phase's alpha, and under budgets that change by phase
    every phase's budget: ``B12-M5-C5-a0.3-0.5-0.4-lam1``, ``B12-M5-C5-a0.4-0.4-E6-7``."""
    if has_budgets(schedule):
        power_budget = schedule[0][2]
    text = system.label(power_budget)
    first = f"-a{system.label().split('-a', 1)[1].split('-', 1)[0]}-"
    text = text.replace(first, "-a" + "-".join(f"{p[0]:g}" for p in schedule) + "-", 1)
    if has_budgets(schedule):
        text = text.replace(
            f"-E{power_budget:g}", "-E" + "-".join(f"{p[2]:g}" for p in schedule), 1
        )
    return text


def schedule_steps(schedule: list[tuple[Any, ...]]) -> int:
    """The slots of all the phases."""
    return sum(int(p[1]) for p in schedule)


def check_steps(steps: int, schedule: list[tuple[Any, ...]]) -> None:
    """Refuse a run shorter than its schedule (a longer one stays in the last phase)."""
    total = schedule_steps(schedule)
    if steps < total:
        raise QGreedyUCBError(
            f"steps={steps!r}: shorter than the alpha_schedule "
            f"({total:,} steps in {len(schedule)} phases); allowed: steps "
            f">= {total}"
        )
