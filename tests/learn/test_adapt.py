"""Changing traffic: phases, the adaptive forms, the detector, the study."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest

from qgreedyucb import QueueSchedulingEnv, QueueSchedulingVectorEnv, QueueSystem
from qgreedyucb.cli import main
from qgreedyucb.errors import QGreedyUCBError
from qgreedyucb.experiments import parse_experiment
from qgreedyucb.learn.adapt import AdaptSettings, simulate_detector, split_adapt
from qgreedyucb.learn.phases import build_phases, parse_schedule
from qgreedyucb.learn.runner import Run, run_seeds
from qgreedyucb.solve import policy_iteration

B12 = QueueSystem(12, 5, 5, 0.4)


@pytest.mark.parametrize("name", ["qgreedyucb", "qlearning", "certainty", "arl"])
def test_one_phase_is_bit_identical_to_a_plain_run(name: str) -> None:
    phases = build_phases(B12, parse_schedule("0.4:200000"))
    staged = Run(phases[0].mdp, name, steps=200_000, seed=3, phases=phases).advance().trace()
    plain = Run(B12.mdp(), name, steps=200_000, seed=3).advance().trace()
    for key in ("t", "average_reward", "regret", "coupled_regret", "greedy", "greedy_gain"):
        assert np.array_equal(getattr(staged, key), getattr(plain, key)), key


def test_phases_switch_at_the_stated_steps() -> None:
    """The arrival law and the costs change exactly at the boundaries: the shadow (the
    phase-wise optimum) earns each phase's reward, and the arrivals' frequency follows the
    schedule."""
    schedule = parse_schedule("0.2:30000,0.9:20000,0.5:25000")
    phases = build_phases(B12, schedule)
    run = Run(phases[0].mdp, "fixed", steps=75_000, seed=1, phases=phases)
    seen, ts = [], []
    while not run.done:
        run.next_checkpoint()
        ts.append(run.t)
        seen.append((run.t, run.state["phase"]))
    assert {30_000, 50_000, 75_000} <= set(ts)  # the boundaries are checkpoints
    # after slot t the loop holds the phase of slot t + 1
    assert all(ph == (t >= 30_000) + (t >= 50_000) for t, ph in seen)
    trace = run.trace()
    assert [p["start"] for p in trace.phases] == [0, 30_000, 50_000]
    assert [p["steps"] for p in trace.phases] == [30_000, 20_000, 25_000]
    for p, (alpha, _) in zip(trace.phases, schedule, strict=True):
        assert p["alpha"] == alpha
        assert p["optimal_gain"] == pytest.approx(
            policy_iteration(QueueSystem(12, 5, 5, alpha).mdp()).gain
        )
        # fixed follows the phase-wise optimum: it never loses to it, in any phase
        assert p["coupled_regret"] == 0.0
        assert p["recovered_after"] is not None


def test_environment_half_follows_the_schedule() -> None:
    """Arrivals drawn by the loop follow each phase's alpha (certainty counts them)."""
    schedule = parse_schedule("0.2:40000,0.8:40000")
    phases = build_phases(B12, schedule)
    run = Run(phases[0].mdp, "certainty", steps=80_000, seed=2, phases=phases)
    run.advance(until=40_000)
    seen = run.state["work"][10].copy()  # certainty's outcome counts
    assert seen[1] / seen.sum() == pytest.approx(0.2, abs=0.01)
    run.advance()
    later = run.state["work"][10] - seen
    assert later[1] / later.sum() == pytest.approx(0.8, abs=0.01)


def test_phase_runs_resume_and_agree_across_workers() -> None:
    phases = build_phases(B12, parse_schedule("0.3:30000,0.5:30000"))
    adapt = AdaptSettings(adapt="restart", detector_warmup=2000)
    whole = (
        Run(phases[0].mdp, "qgreedyucb", steps=60_000, seed=4, phases=phases, adapt=adapt)
        .advance()
        .trace()
    )
    half = Run(phases[0].mdp, "qgreedyucb", steps=60_000, seed=4, phases=phases, adapt=adapt)
    half.advance(until=int(half.grid[np.searchsorted(half.grid, 40_000)]))
    resumed = Run.restore(phases[0].mdp, half.snapshot(), phases=phases).advance().trace()
    assert np.array_equal(whole.average_reward, resumed.average_reward)
    assert whole.phases == resumed.phases
    one = run_seeds(
        phases[0].mdp,
        "certainty",
        steps=60_000,
        seeds=[0, 1],
        workers=1,
        phases=phases,
        adapt=adapt,
    )
    two = run_seeds(
        phases[0].mdp,
        "certainty",
        steps=60_000,
        seeds=[0, 1],
        workers=2,
        phases=phases,
        adapt=adapt,
    )
    for a, b in zip(one, two, strict=True):
        assert np.array_equal(a.coupled_regret, b.coupled_regret) and a.phases == b.phases


def test_detector_fires_on_a_change_and_is_quiet_on_a_stationary_stream() -> None:
    # a step change of 0.2 in either direction: an alarm within a few thousand slots
    for before, after in ((0.3, 0.5), (0.5, 0.3), (0.4, 0.5)):
        for seed in range(5):
            out = simulate_detector(before, after, 50_000, 100_000, seed=seed)
            assert out["false_alarms"] == 0
            assert out["delay"] is not None and out["delay"] < 5_000, (before, after, out)
    # stationary: the stated false-alarm rate is below 1e-8 per slot; 6e7 slots measured
    alarms = sum(
        simulate_detector(p, p, 10**9, 2 * 10**7, seed=s)["alarms"]
        for p, s in ((0.3, 0), (0.4, 1), (0.5, 2))
    )
    assert alarms <= 2  # expected <= 0.6 at the stated rate
    # a lower threshold alarms often: the measurement can see false alarms
    eager = AdaptSettings(adapt="restart", detector_threshold=10.0)
    assert simulate_detector(0.4, 0.4, 10**9, 10**6, seed=0, settings=eager)["alarms"] > 10


def test_adaptive_certainty_recovers_and_plain_does_not() -> None:
    phases = build_phases(B12, parse_schedule("0.3:300000,0.5:300000"))
    plain = Run(phases[0].mdp, "certainty", steps=600_000, seed=0, phases=phases)
    adaptive = Run(
        phases[0].mdp,
        "certainty",
        steps=600_000,
        seed=0,
        phases=phases,
        adapt=AdaptSettings(adapt="restart"),
    )
    p, a = plain.advance().trace(), adaptive.advance().trace()
    assert a.phases[1]["recovered_after"] is not None
    assert a.phases[1]["recovered_after"] <= 10**5
    assert a.final_coupled_regret < p.final_coupled_regret
    assert adaptive.state["work"][1][4] >= 1  # the detector fired (ALARMS)


def test_window_caps_visit_counts_and_relaxes_qhat() -> None:
    mdp = B12.mdp()
    run = Run(
        mdp, "qgreedyucb", steps=50_000, seed=1, adapt=AdaptSettings(adapt="window", window=100)
    ).advance()
    assert run.state["counts"].max() <= 100
    plain = Run(mdp, "qgreedyucb", steps=50_000, seed=1).advance()
    assert plain.state["counts"].max() > 100


def test_bad_schedules_and_adapt_settings() -> None:
    for text, where in [
        ("0.3:3e6,1.5:1e6", "phase 2: alpha=1.5"),
        ("0.3:0", "phase 1: steps"),
        ("0.3:2.5", "phase 1: steps=2.5"),
        ("x:1", "phase 1: 'x:1'"),
        ("0.3", "phase 1: '0.3'"),
        ("", "alpha_schedule=''"),
    ]:
        with pytest.raises(QGreedyUCBError, match=where.replace("(", r"\(")):
            parse_schedule(text)
    with pytest.raises(QGreedyUCBError, match="phase 2"):
        parse_schedule([[0.3, 10], [0.0, 10]])
    phases = build_phases(B12, parse_schedule("0.3:100,0.5:100"))
    with pytest.raises(QGreedyUCBError, match="shorter than the alpha_schedule"):
        Run(phases[0].mdp, "qlearning", steps=150, phases=phases)
    for values, text in [
        ({"adapt": "window", "window": 0}, "window=0"),
        ({"adapt": "restart", "detector_shift": 0.0}, "detector_shift=0.0"),
        ({"adapt": "restart", "detector_threshold": -1.0}, "detector_threshold=-1.0"),
        ({"adapt": "forget"}, "adapt='forget'"),
    ]:
        with pytest.raises(QGreedyUCBError, match=text):
            AdaptSettings(**values)
    with pytest.raises(QGreedyUCBError, match="needs adapt='window'"):
        split_adapt({"window": 10})
    with pytest.raises(QGreedyUCBError, match="pds has no adaptive form"):
        Run(B12.mdp(), "pds", steps=10, adapt=AdaptSettings(adapt="restart"))


def test_learn_command_with_a_schedule(capsys: pytest.CaptureFixture[str]) -> None:
    base = [
        "learn",
        "-B",
        "12",
        "-M",
        "5",
        "-C",
        "5",
        "--seeds",
        "2",
        "--workers",
        "1",
        "--no-progress",
    ]
    assert (
        main(
            [
                *base,
                "--alpha-schedule",
                "0.3:2e4,0.5:2e4",
                "--algo",
                "certainty",
                "--adapt",
                "restart",
                "--detector-warmup",
                "1000",
                "--json",
            ]
        )
        == 0
    )
    out = json.loads(capsys.readouterr().out)
    assert out["alpha_schedule"] == [[0.3, 20000], [0.5, 20000]]
    assert out["steps"] == 40_000 and out["adapt"]["adapt"] == "restart"
    for run in out["runs"]:
        assert [p["alpha"] for p in run["phases"]] == [0.3, 0.5]
        assert set(run["phases"][0]) >= {
            "alpha",
            "optimal_gain",
            "recovered_after",
            "coupled_regret",
            "start",
            "steps",
        }
    assert main([*base, "--alpha-schedule", "0.3:2e4,0.5:2e4"]) == 0
    assert "recovered after" in capsys.readouterr().out
    assert main([*base, "--alpha-schedule", "0.3:2e4,1.2:1e4"]) == 2
    assert "phase 2: alpha=1.2" in capsys.readouterr().err
    assert main([*base, "--alpha-schedule", "0.3:2e4", "--steps", "1e4"]) == 2
    assert "shorter than the alpha_schedule" in capsys.readouterr().err
    assert main([*base]) == 2
    assert "--alpha" in capsys.readouterr().err


def test_experiment_files_take_schedules_and_adapt(tmp_path) -> None:
    data = {
        "system": {
            "buffer": 6,
            "batch": 3,
            "max_tx": 3,
            "alpha_schedule": [[0.3, 5000], [0.6, 5000]],
        },
        "algorithms": [{"name": "qlearning", "adapt": ["none", "restart"]}],
        "run": {"steps": 10_000, "seeds": 2},
    }
    exp = parse_experiment(data, "t.toml")
    assert len(exp.runs) == 4
    assert {r.settings.get("adapt") for r in exp.runs} == {None, "restart"}
    assert exp.runs[0].label == "B6-M3-C3-a0.3-0.6-lam1"
    plain = parse_experiment({**data, "algorithms": [{"name": "qlearning"}]}, "p.toml")
    assert plain.runs[0].id in {r.id for r in exp.runs}  # adapt='none' keeps the plain id
    for bad, text in [
        ({**data["system"], "alpha": 0.4}, "takes the place of alpha"),
        ({**data["system"], "alpha_schedule": "0.3:5000,2:10"}, "phase 2: alpha=2.0"),
    ]:
        with pytest.raises(QGreedyUCBError, match=text):
            parse_experiment({**data, "system": bad}, "t.toml")
    with pytest.raises(QGreedyUCBError, match=r"shorter than the system\.alpha_schedule"):
        parse_experiment({**data, "run": {"steps": 100}}, "t.toml")
    with pytest.raises(QGreedyUCBError, match="unknown setting of pds"):
        parse_experiment({**data, "algorithms": [{"name": "pds", "adapt": "restart"}]}, "t")

    from qgreedyucb.experiments import run_experiment
    from qgreedyucb.experiments.store import load_results

    run_experiment(exp, tmp_path / "out", workers=1, progress=False)
    runs, _ = load_results(tmp_path / "out")
    assert runs["phases"].map(len).tolist() == [2, 2, 2, 2]
    assert sorted(runs["variant"].unique()) == ["qlearning", "qlearning(adapt=restart)"]
    from qgreedyucb.experiments import plot_results

    written = plot_results(tmp_path / "out")
    assert "phases_B6-M3-C3-a0.3-0.6-lam1.png" in {p.name for p in written}


def test_environments_take_a_schedule() -> None:
    env = QueueSchedulingEnv(12, 5, 5, alpha_schedule="0.1:2000,0.9:2000")
    env.reset(seed=0)
    arrivals = [env.step(0 if t % 2 else 1)[4]["arrival"] for t in range(4000)]
    assert np.mean(arrivals[:2000]) == pytest.approx(0.1, abs=0.03)
    assert np.mean(arrivals[2000:]) == pytest.approx(0.9, abs=0.03)
    env.reset(seed=0, options={"alpha": 0.5})
    assert env.mdp.delay[1] == pytest.approx(1 / 2.5)
    with pytest.raises(QGreedyUCBError, match=r"options\['alpha'\]=2"):
        env.reset(options={"alpha": 2})
    venv = QueueSchedulingVectorEnv(32, 12, 5, 5, alpha_schedule=[[0.2, 100], [0.8, 100]])
    venv.reset(seed=1)
    rates = [venv.step(np.zeros(32, dtype=np.int64))[4]["arrival"].mean() for _ in range(200)]
    assert np.mean(rates[:100]) == pytest.approx(0.2, abs=0.05)
    assert np.mean(rates[100:]) == pytest.approx(0.8, abs=0.05)


def test_traffic_study_table_and_figure(tmp_path) -> None:
    from qgreedyucb.studies import traffic

    exp = traffic.experiment(
        seeds=2, scale=0.01, learners=["qlearning", "certainty"], variants=["none", "restart"]
    )
    assert exp.runs[0].schedule == [(0.3, 30000), (0.5, 30000), (0.4, 30000)]
    study = traffic.run_traffic(
        tmp_path / "t",
        seeds=2,
        learners=["certainty"],
        variants=["none", "restart"],
        workers=1,
        progress=False,
    )
    assert [(r["learner"], r["adapt"]) for r in study.rows] == [
        ("certainty", "none"),
        ("certainty", "restart"),
    ]
    restart = study.rows[1]
    assert restart["paired_seeds"] == 2 and 0 <= restart["lower_than_plain"] <= 2
    assert "back within 1e5" in (tmp_path / "t" / "traffic.md").read_text()
    assert any(p.name.endswith(".png") for p in study.figures)
    with pytest.raises(QGreedyUCBError, match="variants: 'forget'"):
        traffic.experiment(variants=["forget"])


def test_the_budget_may_change_by_phase() -> None:
    from qgreedyucb.learn.constrained import BudgetSettings, budget_target

    schedule = parse_schedule("0.4:100000:6,0.4:100000:7")
    assert schedule == [(0.4, 100000, 6.0), (0.4, 100000, 7.0)]
    phases = build_phases(B12, schedule)
    budget = BudgetSettings(power_budget=6.0, multiplier_rule="queue", v=1000.0)
    trace = (
        Run(phases[0].mdp, "qlearning", steps=200_000, seed=0, phases=phases, budget=budget)
        .advance()
        .trace()
    )
    for p, E in zip(trace.phases, (6.0, 7.0), strict=True):
        target = budget_target(B12.mdp(), E)
        assert p["power_budget"] == E
        assert p["optimal_delay"] == pytest.approx(target.delay)
        assert p["optimal_multiplier"] == pytest.approx(target.multiplier)
        assert p["optimal_gain"] == pytest.approx(-(target.delay + target.multiplier * E))
        assert p["power_excess"] == pytest.approx(p["power"] / E - 1)
    # one phase under a budget is the plain budget run, bit for bit
    one = build_phases(B12, parse_schedule("0.4:50000:7"))
    staged = (
        Run(
            one[0].mdp,
            "qgreedyucb",
            steps=50_000,
            seed=1,
            phases=one,
            budget=BudgetSettings(power_budget=7.0),
        )
        .advance()
        .trace()
    )
    plain = (
        Run(B12.mdp(), "qgreedyucb", steps=50_000, seed=1, budget=BudgetSettings(power_budget=7.0))
        .advance()
        .trace()
    )
    for key in ("average_reward", "delay", "power", "multiplier", "coupled_regret"):
        assert np.array_equal(getattr(staged, key), getattr(plain, key)), key
    lp = (
        Run(
            phases[0].mdp,
            "certainty",
            steps=200_000,
            seed=0,
            phases=phases,
            budget=BudgetSettings(power_budget=6.0),
        )
        .advance()
        .trace()
    )
    assert [p["power_budget"] for p in lp.phases] == [6.0, 7.0]
    assert abs(lp.phases[1]["power_excess"]) < 0.02  # it re-plans when told its new budget
    with pytest.raises(QGreedyUCBError, match=r"phase 2: power_budget=1\.0: infeasible"):
        Run(
            phases[0].mdp,
            "qlearning",
            steps=200_000,
            phases=build_phases(B12, parse_schedule("0.4:100000:6,0.4:100000:1")),
            budget=budget,
        )
    with pytest.raises(QGreedyUCBError, match="phase 2: either every phase has a power"):
        parse_schedule("0.4:10:6,0.4:10")


def test_stored_policy_regret_is_the_phase_wise_one_as_in_the_trace(tmp_path) -> None:
    """load_results reads each checkpoint's policy regret against its own phase's optimum,
    as Trace.policy_regret does (not against the last phase's gain)."""
    from qgreedyucb.experiments import load_results, run_experiment
    from qgreedyucb.learn import make_settings

    data = {
        "system": {"buffer": 6, "batch": 3, "max_tx": 3, "alpha_schedule": "0.3:4000,0.7:4000"},
        "algorithms": [{"name": "qlearning"}],
        "run": {"steps": 8000, "seeds": 1, "checkpoints_per_decade": 5},
    }
    run_experiment(parse_experiment(data, "t.toml"), tmp_path, progress=False, workers=1)
    runs, checkpoints = load_results(tmp_path)
    phases = build_phases(QueueSystem(6, 3, 3, 0.3), parse_schedule("0.3:4000,0.7:4000"))
    trace = run_seeds(
        phases[0].mdp,
        "qlearning",
        make_settings("qlearning"),
        steps=8000,
        seeds=[0],
        workers=1,
        checkpoints_per_decade=5,
        phases=phases,
    )[0]
    stored = checkpoints.sort_values("t")["policy_regret"].to_numpy()
    gains = {p["optimal_gain"] for p in trace.phases}
    assert len(gains) == 2  # the two phases' optima differ, so a wrong reading would show
    np.testing.assert_allclose(stored, trace.policy_regret, rtol=0, atol=1e-12)
    assert runs["policy_regret"].iloc[0] == pytest.approx(trace.policy_regret[-1])


def test_phases_that_would_leave_a_given_value_unused_are_refused() -> None:
    from qgreedyucb.learn.constrained import BudgetSettings

    b6 = QueueSystem(buffer=6, batch=3, max_tx=3, alpha=0.4).mdp()
    phases = build_phases(B12, parse_schedule("0.4:1000,0.5:1000"))
    with pytest.raises(
        QGreedyUCBError, match=re.escape("mdp='B6-M3-C3-a0.4-lam1': the phases are built")
    ):
        Run(b6, "qlearning", steps=2000, phases=phases)
    Run(B12.mdp(), "qlearning", steps=2000, phases=phases)  # an equal system is the same
    budgets = build_phases(B12, parse_schedule("0.4:1000:6,0.4:1000:7"))
    with pytest.raises(QGreedyUCBError, match="phases: they carry power budgets"):
        Run(budgets[0].mdp, "qlearning", steps=2000, phases=budgets)
    with pytest.raises(QGreedyUCBError, match=r"power_budget=7\.0: has no effect, the phases"):
        Run(
            budgets[0].mdp,
            "qlearning",
            steps=2000,
            phases=budgets,
            budget=BudgetSettings(power_budget=7.0),
        )
    with pytest.raises(QGreedyUCBError, match=r"lam=5\.0: has no effect under a power budget"):
        run_seeds(
            QueueSystem(buffer=6, batch=3, max_tx=3, alpha=0.4, lam=5).mdp(),
            "qlearning",
            steps=1000,
            seeds=[0],
            budget=BudgetSettings(power_budget=3.0),
        )


def test_an_experiment_file_takes_per_phase_budgets_from_the_phases() -> None:
    from qgreedyucb.experiments import parse_experiment

    system = {"buffer": 12, "batch": 5, "max_tx": 5, "alpha_schedule": "0.4:1000:6,0.4:1000:7"}
    data = {"system": system, "algorithms": [{"name": "qlearning"}], "run": {"steps": 2000}}
    (spec,) = parse_experiment(data, "t.toml").runs
    assert spec.settings["power_budget"] == 6.0 and spec.label == "B12-M5-C5-a0.4-0.4-E6-7"
    cases = [
        ({"name": "qlearning", "power_budget": 9}, "algorithms[0].power_budget: has no effect"),
        ({"name": "pds"}, "algorithms[0]: the system's alpha_schedule phases carry power budgets"),
        (
            {"name": "qlearning", "v": 5},
            "algorithms[0].v: has an effect only with multiplier_rule=",
        ),
    ]
    for algorithm, text in cases:
        with pytest.raises(QGreedyUCBError) as caught:
            parse_experiment({**data, "algorithms": [algorithm]}, "t.toml")
        assert text in str(caught.value), str(caught.value)
    mixed = {**system, "alpha_schedule": ["0.4:1000:6,0.4:1000:7", "0.4:1000,0.5:1000"]}
    with pytest.raises(QGreedyUCBError, match="either every schedule's phases carry power"):
        parse_experiment({**data, "system": mixed}, "t.toml")
