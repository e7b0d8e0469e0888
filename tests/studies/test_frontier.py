"""Coupled regret, the fixed-policy learner and the learners that use the known structure."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from qgreedyucb import QueueSystem
from qgreedyucb.cli import main
from qgreedyucb.errors import QGreedyUCBError
from qgreedyucb.experiments import (
    load_results,
    paired_regret,
    parse_experiment,
    run_experiment,
    summarize,
)
from qgreedyucb.learn import Run, certainty, make_settings, run
from qgreedyucb.solve import evaluate, policy_iteration

B12 = QueueSystem(12, 5, 5, 0.4)


def test_the_optimal_policy_has_coupled_regret_zero_at_every_checkpoint() -> None:
    trace = run(B12.mdp(), "fixed", steps=200_000, seed=3)
    assert np.all(trace.coupled_regret == 0.0)
    assert np.any(trace.regret != 0.0)  # t g* - sum r carries the arrivals' noise
    assert abs(trace.final_regret) > 10
    assert trace.converged_at == 1


def test_coupled_regret_of_a_fixed_policy_grows_at_its_gain_gap() -> None:
    mdp = B12.mdp()
    policy = [0, 1, 1, 1, 1, 1, 1, 2, 3, 4, 5, 5, 5]
    gap = policy_iteration(mdp).gain - evaluate(mdp, np.array(policy)).gain
    steps = 2_000_000
    trace = run(
        mdp, "fixed", make_settings("fixed", policy=",".join(map(str, policy))), steps=steps, seed=1
    )
    assert trace.final_coupled_regret / steps == pytest.approx(gap, rel=0.05)
    assert list(trace.greedy[-1]) == policy and trace.converged_at is None


def test_same_seed_same_arrivals_for_every_learner() -> None:
    """The shadow optimal policy sees the same arrivals whatever the learner does, so its
    reward sum does not depend on the learner."""
    mdp = B12.mdp()
    sums = {
        name: Run(mdp, name, steps=50_000, seed=7).advance().state["shadow_sum"]
        for name in ("qgreedyucb", "qlearning", "fixed")
    }
    assert len(set(sums.values())) == 1


def test_the_shared_law_shortcut_gives_the_same_numbers(monkeypatch: pytest.MonkeyPatch) -> None:
    from qgreedyucb.learn import runner

    # the paper's system, and a general one whose rows have zero-probability outcomes
    # between positive ones (the channel never leaves state 0 for 1)
    for mdp in (
        QueueSystem(10, 5, 4, 0.4, overflow="drop").mdp(),
        QueueSystem(
            10, 5, 4, 0.4, overflow="drop", channel_gains="1,0.5", channel_matrix="1,0;0.3,0.7"
        ).mdp(),
    ):
        fast = Run(mdp, "qlearning", steps=100_000, seed=2).advance().trace()
        real = runner.make_advance
        with monkeypatch.context() as m:
            m.setattr(
                runner,
                "make_advance",
                lambda act, update, shared, gaps, recipe=None, real=real: real(
                    act, update, False, gaps
                ),
            )
            slow = Run(mdp, "qlearning", steps=100_000, seed=2).advance().trace()
        np.testing.assert_array_equal(fast.coupled_regret, slow.coupled_regret)
        assert fast.final_coupled_regret != 0


@pytest.mark.parametrize(
    ("policy", "message"),
    [
        ("0,1,x", "policy='0,1,x': must be 'optimal' or integers separated by commas"),
        ("0,1,2", "has 3 actions; the system has 13 states"),
        ("5,1,2,2,2,2,3,3,3,3,4,4,5", "action 5 is not valid in state 0; allowed there: [0]"),
    ],
)
def test_bad_fixed_policies_are_refused(policy: str, message: str) -> None:
    with pytest.raises(QGreedyUCBError, match=message.replace("[", r"\[").replace("]", r"\]")):
        Run(B12.mdp(), "fixed", make_settings("fixed", policy=policy), steps=10)


def test_learn_json_has_coupled_regret_per_run_and_checkpoint(
    capsys: pytest.CaptureFixture[str],
) -> None:
    assert (
        main(
            [
                "learn",
                "--algo",
                "fixed",
                "-B",
                "6",
                "-M",
                "3",
                "-C",
                "3",
                "--alpha",
                "0.4",
                "--steps",
                "1e4",
                "--seeds",
                "2",
                "--no-progress",
                "--json",
            ]
        )
        == 0
    )
    data = json.loads(capsys.readouterr().out)
    for r in data["runs"]:
        assert r["coupled_regret"] == 0.0
        assert r["checkpoints"]["coupled_regret"] == [0.0] * len(r["checkpoints"]["t"])
    assert (
        main(
            [
                "learn",
                "--algo",
                "fixed",
                "--policy",
                "0,1,2",
                "-B",
                "6",
                "-M",
                "3",
                "-C",
                "3",
                "--alpha",
                "0.4",
                "--steps",
                "10",
            ]
        )
        == 2
    )


def test_store_summary_and_paired_comparisons_carry_both_regrets(tmp_path: Path) -> None:
    path = tmp_path / "c.toml"
    path.write_text(
        'name = "c"\n[system]\nbuffer = 6\nbatch = 3\nmax_tx = 3\nalpha = 0.4\n'
        '[[algorithms]]\nname = "qgreedyucb"\n[[algorithms]]\nname = "fixed"\n'
        "[run]\nsteps = 10_000\nseeds = 3\n"
    )
    assert (
        main(["run", str(path), "--out", str(tmp_path / "r"), "--no-progress", "--workers", "1"])
        == 0
    )
    runs, checkpoints = load_results(tmp_path / "r")
    assert {"regret", "coupled_regret"} <= set(checkpoints.columns)
    assert (runs.loc[runs["algorithm"] == "fixed", "coupled_regret"] == 0).all()
    summary = summarize(runs, checkpoints)
    assert {"regret", "coupled_regret"} <= set(summary["metric"])
    paired = paired_regret(runs, checkpoints)
    assert set(paired["measure"]) == {"regret", "coupled_regret"}
    # the optimal policy's rewards cancel in a paired difference: the same for both measures
    by = paired.set_index(["measure", "t"])["difference"]
    np.testing.assert_allclose(by["regret"].to_numpy(), by["coupled_regret"].to_numpy())
    text = (tmp_path / "r" / "statistics.csv").read_text()
    assert "coupled_regret" in text
    figures = {p.name for p in (tmp_path / "r" / "figures").iterdir()}
    assert "coupled_regret_B6-M3-C3-a0.4-lam1.png" in figures
    assert "coupled_regret_loglog_B6-M3-C3-a0.4-lam1.png" in figures


def test_a_run_folder_from_before_coupled_regret_is_outdated_not_mixed(tmp_path: Path) -> None:
    exp = parse_experiment(
        {
            "name": "c",
            "system": {"buffer": 6, "batch": 3, "max_tx": 3, "alpha": 0.4},
            "algorithms": [{"name": "qlearning"}],
            "run": {"steps": 1000, "seeds": 1},
        },
        "c.toml",
    )
    run_experiment(exp, tmp_path / "r", workers=1, progress=False)
    folder = next((tmp_path / "r" / "runs").iterdir())
    summary = json.loads((folder / "summary.json").read_text())
    del summary["coupled_regret"]
    (folder / "summary.json").write_text(json.dumps(summary))
    from qgreedyucb.experiments import ResultStore

    assert ResultStore(tmp_path / "r").check(folder.name).startswith("outdated")
    with pytest.warns(Warning, match="outdated"):
        report = run_experiment(exp, tmp_path / "r", workers=1, progress=False)
    assert len(report.computed) == 1


def test_a_qgreedyucb_run_recorded_off_q_is_outdated_and_others_are_kept(tmp_path: Path) -> None:
    """Runs written before the greedy policy was read off the table the learner acts on
    (record version 1): Q-greedyUCB's plain runs would record other policies now, so they are
    set aside and run again; Q-learning's and every budget run's are the same, so kept."""
    from qgreedyucb.experiments import ResultStore

    exp = parse_experiment(
        {
            "system": {"buffer": 6, "batch": 3, "max_tx": 3, "alpha": 0.4},
            "algorithms": [
                {"name": "qgreedyucb"},
                {"name": "qlearning"},
                {"name": "qgreedyucb", "power_budget": 6.0},
            ],
            "run": {"steps": 1000, "seeds": 1},
        },
        "g.toml",
    )
    run_experiment(exp, tmp_path / "r", workers=1, progress=False)
    store = ResultStore(tmp_path / "r")
    for spec in exp.runs:
        summary = json.loads((store.path(spec.id) / "summary.json").read_text())
        assert summary.pop("record") == 2
        (store.path(spec.id) / "summary.json").write_text(json.dumps(summary))
    outdated = [r for r in exp.runs if store.check(r.id)]
    assert [(r.algorithm, "power_budget" in r.settings) for r in outdated] == [
        ("qgreedyucb", False)
    ]
    assert store.check(outdated[0].id).startswith("outdated: its greedy policies")
    with pytest.warns(Warning, match="outdated"):
        report = run_experiment(exp, tmp_path / "r", workers=1, progress=False)
    assert report.computed == [outdated[0].id]


# --- learners that use the known structure --------------------------------------------------

B6 = QueueSystem(6, 3, 3, 0.4)


def test_certainty_plans_on_the_doubling_schedule_and_ends_optimal() -> None:
    r = Run(B6.mdp(), "certainty", steps=100_000, seed=0).advance()
    trace = r.trace()
    stats = r.state["work"][certainty.STATS]
    assert stats[1] == 17  # plans at 1, 2, 4, ..., 65536
    assert trace.converged_at is not None
    assert 0 <= trace.final_coupled_regret < 200


def test_pds_ends_optimal_and_near_the_shadow() -> None:
    for seed in range(3):
        trace = run(B6.mdp(), "pds", steps=100_000, seed=seed)
        assert trace.converged_at is not None
        assert abs(trace.final_coupled_regret) < 1000


def test_structure_learners_refuse_a_system_without_exogenous_outcomes() -> None:
    from shared import tiny_mdp

    for name in ("certainty", "pds"):
        with pytest.raises(QGreedyUCBError, match="has no exogenous outcome structure"):
            Run(tiny_mdp(), name, steps=10)


@pytest.mark.parametrize(
    ("name", "values", "message"),
    [
        ("certainty", {"prior": 0}, "prior=0: must be a finite number > 0"),
        ("certainty", {"moved": 2.0}, r"moved=2.0: must lie in \(0, 1\]"),
        ("certainty", {"delta": 1.0}, r"delta=1.0: must lie in \(0, 1\)"),
        ("certainty", {"tol": 0.0}, "tol=0.0: must be a finite number > 0"),
        ("certainty", {"optimism": "maybe"}, "optimism='maybe': allowed: 'none', 'pessimistic'"),
        ("pds", {"phi": -1.0}, "phi=-1.0: must be a finite number > 0"),
        ("pds", {"virtual": "yes"}, "virtual='yes': allowed: 'on', 'off'"),
        ("pds", {"reference": -1}, "reference=-1: must be a post-decision state index >= 0"),
    ],
)
def test_bad_settings_of_new_learners_get_one_line_errors(
    name: str, values: dict, message: str
) -> None:
    with pytest.raises(QGreedyUCBError, match=message):
        make_settings(name, **values)


def test_pds_reference_must_be_a_post_decision_state() -> None:
    with pytest.raises(
        QGreedyUCBError,
        match=r"reference=9: must be a post-decision state "
        r"of the system, 0..3",
    ):
        Run(B6.mdp(), "pds", make_settings("pds", reference=9), steps=10)


# --- the paper's ARL: reward-rate rules, by hand --------------------------------------------


def test_arl_reward_rate_rules_three_steps_by_hand() -> None:
    from test_house import g, replay

    beta = 0.3
    pinned = {"beta": beta, "reference": 1, "ref_action": 0}  # Q(1, 0) pinned
    # greedy flags of the three steps: (0,1) ties at 0 (greedy), (1,0) only action (greedy),
    # then Q(0,1) < Q(0,0) = 0 (not greedy)
    Q, _, sc = replay("arl", rho="greedy", **pinned)
    rho = 0.0
    td = -1.0 - rho
    q01, rho = g(1) * td, rho + beta * td
    td = -2.0 - rho + 0.0 - 0.0
    rho += beta * td
    q01 += g(2) * (-1.0 - rho + 0.0 - q01)  # not greedy: rho stays
    assert Q[0, 1] == pytest.approx(q01, rel=1e-14) and sc[0] == pytest.approx(rho, rel=1e-14)

    Q, _, sc = replay("arl", rho="mean", **pinned)
    q01 = g(1) * (-1.0 - 0.0)
    rho = -1.0  # mean of the greedy rewards: -1
    rho = (-1.0 - 2.0) / 2  # then -1 and -2
    q01 += g(2) * (-1.0 - rho + 0.0 - q01)
    assert Q[0, 1] == pytest.approx(q01, rel=1e-14) and sc[0] == pytest.approx(rho, rel=1e-14)
    assert sc[1] == 2  # two greedy steps counted

    Q, _, sc = replay("arl", pin="off", beta=beta)  # every step, and Q(1, 0) learns too
    rho = 0.0
    td = -1.0
    q01, rho = g(1) * td, rho + beta * td
    td = -2.0 - rho + 0.0 - 0.0
    q10, rho = g(1) * td, rho + beta * td
    td = -1.0 - rho + q10 - q01
    q01, rho = q01 + g(2) * td, rho + beta * td
    assert Q[1, 0] == pytest.approx(q10, rel=1e-14) and Q[0, 1] == pytest.approx(q01, rel=1e-14)
    assert sc[0] == pytest.approx(rho, rel=1e-14)


# --- generic learners with regret guarantees and their planner ------------------------------


def test_value_iteration_on_the_true_model_finds_the_exact_optimum() -> None:
    from qgreedyucb.learn.kernel import valid_lists
    from qgreedyucb.learn.planning import value_iteration

    for system in (B12, QueueSystem(10, 5, 4, 0.4, overflow="drop", drop_penalty=1.0)):
        mdp = system.mdp()
        S, A = mdp.valid.shape
        dense = np.zeros((S, A, S))  # the same law over successor states (K = S)
        for k in range(mdp.next_state.shape[2]):
            np.add.at(
                dense,
                (np.arange(S)[:, None], np.arange(A)[None, :], mdp.next_state[:, :, k]),
                mdp.next_prob[:, :, k],
            )
        succ = np.broadcast_to(np.arange(S), (S, A, S)).copy()
        valid, n_valid = valid_lists(mdp.valid)
        policy = np.zeros(S, dtype=np.int64)
        for sign, identity in ((0, True), (1, True), (-1, False)):  # radius 0: all the same
            h = np.zeros(S)
            gain, _ = value_iteration(
                succ,
                dense,
                mdp.reward,
                np.zeros((S, A)),
                sign,
                identity,
                valid,
                n_valid,
                h,
                np.zeros(S),
                np.zeros(S, dtype=np.int64),
                np.zeros(S),
                policy,
                0.5,
                1e-10,
                100_000,
            )
            exact = policy_iteration(mdp)
            assert gain == pytest.approx(exact.gain, abs=1e-8)
            assert evaluate(mdp, policy).gain == pytest.approx(exact.gain, abs=1e-9)


def test_optimism_moves_mass_to_the_best_successor_within_the_radius() -> None:
    from qgreedyucb.learn.planning import _continuation

    h = np.array([0.0, 5.0, -3.0])
    succ = np.array([[[0, 1, 2]]])
    prob = np.array([[[0.5, 0.2, 0.3]]])
    order = np.array([1, 0, 2])  # h descending
    # optimism: +0.2 on the best successor (1), taken from the worst (2): (0.5, 0.4, 0.1)
    best = _continuation(0, 0, h, succ, prob, 0.4, 1, True, order, np.zeros(3))
    assert best == pytest.approx(0.5 * 0 + 0.4 * 5 + 0.1 * -3)
    # pessimism: +0.2 on the worst (2), taken from the best first (1): (0.5, 0.0, 0.5)
    worst = _continuation(
        0, 0, h, succ, prob, 0.4, -1, False, np.zeros(3, dtype=np.int64), np.zeros(3)
    )
    assert worst == pytest.approx(0.5 * 0 + 0.0 * 5 + 0.5 * -3)
    # a radius of 2 or more: all the mass on the best successor
    assert _continuation(0, 0, h, succ, prob, 2.5, 1, True, order, np.zeros(3)) == 5.0


@pytest.mark.parametrize("name", ["ucrl2", "psrl", "optimistic_q"])
def test_generic_learners_run_and_improve_on_b6(name: str) -> None:
    mdp = B6.mdp()
    early = run(mdp, name, steps=1_000, seed=0)
    late = run(mdp, name, steps=300_000, seed=0)
    assert late.final_average_reward > early.final_average_reward
    # UCRL2 explores the longest (its confidence sets are wide): 0.5 holds all three here
    assert late.greedy_gain[-1] >= policy_iteration(mdp).gain - 0.5


@pytest.mark.parametrize(
    ("name", "values", "message"),
    [
        ("ucrl2", {"delta": 0.0}, r"delta=0.0: must lie in \(0, 1\)"),
        ("ucrl2", {"reward_range": -1.0}, "reward_range=-1.0: must be a finite number >= 0"),
        ("psrl", {"prior": 0.0}, "prior=0.0: must be a finite number > 0"),
        ("psrl", {"tol": -1.0}, "tol=-1.0: must be a finite number > 0"),
        ("optimistic_q", {"gamma": 1.0}, r"gamma=1.0: must lie in \(0, 1\)"),
        ("optimistic_q", {"c": 0.0}, "c=0.0: must be a finite number > 0"),
    ],
)
def test_bad_settings_of_generic_learners_get_one_line_errors(
    name: str, values: dict, message: str
) -> None:
    with pytest.raises(QGreedyUCBError, match=message):
        make_settings(name, **values)


# --- the frontier command ---------------------------------------------------------------------


def test_frontier_command_writes_its_table_and_resumes(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    args = [
        "frontier",
        "--out",
        str(tmp_path / "f"),
        "--steps",
        "1e3",
        "--seeds",
        "2",
        "--system",
        "B12",
        "--learner",
        "qgreedyucb",
        "--learner",
        "certainty",
        "--no-progress",
        "--json",
    ]
    assert main(args) == 0
    data = json.loads(capsys.readouterr().out)
    assert [r["learner"] for r in data["rows"]] == ["qgreedyucb", "certainty"]
    assert (tmp_path / "f" / "frontier.md").read_text().count("| certainty |") == 1
    assert (tmp_path / "f" / "frontier.csv").exists()
    assert main(args) == 0  # again: every run found done
    assert json.loads(capsys.readouterr().out)["rows"] == data["rows"]


def test_frontier_refuses_unknown_systems_and_learners(tmp_path: Path) -> None:
    assert main(["frontier", "--out", str(tmp_path / "f"), "--system", "B99"]) == 2
    assert main(["frontier", "--out", str(tmp_path / "g"), "--learner", "fixed"]) == 2


def test_frontier_slope_reads_the_last_decades() -> None:
    from qgreedyucb.studies.frontier import slope

    assert slope(np.array([1e5, 1e7]), np.array([10.0, 1000.0])) == pytest.approx(1.0)
    assert slope(np.array([1e5, 1e7]), np.array([10.0, 100.0])) == pytest.approx(0.5)
    assert np.isnan(slope(np.array([1e5, 1e7]), np.array([-1.0, 100.0])))


def test_an_exogenous_structure_that_does_not_fit_the_arrays_is_refused() -> None:
    from dataclasses import replace as dc_replace

    from qgreedyucb.mdp import Exogenous, TabularMDP

    mdp = B6.mdp()
    assert mdp.exogenous is not None
    fields = {
        k: getattr(mdp, k)
        for k in (
            "valid",
            "next_state",
            "next_prob",
            "delay",
            "power",
            "drops",
            "lam",
            "drop_penalty",
            "start_state",
        )
    }
    post = mdp.exogenous.post.copy()
    post[3, 1] = 0  # q=3 sending 1 leaves 2, not 0
    with pytest.raises(QGreedyUCBError, match="post-decision state 0 disagree"):
        TabularMDP(**fields, exogenous=Exogenous(mdp.exogenous.law, post, ("a", "b")))
    with pytest.raises(
        QGreedyUCBError,
        match=r"next_prob\[0, 0\] = \[0.6, 0.4\] is not the "
        r"law \[0.5, 0.5\]",
    ):
        TabularMDP(**fields, exogenous=dc_replace(mdp.exogenous, law=np.array([0.5, 0.5])))


def test_with_weights_keeps_the_post_decision_tables_right() -> None:
    mdp = QueueSystem(10, 5, 4, 0.4, overflow="drop", drop_penalty=2.0).mdp()
    for lam, weight in ((3.0, 1.0), (1.0, 0.0), (0.5, 0.25)):
        fast = mdp.with_weights(lam, weight)
        from qgreedyucb.mdp import TabularMDP

        checked = TabularMDP(
            valid=fast.valid,
            next_state=fast.next_state,
            next_prob=fast.next_prob,
            delay=fast.delay,
            power=fast.power,
            drops=fast.drops,
            lam=fast.lam,
            drop_penalty=fast.drop_penalty,
            exogenous=mdp.exogenous,
        )
        for a, b in zip(fast.post_decision(), checked.post_decision(), strict=True):
            np.testing.assert_allclose(a, b)


@pytest.mark.parametrize("name", ["certainty", "psrl", "ucrl2", "fixed", "pds"])
def test_recorded_policies_are_copies_not_the_learners_live_array(name: str) -> None:
    r = Run(B12.mdp(), name, steps=20_000, seed=0)
    r.next_checkpoint()  # the first checkpoint
    first = r.records["greedy"][0].copy()
    r.advance()
    np.testing.assert_array_equal(r.records["greedy"][0], first)
    for rec in r.records["greedy"]:
        assert all(rec is not w for w in r.state["work"])


def test_certainty_policy_history_is_its_own() -> None:
    trace = run(B12.mdp(), "certainty", steps=100_000, seed=0)
    # the plan at step 1 (alpha estimated from one outcome) is not the final one
    assert list(trace.greedy[0]) != list(trace.greedy[-1])
