"""Learners: compiled = interpreted, known single updates, determinism, the environment half."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from numba import njit

from qgreedyucb import QueueSystem
from qgreedyucb.learn import (
    ALGORITHMS,
    Run,
    checkpoint_grid,
    make_settings,
    run,
    run_seeds,
)
from qgreedyucb.learn.kernel import make_advance, policy_rows, valid_lists
from qgreedyucb.learn.registry import get_algorithm
from qgreedyucb.learn.rng import randint, seed_streams
from shared import tiny_mdp

SYSTEM = dict(buffer=12, batch=5, max_tx=5, alpha=0.4, lam=1.0)
CASES = [
    ("qgreedyucb", {}),
    ("qgreedyucb", {"sigma": 0.3, "delta": 0.2, "phi": 0.7, "theta": 2.0}),
    ("qgreedyucb", {"ties": "lowest", "epsilon": 0.05, "target": "qhat", "reference": 2}),
    ("qgreedyucb", {"n_states": 50, "n_actions": 7}),
    ("qlearning", {}),
    ("qlearning", {"epsilon": 0.2, "phi": 0.5, "theta": 3.0, "reference": 1, "ties": "lowest"}),
    ("arl", {}),
    (
        "arl",
        {
            "epsilon": 0.1,
            "beta": 0.2,
            "reference": 5,
            "ref_action": 2,
            "ties": "lowest",
            "phi": 2.0,
            "theta": 4.0,
        },
    ),
    ("arl", {"rho": "mean", "pin": "off"}),
    ("arl", {"rho": "greedy", "epsilon": 0.2}),
    ("rlearning", {}),
    ("rlearning", {"epsilon": 0.3, "beta": 0.05, "ties": "lowest", "phi": 0.5, "theta": 0.5}),
    ("differential", {}),
    ("differential", {"eta": 0.5, "epsilon": 0.2, "ties": "lowest", "phi": 0.9, "theta": 1.5}),
    ("fixed", {}),
    ("fixed", {"policy": "0,1,1,1,1,1,1,2,3,4,5,5,5"}),
    ("certainty", {}),
    ("certainty", {"schedule": "moved", "optimism": "pessimistic", "prior": 2.0, "moved": 0.05}),
    ("certainty", {"optimism": "optimistic", "delta": 0.2, "tol": 1e-6}),
    ("pds", {}),
    ("pds", {"virtual": "off", "phi": 0.5, "theta": 2.0, "reference": 1}),
    ("ucrl2", {}),
    ("ucrl2", {"delta": 0.2, "reward_range": 40.0}),
    ("psrl", {}),
    ("psrl", {"prior": 0.5, "tol": 1e-3}),
    ("optimistic_q", {}),
    ("optimistic_q", {"gamma": 0.9, "c": 0.5, "reward_range": 50.0}),
    # the step-size rules other than the default (tests/learn/test_steps.py: their values)
    ("qgreedyucb", {"step": "power", "omega": 0.7, "phi": 2.0}),
    ("qgreedyucb", {"step": "global", "phi": 50.0}),
    ("qlearning", {"step": "constant", "phi": 0.1}),
    ("arl", {"step": "power", "omega": 0.55}),
    ("pds", {"step": "global", "virtual": "off", "phi": 20.0}),
]


def test_every_learner_has_a_compiled_equals_interpreted_case() -> None:
    assert {name for name, _ in CASES} == set(ALGORITHMS)


def test_compiled_equals_interpreted_step_for_step() -> None:
    steps, seed = 2500, 11  # past certainty's re-plans at 1, 2, 4, ..., 2048
    cases = [[name, settings, SYSTEM, steps, seed] for name, settings in CASES]
    script = Path(__file__).with_name("_interpreted.py")
    proc = subprocess.run(
        [sys.executable, str(script), json.dumps(cases)], capture_output=True, text=True, check=True
    )
    interpreted = json.loads(proc.stdout)
    mdp = QueueSystem(**SYSTEM).mdp()
    for (name, settings), ref in zip(CASES, interpreted, strict=True):
        r = Run(mdp, name, make_settings(name, **settings), steps=steps, seed=seed).advance()
        for key in ("Q", "table", "counts", "scalars"):
            np.testing.assert_array_equal(
                r.state[key], np.array(ref[key]), err_msg=f"{name} {settings} {key}"
            )
        for mine, theirs in zip(r.state["work"], ref["work"], strict=True):
            np.testing.assert_array_equal(mine, np.array(theirs), err_msg=f"{name} work")
        for key in ("reward_sum", "s", "shadow_sum", "s_shadow"):
            assert r.state[key] == ref[key], (name, settings, key)


def test_a_run_compiles_its_choices_in_and_matches_the_kernels_that_read_them() -> None:
    """A model-free learner's run compiles its kernels for its choices (ties, target, step,
    ...: ``Settings.code_choices``); the kernels every process shares, which the constrained,
    adaptive and many-user forms use, read them from the parameters: the same numbers."""
    mdp = QueueSystem(**SYSTEM).mdp()
    cases = [
        ("qgreedyucb", {"ties": "lowest", "target": "qhat", "step": "power", "epsilon": 0.1}),
        ("qlearning", {"step": "constant", "phi": 0.1, "ties": "lowest"}),
        ("arl", {"rho": "mean", "pin": "off"}),
    ]
    for name, values in cases:
        settings = make_settings(name, **values)
        fixed = settings.code_choices()
        items = dict(settings.choice_items())
        assert {"ties", "step"} <= items.keys() and len(fixed) == len(items)
        assert all(items[k] == v for k, v in values.items() if k in items)
        compiled_in = Run(mdp, name, settings, steps=3000, seed=5)
        assert compiled_in.recipe == ("plain", name, fixed)
        shared = Run(mdp, name, settings, steps=3000, seed=5)
        algo = get_algorithm(name)
        shared.act, shared.update, shared.recipe = algo.act, algo.update, ("plain", name)
        compiled_in.advance()
        shared.advance()
        for key in ("Q", "table", "counts", "scalars", "reward_sum", "shadow_sum", "s"):
            np.testing.assert_array_equal(
                compiled_in.state[key], shared.state[key], err_msg=f"{name} {key}"
            )


def one_update(
    name: str,
    settings: dict[str, object],
    s: int,
    a: int,
    r: float,
    s_next: int,
    t: int,
    q: np.ndarray,
    table: np.ndarray | None = None,
    scalars: np.ndarray | None = None,
    counts: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    algo = ALGORITHMS[name]
    mdp = tiny_mdp()
    valid, n_valid = valid_lists(mdp.valid)
    q = q.copy()
    table = np.zeros((2, 2)) if table is None else table.copy()
    counts = np.zeros((2, 2), dtype=np.int64) if counts is None else counts.copy()
    scalars = np.zeros(4) if scalars is None else scalars.copy()
    params = algo.params(make_settings(name, **settings), 2, 2)
    work = algo.workspace(make_settings(name, **settings), mdp, np.zeros(2, dtype=np.int64))
    algo.update(
        s,
        a,
        0,
        r,
        s_next,
        t,
        q,
        table,
        counts,
        scalars,
        valid,
        n_valid,
        params,
        work,
        seed_streams(0)[1],
    )
    return q, table, scalars


def test_known_answer_qgreedyucb_eq3() -> None:
    q = np.array([[-1.0, -2.0], [-3.0, 0.0]])
    qhat = np.array([[-1.5, -0.5], [-3.0, 0.0]])
    counts = np.array([[0, 2], [0, 0]])
    # Visit 3 of (0, 1) at step t = 7; S = A = 2; sigma = 1, delta = 0.01, gamma = 1/(3+1).
    new_q, new_hat, _ = one_update("qgreedyucb", {}, 0, 1, -4.0, 1, 7, q, qhat, counts=counts)
    bonus = math.sqrt(math.log(2 * 2 * 3 * 7 / 0.01) / 3)
    future, offset = -3.0, -1.0  # max over valid actions of Q(1, .) and of Q(0, .)
    expected = 0.75 * -2.0 + 0.25 * (-4.0 + future - offset + bonus)
    assert new_q[0, 1] == pytest.approx(expected, rel=1e-15)
    assert new_hat[0, 1] == pytest.approx(min(-0.5, expected), rel=1e-15)
    assert new_q[[0, 1, 1], [0, 0, 1]].tolist() == [-1.0, -3.0, 0.0]
    # target = "qhat" takes the next state's value from Q-hat.
    new_q, _, _ = one_update(
        "qgreedyucb", {"target": "qhat"}, 0, 1, -4.0, 0, 7, q, qhat, counts=counts
    )
    assert new_q[0, 1] == pytest.approx(0.75 * -2.0 + 0.25 * (-4.0 - 0.5 + 1.0 + bonus))


def test_known_answer_baselines() -> None:
    q = np.array([[-1.0, -2.0], [-3.0, 0.0]])
    new, _, _ = one_update("qlearning", {}, 0, 1, -4.0, 1, 1, q)
    assert new[0, 1] == pytest.approx(-2.0 + 0.5 * (-4.0 - 3.0 + 1.0 + 2.0))
    rho = np.array([-2.5, 0, 0, 0])
    new, _, sc = one_update("differential", {"eta": 0.2}, 0, 1, -4.0, 1, 1, q, scalars=rho)
    td = -4.0 + 2.5 - 3.0 + 2.0
    assert new[0, 1] == pytest.approx(-2.0 + 0.5 * td)
    assert sc[0] == pytest.approx(-2.5 + 0.2 * 0.5 * td)
    new, _, sc = one_update("arl", {"beta": 0.1}, 0, 1, -4.0, 1, 1, q, scalars=rho)
    assert new[0, 1] == pytest.approx(-2.0 + 0.5 * td) and sc[0] == pytest.approx(-2.5 + 0.1 * td)
    new, _, sc = one_update("arl", {"beta": 0.1}, 0, 0, -4.0, 1, 1, q, scalars=rho)
    assert new[0, 0] == -1.0, "the reference pair stays pinned"
    # R-learning: (0, 0) is greedy (Q = -1 > -2), so rho moves; (0, 1) is not.
    new, _, sc = one_update("rlearning", {"beta": 0.1}, 0, 0, -4.0, 1, 1, q, scalars=rho)
    assert new[0, 0] == pytest.approx(-1.0 + 0.5 * (-4.0 + 2.5 - 3.0 + 1.0))
    assert sc[0] == pytest.approx(-2.5 + 0.1 * (-4.0 + 2.5 - 3.0 + 1.0))
    _, _, sc = one_update("rlearning", {"beta": 0.1}, 0, 1, -4.0, 1, 1, q, scalars=rho)
    assert sc[0] == -2.5


def test_learners_only_take_valid_actions() -> None:
    mdp = QueueSystem(10, 5, 4, 0.4, overflow="drop").mdp()
    for name in ALGORITHMS:
        explore = (
            {"epsilon": 0.5}
            if "epsilon" in ALGORITHMS[name].settings().as_dict() and name != "qgreedyucb"
            else {}
        )
        r = Run(mdp, name, make_settings(name, **explore), steps=20_000).advance()
        assert not r.state["counts"][~mdp.valid].any()


def test_same_seed_same_trace_and_worker_counts_agree() -> None:
    mdp = QueueSystem(6, 3, 3, 0.4).mdp()
    a = run(mdp, "qgreedyucb", steps=30_000, seed=5)
    b = run(mdp, "qgreedyucb", steps=30_000, seed=5)
    np.testing.assert_array_equal(a.average_reward, b.average_reward)
    np.testing.assert_array_equal(a.greedy, b.greedy)
    c = run(mdp, "qgreedyucb", steps=30_000, seed=6)
    assert not np.array_equal(a.average_reward, c.average_reward)
    one = run_seeds(mdp, "qlearning", steps=50_000, seeds=[1, 2, 3], workers=1)
    two = run_seeds(mdp, "qlearning", steps=50_000, seeds=[1, 2, 3], workers=2)
    for x, y in zip(one, two, strict=True):
        np.testing.assert_array_equal(x.regret, y.regret)
        np.testing.assert_array_equal(x.Q, y.Q)


def test_checkpoint_and_resume_equals_uninterrupted() -> None:
    mdp = QueueSystem(12, 5, 5, 0.4).mdp()
    full = Run(mdp, "qgreedyucb", steps=200_000, seed=9).advance()
    part = Run(mdp, "qgreedyucb", steps=200_000, seed=9).advance(until=77_777)
    snap = part.snapshot()
    del part
    resumed = Run.restore(mdp, snap).advance()
    a, b = full.trace(), resumed.trace()
    np.testing.assert_array_equal(a.t, b.t)
    np.testing.assert_array_equal(a.average_reward, b.average_reward)
    np.testing.assert_array_equal(a.Q, b.Q)


def test_same_seed_same_arrivals_for_every_algorithm() -> None:
    # All learners consume exactly one environment draw per step.
    mdp = QueueSystem(12, 5, 5, 0.4).mdp()
    streams = {
        name: Run(mdp, name, steps=5000, seed=4).advance().state["env_rng"] for name in ALGORITHMS
    }
    first = next(iter(streams.values()))
    for s in streams.values():
        np.testing.assert_array_equal(s, first)


@njit
def _uniform_act(s, t, q, table, counts, scalars, valid, n_valid, params, work, rng):  # type: ignore[no-untyped-def]
    return valid[s, randint(rng, n_valid[s])]


@njit
def _record(
    s,
    a,
    outcome,
    r,
    s_next,
    t,
    q,
    table,
    counts,
    scalars,
    valid,
    n_valid,
    params,  # type: ignore[no-untyped-def]
    work,
    rng,
):
    counts[s, a] += 1
    q[s, a] += r  # reward sum of the pair
    if s_next != s - a:  # an arrival
        table[s, a] += 1.0
        work[0][0] += outcome  # the outcome slot says "arrival" exactly when one came


def test_environment_half_matches_transition_law() -> None:
    system = QueueSystem(12, 5, 5, 0.3)
    mdp = system.mdp()
    valid, n_valid = valid_lists(mdp.valid)
    q, table = np.zeros(mdp.valid.shape), np.zeros(mdp.valid.shape)
    counts = np.zeros(mdp.valid.shape, dtype=np.int64)
    env, agent = seed_streams(123)
    work = (np.zeros(1),)
    shadow = policy_rows(mdp, mdp.greedy(mdp.reward))
    make_advance(_uniform_act, _record)(
        400_000,
        0,
        0,
        0,
        mdp.next_state,
        mdp.next_prob,
        mdp.next_reward,
        valid,
        n_valid,
        *shadow,
        q,
        table,
        counts,
        np.zeros(4),
        np.zeros(1),
        work,
        agent,
        env,
    )
    assert work[0][0] == table.sum()
    seen = counts > 0
    n = counts[seen]
    freq = table[seen] / n
    bound = 4.5 * np.sqrt(0.3 * 0.7 / n)  # ~ a 4.5-sigma band per pair
    assert np.all(np.abs(freq - 0.3) <= bound)
    np.testing.assert_allclose(q[seen] / n, mdp.reward[seen])
    assert seen.sum() == mdp.valid.sum()


def test_checkpoint_grid() -> None:
    grid = checkpoint_grid(10**7, 20)
    assert grid[0] == 1 and grid[-1] == 10**7
    assert set(10 ** np.arange(8)) <= set(grid.tolist())
    per_decade = np.histogram(np.log10(grid[grid >= 10]), bins=np.arange(1, 8))[0]
    assert np.all(per_decade >= 20)
    assert checkpoint_grid(12345, 20)[-1] == 12345


@pytest.mark.parametrize(
    ("name", "settings", "text"),
    [
        ("qgreedyucb", {"sigma": 0}, "sigma=0: must be a finite number > 0"),
        ("qgreedyucb", {"sigma": -1.0}, "sigma=-1.0"),
        ("qgreedyucb", {"delta": 1.0}, "delta=1.0: must lie in (0, 1)"),
        ("qgreedyucb", {"delta": 0.0}, "delta=0.0"),
        ("qlearning", {"epsilon": 1.5}, "epsilon=1.5: must lie in [0, 1]"),
        ("qlearning", {"epsilon": -0.1}, "epsilon=-0.1"),
        ("qgreedyucb", {"ties": "first"}, "ties='first': allowed: 'random', 'lowest'"),
        ("qgreedyucb", {"bogus": 1}, "unknown setting 'bogus'"),
        ("nope", {}, "algorithm='nope': unknown; allowed: qgreedyucb"),
    ],
)
def test_bad_settings(name: str, settings: dict[str, object], text: str) -> None:
    with pytest.raises(ValueError) as info:
        make_settings(name, **settings)
    assert text in str(info.value) and "\n" not in str(info.value)


def test_bad_steps_and_reference() -> None:
    mdp = QueueSystem(6, 3, 3, 0.4).mdp()
    with pytest.raises(ValueError, match=r"steps=0: must be an integer from 1 to 1e\+12"):
        Run(mdp, "qlearning", steps=0)
    with pytest.raises(ValueError, match=r"reference=9: must be a state of the system, 0..6"):
        Run(mdp, "qlearning", make_settings("qlearning", reference=9), steps=10)
    with pytest.raises(ValueError, match="ref_action=3: must be a valid action of state 0"):
        Run(mdp, "arl", make_settings("arl", ref_action=3), steps=10)


def _optimal(trace: object) -> bool:
    """The final greedy policy has the optimal gain (to 1e-9): the trace's own test."""
    return trace.converged_at is not None  # type: ignore[attr-defined]


def test_convergence_reduced() -> None:
    """Reduced version of the slow test: B=6, M=3, C=3, 10^6 steps, 4 seeds (measured:
    Q-greedyUCB optimal in 4 of 4 seeds, Q-learning in 3 of 4, the fourth 0.019 off)."""
    mdp = QueueSystem(6, 3, 3, 0.4).mdp()
    ucb = run_seeds(mdp, "qgreedyucb", steps=10**6, seeds=range(4), workers=2)
    ql = run_seeds(mdp, "qlearning", steps=10**6, seeds=range(4), workers=2)
    assert all(_optimal(t) for t in ucb)
    assert sum(_optimal(t) for t in ql) >= 3
    assert np.mean([t.final_regret for t in ucb]) < np.mean([t.final_regret for t in ql])


@pytest.mark.slow
def test_convergence_paper_system_1e7_steps() -> None:
    """B=12 at 10^7 steps, seeds 0-9 (measured: both learners optimal in 6 of 10 seeds; the
    others end on a policy that differs at a rarely visited queue length and costs at most
    0.03 of average reward, 0.4% of g*)."""
    mdp = QueueSystem(12, 5, 5, 0.4).mdp()
    ucb = run_seeds(mdp, "qgreedyucb", steps=10**7, seeds=range(10))
    ql = run_seeds(mdp, "qlearning", steps=10**7, seeds=range(10))
    for traces in (ucb, ql):
        assert sum(_optimal(t) for t in traces) >= 6
        assert max(t.policy_regret[-1] for t in traces) <= 0.03
    assert np.mean([t.final_regret for t in ucb]) < np.mean([t.final_regret for t in ql])


CACHED_RUN = """
import json, sys
from qgreedyucb import QueueSystem
from qgreedyucb.learn import Run
from qgreedyucb.learn.constrained import BudgetSettings
mdp = QueueSystem(6, 3, 3, 0.4).mdp()
out = []
for budget in (None, BudgetSettings(power_budget=3.0)):
    r = Run(mdp, "qlearning", steps=5000, seed=1, budget=budget)
    trace = r.advance().trace()
    from qgreedyucb.learn.kernel import make_advance
    loop = make_advance(r.act, r.update, True, False, recipe=r.recipe)
    hits = sum(getattr(loop, "stats", None).cache_hits.values()) if hasattr(loop, "stats") \\
        else 0
    out.append([trace.regret.tolist(), trace.coupled_regret.tolist(), hits])
print(json.dumps(out))
"""


def test_compiled_loops_are_cached_on_disk_and_give_the_same_numbers(tmp_path: Path) -> None:
    """A second process loads the loops from the disk cache (what makes Ray workers and the
    next command start fast) and computes the same numbers as a loop compiled in memory."""
    import os

    def run(cache: str) -> list:
        env = dict(os.environ, QGREEDYUCB_CACHE_DIR=cache)
        proc = subprocess.run(
            [sys.executable, "-c", CACHED_RUN], capture_output=True, text=True, env=env, timeout=600
        )
        assert proc.returncode == 0, proc.stderr
        return json.loads(proc.stdout.splitlines()[-1])

    memory = run("")
    first = run(str(tmp_path))
    second = run(str(tmp_path))
    assert [x[:2] for x in memory] == [x[:2] for x in first] == [x[:2] for x in second]
    assert all(x[2] == 0 for x in first) and all(x[2] >= 1 for x in second)
    assert len(list(tmp_path.glob("loops/*/loop_*.py"))) == 2


TOGETHER = """
import json, sys, time
from qgreedyucb import QueueSystem
from qgreedyucb.learn import Run
from qgreedyucb.learn.kernel import make_advance
mdp = QueueSystem(6, 3, 3, 0.4).mdp()
r = Run(mdp, "rlearning", steps=10, seed=1)
loop = make_advance(r.act, r.update, True, False, recipe=r.recipe)
while time.time() < float(sys.argv[1]):  # both start their first call together
    time.sleep(0.005)
r.advance()
print(json.dumps([sum(loop.stats.cache_hits.values()), sum(loop.stats.cache_misses.values())]))
"""


def test_two_processes_on_an_empty_cache_compile_a_loop_once(tmp_path: Path) -> None:
    """Two workers starting together on an empty loop cache: one compiles (under the loop's
    lock), the other waits and reads what it wrote."""
    import os
    import time

    env = dict(os.environ, QGREEDYUCB_CACHE_DIR=str(tmp_path))
    start = str(time.time() + 8.0)  # after both have imported the toolkit
    procs = [
        subprocess.Popen(
            [sys.executable, "-c", TOGETHER, start],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=env,
        )
        for _ in range(2)
    ]
    outs = [p.communicate(timeout=600) for p in procs]
    assert all(p.returncode == 0 for p in procs), [err for _, err in outs]
    counts = [json.loads(out.splitlines()[-1]) for out, _ in outs]
    assert sorted(counts) == [[0, 1], [1, 0]]  # one compiled, one read


def test_an_unwritable_cache_falls_back_to_compiling_with_one_warning() -> None:
    import os

    code = (
        "import warnings; warnings.simplefilter('always')\n"
        "from qgreedyucb import QueueSystem; from qgreedyucb.learn import run\n"
        "m = QueueSystem(6, 3, 3, 0.4).mdp()\n"
        "print(run(m, 'qlearning', steps=1000, seed=0).regret[-1])\n"
        "print(run(m, 'arl', steps=1000, seed=0).regret[-1])\n"
    )
    env = dict(os.environ, QGREEDYUCB_CACHE_DIR="/proc/no-such-folder")
    proc = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=600
    )
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr.count("compiled loops are not cached on disk") == 1


def test_only_the_toolkits_own_learners_are_cached_on_disk() -> None:
    """A learner defined outside qgreedyucb.learn is compiled in memory: the cache's key is a
    digest of the toolkit's code, so an edit to outside code must never meet a stale loop."""
    from dataclasses import replace

    from qgreedyucb.learn import ALGORITHMS
    from qgreedyucb.learn.runner import _ours

    @njit(inline="always")
    def outside_update(
        s, a, outcome, r, s_next, t, Q, table, counts, scalars, valid, n_valid, params, work, rng
    ) -> None:
        counts[s, a] += 1

    assert all(_ours(a) for a in ALGORITHMS.values())
    assert not _ours(replace(ALGORITHMS["qlearning"], update=outside_update))


def test_exact_figures_are_remembered_by_content_across_runs() -> None:
    from qgreedyucb.learn.runner import PolicyScores, mdp_key
    from qgreedyucb.solve import evaluate, policy_iteration

    mdp = QueueSystem(6, 3, 3, 0.4).mdp()
    assert mdp_key(QueueSystem(6, 3, 3, 0.4).mdp()) == mdp_key(mdp)  # a rebuilt system
    assert mdp_key(QueueSystem(6, 3, 3, 0.5).mdp()) != mdp_key(mdp)
    assert mdp_key(QueueSystem(6, 3, 3, 0.4, lam=2.0).mdp()) != mdp_key(mdp)
    cache = PolicyScores(max_bytes=1000)
    key = mdp_key(mdp)
    best = policy_iteration(mdp).greedy
    sol = evaluate(mdp, best)
    assert cache.score(mdp, key, best) == (sol.gain, sol.cost, sol.power)
    # a randomised policy is its own entry (its bytes are not actions)
    S = mdp.n_states
    low = np.array([mdp.valid_actions(s)[0] for s in range(S)])
    high = np.array([mdp.valid_actions(s)[-1] for s in range(S)])
    mixed = 0.5 * mdp.policy_matrix(low) + 0.5 * mdp.policy_matrix(high)
    exact = evaluate(mdp, mixed)
    assert cache.score(mdp, key, mixed) == (exact.gain, exact.cost, exact.power)
    assert len(cache.entries) == 2
    # the oldest go first when the keys pass max_bytes
    for policy in (low, high, best, low):
        cache.score(mdp, key, policy)
    assert cache.bytes <= 1000 and len(cache.entries) < 5
    assert next(reversed(cache.entries))[1].endswith(low.astype(np.int64).tobytes())


def test_an_unreadable_cached_loop_is_compiled_in_memory_and_written_again(
    tmp_path: Path,
) -> None:
    """A truncated .nbi and a garbled .nbc: one warning naming the folder for each loop, the
    same numbers, and the next process finds the entries whole again."""
    import os

    def run(expect_warning: bool) -> list:
        env = dict(os.environ, QGREEDYUCB_CACHE_DIR=str(tmp_path))
        proc = subprocess.run(
            [sys.executable, "-W", "always", "-c", CACHED_RUN],
            capture_output=True,
            text=True,
            env=env,
            timeout=600,
        )
        assert proc.returncode == 0, proc.stderr
        said = proc.stderr.count("cached machine code of loop_")
        assert said == (2 if expect_warning else 0), proc.stderr  # two loops, one warning each
        if expect_warning:
            assert str(tmp_path) in proc.stderr
        return [x[:2] for x in json.loads(proc.stdout.splitlines()[-1])]

    whole = run(False)
    cached = list(tmp_path.glob("loops/*/__pycache__/loop_*.nb[ic]"))
    assert cached
    for path in cached:
        data = path.read_bytes()
        path.write_bytes(data[: len(data) // 3] if path.suffix == ".nbi" else b"\x80garbage" * 9)
    assert run(True) == whole
    assert run(False) == whole
