"""The step-size rules: one declaration, each rule's value, the default bit for bit."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from test_learn import one_update

from qgreedyucb import QueueSystem
from qgreedyucb.errors import QGreedyUCBError
from qgreedyucb.learn import ALGORITHMS, Run, make_settings
from qgreedyucb.learn.common import OMEGA, PHI, STEP, STEP_RULES, THETA, StepSettings, step_size

STEPPED = ("qgreedyucb", "qlearning", "arl", "rlearning", "differential", "pds")


def test_every_stochastic_approximation_learner_takes_the_shared_declaration() -> None:
    names = {f.name for f in dataclasses.fields(StepSettings)}
    for name, algo in ALGORITHMS.items():
        if name in STEPPED:
            assert issubclass(algo.settings, StepSettings), name
            # first in the settings, so every kernel finds them at the same positions
            assert algo.settings.index("phi", "theta", "step", "omega") == (PHI, THETA, STEP, OMEGA)
        else:
            assert not names & {f.name for f in dataclasses.fields(algo.settings)}, name


@pytest.mark.parametrize(
    ("settings", "expected"),
    [
        ({}, 1 / 4),  # k = 3 visits after this one's increment, theta = 1
        ({"phi": 0.5, "theta": 2.0}, 0.5 / 5),
        ({"step": "power", "omega": 0.7}, 1 / 4**0.7),
        ({"step": "power", "omega": 0.6, "phi": 2.0, "theta": 3.0}, 2.0 / 6**0.6),
        ({"step": "constant", "phi": 0.05}, 0.05),
        ({"step": "global", "phi": 3.0}, 3.0 / (7 + 1)),  # the slot t = 7
    ],
)
def test_each_rule_gives_its_step_in_the_update(settings: dict, expected: float) -> None:
    q = np.array([[-1.0, -2.0], [-3.0, 0.0]])
    counts = np.array([[0, 2], [0, 0]])
    new, _, _ = one_update("qlearning", settings, 0, 1, -4.0, 1, 7, q, counts=counts)
    td = -4.0 - 3.0 + 1.0 + 2.0  # r + max Q(1, .) - max Q(0, .) - Q(0, 1)
    assert new[0, 1] == pytest.approx(-2.0 + expected * td, rel=1e-14)
    assert step_size.py_func(
        3,
        7,
        float(STEP_RULES.index(settings.get("step", "harmonic"))),
        settings.get("phi", 1.0),
        settings.get("theta", 1.0),
        settings.get("omega", 0.8),
    ) == pytest.approx(expected, rel=1e-14)


def test_power_with_omega_one_is_the_harmonic_rule_bit_for_bit() -> None:
    mdp = QueueSystem(12, 5, 5, 0.4).mdp()
    for name in ("qgreedyucb", "qlearning"):
        a = Run(mdp, name, steps=20_000, seed=3).advance()
        b = Run(
            mdp, name, make_settings(name, step="power", omega=1.0), steps=20_000, seed=3
        ).advance()
        np.testing.assert_array_equal(a.state["Q"], b.state["Q"])
        assert a.state["reward_sum"] == b.state["reward_sum"]
        c = Run(mdp, name, make_settings(name, step="global"), steps=20_000, seed=3).advance()
        assert not np.array_equal(a.state["Q"], c.state["Q"]), "another rule, other numbers"


def test_the_defaults_are_the_numbers_of_before() -> None:
    """The paper's 1/(k+1): regret pinned from before the rules were settings."""
    mdp = QueueSystem(12, 5, 5, 0.4).mdp()
    r = Run(mdp, "qgreedyucb", steps=100_000, seed=1).advance().trace()
    assert r.final_regret == 27780.915979708312
    assert r.final_coupled_regret == 32329.0


@pytest.mark.parametrize(
    ("settings", "message"),
    [
        ({"step": "slow"}, "step='slow': allowed: 'harmonic', 'power', 'constant', 'global'"),
        ({"step": "power", "omega": 0.5}, "omega=0.5: must lie in (0.5, 1]"),
        ({"step": "power", "omega": 1.2}, "omega=1.2: must lie in (0.5, 1]"),
        ({"omega": 0.7}, "omega=0.7: has an effect only with step='power'"),
        ({"step": "constant", "phi": 0.0}, "phi=0.0: must be a finite number > 0"),
    ],
)
def test_bad_step_settings_are_refused_by_name(settings: dict, message: str) -> None:
    for name in ("qgreedyucb", "pds"):
        with pytest.raises(QGreedyUCBError) as err:
            make_settings(name, **settings)
        assert message in str(err.value)


def test_runs_stored_before_the_rules_keep_their_ids() -> None:
    """At their defaults step and omega are left out of a run's spec (ids from before)."""
    from qgreedyucb.experiments.spec import parse_experiment

    system = {"buffer": 12, "batch": 5, "max_tx": 5, "alpha": 0.4, "lam": 1.0}
    algorithms = [
        {"name": "qgreedyucb"},
        {"name": "qlearning", "epsilon": 0.1},
        {"name": "pds"},
        {"name": "qlearning", "power_budget": 6.0},
        {"name": "qlearning", "step": "power", "omega": 0.7},
    ]
    exp = parse_experiment(
        {"name": "x", "system": system, "algorithms": algorithms, "run": {"steps": 1000}}, "t"
    )
    ids = [r.id for r in exp.runs]
    assert ids[:4] == [
        "96d58e24a10924f3",
        "96082bb2829ac2d8",
        "35fe0ba03e69390e",
        "d6711d81cad397eb",
    ]
    assert exp.runs[4].settings["step"] == "power" and exp.runs[4].settings["omega"] == 0.7
