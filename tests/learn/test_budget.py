"""Learning under a power budget: the constrained forms' bookkeeping, bad input, the study."""

from __future__ import annotations

import json
import math
import re

import numpy as np
import pytest

from qgreedyucb import QueueSystem
from qgreedyucb.cli import main
from qgreedyucb.errors import QGreedyUCBError
from qgreedyucb.experiments import parse_experiment
from qgreedyucb.learn import make_settings
from qgreedyucb.learn.constrained import (
    S_LAMBDA,
    S_POWER_SUM,
    S_QUEUE,
    STATE,
    BudgetSettings,
    budget_target,
    split_settings,
)
from qgreedyucb.learn.registry import constrained_learners
from qgreedyucb.learn.runner import Run, run_seeds
from qgreedyucb.solve import linear_program

B12 = QueueSystem(12, 5, 5, 0.4)
SMALL = QueueSystem(6, 3, 3, 0.4)


@pytest.fixture(scope="module")
def b12():
    return B12.mdp()


@pytest.mark.parametrize("name", ["qlearning", "rlearning", "arl", "differential"])
def test_lambda_held_at_lambda_star_is_the_learner_on_p2(b12, name: str) -> None:
    """With lambda held at lambda*, delay table + lambda* x power table follows the learner's
    own update on P2 at lambda*: same actions, same rewards, same table (up to rounding)."""
    target = budget_target(b12, 6.0)
    lam = target.multiplier
    budget = BudgetSettings(power_budget=6.0, multiplier_rule="fixed", multiplier_start=lam)
    held = Run(b12, name, steps=200_000, seed=3, budget=budget).advance()
    plain = Run(b12.with_weights(lam), name, steps=200_000, seed=3).advance()
    combined = held.state["Q"] + lam * held.state["work"][0]
    assert np.allclose(combined, plain.state["Q"], rtol=1e-9, atol=1e-9)
    assert np.array_equal(held.state["counts"], plain.state["counts"])
    assert held.state["reward_sum"] == pytest.approx(plain.state["reward_sum"], rel=1e-12)
    assert np.array_equal(held.trace().greedy, plain.trace().greedy)
    assert held.trace().multiplier[-1] == lam


def test_qgreedyucb_held_at_a_lambda_ends_where_plain_qgreedyucb_does(b12) -> None:
    """Q-greedyUCB's running minimum is the delay table's only (documented), so held at a
    fixed lambda it is not bit for bit Q-greedyUCB on P2; on the same arrivals it ends on the
    same policy, with nearly the same reward."""
    budget = BudgetSettings(power_budget=7.0, multiplier_rule="fixed", multiplier_start=1.0)
    for seed in (0, 1, 2):
        held = Run(b12, "qgreedyucb", steps=10**6, seed=seed, budget=budget).advance().trace()
        plain = Run(b12.with_weights(1.0), "qgreedyucb", steps=10**6, seed=seed).advance().trace()
        assert np.array_equal(held.greedy[-1], plain.greedy[-1])
        # held runs are scored at lambda* = 0.267; rescore at lambda = 1
        reward = -(held.delay[-1] + 1.0 * held.power[-1])
        assert reward == pytest.approx(plain.final_average_reward, rel=0.01)


def _rule_by_hand(budget: BudgetSettings, powers: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """lambda_t and Z_t of the rules, written out plainly."""
    E = budget.power_budget
    lam, z = budget.multiplier_start, budget.multiplier_start * budget.v
    integral = budget.multiplier_start / budget.ki if budget.ki > 0 else 0.0
    smooth = E
    lams, zs = [], []
    for t, p in enumerate(powers, start=1):
        if budget.multiplier_rule == "queue":
            z = max(0.0, z + p - E)
            lam = z / budget.v
        elif budget.multiplier_rule == "dual":
            lam = max(0.0, lam + budget.eta0 * t**-budget.eta_exponent * (p - E))
        elif budget.multiplier_rule == "pid":
            old = smooth
            smooth = old + budget.smoothing * (p - old)
            err = smooth - E
            integral = max(0.0, integral + err)
            lam = max(
                0.0, budget.kp * err + budget.ki * integral + budget.kd * max(0.0, smooth - old)
            )
        lams.append(lam)
        zs.append(z)
    return np.array(lams), np.array(zs)


@pytest.mark.parametrize(
    "rule, extra",
    [
        ("queue", {"v": 50.0}),
        ("dual", {"eta0": 0.5, "eta_exponent": 0.7}),
        ("pid", {"kp": 0.2, "ki": 0.01, "kd": 0.5, "smoothing": 0.1}),
        ("queue", {"v": 20.0, "multiplier_start": 0.3}),
    ],
)
def test_multiplier_rules_step_by_step(b12, rule: str, extra: dict[str, float]) -> None:
    budget = BudgetSettings(power_budget=6.0, multiplier_rule=rule, **extra)
    run = Run(b12, "qlearning", steps=300, seed=5, budget=budget)
    sums, lams, zs = [0.0], [], []
    for t in range(1, 301):
        run.advance(until=t)
        st = run.state["work"][STATE]
        sums.append(st[S_POWER_SUM])
        lams.append(st[S_LAMBDA])
        zs.append(st[S_QUEUE])
    powers = np.diff(sums)
    assert set(np.round(powers, 9)) <= set(np.round(b12.power[b12.valid], 9))
    want_lam, want_z = _rule_by_hand(budget, powers)
    assert np.allclose(lams, want_lam, rtol=1e-12, atol=1e-12)
    if rule == "queue":
        assert np.allclose(zs, want_z, rtol=1e-12, atol=1e-12)


def test_run_reports_the_budget_figures(b12) -> None:
    budget = BudgetSettings(power_budget=6.0, multiplier_rule="pid")
    trace = Run(b12, "qgreedyucb", steps=20_000, seed=1, budget=budget).advance().trace()
    sol = linear_program(b12, power_budget=6.0)
    assert trace.budget["optimal_delay"] == pytest.approx(sol.cost)
    assert trace.budget["optimal_multiplier"] == pytest.approx(sol.multiplier)
    assert trace.delay_excess == pytest.approx(trace.delay / sol.cost - 1)
    assert trace.power_excess == pytest.approx(trace.power / 6.0 - 1)
    # running averages: the Lagrangian reward splits into the two costs
    lam = trace.budget["optimal_multiplier"]
    assert trace.average_reward == pytest.approx(-(trace.delay + lam * trace.power))
    # the exact figures of the policy followed
    from qgreedyucb.solve import evaluate

    sol_last = evaluate(b12, trace.greedy[-1])
    assert trace.policy_delay[-1] == pytest.approx(sol_last.cost)
    assert trace.policy_power[-1] == pytest.approx(sol_last.power)
    summary = trace.summary()
    for key in (
        "delay",
        "power",
        "delay_excess",
        "power_excess",
        "multiplier",
        "policy_delay",
        "policy_power",
        "optimal_delay",
        "optimal_multiplier",
        "power_budget",
        "slack",
    ):
        assert key in summary, key
        if key not in ("optimal_delay", "optimal_multiplier", "power_budget", "slack"):
            assert len(summary["checkpoints"][key]) == len(trace.t)


def test_certainty_follows_the_lp_of_its_estimate(b12) -> None:
    budget = BudgetSettings(power_budget=6.0)
    run = Run(b12, "certainty", steps=2**16, seed=2, budget=budget).advance()
    trace = run.trace()
    sol = linear_program(b12, power_budget=6.0)
    policy = run.form.policy(run.state, run.mdp)
    assert np.allclose(policy.sum(axis=1), 1.0)
    assert len(np.flatnonzero((policy > 0).sum(axis=1) > 1)) <= 1  # mixes in one state
    # the LP of its estimate (planned at 2**16, the last step), not of the true system
    estimate = run.form.estimate(run.state, run.mdp, 1.0)
    planned = linear_program(estimate, power_budget=6.0)
    assert trace.multiplier[-1] == pytest.approx(planned.multiplier, rel=1e-9)
    assert np.allclose(policy, planned.policy, atol=1e-9)
    assert abs(trace.multiplier[-1] / sol.multiplier - 1) < 0.5
    assert abs(trace.policy_power[-1] / 6.0 - 1) < 0.02
    # its estimate is the scheduler's own: the law from the outcomes it counted
    seen = run.state["work"][0]
    assert seen.sum() == 2**16


@pytest.mark.parametrize("name", ["qgreedyucb", "certainty"])
def test_budget_runs_resume_and_agree_across_workers(b12, name: str) -> None:
    budget = BudgetSettings(power_budget=7.0, multiplier_rule="pid")
    whole = Run(b12, name, steps=50_000, seed=4, budget=budget).advance().trace()
    half = Run(b12, name, steps=50_000, seed=4, budget=budget)
    half.advance(until=int(half.grid[len(half.grid) // 2]))  # a checkpoint: the same chunks
    resumed = Run.restore(b12, half.snapshot()).advance().trace()
    for key in ("average_reward", "delay", "power", "multiplier", "policy_power"):
        assert np.array_equal(getattr(whole, key), getattr(resumed, key)), key
    one = run_seeds(b12, name, steps=20_000, seeds=[0, 1], workers=1, budget=budget)
    two = run_seeds(b12, name, steps=20_000, seeds=[0, 1], workers=2, budget=budget)
    for a, b in zip(one, two, strict=True):
        assert np.array_equal(a.power, b.power) and np.array_equal(a.delay, b.delay)


def test_bad_budgets_and_rule_settings(b12) -> None:
    with pytest.raises(QGreedyUCBError) as solve_error:
        linear_program(b12, power_budget=3.0)
    with pytest.raises(QGreedyUCBError) as learn_error:
        Run(b12, "qlearning", steps=10, budget=BudgetSettings(power_budget=3.0))
    assert str(learn_error.value) == str(solve_error.value)
    assert "least achievable average power" in str(learn_error.value)
    slack = budget_target(b12, 40.0)
    assert slack.slack and slack.multiplier == 0.0
    assert not budget_target(b12, 6.0).slack
    for values, text in [
        ({"v": 0.0}, "v=0.0"),
        ({"eta0": -1.0}, "eta0=-1.0"),
        ({"eta_exponent": 2.0}, "eta_exponent=2.0"),
        ({"kp": -0.1}, "kp=-0.1"),
        ({"smoothing": 0.0}, "smoothing=0.0"),
        ({"multiplier_rule": "pid", "kp": 0.0, "ki": 0.0, "kd": 0.0}, "kp=0"),
        ({"multiplier_rule": "newton"}, "multiplier_rule='newton'"),
        ({"multiplier_start": math.inf}, "multiplier_start=inf"),
    ]:
        with pytest.raises(QGreedyUCBError, match=text.replace("[", r"\[")):
            BudgetSettings(power_budget=6.0, **values)
    with pytest.raises(QGreedyUCBError, match="power_budget=-1"):
        BudgetSettings(power_budget=-1.0)
    with pytest.raises(QGreedyUCBError, match="pds has no constrained form"):
        Run(b12, "pds", steps=10, budget=BudgetSettings(power_budget=6.0))
    with pytest.raises(QGreedyUCBError, match="schedule='moved'"):
        Run(
            b12,
            "certainty",
            make_settings("certainty", schedule="moved"),
            steps=10,
            budget=BudgetSettings(power_budget=6.0),
        )
    with pytest.raises(QGreedyUCBError, match="needs a power_budget"):
        split_settings({"multiplier_rule": "dual"})
    assert "qgreedyucb" in constrained_learners() and "pds" not in constrained_learners()


def test_learn_command_with_a_budget(capsys) -> None:
    base = [
        "learn",
        "-B",
        "6",
        "-M",
        "3",
        "-C",
        "3",
        "--alpha",
        "0.4",
        "--steps",
        "2e4",
        "--seeds",
        "2",
        "--workers",
        "1",
        "--no-progress",
    ]
    assert (
        main([*base, "--power-budget", "3", "--multiplier-rule", "queue", "--v", "100", "--json"])
        == 0
    )
    out = json.loads(capsys.readouterr().out)
    assert out["power_budget"] == 3.0 and out["optimal_multiplier"] > 0
    for run in out["runs"]:
        for key in (
            "delay",
            "power",
            "delay_excess",
            "power_excess",
            "multiplier",
            "policy_delay",
            "policy_power",
        ):
            assert isinstance(run[key], float), key
            assert len(run["checkpoints"][key]) == len(run["checkpoints"]["t"])
        assert run["budget"]["multiplier_rule"] == "queue" and run["budget"]["v"] == 100
    assert main([*base, "--power-budget", "3", "--algo", "certainty"]) == 0
    text = capsys.readouterr().out
    assert "D*(E)" in text and "lambda*" in text and "power excess" in text
    assert main([*base, "--power-budget", "0.5"]) == 2
    assert "least achievable average power" in capsys.readouterr().err
    assert main([*base, "--power-budget", "3", "--eta0", "0"]) == 2
    assert "eta0=0.0" in capsys.readouterr().err
    assert main([*base, "--power-budget", "100"]) == 0
    assert "slack" in capsys.readouterr().out


def test_experiment_files_cross_budgets(tmp_path) -> None:
    data = {
        "system": {"buffer": 6, "batch": 3, "max_tx": 3, "alpha": 0.4},
        "algorithms": [
            {"name": "qlearning", "power_budget": [3.0, 4.0], "multiplier_rule": ["queue", "pid"]},
            {"name": "qlearning"},
        ],
        "run": {"steps": 1000, "seeds": 1},
    }
    exp = parse_experiment(data, "budget.toml")
    budgets = [r.settings.get("power_budget") for r in exp.runs]
    assert sorted(b for b in budgets if b is not None) == [3.0, 3.0, 4.0, 4.0]
    assert budgets.count(None) == 1
    plain = next(r for r in exp.runs if "power_budget" not in r.settings)
    assert (
        plain.id
        == parse_experiment({**data, "algorithms": [{"name": "qlearning"}]}, "x.toml").runs[0].id
    )  # plain runs keep their ids
    bad = {**data, "algorithms": [{"name": "qlearning", "power_budget": 0.1}]}
    with pytest.raises(QGreedyUCBError, match=r"budget.toml: algorithms\[0\]\.power_budget"):
        parse_experiment(bad, "budget.toml")
    bad = {**data, "algorithms": [{"name": "pds", "power_budget": 3.0}]}
    with pytest.raises(QGreedyUCBError, match="power_budget: pds has no constrained form"):
        parse_experiment(bad, "budget.toml")

    from qgreedyucb.experiments import run_experiment
    from qgreedyucb.experiments.store import load_results

    run_experiment(exp, tmp_path / "out", workers=1, progress=False)
    runs, checkpoints = load_results(tmp_path / "out")
    constrained = runs[runs["power_budget"].notna()]
    assert len(constrained) == 4 and constrained["power_excess"].notna().all()
    assert {"delay", "power", "multiplier"} <= set(checkpoints.columns)
    assert runs.loc[runs["power_budget"].isna(), "variant"].tolist() == ["qlearning"]
    assert "power_budget=3" in " ".join(constrained["variant"])


def test_budget_study_table_and_figures(tmp_path) -> None:
    from qgreedyucb.studies import budget as powerbudget

    study = powerbudget.run_budget(
        tmp_path / "b",
        steps=3000,
        seeds=2,
        learners=["qlearning", "certainty"],
        rules=["pid"],
        workers=1,
        progress=False,
    )
    assert [(r["power_budget"], r["learner"], r["rule"]) for r in study.rows] == [
        (6.0, "qlearning", "pid"),
        (6.0, "certainty", "LP"),
        (7.0, "qlearning", "pid"),
        (7.0, "certainty", "LP"),
    ]
    assert {p.name for p in study.figures} >= {"budget_delay_power.png", "budget_multiplier.png"}
    text = (tmp_path / "b" / "budget.md").read_text()
    assert "E = 6 (D* = 1.7470" in text and "| 7 | certainty | LP |" in text
    row = dict(study.rows[0])
    row["delay_excess"] = {"mean": 0.019, "worst": 0.03}
    row["power_excess"] = {"mean": 0.004, "worst": -0.009}
    assert powerbudget.meets(row)
    row["power_excess"] = {"mean": 0.004, "worst": 0.011}
    assert not powerbudget.meets(row)
    with pytest.raises(QGreedyUCBError, match="rules: 'newton'"):
        powerbudget.experiment(10, 1, rules=["newton"])


@pytest.mark.parametrize(
    ("values", "says"),
    [
        ({"v": 1e-300}, "v=1e-300: out of range for the multiplier rule"),
        ({"v": 1e-320}, "allowed: v >= 1e-12"),
        ({"eta0": 1e300}, "eta0=1e+300"),
        ({"kp": 1e300, "ki": 1e300}, "kp=1e+300"),
        ({"multiplier_start": 1.7e308}, "allowed: multiplier_start <= 1e+12"),
    ],
)
def test_multiplier_gains_are_bounded_as_costs_are(values: dict, says: str) -> None:
    with pytest.raises(QGreedyUCBError, match=re.escape(says)):
        BudgetSettings(power_budget=6.0, **values)
    for rule, gains in (("queue", {"v": 1e12}), ("dual", {"eta0": 1e12}), ("pid", {"kp": 1e12})):
        BudgetSettings(power_budget=6.0, multiplier_rule=rule, multiplier_start=1e12, **gains)


def test_the_budget_target_is_solved_once_a_process_for_a_system_and_budget(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    import qgreedyucb.learn.constrained as constrained
    from qgreedyucb import caches

    caches.clear()
    solved: list[float] = []
    real = constrained._solved_target
    monkeypatch.setattr(constrained, "_solved_target", lambda m, e: solved.append(e) or real(m, e))
    mdp = B12.mdp()
    first = budget_target(mdp, 6.0)
    assert budget_target(B12.mdp(), 6.0) is first  # an equal MDP, built again: the same answer
    assert budget_target(mdp, 5.5) is not first and solved == [6.0, 5.5]
    with pytest.raises(QGreedyUCBError):
        budget_target(mdp, 0.01)  # infeasible: refused every time, never remembered
    caches.clear()
    again = budget_target(mdp, 6.0)
    assert again is not first and again.multiplier == first.multiplier


def test_the_least_power_is_solved_once_a_process_for_an_mdp(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """A planner checks its budget against the least power and then solves P1, which checks
    it again: one LP for both; another MDP is solved anew, and caches.clear() forgets."""
    import importlib

    from qgreedyucb import caches

    lp = importlib.import_module("qgreedyucb.solve.lp")
    caches.clear()
    solved: list[int] = []
    real = lp._solve
    monkeypatch.setattr(lp, "_solve", lambda *a, **k: solved.append(1) or real(*a, **k))
    first = lp.least_power(B12.mdp())
    assert lp.least_power(B12.mdp()) == first and len(solved) == 1
    lp.occupation_program(B12.mdp(), power_budget=6.0)
    assert len(solved) == 2  # P1 alone: its check of the least power is remembered
    other = QueueSystem(12, 5, 5, 0.3).mdp()
    assert lp.least_power(other) != first and len(solved) == 3
    caches.clear()
    assert lp.least_power(B12.mdp()) == first and len(solved) == 4
