"""qgreedyucb tune: the space from the declarations, trials as runs, resuming, sharing, the
held-out table, and bad input refused before any trial."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

optuna = pytest.importorskip("optuna")

from qgreedyucb import QueueSystem  # noqa: E402
from qgreedyucb.errors import QGreedyUCBError  # noqa: E402
from qgreedyucb.experiments.store import ResultStore  # noqa: E402
from qgreedyucb.learn import Run, make_settings  # noqa: E402
from qgreedyucb.tune import default_space, parse_space, tune  # noqa: E402
from qgreedyucb.tune.space import base_settings  # noqa: E402
from qgreedyucb.tune.study import make_setup  # noqa: E402
from qgreedyucb.tune.trials import TrialRuns, objective_value  # noqa: E402

PAPER = QueueSystem(12, 5, 5, 0.4)
SYSTEM = ["-B", "12", "-M", "5", "-C", "5", "--alpha", "0.4"]


def cli(*args: str, check: bool = True) -> subprocess.CompletedProcess[str]:
    proc = subprocess.run(
        [sys.executable, "-m", "qgreedyucb", *args], capture_output=True, text=True
    )
    if check:
        assert proc.returncode == 0, proc.stderr
    return proc


def test_the_default_space_is_the_declared_one() -> None:
    space = default_space("qgreedyucb", {})
    names = [d.name for d in space.dimensions]
    assert set(names) == {"phi", "theta", "step", "omega", "sigma", "delta"}
    assert names.index("step") < names.index("omega"), "a setting omega needs comes first"
    assert "sigma" not in [d.name for d in default_space("qgreedyucb", {"sigma": 2.0}).dimensions]
    budget = [d.name for d in default_space("qlearning", {"power_budget": 6.0}).dimensions]
    assert {"kp", "ki", "smoothing", "eta0", "v", "epsilon"} <= set(budget)
    assert "power_budget" not in budget


def test_a_dimension_is_searched_only_where_it_has_an_effect() -> None:
    space = parse_space("step=harmonic|power,omega,phi=0.5:2", "qlearning", {})
    base = base_settings("qlearning", {})
    harmonic = space.suggest(optuna.trial.FixedTrial({"step": "harmonic", "phi": 1.0}), base)
    assert harmonic == {"step": "harmonic", "phi": 1.0}
    power = space.suggest(optuna.trial.FixedTrial({"step": "power", "omega": 0.7, "phi": 1}), base)
    assert power["omega"] == 0.7
    fixed = parse_space("theta=3,step=power,omega=0.6:0.9", "qlearning", {})
    assert dict(fixed.fixed) == {"theta": 3.0, "step": "power"}
    assert [d.name for d in fixed.dimensions] == ["omega"]


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("foo=1:2", "--space: 'foo' is not a setting of qgreedyucb; allowed: phi, theta"),
        ("phi=0:2", "--space: phi=0:2:linear: phi=0.0: must be a finite number > 0"),
        ("step=power,omega=0.3:1", "--space: omega=0.3:1:linear: omega=0.3: must lie in (0.5, 1]"),
        ("phi=0:2:log", "a log scale needs LOW > 0"),
        ("phi=1:2:cubic", "scale 'cubic'; allowed: log, linear"),
        ("phi=2:1", "needs LOW < HIGH"),
        ("step=slow|power", "'slow' is not a value of step; allowed: harmonic|power"),
        ("reference", "reference declares no range to search"),
        ("sigma=1:2,sigma=2:3", "sigma is given twice"),
        ("kp=0.1:1", "'kp' is not a setting of qgreedyucb; allowed"),
    ],
)
def test_bad_space_is_refused_by_name(text: str, message: str) -> None:
    with pytest.raises(QGreedyUCBError) as err:
        parse_space(text, "qgreedyucb", {})
    assert message in str(err.value)


def test_objectives_read_the_checkpoints() -> None:
    curve = {
        "t": np.array([10, 100, 1000]),
        "coupled_regret": np.array([1.0, 5.0, 9.0]),
        "gap": np.array([0.5, 0.0, 0.0]),
        "optimal": np.array([False, True, True]),
    }
    assert objective_value("coupled_regret", curve, 100, 1000) == 5.0
    assert objective_value("final_gap", curve, 10, 1000) == 0.5
    assert objective_value("converged_at", curve, 1000, 1000) == 100
    never = {**curve, "optimal": np.array([True, True, False])}
    assert objective_value("converged_at", never, 1000, 1000) == 2000, "twice the horizon"


def test_a_run_stopped_early_is_stored_as_the_shorter_run_it_is(tmp_path: Path) -> None:
    setup, _ = make_setup(
        PAPER,
        "qlearning",
        {},
        phases=None,
        space=None,
        steps=10_000,
        seeds=1,
        held_out=1,
        seed0=4,
        objective="coupled_regret",
    )
    store = ResultStore(tmp_path)
    flat = setup.flat({"phi": 0.5})
    mdp = PAPER.mdp()
    from qgreedyucb.solve import policy_iteration

    sol = policy_iteration(mdp)
    runs = TrialRuns(setup, flat, store, (sol.gain, sol.greedy.tolist()))
    at_1000 = runs.value(1000)
    (run_id,) = runs.keep(1000)
    stored = store.trace_table(run_id)
    alone = Run(mdp, "qlearning", make_settings("qlearning", phi=0.5), steps=1000, seed=4)
    trace = alone.advance().trace()
    np.testing.assert_array_equal(stored["t"].to_numpy(), trace.t)
    np.testing.assert_array_equal(stored["coupled_regret"].to_numpy(), trace.coupled_regret)
    assert at_1000 == trace.final_coupled_regret
    again = TrialRuns(setup, flat, store, (sol.gain, sol.greedy.tolist()))
    assert again.value(1000) == at_1000 and not again.live, "read from the store, not run"


def test_tune_runs_resumes_and_reports_held_out(tmp_path: Path) -> None:
    out = tmp_path / "t"
    kwargs = dict(
        trials=6,
        steps=10_000,
        seeds=2,
        held_out=3,
        out=out,
        workers=1,
        progress=False,
        space="phi=0.2:5:log,sigma=0.05:5:log",
    )
    first = tune(PAPER, "qgreedyucb", **kwargs)  # type: ignore[arg-type]
    d = first.to_dict()
    assert d["trials"] == 6 and d["ran"] == 6 and d["complete"] + d["pruned"] == 6
    assert set(d["best"]) == {"phi", "sigma"}
    held = d["held_out"]
    assert held["seeds"] == [2, 3, 4]
    for key in ("tuned", "default", "difference"):
        assert held[key]["low"] <= held[key]["mean"] <= held[key]["high"]
    assert held["difference"]["mean"] == pytest.approx(
        held["tuned"]["mean"] - held["default"]["mean"]
    )
    assert (out / "tune.md").exists() and (out / "figures" / "history.png").exists()
    assert json.loads((out / "tune.json").read_text())["setup"]["seeds"] == [0, 1]
    again = tune(PAPER, "qgreedyucb", **kwargs)  # type: ignore[arg-type]
    assert again.ran == 0 and again.trials == 6
    more = tune(PAPER, "qgreedyucb", **{**kwargs, "trials": 8})  # type: ignore[arg-type]
    assert more.ran == 2 and more.trials == 8
    with pytest.raises(QGreedyUCBError, match=r"made for another setup .*steps"):
        tune(PAPER, "qgreedyucb", **{**kwargs, "steps": 20_000, "study": first.study})  # type: ignore[arg-type]


def test_a_killed_tune_resumes_without_repeating_finished_trials(tmp_path: Path) -> None:
    out = tmp_path / "k"
    args = [
        "tune",
        *SYSTEM,
        "--algo",
        "qlearning",
        "--trials",
        "12",
        "--steps",
        "2e5",
        "--seeds",
        "2",
        "--held-out",
        "2",
        "--workers",
        "1",
        "--out",
        str(out),
        "--space",
        "phi=0.2:5:log,epsilon=0.001:0.2:log",
        "--no-progress",
        "--json",
    ]
    proc = subprocess.Popen(
        [sys.executable, "-m", "qgreedyucb", *args],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    url = f"sqlite:///{out / 'study.db'}"
    ended: dict[int, float] = {}
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and len(ended) < 3:
        time.sleep(0.5)
        try:
            (name,) = optuna.study.get_all_study_names(url)
            study = optuna.load_study(study_name=name, storage=url)
        except Exception:
            continue
        ended = {t.number: t.value for t in study.trials if t.state.name == "COMPLETE"} | {
            t.number: -1.0 for t in study.trials if t.state.name == "PRUNED"
        }
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    assert len(ended) >= 3, "the tune made no progress to kill"
    study = optuna.load_study(study_name=name, storage=url)
    before = {t.number: t.value for t in study.trials if t.state.name in ("COMPLETE", "PRUNED")}
    result = json.loads(cli(*args).stdout)
    assert result["trials"] == 12 and result["ran"] == 12 - len(before)
    study = optuna.load_study(study_name=name, storage=url)
    for number, value in before.items():  # the finished trials kept, not run again
        assert study.trials[number].value == value
    states = [t.state.name for t in study.trials]
    assert "RUNNING" not in states
    assert states.count("COMPLETE") + states.count("PRUNED") == 12


def test_two_tunes_on_one_storage_share_the_study(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'shared.db'}"
    args = [
        "tune",
        *SYSTEM,
        "--algo",
        "qlearning",
        "--trials",
        "10",
        "--steps",
        "1e4",
        "--seeds",
        "2",
        "--held-out",
        "2",
        "--workers",
        "1",
        "--storage",
        url,
        "--study",
        "shared",
        "--space",
        "phi=0.2:5:log",
        "--no-progress",
        "--json",
    ]
    procs = [
        subprocess.Popen(
            [sys.executable, "-m", "qgreedyucb", *args, "--out", str(tmp_path / f"o{i}")],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for i in range(2)
    ]
    outs = [p.communicate(timeout=300) for p in procs]
    for p, (_, err) in zip(procs, outs, strict=True):
        assert p.returncode == 0, err
    results = [json.loads(o) for o, _ in outs]
    study = optuna.load_study(study_name="shared", storage=url)
    finished = [t for t in study.trials if t.state.name in ("COMPLETE", "PRUNED")]
    assert 10 <= len(finished) <= 11  # (a race of the two checks can add one)
    assert sum(r["ran"] for r in results) == len(finished)


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--space", "foo=1:2"], "--space: 'foo' is not a setting of qgreedyucb"),
        (["--space", "sigma=-1:2"], "--space: sigma=-1:2:linear: sigma=-1.0: must be"),
        (["--objective", "fast"], "--objective='fast': allowed: coupled_regret"),
        (["--storage", "sqlite:////nonexistent/x/y.db"], "--storage='sqlite:////nonexistent"),
        (["--storage", "journal:/nonexistent/x.log"], "cannot be opened"),
        (["--storage", "nosuchdb://x"], "cannot be opened"),
        (["--trials", "0"], "--trials=0: allowed: 1 to"),
        (["--power-budget", "0.1"], "power_budget"),
    ],
)
def test_bad_input_is_one_line_before_any_trial(
    tmp_path: Path, extra: list[str], message: str
) -> None:
    out = tmp_path / "bad"
    proc = cli("tune", *SYSTEM, "--out", str(out), *extra, check=False)
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and message in proc.stderr, proc.stderr
    assert not (out / "study.db").exists() and not (out / "results" / "runs").exists()


def test_a_dimension_that_could_never_take_effect_is_refused() -> None:
    with pytest.raises(QGreedyUCBError, match="omega has an effect only with step='power'"):
        parse_space("omega=0.6:0.9", "qlearning", {})
    with pytest.raises(QGreedyUCBError, match="kp has an effect only with multiplier_rule="):
        parse_space("kp=0.01:1", "qlearning", {"power_budget": 6.0, "multiplier_rule": "dual"})
    assert [d.name for d in parse_space("step=power|harmonic,omega", "qlearning", {}).dimensions]


def test_a_trial_worse_than_the_median_at_a_decade_is_pruned(tmp_path: Path) -> None:
    """The coupled regret only grows, so the rule compares each decade's value itself."""
    result = tune(
        PAPER,
        "qlearning",
        trials=14,
        steps=100_000,
        seeds=2,
        held_out=2,
        workers=1,
        out=tmp_path / "p",
        progress=False,
        space="phi=0.05:20:log,epsilon=0.0001:0.5:log",
    )
    assert result.pruned >= 1
    study = optuna.load_study(study_name=result.study, storage=result.storage)
    done = [t for t in study.trials if t.state.name == "COMPLETE"]
    for trial in study.trials:
        if trial.state.name != "PRUNED":
            continue
        step = max(trial.intermediate_values)
        assert step >= 10_000 and step == trial.user_attrs["pruned_at"]
        before = [t for t in done if t.number < trial.number and step in t.intermediate_values]
        assert trial.intermediate_values[step] > np.median(
            [t.intermediate_values[step] for t in before]
        )


def test_tune_under_a_power_budget_and_under_a_schedule(tmp_path: Path) -> None:
    """The constrained form (its rule's gains in the space) and traffic in phases: the same
    objective, runs scored as learn scores them."""
    budget = tune(
        PAPER,
        "qlearning",
        fixed={"power_budget": 6.0},
        trials=3,
        steps=5_000,
        seeds=1,
        held_out=2,
        workers=1,
        out=tmp_path / "b",
        progress=False,
        space="kp=0.01:1:log,phi",
    )
    assert set(budget.best) <= {"kp", "phi"} and budget.trials == 3
    store = ResultStore(tmp_path / "b" / "results")
    ids, _ = store.scan()
    specs = [store.spec(i) for i in ids]
    assert all(s.settings["power_budget"] == 6.0 for s in specs)
    assert {s.settings["multiplier_rule"] for s in specs} == {"pid"}
    staged = tune(
        PAPER,
        "qgreedyucb",
        phases=[(0.3, 3000), (0.5, 3000)],
        trials=2,
        steps=6_000,
        seeds=1,
        held_out=2,
        workers=1,
        out=tmp_path / "s",
        progress=False,
        space="sigma",
    )
    store = ResultStore(tmp_path / "s" / "results")
    ids, _ = store.scan()
    assert all(store.spec(i).schedule == [(0.3, 3000), (0.5, 3000)] for i in ids)
    assert staged.held_out["default"]["mean"] > 0


def test_a_budget_one_phase_cannot_meet_is_refused_before_any_trial(tmp_path: Path) -> None:
    out = tmp_path / "phases"
    proc = cli(
        "tune", "-B", "12", "-M", "5", "-C", "5", "--alpha-schedule", "0.3:5e3,0.5:5e3",
        "--algo", "qlearning", "--power-budget", "6", "--out", str(out), check=False,
    )  # fmt: skip
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1
    assert "power_budget: infeasible" in proc.stderr and "got 6.0" in proc.stderr
    assert not out.exists()


def test_a_trial_killed_before_its_first_line_is_recovered(tmp_path: Path) -> None:
    """A tune killed while Optuna samples a new trial leaves it running with no owner: it
    is failed and queued again when every worker the study has known is of this host and
    gone, and left alone while one of them lives (or where no worker was ever recorded)."""
    import socket

    from qgreedyucb.tune.trials import _enrol, recover

    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    host = socket.gethostname()
    url = f"sqlite:///{tmp_path / 'study.db'}"

    def study_with(workers: list[int]) -> object:
        study = optuna.create_study(study_name=f"s{len(workers)}{workers}", storage=url)
        for pid in workers:
            study.set_user_attr(f"worker:{host}:{pid}", True)
        study.ask()  # running, with no host or pid yet
        return study

    orphan = study_with([dead.pid])
    assert recover(orphan) == 1
    states = [t.state.name for t in orphan.get_trials(deepcopy=False)]
    assert states == ["FAIL", "WAITING"]  # failed, and its settings queued again
    living = study_with([dead.pid, os.getpid()])
    assert recover(living) == 0
    assert recover(study_with([])) == 0  # a study from before workers were recorded
    _enrol(living)
    assert f"worker:{host}:{os.getpid()}" in living.user_attrs
