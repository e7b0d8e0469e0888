"""Average-payoff RL, Singh (1994) Algorithm 3 (the paper's "ARL" baseline).

Singh, "Reinforcement learning algorithms for average-payoff Markovian decision processes",
AAAI 1994; the reward-rate update with the TD error as in Wan, Naik, Sutton (2021):

    d = r - rho + max_a' Q(s',a') - Q(s,a);  Q(s,a) += g_k d;  rho += beta d,

with one reference pair pinned to Q = 0 (it is never updated), which fixes the free constant.
The ``rho`` setting chooses among the reward-rate rules of the literature (see RHO_RULES).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from numba import njit

from ..caches import process_cache
from ..errors import QGreedyUCBError
from .common import (
    PLAIN,
    Algorithm,
    EpsilonGreedySettings,
    Fixed,
    check_index,
    check_unit,
    epsilon_greedy_act,
    ix,
    param_reader,
    setting,
    step_rate,
)

if TYPE_CHECKING:
    from ..mdp import TabularMDP

CITATION = (
    "Singh (1994), Reinforcement learning algorithms for average-payoff Markovian "
    "decision processes, AAAI, Algorithm 3"
)
RATE = 0  # scalars[RATE]: the reward-rate estimate rho
GREEDY_STEPS = 1  # scalars[GREEDY_STEPS]: greedy steps so far (rho="mean")
# The reward-rate rules found in the literature: every step with the TD error (Wan, Naik,
# Sutton 2021's reading), only after greedy actions (Singh 1994, Algorithm 3 as R-learning
# does), or the sample mean of the rewards on greedy steps (Singh 1994, Algorithm 4).
RHO_RULES = ("every", "greedy", "mean")


@dataclass(frozen=True)
class ARLSettings(EpsilonGreedySettings):
    """Settings of average-payoff RL."""

    beta: float = setting(0.01, "reward-rate step size, in (0, 1]", search=(1e-4, 0.5, "log"))
    reference: int = setting(
        0, "state of the pair pinned to Q = 0", state=True, needs=("pin", ("on",))
    )
    ref_action: int = setting(
        0,
        "action of the pair pinned to Q = 0 (valid in the reference state)",
        needs=("pin", ("on",)),
    )
    pin: str = setting(
        "on",
        "pin the reference pair to Q = 0 ('off': no pinned pair, rho alone fixes the level)",
        choices=("on", "off"),
    )
    rho: str = setting(
        "every",
        "reward-rate rule: 'every' step by the TD error, only after "
        "'greedy' actions, or the 'mean' reward of greedy steps",
        choices=RHO_RULES,
    )

    def validate(self) -> None:
        super().validate()
        check_unit("beta", self.beta, open_low=True)
        check_index("ref_action", self.ref_action)

    def check_mdp(self, mdp: TabularMDP) -> None:
        super().check_mdp(mdp)
        s, a = self.reference, self.ref_action
        if a >= mdp.n_actions or not mdp.valid[s, a]:
            raise QGreedyUCBError(
                f"ref_action={a!r}: must be a valid action of state {s}; "
                f"allowed: {mdp.valid_actions(s).tolist()}"
            )


EPSILON, BETA, REFERENCE, REF_ACTION, TIE, PIN, RHO_RULE = ARLSettings.index(
    "epsilon", "beta", "reference", "ref_action", "ties", "pin", "rho"
)


@process_cache
def kernels(readers: tuple[Any, ...] = PLAIN, fixed: Fixed = ()) -> tuple[Any, Any]:
    """``act`` and ``update`` reading the tables through ``readers`` (see common.PLAIN),
    the choices in ``fixed`` compiled in (common.param_reader)."""
    best, is_greedy = readers[0], readers[2]
    rho_rule, pin = param_reader(RHO_RULE, fixed), param_reader(PIN, fixed)
    learning_rate = step_rate(fixed)

    @njit(inline="always")
    def update(
        s, a, outcome, r, s_next, t, Q, table, counts, scalars, valid, n_valid, params, work, rng
    ):
        """One slot of average-payoff RL: the TD update and the reward rate by the chosen rule."""
        counts[ix(s), ix(a)] += 1
        rule = rho_rule(params)
        # before the update
        greedy = rule == 0.0 or is_greedy(Q, s, a, valid, n_valid, work, 0)
        future = best(Q, s_next, valid, n_valid, work, 0)
        td = r - scalars[RATE] + future - Q[ix(s), ix(a)]
        if pin(params) == 1.0 or not (s == int(params[REFERENCE]) and a == int(params[REF_ACTION])):
            Q[ix(s), ix(a)] += learning_rate(params, counts[ix(s), ix(a)], t) * td
        if rule == 2.0:
            if greedy:
                scalars[GREEDY_STEPS] += 1.0
                scalars[RATE] += (r - scalars[RATE]) / scalars[GREEDY_STEPS]
        elif greedy:
            scalars[RATE] += params[BETA] * td

    return epsilon_greedy_act(EPSILON, TIE, readers, fixed), update


act, update = kernels()
ALGORITHM = Algorithm("arl", ARLSettings, act, update, CITATION, in_paper=True, kernels=kernels)
