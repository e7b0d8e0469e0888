"""The Python API refuses wrong types by name and takes NumPy numbers where it takes Python's
(issue 25's Python API cases: each one refused with one line, or answered)."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from qgreedyucb import QueueSystem, linear_program, policy_iteration, solve, tradeoff_curve
from qgreedyucb.env import QueueSchedulingEnv, QueueSchedulingVectorEnv
from qgreedyucb.errors import QGreedyUCBError
from qgreedyucb.mdp import TabularMDP
from shared import tiny_mdp


@pytest.mark.parametrize("solver", [policy_iteration, linear_program, solve, tradeoff_curve])
def test_a_solver_given_a_queue_system_says_to_build_its_mdp(solver: Any) -> None:
    with pytest.raises(
        QGreedyUCBError,
        match=r"mdp: expected a TabularMDP, got a QueueSystem; "
        r"give its \.mdp\(\)",
    ):
        solver(QueueSystem(6, 3, 3, 0.4))


@pytest.mark.parametrize("budget", ["6", True, None, [6]])
def test_a_power_budget_is_a_number(budget: Any) -> None:
    mdp = QueueSystem(6, 3, 3, 0.4).mdp()
    if budget is None:
        assert linear_program(mdp, power_budget=budget).multiplier is None  # P2
        return
    with pytest.raises(QGreedyUCBError, match=r"power_budget=.*: must be a number"):
        linear_program(mdp, power_budget=budget)
    assert linear_program(mdp, power_budget=np.float64(4.0)).power <= 4.0 * (1 + 1e-9)


def test_power_costs_take_the_command_lines_text() -> None:
    assert QueueSystem(5, 2, 3, 0.4, power="0,1,4,9").power_costs == (0.0, 1.0, 4.0, 9.0)
    with pytest.raises(QGreedyUCBError, match=r"power='0,1,x': give the power cost"):
        QueueSystem(5, 2, 3, 0.4, power="0,1,x")


def _arrays() -> dict[str, Any]:
    m = tiny_mdp()
    names = ("valid", "next_state", "next_prob", "delay", "power", "drops")
    return {name: np.array(getattr(m, name)) for name in names}


def test_an_mdp_copies_what_it_is_given_and_takes_lists() -> None:
    given = _arrays()
    mdp = TabularMDP(**given)
    assert all(a.flags.writeable for a in given.values()), "the caller's arrays stay theirs"
    assert not mdp.delay.flags.writeable
    listed = TabularMDP(**{k: v.tolist() for k, v in given.items()})
    assert listed.valid.dtype == bool and listed.delay.dtype == np.float64
    np.testing.assert_array_equal(listed.reward, mdp.reward)


@pytest.mark.parametrize(
    ("change", "says"),
    [
        ({"delay": ["a", "b"]}, "delay: holds text"),
        ({"lam": True}, "lam=True: must be a finite number"),
        ({"drops": -np.ones((2, 2, 2))}, "drops: packets lost must be >= 0"),
        ({"lam": 1e300, "power": np.full((2, 2), 1e300)}, "is not finite on some valid pair"),
        (
            {
                "next_state": np.zeros((2, 2, 0), int),
                "next_prob": np.zeros((2, 2, 0)),
                "drops": np.zeros((2, 2, 0)),
            },
            "K = 0 successors",
        ),
    ],
)
def test_an_mdp_refuses_what_it_cannot_be_by_name(change: dict[str, Any], says: str) -> None:
    with pytest.raises(QGreedyUCBError, match=says):
        TabularMDP(**{**_arrays(), **change})


def test_environments_take_numpy_integers() -> None:
    assert QueueSchedulingVectorEnv(np.int64(2)).num_envs == 2
    assert QueueSchedulingEnv(max_episode_steps=np.int64(5)).max_episode_steps == 5
    with pytest.raises(QGreedyUCBError, match="num_envs=True"):
        QueueSchedulingVectorEnv(True)


def test_qgreedyucb_solve_is_the_function_after_the_subpackage_is_imported() -> None:
    import subprocess
    import sys

    code = (
        "import qgreedyucb.solve.tradeoff, qgreedyucb; from qgreedyucb import solve; "
        "print(callable(solve) and solve.__module__)"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert done.stdout.strip() == "qgreedyucb.solve.solve"
