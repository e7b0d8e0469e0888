"""A fixed policy run as a learner: the measuring stick of the other learners.

``policy="optimal"`` follows the exact optimum (policy iteration), so its coupled regret is
exactly 0 at every checkpoint while its ``regret`` (t g* - sum of rewards) shows the arrivals'
own noise; ``policy="0,1,2,..."`` follows the given action per state.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numba import njit

from ..errors import QGreedyUCBError
from .common import Algorithm, Settings, follow_work_policy, ix, setting

if TYPE_CHECKING:
    from ..mdp import TabularMDP

CITATION = "a given stationary deterministic policy (no learning)"
ACTIONS = 0  # work[ACTIONS]: the action of each state


@dataclass(frozen=True)
class FixedSettings(Settings):
    """Settings of the fixed policy."""

    policy: str = setting(
        "optimal",
        "'optimal' (the exact optimum) or one action per state, comma-separated, e.g. 0,1,2,2",
        kernel=False,
    )

    def validate(self) -> None:
        if self.policy != "optimal":
            self.actions()

    def actions(self) -> list[int]:
        """The given actions, one per state (for ``policy`` other than 'optimal')."""
        parts = self.policy.split(",") if isinstance(self.policy, str) else []
        if not parts or not all(p.strip().isdigit() for p in parts):
            raise QGreedyUCBError(
                f"policy={self.policy!r}: must be 'optimal' or integers "
                "separated by commas, one action per state (e.g. 0,1,2,2)"
            )
        return [int(p) for p in parts]

    def check_mdp(self, mdp: TabularMDP) -> None:
        super().check_mdp(mdp)
        if self.policy == "optimal":
            return
        actions = self.actions()
        if len(actions) != mdp.n_states:
            raise QGreedyUCBError(
                f"policy={self.policy!r}: has {len(actions)} actions; the "
                f"system has {mdp.n_states} states, one action each"
            )
        for s, a in enumerate(actions):
            if a >= mdp.n_actions or not mdp.valid[s, a]:
                raise QGreedyUCBError(
                    f"policy={self.policy!r}: action {a} is not valid in state {s}; "
                    f"allowed there: {mdp.valid_actions(s).tolist()}"
                )


def workspace(
    settings: FixedSettings, mdp: TabularMDP, optimal_policy: np.ndarray
) -> tuple[np.ndarray, ...]:
    """The policy followed, as one action a state (the exact optimum for 'optimal')."""
    if settings.policy == "optimal":
        return (np.array(optimal_policy, dtype=np.int64), np.ones(1))
    return (np.array(settings.actions(), dtype=np.int64), np.zeros(1))


def on_phase(work: tuple[np.ndarray, ...], mdp: TabularMDP, optimal_policy: np.ndarray) -> None:
    """Traffic in phases: ``policy='optimal'`` follows each phase's optimum (an oracle that
    knows the change); a given policy stays."""
    if work[1][0] == 1.0:
        work[ACTIONS][:] = optimal_policy


act, policy = follow_work_policy(ACTIONS)


@njit(inline="always")
def update(
    s, a, outcome, r, s_next, t, Q, table, counts, scalars, valid, n_valid, params, work, rng
):
    """Nothing to learn: the policy is given."""
    counts[ix(s), ix(a)] += 1


ALGORITHM = Algorithm(
    "fixed",
    FixedSettings,
    act,
    update,
    CITATION,
    make_workspace=workspace,
    policy=policy,
    on_phase=on_phase,
)
