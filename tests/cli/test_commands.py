"""Every command, small: its readable output and its --json (one object on stdout, nothing
else; progress on stderr only). The commands' own behaviour is tested beside what they call
(solve/, learn/, experiments/, studies/); this file holds the command line to its promise."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from qgreedyucb.cli import COMMANDS, main

B6 = ["-B", "6", "-M", "3", "-C", "3", "--alpha", "0.4"]
TINY_EXPERIMENT = """
[system]
buffer = 6
batch = 3
max_tx = 3
alpha = 0.4
[[algorithms]]
name = "qgreedyucb"
[[algorithms]]
name = "qlearning"
[run]
steps = 2000
seeds = 2
"""


def both(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[str, dict[str, Any]]:
    """The command's readable output and its JSON object (both must exit 0)."""
    assert main([*argv]) == 0
    text = capsys.readouterr().out
    assert main([*argv, "--json"]) == 0
    out = capsys.readouterr().out
    assert out.count("\n") == 1, "--json prints one line: one object"
    return text, json.loads(out)


def test_every_command_is_tested_here() -> None:
    tested = {
        name.split("_", 1)[1]
        for name in globals()
        if name.startswith("test_") and name.split("_", 1)[1] in COMMANDS
    }
    assert tested == set(COMMANDS)


def test_solve(capsys: pytest.CaptureFixture[str]) -> None:
    text, data = both(capsys, "solve", *B6)
    assert text.startswith("system B6-M3-C3-a0.4-lam1: P2 (lam = 1), method pi")
    assert f"gain  {data['gain']:.6f}" in text
    assert data["policy"] and data["method"] == "pi" and data["structure"]


def test_tradeoff(capsys: pytest.CaptureFixture[str]) -> None:
    text, data = both(capsys, "tradeoff", *B6)
    assert f"{len(data['vertices'])} vertices on the optimal curve" in text
    first = data["vertices"][0]
    assert f"{first['power']:8.4f}  {first['cost']:9.4f}" in text
    assert data["threshold_policies"] == len(data["points"]) == 40


def test_learn(capsys: pytest.CaptureFixture[str]) -> None:
    text, data = both(capsys, "learn", *B6, "--steps", "3000", "--seeds", "2", "--no-progress")
    assert text.startswith("qgreedyucb on B6-M3-C3-a0.4-lam1: 3,000 steps x 2 seeds")
    assert [r["seed"] for r in data["runs"]] == [0, 1]
    for run in data["runs"]:
        assert f"{run['regret']:9.4g}" in text
    assert data["steps"] == 3000 and data["optimal_policy"]


def test_bench(capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["bench", "--steps", "1e4", "--python-steps", "500", "--repeats", "1"]
    text, data = both(capsys, *argv)
    names = [row["algorithm"] for row in data["algorithms"]]
    assert "qgreedyucb" in names and "qgreedyucb under E=6" in names
    for row in data["algorithms"]:
        assert row["algorithm"] in text
    assert data["repeats"] == 1


@pytest.fixture
def results(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> Path:
    path = tmp_path / "exp.toml"
    path.write_text(TINY_EXPERIMENT)
    out = tmp_path / "r"
    assert main(["run", str(path), "--out", str(out), "--no-progress", "--no-plots"]) == 0
    capsys.readouterr()
    return out


def test_run(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "exp.toml"
    path.write_text(TINY_EXPERIMENT)
    argv = ["run", str(path), "--out", str(tmp_path / "r"), "--no-progress", "--no-plots"]
    text, data = both(capsys, *argv)
    assert "4 runs; computed 4, already complete 0" in text
    assert data["computed"] == 0 and data["skipped"] == 4  # the second call resumes


def test_results(results: Path, capsys: pytest.CaptureFixture[str]) -> None:
    text, data = both(capsys, "results", str(results))
    assert text.startswith(f"{results}: 4 complete runs, 0 unusable folders")
    assert len(data["runs"]) == 4 and data["problems"] == []
    assert data["summary"] and data["paired_regret"]


def test_plot(results: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    text, data = both(capsys, "plot", str(results), "--out", str(tmp_path / "figs"))
    assert text.split() == data["figures"]
    assert any(f.endswith("average_reward_B6-M3-C3-a0.4-lam1.png") for f in data["figures"])


def test_frontier(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["frontier", "--out", str(tmp_path / "f"), "--system", "B12", "--learner"]
    argv += ["qlearning", "--steps", "2000", "--seeds", "1", "--no-progress"]
    text, data = both(capsys, *argv)
    assert text.startswith("**B12") and f"table: {tmp_path / 'f' / 'frontier.md'}" in text
    assert [r["learner"] for r in data["rows"]] == ["qlearning"]


def test_budget(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["budget", "--out", str(tmp_path / "b"), "--learner", "qlearning", "--rule", "pid"]
    argv += ["--steps", "2000", "--seeds", "1", "--no-progress"]
    text, data = both(capsys, *argv)
    assert "| E | learner | rule |" in text and data["verdict"] in text
    assert {(r["learner"], r["rule"]) for r in data["rows"]} == {("qlearning", "pid")}


def test_traffic(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["traffic", "--out", str(tmp_path / "t"), "--learner", "qlearning", "--adapt"]
    argv += ["none", "--seeds", "1", "--no-progress"]
    text, data = both(capsys, *argv)
    assert data["verdict"] in text and "table:" in text
    assert {(r["learner"], r["adapt"]) for r in data["rows"]} == {("qlearning", "none")}


def test_stepsize(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["stepsize", "--out", str(tmp_path / "s"), "--system", "B12", "--learner"]
    argv += ["qlearning", "--steps", "2000", "--seeds", "2", "--no-progress"]
    text, data = both(capsys, *argv)
    assert "**B12-M5-C5-a0.4-lam1, qlearning" in text and data["verdict"] in text
    rules = [r["rule"] for r in data["rows"]]
    assert rules[0] == "1/(k+1) (paper)" and "power omega=0.6" in rules and len(rules) == 9


def test_tune(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    pytest.importorskip("optuna")
    argv = ["tune", *B6, "--algo", "qlearning", "--out", str(tmp_path / "t"), "--trials", "3"]
    argv += ["--steps", "2000", "--seeds", "1", "--held-out", "2", "--space", "phi=0.5:2"]
    text, data = both(capsys, *argv, "--workers", "1", "--no-progress")
    assert text.startswith("# Tuning qlearning") and "Verdict:" in text
    assert data["trials"] == 3 and data["ran"] == 0, "the second call finds the study done"
    assert set(data["best"]) == {"phi"} and data["held_out"]["seeds"] == [1, 2]


def test_reproduce(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    """The command's readable claims and JSON object, on a stand-in for the work (the work
    itself, a tiny reproduction end to end, is tests/studies/test_report.py's)."""
    import qgreedyucb.studies.paper as paper
    from qgreedyucb.studies.paper import Claim, Reproduction

    claims = [
        Claim("Optimal average reward, B=12", "-7.64", "-7.645276", "reproduced", "agrees"),
        Claim("Regret lower", "lower", "+3.1% [+1.0%, +5.0%]", "not enough data", "1 seed"),
    ]
    seen: dict[str, Any] = {}

    def fake(out: str, **kwargs: Any) -> Reproduction:
        seen.update(kwargs)
        fig = Path(out) / "figures" / "fig2_tradeoff.png"
        return Reproduction(Path(out), claims, {"fig2_tradeoff": fig}, 12.5)

    monkeypatch.setattr(paper, "reproduce", fake)
    argv = ["reproduce", "--out", str(tmp_path / "rep"), "--steps", "1e4", "--seeds", "2"]
    text, data = both(capsys, *argv, "--no-progress")
    assert seen["steps"] == 10_000 and seen["seeds"] == 2 and seen["mode"] == "quick"
    assert [c["claim"] for c in data["claims"]] == [c.claim for c in claims]
    assert data["report"] == str(tmp_path / "rep" / "report.md") and data["seconds"] == 12.5
    assert data["figures"] == {"fig2_tradeoff": str(tmp_path / "rep/figures/fig2_tradeoff.png")}
    for claim in claims:
        assert f"- {claim.claim}\n    paper: {claim.paper}\n    here:  {claim.measured}" in text
        assert f"{claim.verdict}: {claim.why}" in text
    assert f"report: {data['report']} and {data['html']} (12 s)" in text


def test_plot_out_writes_only_into_a_folder_of_its_own(
    results: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """plot --out refuses a folder of the user's (its files could be overwritten), as run and
    reproduce do; --force writes there; a folder plot made is its own to draw into again."""
    mine = tmp_path / "mine"
    mine.mkdir()
    name = "average_reward_B6-M3-C3-a0.4-lam1.png"
    (mine / name).write_bytes(b"the user's own picture")
    assert main(["plot", str(results), "--out", str(mine)]) == 2
    assert "not made by qgreedyucb" in capsys.readouterr().err
    assert (mine / name).read_bytes() == b"the user's own picture"
    assert main(["plot", str(results), "--out", str(mine), "--force"]) == 0
    assert (mine / name).read_bytes() != b"the user's own picture"
    capsys.readouterr()  # (a folder plot made is its own to draw into again: test_plot)


def test_tour(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    out = tmp_path / "tour"
    argv = ["tour", "--out", str(out), "--steps", "2e4", "--seeds", "1"]
    assert main(argv) == 0
    captured = capsys.readouterr()
    text = captured.out
    assert "gain -7.645276" in text and "0,1,2,2,2,2,3,3,3,3,4,4,5" in text
    assert "D*(E) = 1.7470, lambda* = 0.5171" in text and "reproduce --quick" in text
    assert [line[:5] for line in captured.err.splitlines()] == ["[1/4]", "[2/4]", "[3/4]", "[4/4]"]
    assert main([*argv, "--json", "--no-progress"]) == 0
    captured = capsys.readouterr()
    assert captured.err == "" and captured.out.count("\n") == 1
    data = json.loads(captured.out)
    assert data["exact"]["gain"] == pytest.approx(-7.645276, abs=1e-6)
    assert data["curve"]["vertices"] == 20 and (out / "tradeoff.png").stat().st_size > 0
    assert data["learned"]["optimal_gain"] == pytest.approx(data["exact"]["gain"])
    assert data["budget"]["optimal_delay"] == pytest.approx(1.746969, abs=1e-6)
    assert json.loads((out / "tour.json").read_text())["exact"] == data["exact"]
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "notes.txt").write_text("mine")
    assert main(["tour", "--out", str(tmp_path / "mine"), "--steps", "1e3"]) == 2
    assert (tmp_path / "mine" / "notes.txt").read_text() == "mine"


USERS = "B=8,M=3,alpha=0.3,C=3,drop_penalty=5; B=6,M=2,alpha=0.4,C=2,drop_penalty=5"


def test_users(capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["users", "solve", "--users", USERS, "--capacity", "3", "--lam", "0.5"]
    text, data = both(capsys, *argv, "--method", "joint")
    assert text.startswith("2 users, capacity 3: P2 (lam = 0.5), method joint")
    assert {"cost", "delay", "drops", "power", "multiplier"} <= set(data)
    assert data["cost"] == pytest.approx(data["delay"] + data["drop_cost"] + 0.5 * data["power"])
    assert data["multiplier"] is None and data["system"]["capacity"] == 3
    budget = ["users", "solve", "--users", USERS, "--copies", "3", "--power-budget", "8"]
    text, exact = both(capsys, *budget, "--method", "decompose")
    assert "6 users, no capacity: P1 (power budget 8), method decompose" in text
    assert exact["power"] == pytest.approx(8.0) and exact["multiplier"] > 0
    assert main([*budget, "--method", "decompose", "--capacity", "3"]) == 2
    assert "--capacity=3: --method decompose is exact" in capsys.readouterr().err
    assert main([*budget, "--lam", "2", "--method", "decompose"]) == 2
    assert "lam=2.0: has no effect under a power budget" in capsys.readouterr().err
    # simulation: the command, smaller
    sim = ["users", "simulate", "--users", USERS, "--copies", "10", "--capacity", "9"]
    sim += ["--lam", "0.5", "--steps", "2000", "--seeds", "2", "--no-progress"]
    text, data = both(capsys, *sim, "--policy", "index")
    assert text.startswith("20 users, capacity 9, lam 0.5: policy index:relaxed, 2,000 slots")
    assert set(data["cost_per_user"]) == {"mean", "low", "high"}
    for part in ("delay", "drops", "power"):
        assert set(data[f"{part}_per_user"]) == {"mean", "low", "high"}
    assert data["bound_per_user"] <= data["cost_per_user"]["mean"]
    assert [row["copies"] for row in data["users"]] == [10, 10]
    assert data["total"]["sent"] <= 9 + 1e-9
    for argv, says in [
        (["--users", ""], "users='': an empty list"),
        (["--users", USERS, "--capacity", "-1"], "capacity=-1: must be a whole number >= 0"),
        (["--users", USERS, "--steps", "0"], "steps='0': allowed: a whole number from 1"),
        (["--users", USERS, "--capacity", "3", "--policy", "decompose"], "--policy decompose"),
        (["--users", USERS, "--capacity", "3", "--power-budget", "2", "--lam", "2"], "lam=2.0"),
        (["--users", "B=8,Q=3"], "'Q': unknown key; allowed: B, M, C"),
    ]:
        assert main(["users", "simulate", *argv]) == 2
        err = capsys.readouterr().err
        assert says in err and err.count("\n") <= 3, err


def test_tune_without_its_extra_says_how_to_install_it(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(
        importlib.util, "find_spec", lambda name, *a: None if name == "optuna" else real(name, *a)
    )
    assert main(["tune", *B6, "--out", str(tmp_path / "t")]) == 2
    assert "pip install 'qgreedyucb[tune]'" in capsys.readouterr().err
    assert not (tmp_path / "t").exists()


def test_users_learn(capsys: pytest.CaptureFixture[str]) -> None:
    base = ["users", "learn", "--users", USERS, "--copies", "2", "--no-progress", "--workers", "1"]
    text, data = both(capsys, *base, "--power-budget", "6", "--steps", "3000", "--seeds", "2")
    assert text.startswith("qgreedyucb on 4 users (budget), 3,000 slots x 2 seeds")
    for key in ("delay", "power", "drops", "cost_per_user", "final_cost_per_user"):
        assert isinstance(data[key], float) and len(data["runs"]) == 2
    for key in ("optimal_delay", "delay_excess", "power_excess"):
        assert isinstance(data[key], float)
    run = data["runs"][0]
    assert data["power_excess"] == pytest.approx(np.mean([r["power_excess"] for r in data["runs"]]))
    assert run["power_excess"] == pytest.approx(run["power"] / 6 - 1)
    cap = ["users", "learn", "--users", USERS, "--no-progress", "--workers", "1", "--capacity", "3"]
    cap += ["--algo", "wiql", "--pool", "--steps", "2000", "--seeds", "1"]
    _, data = both(capsys, *cap)
    assert data["kind"] == "capacity" and data["pool"] and data["bound_per_user"] > 0
    assert "power_excess" not in data and data["optimal_cost_per_user"] >= data["bound_per_user"]
    for argv, says in [
        (["--algo", "wiql"], "algo='wiql': Whittle-index Q-learning allocates a capacity"),
        (["--multiplier-rule", "pid"], "multiplier_rule='pid': without a power budget"),
        (["--capacity", "3", "--power-budget", "6"], "a capacity and a power budget together"),
        (["--algo", "certainty", "--power-budget", "6", "--kp", "1"], "kp=1.0: algo='certainty'"),
        (["--power-budget", "-1"], "power_budget=-1.0"),
        (["--steps", "0"], "steps='0'"),
    ]:
        assert main([*base, "--steps", "100", *argv]) == 2, argv
        err = capsys.readouterr().err
        assert says in err and err.count("\n") <= 3, err


def test_manyusers(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["manyusers", "--out", str(tmp_path / "m"), "--part", "capacity", "--steps", "2e3"]
    text, data = both(capsys, *argv, "--seeds", "2", "--no-progress", "--workers", "1")
    assert text.startswith("# Many users, learned")
    assert "Under the capacity (100 users, 2e+03 slots)" in text
    assert {r["algo"] for r in data["rows"]} == {"certainty", "wiql", "qlearning", "qgreedyucb"}
    assert all(r["seeds"] == 2 and r["n_users"] == 100 for r in data["rows"])
    stored = sorted((tmp_path / "m" / "results").glob("*.json"))
    assert len(stored) == 8
    assert (tmp_path / "m" / "figures" / "manyusers_capacity_N100.png").exists()
    assert main(["manyusers", "--out", str(tmp_path / "m"), "--part", "nope"]) == 2
