"""Learning many users: the compiled loops against their own Python source, the cut against
a sort, the certainty-equivalent learner against the exact decomposition, the scores against
the exact answers, and the refusals."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from qgreedyucb.errors import QGreedyUCBError
from qgreedyucb.users.certainty import estimate
from qgreedyucb.users.exact import solve_decomposed
from qgreedyucb.users.learners import _cut
from qgreedyucb.users.learning import LearnSetup, TableLearner, learn, slots_within
from qgreedyucb.users.rules import solve_index
from qgreedyucb.users.run import rule_for
from qgreedyucb.users.scoring import exact_by_user, exact_on_product, per_user
from qgreedyucb.users.system import system_from_text

TWO = "B=8,M=3,alpha=0.3,C=3,drop_penalty=5; B=6,M=2,alpha=0.4,C=2,drop_penalty=5"


@pytest.mark.parametrize(
    ("algo", "capacity", "budget", "pool"),
    [
        ("qgreedyucb", None, 8.0, False),
        ("qlearning", None, 8.0, True),
        ("rlearning", None, None, False),
        ("qgreedyucb", 3, None, True),
        ("differential", 3, None, False),
        ("wiql", 3, None, False),
    ],
)
def test_compiled_loop_is_its_python_source(algo, capacity, budget, pool) -> None:
    system = system_from_text(TWO, copies=2, capacity=capacity)
    setup = LearnSetup(system, algo, power_budget=budget, pool=pool)
    fast, slow = TableLearner(setup, 3), TableLearner(setup, 3)
    fast.advance(150)
    fast.advance(400)  # in pieces: the run in one
    slow.advance(400, python=True)
    assert np.array_equal(fast.Q, slow.Q) and np.array_equal(fast.Qp, slow.Qp)
    assert np.array_equal(fast.sums, slow.sums) and fast.price == slow.price
    assert fast.Q.shape[0] == (2 if pool else 4)
    if capacity is not None:
        assert fast.sums[3].sum() <= capacity * 400  # never more than the capacity a slot


def _sorted_cut(worth: list[np.ndarray], asked: np.ndarray, capacity: int) -> list[int]:
    """The cut by one sort: asked packets first (by worth), then unasked ones of positive
    worth (by worth); ties to the lower user."""
    over = asked.sum() >= capacity
    keys = []
    for n, w in enumerate(worth):
        for j, v in enumerate(w):
            if j < asked[n]:
                keys.append((0, -v, n, j))
            elif not over and v > 0:
                keys.append((1, -v, n, j))
            else:
                break
    sent = [0] * len(worth)
    for _, _, n, _ in sorted(keys)[:capacity]:
        sent[n] += 1
    return sent


def test_the_cut_is_a_sort() -> None:
    rng = np.random.default_rng(0)
    N, S, A = 7, 4, 4
    for trial in range(300):
        acted = np.round(rng.normal(size=(N * S, A)), 1)  # ties, often
        state = rng.integers(0, S, N)
        top = np.tile(np.minimum(np.arange(S), A - 1), (1, 1))
        asked = np.array([rng.integers(0, top[0, s] + 1) for s in state])
        capacity = int(rng.integers(0, 12))
        worth = []
        for n, s in enumerate(state):
            m = acted[n * S + s, 1:] - acted[n * S + s, :-1]
            worth.append(np.minimum.accumulate(m)[: top[0, s]])
        want = _sorted_cut(worth, asked, capacity)
        got = asked.copy()
        _cut.py_func(state, np.zeros(N, dtype=np.int64), np.arange(N), S, top, acted, got,
                     np.zeros(N * A), capacity)  # fmt: skip
        assert list(got) == want, trial


def test_scores_are_the_exact_answers() -> None:
    system = system_from_text(TWO, copies=3)
    answer = solve_decomposed(system, 9.0)
    rule, _ = rule_for(system, "decompose", 9.0)
    parts = exact_by_user(system, per_user(rule), 0.0)
    assert parts["delay_cost"] == pytest.approx(answer.cost, rel=1e-9)
    assert parts["power"].sum() == pytest.approx(9.0, rel=1e-9)
    small = system_from_text(TWO, capacity=3, lam=0.5)
    rule, _ = rule_for(small, "index")
    exact = solve_index(small)
    assert exact_on_product(small, per_user(rule), 0.5)["cost_per_user"] * 2 == pytest.approx(
        exact.cost, rel=1e-9
    )


def test_a_simulated_score_is_simulated_once_a_process(monkeypatch: pytest.MonkeyPatch) -> None:
    """The same rule on the same system, slots and seed is simulated once, at any price of
    power; the numbers are the simulation's; another seed, system or rule is simulated
    anew."""
    from qgreedyucb import caches
    from qgreedyucb.users import scoring

    caches.clear()
    calls: list[int] = []
    real = scoring.simulate_once
    monkeypatch.setattr(
        scoring, "simulate_once", lambda *a, **k: calls.append(a[3]) or real(*a, **k)
    )
    system = system_from_text(TWO, copies=2, capacity=3, lam=0.5)
    rule, _ = rule_for(system, "index")
    first = scoring.simulated(system, rule, 0.5, 2_000, 1)
    again = scoring.simulated(
        system_from_text(TWO, copies=2, capacity=3, lam=0.5), rule, 0.5, 2_000, 1
    )
    assert len(calls) == 1 and again["cost_per_user"] == first["cost_per_user"]
    np.testing.assert_array_equal(again["cost"], first["cost"])
    priced = scoring.simulated(system, rule, 2.0, 2_000, 1)  # another price: the same run
    assert len(calls) == 1
    np.testing.assert_array_equal(priced["power"], first["power"])
    assert priced["cost_per_user"] == pytest.approx(
        first["cost_per_user"] + 1.5 * first["power"].sum() / system.n_users
    )
    scoring.simulated(system, rule, 0.5, 2_000, 2)
    other, _ = rule_for(system, "index:longest")
    scoring.simulated(system, other, 0.5, 2_000, 1)
    scoring.simulated(system_from_text(TWO, copies=2, capacity=4, lam=0.5), rule, 0.5, 2_000, 1)
    assert len(calls) == 4
    caches.clear()
    fresh = scoring.simulated(system, rule, 0.5, 2_000, 1)
    assert len(calls) == 5 and fresh["cost_per_user"] == first["cost_per_user"]


def test_certainty_learns_the_decomposition() -> None:
    system = system_from_text(TWO, copies=2)
    E = 0.9 * solve_decomposed(system).power
    r = learn(LearnSetup(system, "certainty", power_budget=E), steps=200_000, seeds=(1,))
    out = r.to_dict()
    assert abs(out["power_excess"]) < 0.01 and abs(out["delay_excess"]) < 0.02, out
    assert out["price"] == pytest.approx(out["optimal_multiplier"], rel=0.05)
    seen = np.array([[700, 300], [700, 300], [600, 400], [600, 400]])
    est = estimate(system, seen, pool=True)
    # users 0 and 2 are copies (the list is repeated): their counts together, prior 1
    assert est.users[0].batch_pmfs[0][1] == pytest.approx(701 / 2002)
    assert est.users[2] == est.users[0] and est.users[1] != est.users[0]


def test_same_seed_same_numbers_on_any_number_of_workers() -> None:
    system = system_from_text(TWO, capacity=3)
    setup = LearnSetup(system, "qlearning")
    one = learn(setup, steps=3000, seeds=(0, 1), workers=1).to_dict()
    two = learn(setup, steps=3000, seeds=(0, 1), workers=2).to_dict()
    for a, b in zip(one["runs"], two["runs"], strict=True):
        a.pop("user_slots_per_second"), b.pop("user_slots_per_second")
        assert a == b


def test_slots_within() -> None:
    t = np.array([100, 200, 300, 400])
    assert slots_within(t, np.array([2.0, 1.0, 1.5, 1.005]), 1.0) == 400
    assert slots_within(t, np.array([1.0, 1.0, 1.0, 1.0]), 1.0) == 100
    assert slots_within(t, np.array([1.0, 1.0, 1.0, 1.5]), 1.0) is None


@pytest.mark.parametrize(
    ("kwargs", "says"),
    [
        ({"algo": "nope"}, "algo='nope': unknown; allowed: qgreedyucb"),
        ({"algo": "wiql"}, "allocates a capacity"),
        ({"algo": "certainty", "multiplier_rule": "pid"}, "learns no multiplier"),
        ({"power_budget": 5.0, "multiplier_rule": "fast"}, "multiplier_rule='fast': unknown"),
        ({"power_budget": 5.0, "settings": {"sigma": -1.0}}, "sigma"),
    ],
)
def test_refusals(kwargs, says) -> None:
    system = system_from_text(TWO)
    with pytest.raises(QGreedyUCBError, match=None) as err:
        LearnSetup(system, **kwargs)
    assert says in str(err.value)


CACHED_USERS = """
import json
from qgreedyucb.users.learning import LearnSetup, TableLearner
from qgreedyucb.users.system import system_from_text
system = system_from_text("B=4,M=2,alpha=0.4,C=2", copies=3)
learner = TableLearner(LearnSetup(system, "qlearning", power_budget=2.0), 1)
learner.advance(3000)
hits = sum(getattr(learner.loop(), "stats").cache_hits.values())
print(json.dumps([learner.sums.tolist(), learner.price, hits]))
"""


WARM_USERS = """
from qgreedyucb.studies.manyusers import Point, warm_loops
points = [Point("budget", 2, "qlearning", False, 10, s) for s in range(3)]
print(warm_loops(points, 2))
"""


def test_the_many_user_study_compiles_its_loops_into_the_cache_before_its_runs(
    tmp_path: Path,
) -> None:
    """``manyusers.warm_loops`` (the reproduction's compile part) leaves each distinct
    learner's loop in the machine's loop cache, where the runs' workers read it."""
    env = dict(os.environ, QGREEDYUCB_CACHE_DIR=str(tmp_path))
    proc = subprocess.run([sys.executable, "-c", WARM_USERS], capture_output=True, text=True,
                          env=env, timeout=600)  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.split() == ["1"]
    assert len(list(tmp_path.glob("loops/*/users_*.py"))) == 1


def test_many_user_loops_are_cached_on_disk_and_give_the_same_numbers(tmp_path: Path) -> None:
    """A second process reads a many-user loop's machine code from the disk cache instead of
    compiling it, and computes the numbers of a loop compiled in memory."""

    def run(cache: str) -> list:
        env = dict(os.environ, QGREEDYUCB_CACHE_DIR=cache)
        proc = subprocess.run([sys.executable, "-c", CACHED_USERS], capture_output=True,
                              text=True, env=env, timeout=600)  # fmt: skip
        assert proc.returncode == 0, proc.stderr
        return json.loads(proc.stdout.splitlines()[-1])

    memory, first, second = run(""), run(str(tmp_path)), run(str(tmp_path))
    assert memory[:2] == first[:2] == second[:2]
    assert first[2] == 0 and second[2] >= 1
    assert len(list(tmp_path.glob("loops/*/users_*.py"))) == 1


def test_a_systems_exact_answers_are_solved_once_a_process() -> None:
    """The reference rule and the exact answers of one system and budget are shared by its
    seeds and learners: solved once, handed out as they were (the answers a copy each)."""
    from qgreedyucb import caches
    from qgreedyucb.users.learning import reference, references

    caches.clear()
    system = system_from_text(TWO, copies=2, capacity=3, lam=0.5)
    first = LearnSetup(system, "qlearning", pool=True)
    again = LearnSetup(system_from_text(TWO, copies=2, capacity=3, lam=0.5), "certainty")
    assert reference(again) is reference(first)
    answers = references(first)
    answers["bound_per_user"] = -1.0  # the caller's copy
    assert references(again)["bound_per_user"] > 0
    other = LearnSetup(system_from_text(TWO, copies=2, capacity=4, lam=0.5), "qlearning")
    assert reference(other) is not reference(first)
    kept = reference(first)
    caches.clear()
    fresh = reference(first)
    assert fresh is not kept and fresh[1:] == kept[1:]  # solved again, the same answer
    np.testing.assert_array_equal(fresh[0].requests, kept[0].requests)


def test_the_many_user_study_starts_its_longest_runs_first(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The reproduction's many-user runs, in any order, are handed to the workers longest
    first: certainty (it plans as it learns) under a capacity (each checkpoint's score is
    simulated), then the capacity's model-free runs and the budget's certainty, then the
    budget's model-free runs."""
    from qgreedyucb.experiments import backends
    from qgreedyucb.studies import manyusers

    points = manyusers.report_points("quick")[::-1]
    handed: list = []

    def fake(fn, tasks, **kwargs):  # records the order, runs nothing
        handed.extend(tasks)
        return iter(())

    monkeypatch.setattr(backends, "map_calls", fake)
    manyusers.run_points(points, tmp_path, progress=False)
    kinds = [(q.part, q.algo) for q in handed]
    assert kinds[:3] == [("capacity", "certainty")] * 3
    assert set(kinds[3:9]) == {("capacity", "qgreedyucb"), ("budget", "certainty")}
    assert {k[1] for k in kinds[9:]} == {"qgreedyucb", "qlearning"}
    assert sorted(q.id for q in handed) == sorted(q.id for q in points)
