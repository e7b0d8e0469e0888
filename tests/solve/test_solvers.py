"""Exact solvers: known answers, cross-checks between methods, P1, the trade-off curve."""

from __future__ import annotations

import itertools
import math
import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from qgreedyucb import (
    QueueSystem,
    evaluate,
    least_power,
    linear_program,
    policy_iteration,
    relative_value_iteration,
    threshold_policies,
    tradeoff_curve,
)
from qgreedyucb.errors import QGreedyUCBError, QGreedyUCBWarning
from qgreedyucb.solve import count_threshold_policies, long_run_distribution


@pytest.mark.parametrize(
    ("params", "gain", "policy"),
    [
        ((12, 5, 5), -7.645276, [0, 1, 2, 2, 2, 2, 3, 3, 3, 3, 4, 4, 5]),
        ((6, 3, 3), -3.900885, [0, 1, 2, 2, 2, 2, 3]),
        ((10, 4, 4), -5.627036, [0, 1, 2, 2, 2, 2, 3, 3, 3, 3, 4]),
    ],
)
def test_known_answers(params: tuple[int, int, int], gain: float, policy: list[int]) -> None:
    mdp = QueueSystem(*params, alpha=0.4, lam=1.0).mdp()
    for solver in (policy_iteration, relative_value_iteration, linear_program):
        sol = solver(mdp)
        assert sol.gain == pytest.approx(gain, abs=1e-6)
        assert sol.greedy.tolist() == policy
        assert sol.converged
        assert sol.gain == pytest.approx(-(sol.delay + sol.power), abs=1e-12)


def test_paper_b10_m5_c4_refused_under_error_and_solvable_under_drop() -> None:
    with pytest.raises(ValueError, match="overflow='drop'"):
        QueueSystem(10, 5, 4, 0.4)
    for rule in ("drop", "reject"):
        mdp = QueueSystem(10, 5, 4, 0.4, overflow=rule).mdp()
        a, b = policy_iteration(mdp), linear_program(mdp)
        assert a.gain == pytest.approx(b.gain, abs=1e-8)


def test_evaluate_handles_several_recurrent_classes(paper_b6: QueueSystem) -> None:
    mdp = paper_b6.mdp()
    sol = evaluate(mdp, [0, 0, 0, 0, 3, 3, 3])
    # From q=0 the chain enters {3, 6}: q=3 sends 0, q=6 sends 3; stays at 3 w.p. 0.6.
    assert sol.bias is None
    assert sol.distribution[[3, 6]].sum() == pytest.approx(1.0)
    assert sol.distribution[3] == pytest.approx(0.6)
    assert sol.gain == pytest.approx(-(0.6 * 2.5 + 0.4 * (5 + 9)))


@pytest.mark.parametrize(
    ("system", "policy"),
    [
        # three recurrent classes, the start transient
        (QueueSystem(6, 3, 3, 0.4), [0, 0, 0, 0, 3, 3, 3]),
        # the empty queue's stationary mass about 1e-20: pinning it is singular in floating
        # point, and the fallback pin is taken
        (QueueSystem(13, 3, 3, 63 / 64, 0.0), [0, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 2, 2, 3]),
        (QueueSystem(12, 5, 5, 0.4), [0, 1, 2, 2, 2, 2, 3, 3, 3, 3, 4, 4, 5]),
        (QueueSystem(10, 5, 4, 0.7, overflow="drop"), [0, 0, 1, 1, 2, 2, 2, 3, 3, 4, 4]),
        (QueueSystem(199, 5, 5, 0.4), None),  # 200 states: the largest chain solved densely
    ],
)
def test_small_chains_solved_densely_as_sparse_ones_are(
    system: QueueSystem, policy: list[int] | None, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Chains of at most DENSE_STATES states are solved as arrays: the same distribution,
    classes and figures as the sparse solves of a large chain, to rounding."""
    import sys

    module = sys.modules["qgreedyucb.solve.evaluate"]
    mdp = system.mdp()
    assert mdp.n_states <= module.DENSE_STATES
    if policy is None:
        policy = policy_iteration(mdp).greedy.tolist()
    dense = evaluate(mdp, policy)
    monkeypatch.setattr(module, "DENSE_STATES", 0)
    sparse = evaluate(mdp, policy)
    np.testing.assert_allclose(dense.distribution, sparse.distribution, rtol=0, atol=1e-12)
    for key in ("gain", "delay", "power", "drops"):
        assert getattr(dense, key) == pytest.approx(getattr(sparse, key), rel=1e-11, abs=1e-12)
    assert (dense.bias is None) == (sparse.bias is None)
    P = mdp.transition_matrix(np.asarray(policy))
    for a, b in zip(
        module.chain_structure(P).classes,
        module.chain_structure(P, P.toarray()).classes,
        strict=True,
    ):
        assert a.tolist() == b.tolist()
    if sparse.bias is None:  # several recurrent classes: no Poisson system to compare
        return
    # the Poisson system of policy iteration, sparse here (DENSE_STATES = 0), dense below
    rows = np.arange(mdp.n_states)
    reward = mdp.reward[rows, np.asarray(policy)]
    g_sparse, h_sparse = module.poisson_bias(P, reward, 0)
    monkeypatch.setattr(module, "DENSE_STATES", 200)
    for chain in (P, P.toarray()):
        g_dense, h_dense = module.poisson_bias(chain, reward, 0)
        assert g_dense == pytest.approx(g_sparse, rel=1e-11)
        np.testing.assert_allclose(h_dense, h_sparse, rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize(
    "system",
    [
        QueueSystem(6, 3, 3, 0.4, 1.0),
        QueueSystem(10, 5, 4, 0.4, 1.0, overflow="drop", drop_penalty=5.0),
        QueueSystem(60, 4, 6, 0.5, 1.0),
        QueueSystem(120, 4, 6, 0.5, 1.0),
    ],
    ids=["B6", "B10-drop", "B60", "B120"],
)
def test_small_chains_find_their_classes_without_a_graph(
    system: QueueSystem, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A small chain's long-run distribution by its dense closure (at most CLOSURE_STATES
    states) or by the one-class search (at most DENSE_STATES) is the sparse graph's, on
    random policies (many with several closed classes or a transient start), bit for bit
    in the classes found and to rounding in the distribution."""
    import sys

    module = sys.modules["qgreedyucb.solve.evaluate"]
    mdp = system.mdp()
    rng = np.random.default_rng(3)
    several = transient = 0
    for _ in range(60):
        policy = np.where(mdp.valid, rng.random(mdp.valid.shape), -np.inf).argmax(axis=1)
        kind = rng.random()
        if kind < 0.3:  # idle in some states: several classes or a transient start
            idle = rng.random(mdp.n_states) < 0.5
            policy[idle & mdp.valid[:, 0]] = 0
        elif kind < 0.5:  # send the most in some states: the long queues are transient
            most = mdp.valid.shape[1] - 1 - mdp.valid[:, ::-1].argmax(axis=1)
            policy = np.where(rng.random(mdp.n_states) < 0.8, most, policy)
        P = mdp.transition_matrix(policy)
        dense, structure = module.long_run_distribution(P.toarray(), mdp.start_state)
        from_csr, _ = module.long_run_distribution(P, mdp.start_state)
        sparse, graph = module._long_run(P, P.toarray(), mdp.start_state)
        assert sorted(c.tolist() for c in structure.classes) == sorted(
            c.tolist() for c in graph.classes
        )
        for a, b in ((dense, sparse), (from_csr, sparse)):
            np.testing.assert_allclose(a, b, rtol=0, atol=1e-12)
        start_class = [c for c in graph.classes if mdp.start_state in c]
        several += len(graph.classes) > 1 or not start_class
        transient += sum(map(len, graph.classes)) < mdp.n_states
    assert several > 0 and transient > 0  # absorption and transient states are among them
    monkeypatch.setattr(module, "CLOSURE_STATES", 0)  # the one-class search, else the graph
    P = mdp.transition_matrix(policy)
    np.testing.assert_allclose(
        module.long_run_distribution(P, mdp.start_state)[0], sparse, rtol=0, atol=1e-12
    )


@pytest.mark.parametrize(
    "system",
    [
        QueueSystem(6, 3, 3, 0.4, 1.0),
        QueueSystem(10, 5, 4, 0.4, 1.0, overflow="drop", drop_penalty=5.0),
        QueueSystem(60, 4, 6, 0.5, 2.0),
    ],
    ids=["B6", "B10-drop", "B60"],
)
def test_the_compiled_long_run_averages_are_the_evaluations(system: QueueSystem) -> None:
    """The averages of one compiled call (what a run scores its policies by) are
    evaluate's, deterministic and randomised policies alike, a transient start and several
    closed classes among them; where the call declines, evaluate decides."""
    from qgreedyucb.learn.runner import PolicyScores, mdp_key
    from qgreedyucb.solve.evaluate import long_run_averages

    mdp = system.mdp()
    cost = mdp.delay[:, None] + mdp.drop_penalty * mdp.expected_drops()
    tables = np.stack([mdp.reward, cost, mdp.power])
    scores, key = PolicyScores(), mdp_key(mdp)
    rng = np.random.default_rng(5)
    kinds = set()
    for i in range(80):
        policy = np.where(mdp.valid, rng.random(mdp.valid.shape), -np.inf).argmax(axis=1)
        idle = (rng.random(mdp.n_states) < 0.5) & mdp.valid[:, 0]
        if i % 3 == 0:
            policy[idle] = 0  # several classes, or a transient start
        pi = mdp.policy_matrix(policy)
        if i % 4 == 1:  # randomised
            other = np.where(mdp.valid, rng.random(mdp.valid.shape), -np.inf).argmax(axis=1)
            pi = 0.3 * pi + 0.7 * mdp.policy_matrix(other)
        exact = evaluate(mdp, pi, bias=False)
        averages = long_run_averages(mdp, pi, tables)
        assert averages is not None
        np.testing.assert_allclose(
            averages, [exact.gain, exact.cost, exact.power], rtol=1e-12, atol=1e-12
        )
        assert scores.score(mdp, key, pi) == pytest.approx(
            (exact.gain, exact.cost, exact.power), rel=1e-12, abs=1e-12
        )
        structure = long_run_distribution(mdp.transition_matrix(pi), mdp.start_state)[1]
        start_recurrent = any(mdp.start_state in c for c in structure.classes)
        kinds.add((len(structure.classes) > 1, start_recurrent))
    assert (False, True) in kinds and any(not recurrent for _, recurrent in kinds)
    bigger = QueueSystem(70, 4, 6, 0.5, 1.0).mdp()  # beyond the dense closure: declined
    most = bigger.valid.shape[1] - 1 - bigger.valid[:, ::-1].argmax(axis=1)
    assert long_run_averages(bigger, bigger.policy_matrix(most), tables) is None


@pytest.mark.parametrize(
    ("system", "initial"),
    [
        (QueueSystem(6, 3, 3, 0.4, 1.0), [0, 0, 0, 0, 3, 3, 3]),  # three closed classes
        (QueueSystem(10, 5, 4, 0.4, 1.0, overflow="drop", drop_penalty=5.0), None),
        (QueueSystem(50, 4, 6, 0.5, 0.3), None),
    ],
    ids=["B6-three-classes", "B10-drop", "B50"],
)
def test_policy_iteration_on_dense_small_chains_is_the_sparse_one(
    system: QueueSystem, initial: list[int] | None, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Policy iteration holds a chain of at most CLOSURE_STATES states as an array (its
    classes by closure, a several-class policy routed as on the sparse graph): the same
    policy, gain, bias and iterations, bit for bit."""
    import sys

    module = sys.modules["qgreedyucb.solve.pi"]
    mdp = system.mdp()
    start = None if initial is None else np.asarray(initial)
    dense = policy_iteration(mdp, initial=start)
    monkeypatch.setattr(module, "CLOSURE_STATES", 0)
    sparse = policy_iteration(mdp, initial=start)
    assert dense.greedy.tolist() == sparse.greedy.tolist()
    assert dense.iterations == sparse.iterations
    assert (dense.gain, dense.delay, dense.power) == (sparse.gain, sparse.delay, sparse.power)
    np.testing.assert_array_equal(dense.bias, sparse.bias)


def test_evaluate_matches_simulation(paper_b12: QueueSystem) -> None:
    mdp = paper_b12.mdp()
    policy = policy_iteration(mdp).greedy
    rng = np.random.default_rng(7)
    n = 200_000
    arrivals = rng.random(n) < 0.4
    s, total = 0, 0.0
    rewards = np.empty(n)
    for t in range(n):
        a = policy[s]
        rewards[t] = mdp.reward[s, a]
        s = mdp.next_state[s, a, int(arrivals[t])]
    total = rewards.mean()
    # Batch means give a standard error that accounts for correlation.
    se = rewards.reshape(100, -1).mean(axis=1).std(ddof=1) / 10
    assert abs(total - evaluate(mdp, policy).gain) < 4 * se


system_strategy = st.builds(
    lambda room, m, extra, alpha, lam: QueueSystem(m + 1 + room, m, m + extra, alpha, lam),
    st.integers(0, 10),
    st.integers(1, 4),
    st.integers(0, 3),
    st.floats(0.05, 0.99),
    st.floats(0.0, 5.0),
)


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(system=system_strategy)
@example(system=QueueSystem(15, 4, 7, 0.99, 5.0))  # the strategy's corners: slow RVI
@example(system=QueueSystem(2, 1, 1, 0.05, 0.0))
@example(system=QueueSystem(13, 4, 5, 0.0546875, 4.0))  # the LP's gain 8.6e-9 off: set aside
def test_pi_rvi_lp_and_best_threshold_agree(system: QueueSystem) -> None:
    mdp = system.mdp()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        # the LP's answer may be set aside for policy iteration's, with this warning: the
        # answer is then PI's (checked below), which is what the fallback promises
        warnings.filterwarnings("default", message="linear program set aside")
        pi, rvi, lp = policy_iteration(mdp), relative_value_iteration(mdp), linear_program(mdp)
    assert rvi.gain == pytest.approx(pi.gain, abs=1e-8)
    assert lp.gain == pytest.approx(pi.gain, abs=1e-8)
    if count_threshold_policies(mdp) <= 3000:
        best = max(-(p.delay + system.lam * p.power) for p in threshold_policies(mdp))
        assert best == pytest.approx(pi.gain, abs=1e-8)
    assert np.all(np.diff(pi.greedy) >= 0), "optimal policy is monotone when C >= M"


@pytest.mark.parametrize(("batch", "max_tx"), [(2, 2), (2, 4), (1, 3)])
def test_deterministic_arrivals_alpha_one(batch: int, max_tx: int) -> None:
    # alpha = 1 with C = M: the queue never shrinks, so the MDP is not communicating.
    mdp = QueueSystem(5, batch, max_tx, 1.0, 0.5).mdp()  # small: every policy is tried
    pi, lp = policy_iteration(mdp), linear_program(mdp)
    assert pi.gain == pytest.approx(lp.gain, abs=1e-9)
    options = [mdp.valid_actions(s) for s in range(mdp.n_states)]
    best = max(evaluate(mdp, np.array(p)).gain for p in itertools.product(*options))
    assert pi.gain == pytest.approx(best, abs=1e-9)


def test_pi_equals_brute_force_over_all_deterministic_policies() -> None:
    for params in [(4, 2, 2, 0.5, 1.0), (5, 2, 3, 0.3, 0.4), (4, 1, 2, 0.7, 2.0)]:
        mdp = QueueSystem(*params).mdp()
        options = [mdp.valid_actions(s) for s in range(mdp.n_states)]
        best = max(evaluate(mdp, np.array(p)).gain for p in itertools.product(*options))
        assert policy_iteration(mdp).gain == pytest.approx(best, abs=1e-10)


def test_pymdptoolbox_relative_value_iteration_agrees() -> None:
    mdptoolbox = pytest.importorskip("mdptoolbox.mdp")
    for params in [(12, 5, 5, 0.4, 1.0), (6, 3, 3, 0.4, 1.0), (9, 2, 4, 0.6, 0.3)]:
        mdp = QueueSystem(*params).mdp()
        S, A = mdp.valid.shape
        P = np.zeros((A, S, S))
        R = np.zeros((S, A))
        for s, a in itertools.product(range(S), range(A)):
            if mdp.valid[s, a]:
                for k in range(2):
                    P[a, s, mdp.next_state[s, a, k]] += mdp.next_prob[s, a, k]
                R[s, a] = mdp.reward[s, a]
            else:  # an invalid action: stay, at a cost no valid action has
                P[a, s, s] = 1.0
                R[s, a] = -1e6
        solver = mdptoolbox.RelativeValueIteration(P, R, epsilon=1e-10, max_iter=100_000)
        solver.run()
        ours = policy_iteration(mdp)
        assert list(solver.policy) == ours.greedy.tolist()
        assert evaluate(mdp, np.array(solver.policy)).gain == pytest.approx(ours.gain, abs=1e-9)


def test_p1_meets_budget_lies_on_curve_and_randomises_once(paper_b6: QueueSystem) -> None:
    mdp = paper_b6.mdp()
    vertices = tradeoff_curve(mdp)
    for budget in np.linspace(vertices[-1].power, vertices[0].power, 9)[1:-1]:
        sol = linear_program(mdp, power_budget=budget)
        assert sol.power <= budget + 1e-9
        assert len(sol.randomized_states) <= 1
        # On the curve: linear interpolation between the neighbouring vertices.
        pw = [v.power for v in vertices][::-1]
        dl = [v.delay for v in vertices][::-1]
        assert sol.delay == pytest.approx(np.interp(budget, pw, dl), abs=1e-8)
        # Duality: D*(E) = max over lam of min_pi D + lam (P - E), attained at lam*.
        lam = sol.multiplier
        assert lam is not None and lam >= 0
        p2 = policy_iteration(mdp.with_weights(lam))
        assert -p2.gain - lam * budget == pytest.approx(sol.delay, abs=1e-8)


def test_p1_bad_and_infeasible_budgets(paper_b6: QueueSystem) -> None:
    mdp = paper_b6.mdp()
    floor = least_power(mdp)
    with pytest.raises(ValueError, match=r"infeasible; the least achievable average power"):
        linear_program(mdp, power_budget=floor * 0.9)
    with pytest.raises(ValueError, match=r"power_budget=-1.0: must be a finite number >= 0"):
        linear_program(mdp, power_budget=-1.0)
    loose = linear_program(mdp, power_budget=100.0)
    assert loose.multiplier == pytest.approx(0.0, abs=1e-9)


def test_tradeoff_curve_shape_and_lambda_ranges(paper_b6: QueueSystem) -> None:
    mdp = paper_b6.mdp()
    vertices = tradeoff_curve(mdp)
    assert [v.policy for v in vertices][3] == (0, 1, 2, 2, 2, 2, 3)
    powers = np.array([v.power for v in vertices])
    delays = np.array([v.delay for v in vertices])
    assert np.all(np.diff(powers) < 0) and np.all(np.diff(delays) > 0)
    slopes = np.diff(delays) / -np.diff(powers)
    assert np.all(np.diff(slopes) > 0), "convex: slopes grow towards low power"
    assert vertices[0].lam_min == 0 and np.isinf(vertices[-1].lam_max)
    for a, b in itertools.pairwise(vertices):
        assert a.lam_max == pytest.approx(b.lam_min)
        assert sum(x != y for x, y in zip(a.policy, b.policy, strict=True)) == 1
    # Each vertex is P2-optimal inside its lambda range, and lam = 1 picks the paper's policy.
    for v in vertices:
        lam = v.lam_min + 0.5 * (min(v.lam_max, v.lam_min + 2.0) - v.lam_min)
        assert policy_iteration(mdp.with_weights(lam)).greedy.tolist() == list(v.policy)


@settings(max_examples=15, deadline=None)
@given(system=system_strategy.filter(lambda s: s.buffer <= 8))
@example(system=QueueSystem(7, 2, 2, 0.96875, 0.0))  # slope 1e7 at the least power
@example(system=QueueSystem(7, 2, 2, 0.984375, 0.0))  # slope 2.6e8: 2e-9 of power, 0.5 of delay
@example(system=QueueSystem(8, 2, 2, 0.984375, 0.0))  # powers exact to 2.4e-10 only
def test_tradeoff_curve_is_the_lower_hull_of_all_threshold_points(system: QueueSystem) -> None:
    mdp = system.mdp()
    vertices = tradeoff_curve(mdp)
    pw = np.array([v.power for v in vertices])[::-1]
    dl = np.array([v.delay for v in vertices])[::-1]
    slopes = np.abs(np.diff(dl) / np.diff(pw)) if len(pw) > 1 else np.zeros(1)
    for p in threshold_policies(mdp):
        if pw[0] - 1e-9 <= p.power <= pw[-1] + 1e-9:
            # what the error of an exact power is worth along the curve: near alpha = 1 the
            # chain drains slowly and a power is exact to about 1e-10 (relative) only, while
            # the slope near the least power reaches 5e8 (alpha = 63/64, B = 8: a threshold
            # point 3e-11 from a corner's power, read through np.interp, is 0.49 off)
            rounding = 1e-9 * p.power * float(slopes.max())
            assert p.delay >= np.interp(p.power, pw, dl) - 1e-8 - rounding
        else:
            assert p.power >= pw[0] - 1e-9
    for v in vertices:
        with warnings.catch_warnings(record=True) as caught:  # an LP set aside is exact too
            warnings.simplefilter("always")
            lp = linear_program(mdp, power_budget=v.power)
        assert all("set aside" in str(w.message) for w in caught), [str(w.message) for w in caught]
        # the same rounding allowance: the LP's power equals the corner's to the last bit
        # and its delay still moves by slope x 1e-15
        rounding = 1e-14 * v.power * float(slopes.max())
        assert lp.delay == pytest.approx(v.delay, abs=1e-7 + rounding)


def test_threshold_policies_are_monotone_and_counted(paper_b6: QueueSystem) -> None:
    mdp = paper_b6.mdp()
    points = threshold_policies(mdp)
    assert len(points) == count_threshold_policies(mdp) == 40
    for p in points:
        assert all(b >= a for a, b in itertools.pairwise(p.policy))
        assert all(mdp.valid[s, a] for s, a in enumerate(p.policy))
    with pytest.raises(ValueError, match="limit=10: this system has 40 threshold"):
        threshold_policies(mdp, limit=10)


def test_tradeoff_curve_against_every_deterministic_policy() -> None:
    for params in [(4, 2, 2, 0.5), (5, 2, 3, 0.3), (5, 1, 2, 0.6)]:
        mdp = QueueSystem(*params).mdp()
        vertices = tradeoff_curve(mdp)
        pw = np.array([v.power for v in vertices])[::-1]
        dl = np.array([v.delay for v in vertices])[::-1]
        options = [mdp.valid_actions(s) for s in range(mdp.n_states)]
        for p in itertools.product(*options):
            sol = evaluate(mdp, np.array(p))
            assert sol.power >= pw[0] - 1e-9
            if sol.power <= pw[-1]:
                assert sol.delay >= np.interp(sol.power, pw, dl) - 1e-9


@pytest.mark.parametrize(
    "system",
    [
        QueueSystem(12, 5, 5, 0.4),
        QueueSystem(10, 5, 4, 0.4, overflow="drop", drop_penalty=2.0),
        QueueSystem(30, 3, 6, 0.5, power=[0, 1, 3, 6, 10, 15, 21]),
    ],
)
def test_every_corner_is_optimal_on_its_lambda_interval_by_a_cold_solve(
    system: QueueSystem,
) -> None:
    """The curve warm-starts each solve from a neighbouring corner; a solve from the default
    start at the middle of each corner's lambda interval must find the same value."""
    mdp = system.mdp()
    for v in tradeoff_curve(mdp):
        if math.isinf(v.lam_max):
            continue
        lam = 0.5 * (v.lam_min + v.lam_max)
        cold = policy_iteration(mdp.with_weights(lam))
        assert cold.cost + lam * cold.power == pytest.approx(v.cost + lam * v.power, rel=1e-9)
        assert tuple(int(a) for a in cold.greedy) == v.policy or math.isclose(
            cold.power, v.power, rel_tol=1e-9
        )


def test_tradeoff_curve_where_two_candidates_have_almost_the_same_power() -> None:
    """B=50, M=5, C=8, alpha=0.5 once met a candidate whose power equals an end's to 1e-13:
    the slope between them was about -2e14 (and the solve refused the negative lambda)."""
    from qgreedyucb.solve import policy_iteration, tradeoff_curve

    mdp = QueueSystem(50, 5, 8, 0.5).mdp()
    curve = tradeoff_curve(mdp)
    powers = np.array([v.power for v in curve])
    costs = np.array([v.cost for v in curve])
    assert len(curve) > 50 and np.all(np.diff(powers) < 0) and np.all(np.diff(costs) > 0)
    slopes = -np.diff(costs) / np.diff(powers)
    assert np.all(np.diff(slopes) > -1e-9)  # convex
    for v in curve[1:-1:10]:  # each corner is P2-optimal inside its lambda interval
        lam = 0.5 * (v.lam_min + v.lam_max)
        best = policy_iteration(mdp.with_weights(lam))
        assert -(v.cost + lam * v.power) == pytest.approx(best.gain, rel=1e-9, abs=1e-9)


def test_tradeoff_curve_ends_break_ties_toward_the_curve() -> None:
    """B=8, M=3, C=3, alpha=0.5: several policies have the least power 2.75; the curve must
    end at the one with the least delay among them (2.5), not at another (2.833)."""
    vertices = tradeoff_curve(QueueSystem(8, 3, 3, 0.5).mdp())
    assert vertices[-1].power == pytest.approx(2.75)
    assert vertices[-1].delay == pytest.approx(2.5)


@pytest.mark.parametrize("method", ["auto", "walk", "dichotomic"])
def test_tradeoff_curve_of_a_system_that_is_not_communicating(method: str) -> None:
    """alpha = 1 with C = M: the queue never shrinks, policy iteration hands the ends to the
    LP (no bias to break ties with); the curve is the one policy that keeps the queue at M."""
    vertices = tradeoff_curve(QueueSystem(6, 3, 3, 1.0).mdp(), method=method)
    assert [(v.power, v.delay) for v in vertices] == [(pytest.approx(9.0), pytest.approx(1.0))]


@pytest.mark.parametrize(
    "system",
    [
        QueueSystem(12, 5, 5, 0.4),
        QueueSystem(6, 3, 3, 0.4),
        QueueSystem(100, 5, 8, 0.4),
        QueueSystem(10, 5, 4, 0.4, overflow="drop", drop_penalty=2.0),
        QueueSystem(8, 3, 3, 0.5),
        QueueSystem(30, 3, 6, 0.3, power=[0, 1, 2.5, 4.5, 7, 10, 13.5]),
        QueueSystem(10, 5, 4, 0.3, overflow="reject"),
        QueueSystem(12, 5, 5, 0.4, channel_gains="1,0.5", channel_matrix="0.9,0.1;0.3,0.7"),
    ],
    ids=lambda s: s.label(),
)
def test_the_corner_walk_gives_the_dichotomic_curve(system: QueueSystem) -> None:
    """The walk (one LU a corner) and the dichotomic search (two PI solves a corner) draw
    the same curve: every corner the search finds lies on the walk's curve within 1e-9, and
    the walk's corners lie on or below the search's curve, within 1e-8. (The search stops
    where a new corner would improve its segment's P2 value by less than 1e-9 relative, so it
    can miss corners that close to the curve; the walk finds them.)"""
    mdp = system.mdp()
    walk = tradeoff_curve(mdp, method="walk")
    dich = tradeoff_curve(mdp, method="dichotomic")

    def curve(vertices: list) -> tuple[np.ndarray, np.ndarray]:
        return (
            np.array([v.power for v in vertices])[::-1],
            np.array([v.cost for v in vertices])[::-1],
        )

    for v in dich:
        assert v.cost == pytest.approx(np.interp(v.power, *curve(walk)), rel=1e-9, abs=1e-9)
    for v in walk:
        on = np.interp(v.power, *curve(dich))
        assert on - 1e-8 * max(1.0, on) <= v.cost <= on + 1e-9 * max(1.0, on)
    for i in (0, -1):
        assert walk[i].power == pytest.approx(dich[i].power, rel=1e-9)
        assert walk[i].cost == pytest.approx(dich[i].cost, rel=1e-9)
    with pytest.raises(QGreedyUCBError, match="method='newton': allowed: 'auto'"):
        tradeoff_curve(mdp, method="newton")


@pytest.mark.parametrize(
    "system",
    [
        QueueSystem(40, 5, 20, 0.4),
        QueueSystem(16, 5, 4, 0.4, overflow="drop", drop_penalty=2.0),
        QueueSystem(12, 5, 12, 0.4, channel_gains="1,0.5", channel_matrix="0.9,0.1;0.3,0.7"),
    ],
    ids=lambda s: s.label(),
)
def test_the_search_gives_the_corners_policy_iteration_gives(
    system: QueueSystem, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The dichotomic search solves each lambda by a light policy iteration that keeps the
    corners' biases (``_Lean``); with that disabled every solve is :func:`policy_iteration`
    on the re-weighted MDP (the fallback). Both give the same corners: the same policies,
    their figures within 1e-12."""
    from qgreedyucb.solve import tradeoff

    mdp = system.mdp()
    lean = tradeoff_curve(mdp, method="dichotomic")

    def fail(self: object, policy: np.ndarray) -> None:
        raise tradeoff._FastPathFailed("disabled")

    monkeypatch.setattr(tradeoff._Lean, "evaluate", fail)
    plain = tradeoff_curve(mdp, method="dichotomic")
    assert len(lean) > 10
    assert [v.policy for v in lean] == [v.policy for v in plain]
    for a, b in zip(lean, plain, strict=True):
        assert (a.power, a.delay, a.drops) == pytest.approx(
            (b.power, b.delay, b.drops), rel=1e-12, abs=1e-12
        )


@pytest.mark.parametrize(
    "second_value, answer",
    [(1.0 + 1e-9, "start"), (1.0 - 1e-12, "second"), (1.0 + 1e-13, "second")],
)
def test_the_search_solver_stops_a_cycle_at_the_policy_of_least_value(
    second_value: float, answer: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Rounding in the biases of a large chain can make policy iteration cycle (seen at
    B = 10,000, C = 50): here the start's bias prefers action 1 in state 0, and the bias of
    the policy that takes it prefers action 0 again. The solver notices the repeat and answers
    the policy of least value among those seen (without it: 1,000 iterations, then a fall
    back to policy_iteration, which cycles as well); among equal values (within 1e-12) the
    latest. At its iteration limit it answers the same, with a warning (policy_iteration's
    behaviour at max_iter)."""
    from types import SimpleNamespace

    from qgreedyucb.solve import tradeoff
    from qgreedyucb.solve.kernels import SuccessorGroups

    lean = object.__new__(tradeoff._Lean)
    # pairs (0,0) -> state 0, (0,1) -> state 1, (1,0) -> state 0; (1,1) is not valid
    lean.mdp = SimpleNamespace(
        power=np.zeros((2, 2)),
        drop_penalty=0.0,
        next_state=np.array([[[0], [1]], [[0], [0]]]),
        next_prob=np.array([[[1.0], [1.0]], [[1.0], [0.0]]]),
    )
    lean.tol, lean.rows, lean.next_state = 1e-10, np.arange(2), lean.mdp.next_state
    lean.cost_axis = np.array([[0.0, 0.0], [0.0, np.inf]])
    lean.groups = SuccessorGroups(lean.mdp.next_state, lean.mdp.next_prob, lean.cost_axis < np.inf)
    lean.heavy = np.ones(2, dtype=bool)  # both states carry mass: no sweeps
    prefers = {
        0: np.array([[0.0, 1.0], [0, 0], [0, 0]]),  # h(1) > h(0): action 0
        1: np.array([[1.0, 0.0], [0, 0], [0, 0]]),
    }  # h(0) > h(1): action 1
    evaluated = []

    def evaluate(policy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        evaluated.append(policy.tolist())
        return np.array([second_value, 0.0, 0.0]), prefers[0]

    lean.evaluate = evaluate
    start = np.array([0, 0])
    policy, gains, bias = lean.solve(1.0, start, prefers[1], 1.0)
    assert evaluated == [[1, 0]]
    if answer == "start":
        assert policy.tolist() == [0, 0] and gains is None and bias is prefers[1]
    else:
        assert policy.tolist() == [1, 0] and gains[0] == second_value and bias is prefers[0]
    # at the iteration limit: a warning, and the same answer
    monkeypatch.setattr(tradeoff, "MAX_ITER", 1)
    with pytest.warns(QGreedyUCBWarning, match="stopped after 1 iterations"):
        again = lean.solve(1.0, start, prefers[1], 1.0)
    assert again[0].tolist() == policy.tolist() and again[2] is bias


def test_a_chain_whose_mass_is_far_from_the_empty_queue_is_evaluated_right() -> None:
    """B=13, M=3, C=3, alpha=63/64, sending 1 packet: the queue drifts to the top and the
    empty queue's stationary mass is about 1e-20, so pinning it makes the balance system
    singular in floating point (it once gave delay 0). Found by the property test above."""
    mdp = QueueSystem(13, 3, 3, 63 / 64, 0.0).mdp()
    policy = np.array([0, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 2, 2, 3])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        sol = evaluate(mdp, policy)
    P = mdp.transition_matrix(policy)
    assert np.abs(P.T @ sol.distribution - sol.distribution).sum() < 1e-9
    assert sol.delay > 4.0
    best = max(-p.delay for p in threshold_policies(mdp))
    assert best == pytest.approx(policy_iteration(mdp).gain, abs=1e-8)


def test_the_walk_hands_a_policy_of_several_classes_to_the_search() -> None:
    """Every action allowed (a user of the multi-user system): sending nothing keeps a full
    buffer full, so the walk meets a policy whose biases do not say where it goes (the full
    buffer a class of its own) and made no progress there; it now falls back to the search
    (it used to loop until max_vertices)."""
    mdp = QueueSystem(
        buffer=9, batch=1, max_tx=1, alpha=0.365, drop_penalty=5, overflow="drop"
    ).mdp(actions="all")
    walked = tradeoff_curve(mdp, method="walk")
    searched = tradeoff_curve(mdp, method="dichotomic")
    flat = [x for v in walked for x in (v.power, v.cost)]
    assert flat == pytest.approx([x for v in searched for x in (v.power, v.cost)], rel=1e-9)
    assert walked[0].power == pytest.approx(0.365) and walked[-1].power == 0.0


def test_the_sweeps_save_the_search_evaluations_and_change_no_corner(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Where only states of no visible stationary mass improve, the search's policy iteration
    sweeps their biases (``kernels.settle``) before the next evaluation: fewer sparse LUs,
    the same corners as without the sweeps."""
    from qgreedyucb.solve import tradeoff

    mdp = QueueSystem(150, 5, 25, 0.4, overflow="drop", drop_penalty=2.0).mdp()
    calls = {"evaluate": 0, "settle": 0}
    evaluate, settle = tradeoff._Lean.evaluate, tradeoff.settle

    def counted(self: object, policy: np.ndarray) -> object:
        calls["evaluate"] += 1
        return evaluate(self, policy)  # type: ignore[arg-type]

    def counted_settle(*args: object, **kwargs: object) -> np.ndarray:
        calls["settle"] += 1
        return settle(*args, **kwargs)  # type: ignore[arg-type]

    monkeypatch.setattr(tradeoff._Lean, "evaluate", counted)
    monkeypatch.setattr(tradeoff, "settle", counted_settle)
    swept = tradeoff_curve(mdp, method="dichotomic")
    with_sweeps = dict(calls)
    calls.update(evaluate=0, settle=0)
    monkeypatch.setattr(tradeoff, "SETTLES", 0)
    plain = tradeoff_curve(mdp, method="dichotomic")
    assert with_sweeps["settle"] > 10 and calls["settle"] == 0
    assert with_sweeps["evaluate"] < 0.9 * calls["evaluate"]
    assert len(swept) == len(plain) > 100
    for a, b in zip(swept, plain, strict=True):
        assert (a.power, a.cost) == pytest.approx((b.power, b.cost), rel=1e-9, abs=1e-12)


@pytest.mark.parametrize(
    "system",
    [
        QueueSystem(60, 5, 12, 0.4),
        QueueSystem(12, 5, 12, 0.4, channel_gains="1,0.5", channel_matrix="0.9,0.1;0.3,0.7"),
    ],
    ids=lambda s: s.label(),
)
@pytest.mark.parametrize("shuffled", [False, True])
def test_the_poisson_factors_solve_as_evaluate_does(system: QueueSystem, shuffled: bool) -> None:
    """``PoissonFactors`` builds a policy's Poisson matrix from the MDP's arrays and factors
    it in index order or by COLAMD (whichever is sparser on the first policy). In either
    order, and under any labels of the states, the gain, biases and
    stationary law agree with :func:`evaluate`."""
    from qgreedyucb.mdp import TabularMDP
    from qgreedyucb.solve.poisson import PoissonFactors

    mdp = system.mdp()
    if shuffled:  # the same chain under other labels: the index order is no good there
        perm = np.random.default_rng(3).permutation(mdp.n_states)
        inv = np.argsort(perm)
        mdp = TabularMDP(
            valid=mdp.valid[perm],
            next_state=inv[mdp.next_state[perm]],
            next_prob=mdp.next_prob[perm],
            delay=mdp.delay[perm],
            power=mdp.power[perm],
            drops=mdp.drops[perm],
            lam=1.0,
            start_state=int(inv[mdp.start_state]),
        )
    factors = PoissonFactors(mdp, mdp.start_state)
    rows = np.arange(mdp.n_states)
    low = mdp.valid.argmax(axis=1)
    high = mdp.valid.shape[1] - 1 - mdp.valid[:, ::-1].argmax(axis=1)
    power_only = mdp.with_weights(1.0, delay_weight=0.0)  # reward: minus the power
    for banded in (None, True, False):
        factors.banded = banded
        for c in (1, 3, 12):
            policy = np.clip(c, low, high)
            lu = factors.factor(policy)
            x = lu.solve(mdp.power[rows, policy][:, None])[:, 0]
            sol = evaluate(power_only, policy, reference=mdp.start_state)
            assert x[mdp.start_state] == pytest.approx(-sol.gain, rel=1e-10, abs=1e-12)
            h = x.copy()
            h[mdp.start_state] = 0.0
            assert h == pytest.approx(-np.asarray(sol.bias), rel=1e-8, abs=1e-8)
            assert lu.stationary() == pytest.approx(sol.distribution, abs=1e-10)


def test_the_poisson_factors_refuse_a_policy_of_two_recurrent_classes() -> None:
    """Every action allowed, the policy that sends in state 1 only keeps {0, 1} and the full
    buffer as two classes: its Poisson matrix is singular, in either order."""
    from qgreedyucb.solve.poisson import PoissonFactors, Singular

    mdp = QueueSystem(
        buffer=9, batch=1, max_tx=1, alpha=0.365, drop_penalty=5, overflow="drop"
    ).mdp(actions="all")
    policy = np.zeros(mdp.n_states, dtype=np.int64)
    policy[1] = 1
    for banded in (True, False):
        factors = PoissonFactors(mdp, mdp.start_state)
        factors.banded = banded
        with pytest.raises(Singular):
            factors.factor(policy)


def test_the_walk_hands_over_when_a_switch_makes_a_second_class() -> None:
    """A certainty learner's estimate in the many-user study: every action allowed, one switch
    (the full buffer sending nothing) makes a policy of two recurrent classes whose Woodbury
    update is singular at a 1x1 capacitance (well conditioned however small: the pivot is
    checked too). The walk hands the curve to the search, which draws it; without the check
    the walk went round two policies for a million steps, then failed."""
    from qgreedyucb.solve import tradeoff

    mdp = QueueSystem(
        6, max_tx=2, arrivals="0:0.16666666666666666,2:0.8333333333333334", overflow="drop"
    ).mdp(actions="all")
    first, _last = tradeoff._ends(mdp, 1e-9)
    with pytest.raises(tradeoff._FastPathFailed, match="singular"):
        tradeoff._walk(mdp, first, 1e-9, 100)
    walked = tradeoff_curve(mdp, method="walk")
    searched = tradeoff_curve(mdp, method="dichotomic")
    assert [(v.power, v.cost) for v in walked] == [(v.power, v.cost) for v in searched]
    flat = [x for v in walked for x in (v.power, v.cost)]
    assert flat == pytest.approx([10 / 3, 1.0, 0.0, 3.6])


def test_a_walk_that_comes_back_to_a_policy_hands_over_to_the_search(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Should rounding make the walk switch back and forth between two policies, it stops at
    the first repeat (and the search draws the curve) instead of going round until
    max_vertices."""
    from qgreedyucb.solve import tradeoff

    mdp = QueueSystem(8, 3, 3, 0.4).mdp()
    first, _last = tradeoff._ends(mdp, 1e-9)
    other = np.asarray(first.policy).copy()
    other[3] = 0 if other[3] else 1  # another valid action in state 3
    steps = iter(range(10**6))

    def back_and_forth(_mdp: object, policy: np.ndarray, *args: object) -> tuple:
        n = next(steps)
        return (other if n % 2 == 0 else np.asarray(first.policy)), 0.5

    monkeypatch.setattr(tradeoff, "_next_switch", back_and_forth)
    with pytest.raises(tradeoff._FastPathFailed, match="came back"):
        tradeoff._walk(mdp, first, 1e-9, 100)
    assert next(steps) == 2


GENERAL = [
    QueueSystem(40, 5, 12, 0.4),
    QueueSystem(30, 3, 6, 0.6, overflow="drop"),
    QueueSystem(12, 5, 12, 0.4, channel_gains="1,0.5", channel_matrix="0.9,0.1;0.3,0.7"),
]


@pytest.mark.parametrize("system", GENERAL, ids=lambda s: s.label())
def test_the_grouped_improvement_step_gives_the_pairs_numbers(system: QueueSystem) -> None:
    """The search's improvement pass reads a group a pair (pairs whose successor rows agree
    bit for bit share one, and its expected next bias is summed once): each pair's value,
    the test and the best actions are those of the pairs' own successors, bit for bit, for
    random biases."""
    from qgreedyucb.solve.kernels import SuccessorGroups, improvement

    mdp = system.mdp()
    groups = SuccessorGroups(mdp.next_state, mdp.next_prob, mdp.valid)
    assert len(groups.next_state) < int(mdp.valid.sum())  # pairs do share successor rows
    step = np.where(mdp.valid, mdp.delay[:, None] + 2.5 * mdp.power, np.inf)
    rng = np.random.default_rng(5)
    low = mdp.valid.argmax(axis=1)
    rows = np.arange(mdp.n_states)
    for _ in range(20):
        h = rng.normal(size=mdp.n_states) * 10.0
        mixed = mdp.greedy(rng.random(mdp.valid.shape))
        policy = np.where(rng.random(mdp.n_states) < 0.5, low, mixed)
        improve, best = improvement(step, groups, h, policy, 1e-10)
        # each pair's expected next bias, summed slot by slot
        per_pair = np.zeros(mdp.valid.shape)
        for k in range(mdp.next_state.shape[2]):
            per_pair = per_pair + mdp.next_prob[:, :, k] * h[mdp.next_state[:, :, k]]
        assert np.array_equal(groups.expected[groups.group][mdp.valid], per_pair[mdp.valid])
        value = step + per_pair
        least = value.min(axis=1)
        assert np.array_equal(best, value.argmin(axis=1))
        own = value[rows, policy]
        assert np.array_equal(improve, own > least + 1e-10 * (1.0 + np.abs(least)))
    with pytest.raises(ValueError, match="finite"):
        improvement(step, groups, np.full(mdp.n_states, np.nan), low, 1e-10)


@pytest.mark.parametrize("system", GENERAL, ids=lambda s: s.label())
def test_all_reach_is_shown_only_for_chains_of_one_closed_class(system: QueueSystem) -> None:
    """``all_reach`` (every state reaches the start under the policy, so the chain has one
    closed class) is never True for a policy of several closed classes, and is True for
    the policies that send as much as they may."""
    from qgreedyucb.solve.graph import closed_classes
    from qgreedyucb.solve.kernels import all_reach

    mdp = system.mdp()
    rng = np.random.default_rng(11)
    high = mdp.valid.shape[1] - 1 - mdp.valid[:, ::-1].argmax(axis=1)
    assert all_reach(mdp.next_state, mdp.next_prob, high, mdp.start_state)
    for _ in range(200):
        policy = mdp.greedy(rng.random(mdp.valid.shape))
        classes = closed_classes(mdp.transition_matrix(policy))
        if all_reach(mdp.next_state, mdp.next_prob, policy, mdp.start_state):
            assert len(classes) == 1 and mdp.start_state in classes[0]


def test_all_reach_is_not_shown_for_a_chain_of_several_closed_classes() -> None:
    """Sending exactly a batch (5) from 5 packets up keeps the queue length modulo 5: five
    closed classes, and not every state reaches the empty queue."""
    from qgreedyucb.solve.graph import closed_classes
    from qgreedyucb.solve.kernels import all_reach

    mdp = QueueSystem(40, 5, 12, 0.4).mdp()
    policy = np.where(np.arange(mdp.n_states) >= 5, 5, 0)
    assert len(closed_classes(mdp.transition_matrix(policy))) == 5
    assert not all_reach(mdp.next_state, mdp.next_prob, policy, mdp.start_state)


def test_the_updated_poisson_system_gives_the_stationary_law_a_new_lu_gives() -> None:
    """The search keeps one LU and corrects it by the Woodbury identity as states switch
    actions; the stationary law it gives (transposed system) is a fresh LU's, switch after
    switch, through refactorisations."""
    from qgreedyucb.solve.poisson import PoissonFactors
    from qgreedyucb.solve.tradeoff import _Poisson

    mdp = QueueSystem(60, 5, 12, 0.4).mdp()
    low = mdp.valid.argmax(axis=1)
    high = mdp.valid.shape[1] - 1 - mdp.valid[:, ::-1].argmax(axis=1)
    policy = np.clip(2, low, high)  # as many served as arrive: every state recurrent
    system = _Poisson(mdp, policy, mdp.start_state, refactor=6)
    fresh = PoissonFactors(mdp, mdp.start_state)
    rng = np.random.default_rng(2)
    updated = 0
    for _ in range(25):
        states = rng.choice(np.arange(1, mdp.n_states), size=2, replace=False)
        policy[states] = rng.integers(np.maximum(1, low[states]), high[states] + 1)  # serving
        gains, bias = system.solve(policy)
        updated += system.k > 0
        lu = fresh.factor(policy)
        x = lu.solve(_costs_of(mdp, policy))
        assert gains == pytest.approx(x[mdp.start_state], rel=1e-9)
        x[mdp.start_state] = 0.0
        assert bias == pytest.approx(x.T, rel=1e-8, abs=1e-8)
        assert system.stationary() == pytest.approx(lu.stationary(), abs=1e-12)
    assert updated > 10  # most of the answers came from the update, not a new LU


def _costs_of(mdp, policy: np.ndarray) -> np.ndarray:  # type: ignore[no-untyped-def]
    from qgreedyucb.solve.tradeoff import _costs

    return _costs(mdp)[np.arange(mdp.n_states), policy]
