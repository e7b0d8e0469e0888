"""Builders the tests share (plain functions; conftest.py turns them into fixtures)."""

from __future__ import annotations

import numpy as np

from qgreedyucb.mdp import TabularMDP


def tiny_mdp() -> TabularMDP:
    """Two states, two actions; action 1 in state 0 moves to state 1 w.p. 0.5."""
    valid = np.array([[True, True], [True, False]])
    next_state = np.array([[[0, 0], [0, 1]], [[0, 1], [1, 1]]])
    next_prob = np.array([[[1.0, 0.0], [0.5, 0.5]], [[0.5, 0.5], [1.0, 0.0]]])
    return TabularMDP(
        valid=valid,
        next_state=next_state,
        next_prob=next_prob,
        delay=np.array([0.0, 2.0]),
        power=np.array([[0.0, 1.0], [0.0, 0.0]]),
        drops=np.zeros((2, 2, 2)),
        lam=1.0,
    )
