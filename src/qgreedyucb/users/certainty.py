"""The certainty-equivalent learner of many users: estimate every user's arrival law, act on
the exact answer of the estimate.

The scheduler knows every queue, its costs and its weight, and not the laws of the arrivals.
It counts each user's batches (with ``pool``, the batches of all copies of one system
together), and at slots 1, 2, 4, ... replaces its rule by the exact one of the system with
the estimated laws (a Dirichlet prior of ``prior`` per batch size): the decomposition's
optimum under a power budget alone (its lambda* is lambda_t), each user's own optimum at a
price, the index policy under a capacity (its packet price is nu_t; with a budget too, at the
estimate's bound's lambda*). Between plans the rule runs in the simulator, and the user that
time-shares two tables does so within each stretch between plans. It estimates i.i.d. batch
laws: a user with arrival or channel states is refused.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np

from ..errors import QGreedyUCBError
from .rules import JointRule
from .scoring import per_user
from .system import MultiUserSystem

PRIOR = 1.0  # the Dirichlet prior per batch size


def check_estimable(system: MultiUserSystem) -> None:
    """Refuse users whose law is not an i.i.d. batch law (what the estimate is of)."""
    for n, u in enumerate(system.users):
        if u.n_arrival_states > 1 or u.n_channel > 1:
            raise QGreedyUCBError(
                f"users: user {n + 1} has {u.n_arrival_states} arrival and {u.n_channel} "
                "channel states; algo='certainty' estimates i.i.d. batch laws; allowed: users "
                "without arrival_matrix and channel_matrix"
            )


def estimate(system: MultiUserSystem, seen: np.ndarray, pool: bool, prior: float = PRIOR) -> Any:
    """The system with every user's estimated batch law (``seen``: (N, outcomes) counts)."""
    _, user_type = system.distinct()
    counts = seen.astype(float)
    if pool:
        summed = np.zeros((int(user_type.max()) + 1, seen.shape[1]))
        np.add.at(summed, user_type, counts)
        counts = summed[user_type]
    users = []
    for n, u in enumerate(system.users):
        k = len(u.batch_sizes)
        law = (counts[n, :k] + prior) / (counts[n, :k].sum() + k * prior)
        text = ",".join(f"{b}:{float(p)!r}" for b, p in zip(u.batch_sizes, law, strict=True))
        users.append(replace(u, batch=None, alpha=None, arrivals=text))
    return MultiUserSystem(tuple(users), system.weights, system.capacity, system.lam)


def plan(system: MultiUserSystem, power_budget: float | None) -> tuple[JointRule, float]:
    """The exact rule of a (estimated) system, a row per user, and its price (lambda_t, or
    nu_t under a capacity)."""
    from .run import rule_for

    policy = "decompose" if system.capacity is None else "index"
    rule, _ = rule_for(system, policy, power_budget)
    price = rule.multiplier if system.capacity is None else rule.price
    return per_user(rule), float(price or 0.0)


class CertaintyLearner:
    """One seed's run of the certainty-equivalent learner (see the module text), advanced in
    pieces by the simulator."""

    def __init__(self, setup: Any, seed: int) -> None:
        from .simulator import plant_of, start_carry

        system = setup.system
        check_estimable(system)
        self.setup, self.system = setup, system
        self.plant = plant_of(system)
        self.carry = start_carry(self.plant, seed)
        self.carry["seen"] = np.zeros((system.n_users, self.plant.next_state.shape[3]),
                                      dtype=np.int64)  # fmt: skip
        self.seed = int(seed)
        self._rule, self.price = self._plan()
        self.next_plan = 1

    def _plan(self) -> tuple[JointRule, float]:
        est = estimate(self.system, self.carry["seen"], self.setup.pool)
        return plan(est, self.setup.power_budget)

    @property
    def t(self) -> int:
        """The slots played so far."""
        return int(self.carry["t"])

    @property
    def sums(self) -> np.ndarray:
        """(4, N): every user's delay, power, packets lost and packets sent so far."""
        s, c = self.carry["sums"], self.carry["counts"]
        return np.stack([s[0], s[1], s[2], c[0].astype(float)])

    def advance(self, t_to: int) -> None:
        """Play to slot ``t_to``, re-planning at slots 1, 2, 4, ... on the way."""
        from .simulator import simulate_once

        while self.t < t_to:
            end = min(t_to, self.next_plan)
            simulate_once(
                self.plant, self._rule, end - self.t, self.seed, carry=self.carry, report=False
            )
            if self.t == self.next_plan:
                self._rule, self.price = self._plan()
                self.next_plan *= 2

    def rule(self) -> JointRule:
        """The rule it follows now."""
        return self._rule
