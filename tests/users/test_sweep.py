"""Files of many users: parsed and refused by key, run into a folder the toolkit owns, resumed
(stored runs are skipped, a broken one is redone), tabled and drawn."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from qgreedyucb.cli import main
from qgreedyucb.experiments.spec import ExperimentError
from qgreedyucb.users.sweep import parse_users_experiment

USER = {"B": 6, "M": 2, "alpha": 0.4, "C": 2, "drop_penalty": 5}
FILE = """
name = "tiny"
[[users]]
B = 6
M = 2
alpha = 0.4
C = 2
drop_penalty = 5
[[users]]
B = 4
M = 1
alpha = 0.5
C = 1
weight = 2
[shared]
copies = [2, 20]
capacity_per_user = [0.6]
lam = 0.5
[run]
policies = ["index", "index:longest"]
steps = 2000
burn_in = 100
seeds = 2
"""


def test_a_file_expands_into_its_runs_and_bad_keys_are_refused() -> None:
    exp = parse_users_experiment(
        {"users": [USER, USER], "shared": {"copies": [1, 3], "capacity": 2}, "run": {"seeds": 3}}
    )
    assert len(exp.runs) == 2 * 3 and {r.copies for r in exp.runs} == {1, 3}
    assert all(r.capacity == 2 and r.policy == "index" for r in exp.runs)
    per_user = parse_users_experiment(
        {"users": [USER], "shared": {"copies": 10, "capacity_per_user": 0.7}}
    )
    assert {r.capacity for r in per_user.runs} == {7}
    for data, says in [
        ({"users": []}, "users: give a [[users]] table per user"),
        ({"users": [{**USER, "Q": 1}]}, "users[0].Q: unknown key; allowed: B, M, C"),
        ({"users": [{**USER, "B": 6, "buffer": 6}]}, "users[0].buffer: given twice"),
        ({"users": [{**USER, "alpha": 2.0}]}, "users[0]: users: user 1:"),
        ({"users": [USER], "sharde": {}}, "sharde: unknown key; allowed: name"),
        ({"users": [USER], "shared": {"copies": 0}}, "shared.copies=0: must be a whole number"),
        ({"users": [USER], "shared": {"capacity": -1}}, "shared.capacity=-1: must be"),
        ({"users": [USER]}, "'index' allocates a capacity; give shared.capacity"),
        (
            {"users": [USER], "shared": {"lam": 1.0, "power_budget_per_user": 1.0}},
            "give lam (problem P2) or power_budget_per_user (P1), not both",
        ),
        (
            {"users": [USER], "shared": {"capacity": 1}, "run": {"policies": ["decompose"]}},
            "'decompose' is exact for a power budget alone",
        ),
        ({"users": [USER], "run": {"policies": ["even"]}}, "run.policies: 'even': unknown"),
    ]:
        with pytest.raises(ExperimentError, match=f"^<users>: .*{_escaped(says)}"):
            parse_users_experiment(data)


def _escaped(text: str) -> str:
    import re

    return re.escape(text)


def test_run_resumes_tables_and_draws(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "tiny.toml"
    path.write_text(FILE)
    out = tmp_path / "out"
    assert (
        main(["run", str(path), "--out", str(out), "--no-progress", "--json", "--workers", "1"])
        == 0
    )
    first = json.loads(capsys.readouterr().out)
    assert first["computed"] == 8 and first["skipped"] == 0
    rows = first["rows"]
    assert {r["policy"] for r in rows} == {"index:relaxed", "index:longest"}
    assert all(r["reference"] == "bound" and r["gap"] > -0.05 for r in rows)
    assert (out / "users.md").read_text().startswith("| N | C_tot/N |")
    assert (out / "cost_per_user.png").stat().st_size > 0
    stored = sorted((out / "users").glob("*.json"))
    assert len(stored) == 8
    stored[0].write_text("{ broken")  # a run killed while writing, or a damaged file
    assert (
        main(["run", str(path), "--out", str(out), "--no-progress", "--json", "--workers", "1"])
        == 0
    )
    again = json.loads(capsys.readouterr().out)
    assert again["computed"] == 1 and again["skipped"] == 7
    assert again["rows"] == rows  # the same numbers, redone
    assert main(["run", str(path), "--out", str(out), "--no-progress", "--workers", "1"]) == 0
    text = capsys.readouterr().out
    assert "tiny: 8 runs of many users; computed 0, already complete 8" in text
    # the folder read back: the same rows (in the order of N, capacity, price, policy)
    assert main(["results", str(out), "--json"]) == 0
    back = json.loads(capsys.readouterr().out)
    assert back["runs"] == 8 and back["unreadable"] == 0
    key = lambda r: (r["users"], r["policy"])  # noqa: E731
    assert sorted(back["rows"], key=key) == sorted(rows, key=key)
    (out / "cost_per_user.png").unlink()
    assert main(["plot", str(out)]) == 0
    assert "1 figure files in" in capsys.readouterr().out
    assert (out / "cost_per_user.png").exists()


def test_a_budget_file_draws_the_whole_systems_curve(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "budget.toml"
    path.write_text(
        FILE.split("[shared]")[0]
        + "[shared]\ncopies = 5\npower_budget_per_user = [0.5, 1.0]\n"
        + '[run]\npolicies = ["decompose"]\nsteps = 20000\nseeds = 2\n'
    )
    out = tmp_path / "out"
    assert (
        main(["run", str(path), "--out", str(out), "--no-progress", "--json", "--workers", "1"])
        == 0
    )
    rows = json.loads(capsys.readouterr().out)["rows"]
    for r in rows:
        assert r["reference"] == "exact"
        assert r["power_per_user"] == pytest.approx(r["power_budget_per_user"], rel=0.03)
        assert r["cost_per_user"]["mean"] == pytest.approx(r["reference_per_user"], rel=0.03)
    assert (out / "delay_power.png").stat().st_size > 0
