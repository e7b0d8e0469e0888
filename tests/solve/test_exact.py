"""Every exact answer is checked before it is returned, on systems far larger than the paper's.

The truth for P1 is the trade-off curve (each corner optimal by policy iteration on its lambda
interval), read at the budget; for P2 it is policy iteration, with relative value iteration
beside it. The linear program answers only where its answer passes the check.
"""

from __future__ import annotations

import importlib
import itertools
import json
import warnings
from typing import Any

import numpy as np
import pytest
from click.testing import CliRunner
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from qgreedyucb import QueueSystem
from qgreedyucb.cli import cli
from qgreedyucb.errors import QGreedyUCBWarning
from qgreedyucb.solve import (
    evaluate,
    least_power,
    linear_program,
    policy_iteration,
    relative_value_iteration,
    tradeoff_curve,
)
from qgreedyucb.solve.check import check_p1, check_p2, improvable
from qgreedyucb.solve.lp import occupation_program
from qgreedyucb.solve.pi import initial_policy
from qgreedyucb.solve.tradeoff import constrained_optimum


def curve_value(mdp: Any, budget: float) -> float:
    """D*(E) from the trade-off curve: the segment between the two corners around E."""
    corners = tradeoff_curve(mdp)
    if budget >= corners[0].power:
        return corners[0].cost
    for a, b in itertools.pairwise(corners):
        if a.power >= budget >= b.power:
            return a.cost + (a.power - budget) / (a.power - b.power) * (b.cost - a.cost)
    return corners[-1].cost


def solve_json(args: str) -> dict[str, Any]:
    """``solve ARGS --json``; an LP set aside for an exact fallback (its warning) is allowed,
    and any other warning fails."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        result = CliRunner().invoke(cli, ["solve", *args.split(), "--json"])
    assert result.exit_code == 0, result.output
    out = json.loads(result.stdout)
    for w in caught:
        assert issubclass(w.category, QGreedyUCBWarning) and "set aside" in str(w.message), w
        assert out["method"] in ("pi", "tradeoff"), "a fallback says which method answered"
    return out


PAPER = "-M 5 --alpha 0.4"
GENERAL = (
    "-B 60 -C 6 --arrivals 0:0.5,2:0.3,5:0.2 --channel-gains 1,0.4 --channel-matrix 0.8,0.2;0.3,0.7"
)
MARKOV = "-B 120 -C 8 --arrivals 0:0.9,5:0.1;0:0.4,5:0.6 --arrival-matrix 0.95,0.05;0.1,0.9"
REJECT = "-B 150 -M 5 -C 12 --alpha 0.4 --overflow reject --drop-penalty 10"

# (command line, the figure printed wrong before) for every row of the table; the
# truth is computed below by an independent method, and printed wrong values are refused.
P1_ROWS = [
    (f"-B 200 {PAPER} -C 50 --power-budget 4.1", 82.89),
    (f"-B 200 {PAPER} -C 20 --power-budget 4.3325", 48.5),
    (f"-B 150 {PAPER} -C 30 --power-budget 4.3448", 47.09),
    (f"-B 300 {PAPER} -C 10 --power-budget 4.0817", 94.89),
    (f"-B 100 {PAPER} -C 50 --power-budget 4.0825853640287635", 48.5),
    (f"{GENERAL} --power-budget 5.4419", 22.25),
    (f"{MARKOV} --power-budget 2.0686", 87.25),
]
P2_ROWS = [
    (f"-B 300 {PAPER} -C 30 --lam 50", -351.47),
    (f"-B 200 {PAPER} -C 50 --lam 240", -1506.36),
    (f"{GENERAL} --lam 0.5", -24.71),
    (f"{REJECT} --lam 200", -1263.86),
]


def system_of(args: str) -> QueueSystem:
    """The QueueSystem a command line describes (the CLI's own parser)."""
    from qgreedyucb.cli.options import system_options

    found: dict[str, QueueSystem] = {}

    import click

    @click.command()
    @system_options
    @click.option("--power-budget", type=float, default=None)
    def grab(system: QueueSystem, power_budget: float | None) -> None:
        found["system"] = system

    words = [w for w in args.split() if w not in ("--method", "lp")]
    result = CliRunner().invoke(grab, words)
    assert result.exit_code == 0, result.output
    return found["system"]


@pytest.mark.parametrize(("args", "wrong"), P1_ROWS)
def test_p1_rows_give_the_curve_and_meet_the_budget(args: str, wrong: float) -> None:
    budget = float(args.split()[-1])
    out = solve_json(args)
    truth = curve_value(system_of(args).mdp(), budget)
    assert out["cost"] == pytest.approx(truth, rel=1e-9)
    assert out["power"] <= budget * (1 + 1e-9)
    assert out["converged"] and out["method"] in ("lp", "tradeoff")
    assert abs(out["cost"] - wrong) > 1.0


@pytest.mark.parametrize(("args", "wrong"), P2_ROWS)
def test_p2_rows_give_policy_iterations_gain(args: str, wrong: float) -> None:
    out = solve_json(f"{args} --method lp")
    mdp = system_of(args).mdp()
    pi = policy_iteration(mdp)
    assert out["gain"] == pytest.approx(pi.gain, rel=1e-9)
    assert out["converged"] and out["method"] in ("lp", "pi")
    assert abs(out["gain"] - wrong) > 1.0
    # the policy printed is certified: its bias admits no better action
    sol = evaluate(mdp, np.asarray(out["policy"]))
    assert sol.bias is not None and improvable(mdp, sol.policy, sol.bias).size == 0


def test_the_printed_truths_of_the_table() -> None:
    """The table's truths, to the digits it gives (row 4's 21.48 is 21.494 on the curve)."""
    want = {0: 17.945, 1: 6.357, 2: 6.166, 4: 21.314, 5: 1.708, 6: 27.33}
    for i, value in want.items():
        args = P1_ROWS[i][0]
        assert solve_json(args)["cost"] == pytest.approx(value, abs=6e-3)
    assert solve_json(P1_ROWS[3][0])["cost"] == pytest.approx(21.4942, abs=1e-4)
    for (args, _), value in zip(P2_ROWS, (-219.72, -1001.10, -4.428445, -837.70), strict=True):
        assert solve_json(f"{args} --method lp")["gain"] == pytest.approx(value, abs=6e-3)


def test_the_lp_frequencies_below_the_tolerance_do_not_steer() -> None:
    """The cause of the wrong P1 answers: noise-level frequencies above q = 150 read as
    actions made the LP's chain transient. The policy read off now keeps the LP's chain."""
    mdp = QueueSystem(buffer=200, batch=5, max_tx=50, alpha=0.4).mdp()
    answer = occupation_program(mdp, power_budget=4.1)
    assert answer.objective == pytest.approx(17.945234, abs=1e-5)
    sol = evaluate(mdp, answer.policy, bias=False)
    assert sol.cost == pytest.approx(answer.objective, rel=1e-6)
    assert sol.power == pytest.approx(4.1, rel=1e-6)
    assert not answer.resolved[150:].any() and answer.resolved[:100].all()


def test_a_failed_check_sets_the_lp_aside_with_a_warning(monkeypatch: pytest.MonkeyPatch) -> None:
    from qgreedyucb.solve import lp as lp_module

    mdp = QueueSystem(buffer=40, batch=5, max_tx=10, alpha=0.4).mdp()
    real = lp_module.occupation_program

    def off(*args: Any, **kwargs: Any) -> Any:  # an objective 1e-6 off: the check fails
        from dataclasses import replace

        answer = real(*args, **kwargs)
        return replace(answer, objective=answer.objective * (1 + 1e-6))

    # the module, not the function of the same name that the package exports
    monkeypatch.setattr(
        importlib.import_module("qgreedyucb.solve.solve"), "occupation_program", off
    )
    with pytest.warns(QGreedyUCBWarning, match="set aside .* answered by the trade-off"):
        p1 = linear_program(mdp, power_budget=4.5)
    assert p1.method == "tradeoff" and p1.converged
    assert p1.cost == pytest.approx(curve_value(mdp, 4.5), rel=1e-9)
    with pytest.warns(QGreedyUCBWarning, match="set aside .* answered by policy iteration"):
        p2 = linear_program(mdp)
    assert p2.method == "pi" and p2.gain == pytest.approx(policy_iteration(mdp).gain, rel=1e-12)


def test_the_checks_fail_what_they_must() -> None:
    mdp = QueueSystem(buffer=12, batch=5, max_tx=5, alpha=0.4).mdp()
    best = policy_iteration(mdp)
    assert check_p2(mdp, best, best.gain) == ""
    assert "objective" in check_p2(mdp, best, best.gain * (1 + 1e-8))
    worse = evaluate(mdp, initial_policy(mdp))  # send the most allowed: not optimal at lam 1
    assert "improvement step" in check_p2(mdp, worse, worse.gain)
    p1 = linear_program(mdp, power_budget=6.0)
    assert check_p1(p1, 6.0, p1.cost) == ""
    assert "over the budget" in check_p1(p1, 6.0 * (1 - 1e-8), p1.cost)
    assert "objective" in check_p1(p1, 6.0, p1.cost * (1 + 1e-8))


def test_constrained_optimum_at_the_ends_and_on_a_corner() -> None:
    mdp = QueueSystem(buffer=30, batch=5, max_tx=8, alpha=0.4).mdp()
    corners = tradeoff_curve(mdp)
    top = constrained_optimum(mdp, corners[0].power + 1.0)
    assert top.multiplier == 0.0 and top.cost == pytest.approx(corners[0].cost, rel=1e-12)
    low = constrained_optimum(mdp, least_power(mdp))
    assert low.power == pytest.approx(corners[-1].power, rel=1e-9) and low.converged
    assert low.cost == pytest.approx(curve_value(mdp, low.power), rel=1e-8)
    mid = corners[len(corners) // 2]
    at = constrained_optimum(mdp, mid.power)
    assert at.cost == pytest.approx(mid.cost, rel=1e-9) and at.converged
    assert mid.lam_min - 1e-6 <= at.multiplier <= mid.lam_max + 1e-6


# --- property tests: PI = RVI = LP on P2, and P1 = the curve at 10 budgets ----------------


def systems(max_buffer: int, max_tx: int, max_lam: float) -> st.SearchStrategy[QueueSystem]:
    """The paper's system, batch laws, Markov arrivals and a Markov channel, up to the sizes
    given."""
    paper = st.builds(
        lambda b, m, c, alpha, lam: QueueSystem(
            buffer=m + 1 + b, batch=m, max_tx=m + c, alpha=alpha, lam=lam
        ),
        st.integers(0, max_buffer),
        st.integers(1, 5),
        st.integers(0, max_tx - 5),
        st.floats(0.05, 0.9),
        st.floats(0.0, max_lam),
    )

    def batch_law(p: float) -> str:  # sums to 1 exactly
        half = round(p / 2, 4)
        return f"0:{1 - 2 * half!r},2:{half!r},5:{half!r}"

    laws = st.builds(
        lambda b, c, lam, p: QueueSystem(
            buffer=6 + b, max_tx=5 + c, lam=lam, arrivals=batch_law(p)
        ),
        st.integers(0, max_buffer),
        st.integers(0, max_tx - 5),
        st.floats(0.0, max_lam),
        st.floats(0.1, 0.8),
    )
    channel = st.builds(
        lambda b, c, lam, stay: QueueSystem(
            buffer=6 + b,
            max_tx=5 + c,
            lam=lam,
            arrivals="0:0.5,1:0.3,4:0.2",
            channel_gains="1,0.5",
            channel_matrix=f"{stay:.3f},{1 - stay:.3f};0.3,0.7",
        ),
        st.integers(0, max_buffer // 2),
        st.integers(0, max_tx - 5),
        st.floats(0.0, max_lam),
        st.floats(0.2, 0.9),
    )
    markov = st.builds(
        lambda b, c, lam: QueueSystem(
            buffer=6 + b,
            max_tx=5 + c,
            lam=lam,
            arrivals="0:0.9,5:0.1;0:0.4,5:0.6",
            arrival_matrix="0.95,0.05;0.1,0.9",
        ),
        st.integers(0, max_buffer // 2),
        st.integers(0, max_tx - 5),
        st.floats(0.0, max_lam),
    )
    return st.one_of(paper, laws, channel, markov)


def check_p2_agree(system: QueueSystem) -> None:
    mdp = system.mdp()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", QGreedyUCBWarning)  # an LP set aside is still checked
        lp = linear_program(mdp)
    pi = policy_iteration(mdp)
    rvi = relative_value_iteration(mdp, max_iter=200_000)
    assert pi.converged and lp.converged and lp.method in ("lp", "pi")
    for other in (lp, rvi):
        assert other.gain == pytest.approx(pi.gain, rel=1e-9, abs=1e-9)
        # the same policy's figures: delay and power of the one optimum (ties aside)
        assert (
            other.delay + system.lam * other.power + system.drop_penalty * other.drops
            == pytest.approx(-pi.gain, rel=1e-9, abs=1e-9)
        )


def check_p1_agree(system: QueueSystem, budgets: int) -> None:
    mdp = system.mdp()
    corners = tradeoff_curve(mdp)
    floor, top = least_power(mdp), corners[0].power
    # The least power itself only to 1e-6 of the range: at the very end of a slowly draining
    # queue's curve the slope reaches 1e13 (policies 1e-13 apart in power, units apart in
    # delay), and D*(E) there is not determined to 1e-9 by a double-precision evaluation.
    for E in np.linspace(floor + 1e-6 * (top - floor), top, budgets):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", QGreedyUCBWarning)
            sol = linear_program(mdp, power_budget=E)
        assert sol.converged
        E = max(E, floor)
        assert E * (1 - 1e-9) <= sol.power <= E * (1 + 1e-9)
        # read at the answer's power (E to rounding: the slope near the least power is 1e7)
        assert sol.cost == pytest.approx(curve_value(mdp, sol.power), rel=1e-8, abs=1e-9)
        assert sol.cost == pytest.approx(
            curve_value(mdp, E), rel=1e-8, abs=1e-9 + 1e-14 * (sol.multiplier or 0.0) * E
        )


@settings(max_examples=8, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(system=systems(max_buffer=40, max_tx=10, max_lam=1e3))
def test_pi_rvi_and_lp_agree_on_random_systems(system: QueueSystem) -> None:
    check_p2_agree(system)


@settings(max_examples=6, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(system=systems(max_buffer=40, max_tx=10, max_lam=0.0))
def test_p1_is_the_curve_at_ten_budgets_on_random_systems(system: QueueSystem) -> None:
    check_p1_agree(system, budgets=10)


@pytest.mark.slow
@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(system=systems(max_buffer=300, max_tx=50, max_lam=1e3))
def test_pi_rvi_and_lp_agree_on_large_random_systems(system: QueueSystem) -> None:
    check_p2_agree(system)


@pytest.mark.slow
@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(system=systems(max_buffer=300, max_tx=50, max_lam=0.0))
def test_p1_is_the_curve_at_ten_budgets_on_large_random_systems(system: QueueSystem) -> None:
    check_p1_agree(system, budgets=10)


SCAN = [
    (B, C) for B, C in [(100, 20), (150, 30), (200, 20), (200, 50), (300, 10), (300, 30), (100, 50)]
]


@pytest.mark.slow
@pytest.mark.parametrize(("buffer", "max_tx"), SCAN)
def test_the_scan_of_budgets_near_the_least_power(buffer: int, max_tx: int) -> None:
    """The issue's scan: 7 paper-type systems x 4 budgets near the least power."""
    mdp = QueueSystem(buffer=buffer, batch=5, max_tx=max_tx, alpha=0.4).mdp()
    floor, top = least_power(mdp), tradeoff_curve(mdp)[0].power
    for E in floor + np.array([1e-4, 2e-3, 1e-2, 3e-2]) * (top - floor):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", QGreedyUCBWarning)
            sol = linear_program(mdp, power_budget=E)
        assert sol.power <= E * (1 + 1e-9)
        assert sol.cost == pytest.approx(curve_value(mdp, E), rel=1e-9)
