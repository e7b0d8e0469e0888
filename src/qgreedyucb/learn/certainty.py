"""Certainty equivalence: learn only the law of the arrivals, plan exactly with the rest.

The scheduler knows the queue update and the costs (:meth:`TabularMDP.post_decision`); it
counts the exogenous outcomes it sees (batch or not; in the general system the batch size
and the next channel and arrival states, counted per context: the current channel and
arrival state), estimates each context's law with a Dirichlet
prior (a Beta prior for the queue's two outcomes: ``prior`` pseudo-counts each, 1 = uniform),
and re-plans on its estimate: relative value iteration on the built model, inside the
compiled loop, to a span below ``tol`` (the plan's gain is then within ``tol`` of the
estimate's optimum; policy iteration would need a linear solve, which allocates). Re-planning
happens at steps 1, 2, 4, 8, ... (``schedule="doubling"``) or whenever an estimated
probability has moved by more than ``moved`` since the last plan (``schedule="moved"``; with
optimism at the doubling steps too, since the confidence ball shrinks while the estimate
stays).

``optimism="pessimistic"`` plans for the worst law within an L1 confidence ball of the
estimate (radius ``sqrt(2 ln((2**K - 2) / delta) / n)``, Weissman et al. 2003, the bound
UCRL2 uses; per pair, as a robust plan); ``"optimistic"`` for the best one. The radius is
capped so that every outcome keeps at least half its estimated probability: a law in which
an outcome cannot happen can split the queue into chains that never meet, and a plan on it
has no single gain (value iteration would not settle).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from numba import njit

from ..caches import process_cache
from .common import (
    Algorithm,
    Settings,
    check_positive,
    check_unit,
    follow_work_policy,
    ix,
    setting,
)
from .planning import MAX_SWEEPS, TAU, value_iteration

if TYPE_CHECKING:
    from ..mdp import TabularMDP

CITATION = (
    "certainty equivalence with a known post-decision map (e.g. Kumar, Varaiya 1986, "
    "Stochastic Systems, Ch. 12); the arrival law estimated from counts"
)
OPTIMISM_RULES = ("none", "pessimistic", "optimistic")
# work[...]: the learner's arrays, in this order (see workspace())
(
    SUCC,
    NEXT_REWARD,
    PROB,
    REWARD,
    RADIUS,
    H,
    W,
    ORDER,
    TMP,
    POLICY,
    SEEN,
    PLANNED,
    STATS,
    OFFSET,
) = range(14)  # OFFSET: a state's context times K, its counts' start in SEEN
NEXT_PLAN, PLANS, SWEEPS, GAIN = range(4)  # work[STATS][...]


@dataclass(frozen=True)
class CertaintySettings(Settings):
    """Settings of certainty equivalence."""

    prior: float = setting(
        1.0,
        "Dirichlet (Beta) prior count per outcome, > 0 (1: uniform)",
        search=(0.01, 10.0, "log"),
    )
    schedule: str = setting(
        "doubling",
        "when to re-plan: at steps 1, 2, 4, ... or when the estimate has moved",
        choices=("doubling", "moved"),
    )
    moved: float = setting(
        0.01,
        "schedule='moved': re-plan when an outcome's estimated "
        "probability moved by more than this, in (0, 1]",
        needs=("schedule", ("moved",)),
    )
    optimism: str = setting(
        "none",
        "plan on the estimate, or on the worst or best law in its L1 confidence ball",
        choices=OPTIMISM_RULES,
    )
    delta: float = setting(
        0.05,
        "confidence of the L1 ball of optimism, in (0, 1)",
        needs=("optimism", ("pessimistic", "optimistic")),
    )
    tol: float = setting(1e-9, "span tolerance of value iteration, > 0")

    def validate(self) -> None:
        check_positive("prior", self.prior)
        check_unit("moved", self.moved, open_low=True)
        check_unit("delta", self.delta, open_low=True, open_high=True)
        check_positive("tol", self.tol)


PRIOR, SCHEDULE, MOVED, OPTIMISM, DELTA, TOL = CertaintySettings.index(
    "prior", "schedule", "moved", "optimism", "delta", "tol"
)


def workspace(
    settings: CertaintySettings, mdp: TabularMDP, optimal_policy: np.ndarray
) -> tuple[np.ndarray, ...]:
    """What the scheduler knows (successors and rewards per outcome) and room to plan."""
    context, _ = mdp.contexts()  # refuses a system without exogenous outcomes
    S, A, K = mdp.next_state.shape
    G = int(context.max()) + 1
    first_valid = mdp.greedy(np.zeros(mdp.valid.shape))  # lowest valid action: plan 0
    stats = np.zeros(4)
    stats[NEXT_PLAN] = 1.0
    return (
        np.array(mdp.next_state, dtype=np.int64),
        np.array(mdp.next_reward),
        np.zeros((S, A, K)),
        np.zeros((S, A)),
        np.zeros((S, A)),
        np.zeros(S),
        np.zeros(S),
        np.zeros(max(S, K), dtype=np.int64),
        np.zeros(max(K, G)),
        first_valid,
        np.zeros(G * K),
        np.zeros(G * K),
        stats,
        context * K,
    )


act, policy = follow_work_policy(POLICY)


@njit(inline="always")
def plan(valid, n_valid, params, work):
    """Re-plan on the current estimate of the outcome law."""
    succ, next_reward, prob, reward, radius = (
        work[SUCC],
        work[NEXT_REWARD],
        work[PROB],
        work[REWARD],
        work[RADIUS],
    )
    seen, planned, stats, offset = work[SEEN], work[PLANNED], work[STATS], work[OFFSET]
    S, _, K = succ.shape
    prior = params[PRIOR]
    optimism = int(params[OPTIMISM])
    sign = 0 if optimism == 0 else (-1 if optimism == 1 else 1)
    widths = work[TMP]  # (max(K, G),): a width per context before planning uses it
    for g in range(seen.shape[0] // K):  # each context's law (the channel, arrival state)
        total = 0.0
        for k in range(g * K, g * K + K):
            total += seen[k]
        for k in range(g * K, g * K + K):
            planned[k] = (seen[k] + prior) / (total + K * prior)
        width = 0.0
        if sign != 0:
            width = math.sqrt(2.0 * math.log((2.0**K - 2.0) / params[DELTA]) / max(total, 1.0))
            least = 1.0
            for k in range(g * K, g * K + K):
                least = min(least, planned[k])
            width = min(width, least)  # every outcome keeps at least half its estimate
        widths[g] = width
    for s in range(S):
        base = offset[s]
        width = widths[base // K]
        for j in range(n_valid[s]):
            a = valid[s, j]
            r = 0.0
            for k in range(K):
                prob[s, a, k] = planned[base + k]
                r += planned[base + k] * next_reward[s, a, k]
            reward[s, a] = r
            radius[s, a] = width
    gain, sweeps = value_iteration(
        succ,
        prob,
        reward,
        radius,
        sign,
        False,
        valid,
        n_valid,
        work[H],
        work[W],
        work[ORDER],
        work[TMP],
        work[POLICY],
        TAU,
        params[TOL],
        MAX_SWEEPS,
    )
    stats[PLANS] += 1.0
    stats[SWEEPS] += sweeps
    stats[GAIN] = gain


@njit(inline="always")
def update(
    s, a, outcome, r, s_next, t, Q, table, counts, scalars, valid, n_valid, params, work, rng
):
    """Count the outcome seen; re-plan on the estimate when the schedule says so."""
    counts[ix(s), ix(a)] += 1
    seen, planned, stats = work[SEEN], work[PLANNED], work[STATS]
    base = work[OFFSET][ix(s)]
    seen[ix(base + outcome)] += 1.0
    due = t >= stats[NEXT_PLAN]
    if params[SCHEDULE] == 1.0 and not due:  # "moved": compare with the planned law
        K = work[SUCC].shape[2]
        prior = params[PRIOR]
        total = K * prior
        for k in range(base, base + K):
            total += seen[k]  # the context's visits, unless the counts forget
        for k in range(base, base + K):
            if abs((seen[k] + prior) / total - planned[k]) > params[MOVED]:
                due = True
    if due:
        plan(valid, n_valid, params, work)
        if params[SCHEDULE] == 0.0 or params[OPTIMISM] != 0.0:
            stats[NEXT_PLAN] = 2.0 * t  # with optimism the ball shrinks: doubling as well
        else:
            stats[NEXT_PLAN] = np.inf


@process_cache
def constrained() -> Any:
    """Under a power budget: the P1 linear program of the estimate (learn/constrained.py)."""
    from .constrained import LinearProgramForm

    return LinearProgramForm()


def on_phase(work: tuple[np.ndarray, ...], mdp: TabularMDP, optimal_policy: np.ndarray) -> None:
    """A new traffic phase: its costs (the delay term q/(alpha M) has the phase's alpha,
    which one observed reward gives away) replace the old; the law is still learned."""
    work[NEXT_REWARD][:] = mdp.next_reward


def adapt_params(params: np.ndarray) -> np.ndarray:
    """An adaptive certainty re-plans whenever its estimate moves (schedule='moved')."""
    out = params.copy()
    out[SCHEDULE] = 1.0
    return out


ALGORITHM = Algorithm(
    "certainty",
    CertaintySettings,
    act,
    update,
    CITATION,
    make_workspace=workspace,
    policy=policy,
    constrained=constrained,
    outcome_counts=SEEN,
    adapt_params=adapt_params,
    on_phase=on_phase,
)
