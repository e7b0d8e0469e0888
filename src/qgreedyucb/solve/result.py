"""One result type for every exact solver."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, eq=False)
class Solution:
    """What an exact solver found, with the exact long-run figures of its policy.

    ``gain``, ``delay``, ``power`` and ``drops`` are always the exact long-run averages of
    ``policy`` started from the MDP's start state (computed by :func:`evaluate`), whatever
    the method; ``gain = -(delay + lam * power + drop_penalty * drops)``.

    Names: ``delay`` is always the queueing delay alone; ``cost`` is what problem P1
    minimises and the trade-off curve plots, ``delay + drop_penalty * drops`` (equal to
    ``delay`` without a drop penalty).

    Attributes:
        gain: average reward (negative).
        delay: average queueing delay per slot, ``q / (alpha M)`` averaged.
        power: average power per slot.
        drops: average packets lost per slot (0 unless overflow is 'drop' or 'reject').
        policy: (S, A) action probabilities.
        distribution: (S,) long-run state distribution from the start state.
        bias: (S,) relative values with ``bias[reference] = 0``, or None where not defined
            (a policy with several recurrent classes).
        multiplier: the Lagrange multiplier lambda* of the power constraint (problem P1),
            else None.
        method: which solver produced it (``"pi"``, ``"rvi"``, ``"lp"``, ``"evaluate"``).
        converged: False when the solver stopped at its iteration limit.
        iterations: solver iterations used.
        message: what the solver says about the solve.
        cost: ``delay + drop_penalty * drops``, the objective of P1.
    """

    gain: float
    delay: float
    power: float
    drops: float
    policy: np.ndarray
    distribution: np.ndarray
    bias: np.ndarray | None = None
    multiplier: float | None = None
    method: str = "evaluate"
    converged: bool = True
    iterations: int = 0
    message: str = ""
    cost: float = float("nan")

    @property
    def greedy(self) -> np.ndarray:
        """Most likely action per state (lowest index on ties): (S,) int."""
        return np.asarray(self.policy).argmax(axis=1)

    @property
    def randomized_states(self) -> np.ndarray:
        """States where the policy mixes more than one action."""
        return np.flatnonzero((np.asarray(self.policy) > 1e-12).sum(axis=1) > 1)

    def to_dict(self) -> dict[str, object]:
        """JSON-ready view."""
        return {
            "method": self.method,
            "gain": self.gain,
            "delay": self.delay,
            "power": self.power,
            "drops": self.drops,
            "cost": self.cost,
            "policy": np.round(self.policy, 15).tolist(),
            "greedy": self.greedy.tolist(),
            "multiplier": self.multiplier,
            "converged": self.converged,
            "iterations": self.iterations,
            "message": self.message,
        }
