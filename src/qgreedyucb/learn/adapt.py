"""Adapting to traffic that changes: one setting ``adapt`` of the existing learners.

``adapt = "none"`` is the learner as it is. The other values wrap the learner's own kernels
(no copy of a learner):

- ``window``, forgetting. The model-free learners cap every visit count at ``window``, so
  their step sizes stay at least ``phi / (window + 1 + theta)`` and Q-greedyUCB's bonus stops
  shrinking there; Q-greedyUCB's running minimum Q-hat, which could never rise, relaxes
  toward Q by ``1 / window`` of the gap at each visit. ``certainty`` discounts its counts of
  the arrivals by ``1 - 1 / window`` a slot (a window of about ``window`` slots) and re-plans
  whenever its estimate has moved by more than its ``moved`` setting.
- ``restart``, a change detector. The arrivals are observable from (s, a, s') (the outcome of
  the slot); a two-sided CUSUM (Page 1954) on the arrival indicator x_t watches them: after
  ``detector_warmup`` slots it fixes the reference rate p0 (their mean) and accumulates
  ``S+ <- max(0, S+ + x - p0 - shift/2)``, ``S- <- max(0, S- + p0 - x - shift/2)``; an alarm
  is ``S+`` or ``S-`` above ``detector_threshold``. On an alarm the model-free learners reset
  every visit count and their clock (so step sizes and bonuses start again) and Q-greedyUCB
  sets Q-hat back to its start, 0, optimistic (Q itself is kept, a warm start: one visit
  brings a pair's Q-hat back near its value); ``certainty`` forgets its counts and
  re-plans as its new estimate moves. The detector then warms up again.

Defaults: ``shift = 0.1``, ``threshold = 50``, ``warmup = 10**4``: on the paper's arrival
rates the alarm comes about ``threshold / (|change| - shift / 2)`` slots after a change (a
few hundred to a thousand slots for changes of 0.1 to 0.2), and the false-alarm rate on a
stationary stream is below 1e-8 per slot (measured: :func:`simulate_detector`,
``tests/test_adapt.py``).
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any

import numpy as np
from numba import njit

from ..caches import process_cache
from ..errors import QGreedyUCBError
from .common import Settings, check_positive, check_unit, ix, setting
from .rng import seed_streams, uniform

ADAPT_RULES = ("none", "window", "restart")
# work[1][...] of an adaptive learner: the detector's state
SEEN_SLOTS, WARM_SUM, REFERENCE_RATE, UP, DOWN, ALARMS, LAST_ALARM = range(7)
STATE_SIZE = 7


def _check_count(name: str, value: Any) -> None:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1:
        raise QGreedyUCBError(f"{name}={value!r}: must be a whole number >= 1")


_RESTART = ("adapt", ("restart",))  # the detector's settings (setting's needs=)


@dataclass(frozen=True)
class AdaptSettings(Settings):
    """How a learner adapts to changing traffic (see the module text). In files and JSON
    these sit beside the learner's settings, and only when ``adapt`` is not ``"none"``."""

    adapt: str = setting(
        "none",
        "adapt to changing traffic: 'window' (forget) or 'restart' (on a detected change)",
        choices=ADAPT_RULES,
    )
    window: int = setting(
        10_000,
        "adapt='window': the visit-count cap and the forgetting horizon in slots, >= 1",
        needs=("adapt", ("window",)),
    )
    detector_shift: float = setting(
        0.1,
        "adapt='restart': the change of the arrival probability the CUSUM looks for, in (0, 1]",
        needs=_RESTART,
    )
    detector_threshold: float = setting(
        50.0,
        "adapt='restart': CUSUM alarm threshold, > 0 (larger: fewer false alarms, later alarms)",
        needs=_RESTART,
    )
    detector_warmup: int = setting(
        10_000,
        "adapt='restart': slots that fix the reference "
        "arrival rate after a start or an alarm, >= 1",
        needs=_RESTART,
    )

    def validate(self) -> None:
        _check_count("window", self.window)
        check_unit("detector_shift", self.detector_shift, open_low=True)
        check_positive("detector_threshold", self.detector_threshold)
        _check_count("detector_warmup", self.detector_warmup)


ADAPT_KEYS = tuple(f.name for f in fields(AdaptSettings))
ADAPT, WINDOW, SHIFT, THRESHOLD, WARMUP = AdaptSettings.index(*ADAPT_KEYS)


def check_without_budget(adapt: Any, budget: Any) -> None:
    """Refuse an adaptation together with a power budget (the constrained forms do not adapt
    yet): the one check that run plans and learner configurations share."""
    if adapt is not None and budget is not None:
        raise QGreedyUCBError(
            "adapt: a learner under a power budget cannot adapt yet; allowed: "
            "adapt='none' with power_budget"
        )


def split_adapt(values: dict[str, Any]) -> tuple[dict[str, Any], dict[str, Any] | None]:
    """A learner's settings and its adapt settings (None when it does not adapt)."""
    adapt = {k: v for k, v in values.items() if k in ADAPT_KEYS}
    rest = {k: v for k, v in values.items() if k not in ADAPT_KEYS}
    if adapt.get("adapt", "none") == "none":
        extra = sorted(k for k in adapt if k != "adapt")
        if extra:
            raise QGreedyUCBError(
                f"{extra[0]}={adapt[extra[0]]!r}: an adapt setting needs "
                "adapt='window' or adapt='restart'"
            )
        return rest, None
    return rest, adapt


@njit(inline="always")
def detect(x, t, st, shift, threshold, warmup):
    """One slot of the two-sided CUSUM on the arrival indicator ``x`` (0 or 1); True on an
    alarm (the detector then starts a new warm-up)."""
    n = st[SEEN_SLOTS] + 1.0
    st[SEEN_SLOTS] = n
    alarm = False
    if n <= warmup:
        st[WARM_SUM] += x
        if n == warmup:
            st[REFERENCE_RATE] = st[WARM_SUM] / warmup
    else:
        p0 = st[REFERENCE_RATE]
        half = 0.5 * shift
        up = st[UP] + x - p0 - half
        if up < 0.0:
            up = 0.0
        down = st[DOWN] + p0 - x - half
        if down < 0.0:
            down = 0.0
        st[UP] = up
        st[DOWN] = down
        if up > threshold or down > threshold:
            alarm = True
            st[ALARMS] += 1.0
            st[LAST_ALARM] = t
            st[SEEN_SLOTS] = 0.0
            st[WARM_SUM] = 0.0
            st[UP] = 0.0
            st[DOWN] = 0.0
    return alarm


@njit
def _detector_stream(p_before, p_after, change_at, steps, shift, threshold, warmup, rng):
    st = np.zeros(STATE_SIZE)
    first_after = -1
    alarms_before = 0
    for t in range(1, steps + 1):
        p = p_before if t <= change_at else p_after
        x = 1.0 if uniform(rng) < p else 0.0
        if detect(x, t, st, shift, threshold, warmup):
            if t <= change_at:
                alarms_before += 1
            elif first_after < 0:
                first_after = t
    return alarms_before, first_after, int(st[ALARMS])


def simulate_detector(
    p_before: float,
    p_after: float,
    change_at: int,
    steps: int,
    seed: int = 0,
    settings: AdaptSettings | None = None,
) -> dict[str, Any]:
    """The detector alone on a Bernoulli arrival stream that changes from ``p_before`` to
    ``p_after`` after slot ``change_at`` (``change_at >= steps``: a stationary stream).

    Returns:
        ``false_alarms`` (alarms up to the change), ``delay`` (slots from the change to the
        first alarm after it, None if none) and ``alarms`` (all of them).
    """
    s = settings if settings is not None else AdaptSettings(adapt="restart")
    rng = seed_streams(seed, 1)[0]
    before, first, total = _detector_stream(
        float(p_before),
        float(p_after),
        int(change_at),
        int(steps),
        s.detector_shift,
        s.detector_threshold,
        float(s.detector_warmup),
        rng,
    )
    return {
        "false_alarms": int(before),
        "alarms": int(total),
        "delay": None if first < 0 else int(first - change_at),
    }


@njit(inline="always")
def _scale(seen, keep):
    """Outcome counts times ``keep`` (0: forgotten)."""
    for k in range(seen.shape[0]):
        seen[k] *= keep


@njit(inline="always")
def _forget_all(counts, Q, table, scalars, table_start):
    """A model-free learner restarted: no counts, its tables at their start value."""
    for i in range(counts.shape[0]):
        for j in range(counts.shape[1]):
            counts[i, j] = 0
            Q[i, j] = table_start
            table[i, j] = table_start
    for i in range(scalars.shape[0]):
        scalars[i] = 0.0


@process_cache
def adaptive_kernels(
    act: Any, update: Any, offset: int, relax_table: bool, seen_index: int, table_start: float = 0.0
) -> tuple[Any, Any]:
    """The adaptive form of a learner's ``act`` and ``update``: its own kernels on its own
    ``work`` (``work[0]``), plus the forgetting or the detector (state ``work[1]``; the adapt
    parameters start at ``offset``). ``relax_table``: the learner acts on a running minimum
    in ``table`` (Q-greedyUCB), which a restart sets back to its start value
    ``table_start``; ``seen_index``: the position of the outcome counts in the learner's
    ``work`` for a learner that counts outcomes (``certainty``), else -1."""
    mode_, window_ = offset + ADAPT, offset + WINDOW
    shift_, threshold_, warmup_ = offset + SHIFT, offset + THRESHOLD, offset + WARMUP
    counts_outcomes = seen_index >= 0
    seen_at = seen_index if counts_outcomes else 0

    # A restarted model-free learner starts its clock again too (Q-greedyUCB's bonus reads
    # the step t); certainty keeps the run's clock (it schedules plans by it).
    restart_clock = not counts_outcomes

    @njit(inline="always")
    def adaptive_act(s, t, Q, table, counts, scalars, valid, n_valid, params, work, rng):
        if restart_clock:
            t = t - int(work[1][LAST_ALARM])
        return act(s, t, Q, table, counts, scalars, valid, n_valid, params, work[0], rng)

    @njit(inline="always")
    def adaptive_update(
        s, a, outcome, r, s_next, t, Q, table, counts, scalars, valid, n_valid, params, work, rng
    ):
        base, st = work[0], work[1]
        mode = params[mode_]
        window = params[window_]
        if mode == 1.0 and counts_outcomes:
            _scale(base[seen_at], 1.0 - 1.0 / window)
        clock = t - int(st[LAST_ALARM]) if restart_clock else t
        update(
            s,
            a,
            outcome,
            r,
            s_next,
            clock,
            Q,
            table,
            counts,
            scalars,
            valid,
            n_valid,
            params,
            base,
            rng,
        )
        if mode == 1.0:
            if counts[ix(s), ix(a)] > window:
                counts[ix(s), ix(a)] = int(window)
            if relax_table and table[ix(s), ix(a)] < Q[ix(s), ix(a)]:
                table[ix(s), ix(a)] += (Q[ix(s), ix(a)] - table[ix(s), ix(a)]) / window
        elif mode == 2.0:
            x = 1.0 if outcome > 0 else 0.0
            if detect(x, t, st, params[shift_], params[threshold_], params[warmup_]):
                if counts_outcomes:
                    base[seen_at][:] = 0.0
                else:
                    _forget_all(counts, Q, table, scalars, table_start)

    return adaptive_act, adaptive_update
