"""The general system: any batch law, Markov-modulated arrivals, a Markov channel.

Known answers come from an independent route: a dense model built slot by slot with plain
loops (no NumPy broadcasting, no shared helper with :class:`QueueSystem`), solved by dense
linear algebra.
"""

from __future__ import annotations

import itertools
import json

import numpy as np
import pytest

from qgreedyucb import QueueSystem
from qgreedyucb.cli import main
from qgreedyucb.errors import QGreedyUCBError
from qgreedyucb.experiments import parse_experiment
from qgreedyucb.learn import Run, run
from qgreedyucb.solve import (
    evaluate,
    least_power,
    linear_program,
    policy_iteration,
    tradeoff_curve,
)
from qgreedyucb.solve.rvi import relative_value_iteration
from qgreedyucb.solve.structure import optimal_action_sets, policy_structure

MARKOV = dict(
    buffer=10,
    max_tx=6,
    arrivals="0:0.9,5:0.1;0:0.3,5:0.7",
    arrival_matrix="0.95,0.05;0.1,0.9",
    channel_gains="1,0.5",
    channel_matrix="0.9,0.1;0.3,0.7",
)


def dense_model(
    buffer: int,
    max_tx: int,
    sizes: list[int],
    pmfs: list[list[float]],
    pz: list[list[float]],
    gains: list[float],
    ph: list[list[float]],
    lam: float,
    overflow: str = "error",
) -> tuple[np.ndarray, ...]:
    """P[s, c, s'] and cost[s, c] of the general system, slot by slot (the issue's text)."""
    Z, K = len(pmfs), len(gains)
    S, A = (buffer + 1) * K * Z, max_tx + 1
    # stationary arrival-state distribution by power iteration on the dense matrix
    pi = np.ones(Z) / Z
    for _ in range(20000):
        pi = pi @ np.array(pz)
    mu = sum(pi[z] * sum(b * p for b, p in zip(sizes, pmfs[z], strict=True)) for z in range(Z))
    top = max(b for i, b in enumerate(sizes) if any(pm[i] > 0 for pm in pmfs))
    P = np.zeros((S, A, S))
    cost = np.full((S, A), np.inf)
    for q in range(buffer + 1):
        for h in range(K):
            for z in range(Z):
                s = (q * K + h) * Z + z
                for c in range(A):
                    ok = 0 <= q - c <= buffer - top and c <= max_tx
                    if not ok:
                        continue
                    cost[s, c] = q / mu + lam * c * c / gains[h]
                    for i, b in enumerate(sizes):
                        for z2 in range(Z):
                            for h2 in range(K):
                                p = pmfs[z][i] * pz[z][z2] * ph[h][h2]
                                q2 = min(q - c + b, buffer)
                                P[s, c, (q2 * K + h2) * Z + z2] += p
    return P, cost


def dense_gain(P: np.ndarray, cost: np.ndarray, policy: np.ndarray) -> float:
    S = P.shape[0]
    Pp = P[np.arange(S), policy]
    A = np.vstack([Pp.T - np.eye(S), np.ones((1, S))])
    b = np.zeros(S + 1)
    b[-1] = 1
    d = np.linalg.lstsq(A, b, rcond=None)[0]
    return -float(d @ cost[np.arange(S), policy])


def test_the_model_matches_a_dense_build_slot_by_slot() -> None:
    system = QueueSystem(**MARKOV, lam=0.7)
    mdp = system.mdp()
    P, cost = dense_model(
        10,
        6,
        [0, 5],
        [[0.9, 0.1], [0.3, 0.7]],
        [[0.95, 0.05], [0.1, 0.9]],
        [1.0, 0.5],
        [[0.9, 0.1], [0.3, 0.7]],
        lam=0.7,
    )
    S, A = mdp.valid.shape
    assert S == 11 * 2 * 2 and np.array_equal(mdp.valid, np.isfinite(cost))
    ours = np.zeros((S, A, S))
    for s, a in zip(*np.nonzero(mdp.valid), strict=True):
        for k in range(mdp.next_state.shape[2]):
            ours[s, a, mdp.next_state[s, a, k]] += mdp.next_prob[s, a, k]
    assert np.allclose(ours[mdp.valid], P[mdp.valid], atol=1e-15)
    assert np.allclose(-mdp.reward[mdp.valid], cost[mdp.valid], rtol=1e-12)
    sol = policy_iteration(mdp)
    assert sol.gain == pytest.approx(dense_gain(P, cost, sol.greedy), rel=1e-10)
    # no policy does better: every deterministic policy's one-step improvement is none
    for method in (relative_value_iteration, linear_program):
        assert method(mdp).gain == pytest.approx(sol.gain, rel=1e-7)


def test_the_papers_system_through_the_general_flags_is_bit_identical() -> None:
    old = QueueSystem(12, 5, 5, 0.4)
    new = QueueSystem(12, max_tx=5, arrivals="0:0.6,5:0.4")
    a, b = old.mdp(), new.mdp()
    for name in (
        "valid",
        "next_state",
        "next_prob",
        "delay",
        "power",
        "drops",
        "next_reward",
        "reward",
    ):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    for algo in ("qgreedyucb", "certainty", "pds", "qlearning"):
        ta, tb = run(a, algo, steps=20_000, seed=4), run(b, algo, steps=20_000, seed=4)
        assert np.array_equal(ta.regret, tb.regret) and np.array_equal(
            ta.coupled_regret, tb.coupled_regret
        ), algo
    # a channel of one state of gain 1, given explicitly, is the fixed channel
    one = QueueSystem(12, 5, 5, 0.4, channel_gains=[1.0], channel_matrix=[[1.0]]).mdp()
    assert np.array_equal(one.next_reward, a.next_reward)


def test_a_channel_whose_states_are_all_alike_gives_the_fixed_channel_answer() -> None:
    fixed = policy_iteration(QueueSystem(12, 5, 5, 0.4).mdp())
    system = QueueSystem(
        12, 5, 5, 0.4, channel_gains="1,1,1", channel_matrix="0.2,0.5,0.3;0.6,0.2,0.2;0.1,0.1,0.8"
    )
    sol = policy_iteration(system.mdp())
    assert sol.gain == pytest.approx(fixed.gain, rel=1e-12)
    q, _, _ = system.state_parts(np.arange(system.n_states))
    assert np.array_equal(sol.greedy, fixed.greedy[q])


def test_every_solver_and_the_tradeoff_curve_work_on_the_general_system() -> None:
    system = QueueSystem(**MARKOV)
    mdp = system.mdp()
    pi = policy_iteration(mdp)
    assert relative_value_iteration(mdp).gain == pytest.approx(pi.gain, rel=1e-7)
    E = (least_power(mdp) + pi.power) / 2
    p1 = linear_program(mdp, power_budget=E)
    assert p1.power == pytest.approx(E, rel=1e-7) and p1.multiplier > 0
    curve = tradeoff_curve(mdp)
    assert len(curve) > 3
    for v in curve[1:-1:3]:  # each corner is the P1 optimum at its power
        assert linear_program(mdp, power_budget=v.power).cost == pytest.approx(v.cost, rel=1e-7)


def test_every_learner_runs_on_the_general_system_and_certainty_learns_each_context() -> None:
    from qgreedyucb.learn import ALGORITHMS, certainty

    system = QueueSystem(**MARKOV)
    mdp = system.mdp()
    for algo in ALGORITHMS:
        trace = run(mdp, algo, steps=5_000, seed=1)
        assert np.isfinite(trace.regret).all(), algo
    r = Run(mdp, "certainty", steps=200_000, seed=2).advance()
    seen = r.state["work"][certainty.SEEN].reshape(system.n_contexts, -1)
    law = mdp.exogenous.laws
    visited = seen.sum(axis=1) > 5_000
    assert visited.sum() >= 3
    est = seen[visited] / seen[visited].sum(axis=1, keepdims=True)
    assert np.abs(est - law[visited]).max() < 0.02
    # the coupled shadow sees the same arrivals and channel: the optimum scores 0 on it
    fixed = run(mdp, "fixed", steps=50_000, seed=3)
    assert fixed.coupled_regret[-1] == 0.0
    assert run(mdp, "certainty", steps=200_000, seed=2).greedy_gain[-1] == pytest.approx(
        policy_iteration(mdp).gain, rel=1e-3
    )


def test_pds_applies_an_outcome_only_within_its_own_context() -> None:
    system = QueueSystem(**MARKOV)
    trace = run(system.mdp(), "pds", steps=400_000, seed=0)
    opt = policy_iteration(system.mdp()).gain
    assert trace.greedy_gain[-1] > opt - 0.05 * abs(opt)


def test_the_constrained_certainty_plans_on_each_contexts_law() -> None:
    from qgreedyucb.learn.constrained import BudgetSettings

    system = QueueSystem(**{**MARKOV, "buffer": 20, "max_tx": 8})
    mdp = system.mdp()
    E = (least_power(mdp) + policy_iteration(mdp.with_weights(0.1)).power) / 2
    trace = (
        Run(mdp, "certainty", steps=1_000_000, seed=1, budget=BudgetSettings(power_budget=E))
        .advance()
        .trace()
    )
    best = linear_program(mdp, power_budget=E)
    # the policy it follows at the end, evaluated exactly: on the budget, at the least delay
    # (10**6 slots; measured: within 0.5% and 0.8% on seeds 0-2)
    assert trace.policy_power[-1] == pytest.approx(E, rel=0.01)
    assert trace.policy_delay[-1] == pytest.approx(best.delay, rel=0.015)


def _walks(sets: np.ndarray) -> bool:
    """Brute force: some nondecreasing choice from the (n, A) sets exists."""
    return any(
        all(x <= y for x, y in itertools.pairwise(choice))
        for choice in itertools.product(*[np.flatnonzero(r) for r in sets])
    )


def _random_system(rng: np.random.Generator) -> QueueSystem | None:
    def stochastic(n: int) -> list[list[float]]:
        m = rng.dirichlet(np.full(n, 0.7), size=n)
        return (m / m.sum(axis=1, keepdims=True)).tolist()

    B, C = int(rng.integers(4, 9)), int(rng.integers(2, 5))
    top = int(rng.integers(1, min(B - 1, 5) + 1))
    Z, K = int(rng.integers(1, 3)), int(rng.integers(1, 4))
    pmfs = []
    for _ in range(Z):
        sizes = rng.choice(top + 1, size=min(top + 1, 3), replace=False)
        p = rng.dirichlet(np.ones(len(sizes)))
        pmfs.append([[int(b), float(x)] for b, x in zip(sizes, p / p.sum(), strict=True)])
    kw: dict[str, object] = dict(
        buffer=B,
        max_tx=C,
        lam=float(rng.uniform(0.05, 3)),
        arrivals=pmfs if Z > 1 else pmfs[0],
        overflow="drop" if C < top else "error",
    )
    if Z > 1:
        kw["arrival_matrix"] = stochastic(Z)
    if K > 1:
        kw["channel_gains"] = rng.uniform(0.2, 1.5, K).round(2).tolist()
        kw["channel_matrix"] = stochastic(K)
    try:
        return QueueSystem(**kw)  # type: ignore[arg-type]
    except QGreedyUCBError:  # e.g. no arrival at all, a reducible arrival chain
        return None


def test_structure_is_checked_exactly_on_random_small_systems() -> None:
    """The search for counterexamples: whatever it finds, the report must agree with a brute
    force over every optimal choice (it does not assume monotonicity)."""
    rng = np.random.default_rng(2026)
    found = {"queue": 0, "gain": 0, "systems": 0}
    for _ in range(60):
        system = _random_system(rng)
        if system is None:
            continue
        found["systems"] += 1
        mdp = system.mdp()
        sol = policy_iteration(mdp)
        report = policy_structure(system, mdp)
        sets = optimal_action_sets(mdp, sol.bias)
        B, K, Z = system.buffer, system.n_channel, system.n_arrival_states
        idx = system.state_index(
            *np.meshgrid(np.arange(B + 1), np.arange(K), np.arange(Z), indexing="ij")
        )
        along_q = [idx[:, h, z] for h in range(K) for z in range(Z)]
        order = np.argsort(system.gains, kind="stable")
        along_g = [idx[q, order, z] for q in range(B + 1) for z in range(Z)]
        for key, lines in (("monotone_in_queue", along_q), ("monotone_in_gain", along_g)):
            brute = all(_walks(sets[line]) for line in lines)
            assert report[key]["some_optimal_policy"] == brute, (system, key)
            follows = all(np.all(np.diff(sol.greedy[line]) >= 0) for line in lines)
            assert report[key]["policy"] == follows
            found[key.split("_")[-1]] += not brute
    assert found["systems"] >= 40
    print(f"structure search: {found}")


def test_known_counterexamples_have_no_monotone_optimal_policy() -> None:
    """Found by the search; checked here by enumerating every monotone policy's exact gain."""
    lumpy = QueueSystem(6, max_tx=3, lam=2.51, arrivals="0:0.475,4:0.525", overflow="drop")
    mdp = lumpy.mdp()
    best = policy_iteration(mdp).gain
    rep = policy_structure(lumpy, mdp)["monotone_in_queue"]
    assert not rep["some_optimal_policy"] and rep["counterexample"]["at"]["queue"] == 3
    options = [mdp.valid_actions(s) for s in range(mdp.n_states)]
    monotone = [
        p for p in itertools.product(*options) if all(x <= y for x, y in itertools.pairwise(p))
    ]
    assert max(evaluate(mdp, np.array(p)).gain for p in monotone) < best - 1e-6

    # channel state 2 (gain 0.77) mostly turns into the bad state 1 (gain 0.38): send more
    # there now than in the better state 0 (gain 0.84), whose future is good
    channel = QueueSystem(
        3,
        max_tx=2,
        lam=1.99,
        arrivals="0:0.439,1:0.225,2:0.336",
        channel_gains="0.84,0.38,0.77",
        channel_matrix="0.753,0.065,0.182;0.064,0.906,0.03;0.039,0.635,0.326",
    )
    mdp = channel.mdp()
    best = policy_iteration(mdp).gain
    rep = policy_structure(channel, mdp)["monotone_in_gain"]
    assert not rep["some_optimal_policy"]
    assert policy_structure(channel, mdp)["monotone_in_queue"]["some_optimal_policy"]
    # every policy that is monotone in the gain for each queue length: none is optimal
    order = np.argsort(channel.gains)
    per_q = []
    for q in range(channel.buffer + 1):
        states = channel.state_index(q, order)
        per_q.append(
            [
                dict(zip(states.tolist(), c, strict=True))
                for c in itertools.product(*[mdp.valid_actions(int(s)) for s in states])
                if all(x <= y for x, y in itertools.pairwise(c))
            ]
        )
    gains = []
    for combo in itertools.product(*per_q):
        policy = np.zeros(mdp.n_states, dtype=np.int64)
        for part in combo:
            for s, a in part.items():
                policy[s] = a
        gains.append(evaluate(mdp, policy).gain)
    assert max(gains) < best - 0.03  # measured: 0.034 below the optimum


def test_solve_reports_structure_in_json(capsys: pytest.CaptureFixture[str]) -> None:
    args = [
        "solve",
        "-B",
        "10",
        "-C",
        "6",
        "--arrivals",
        MARKOV["arrivals"],
        "--arrival-matrix",
        MARKOV["arrival_matrix"],
        "--channel-gains",
        "1,0.5",
        "--channel-matrix",
        MARKOV["channel_matrix"],
        "--json",
    ]
    assert main(args) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["structure"]["monotone_in_queue"]["some_optimal_policy"] is True
    assert out["system"]["channel_gains"] == [1.0, 0.5]
    assert len(out["greedy"]) == 44
    assert main(args[:-1]) == 0
    text = capsys.readouterr().out
    assert "h0z0" in text and "monotone in the channel gain" in text
    # the paper's system, through the general flags: the same JSON numbers
    assert main(["solve", "-B", "12", "-C", "5", "--arrivals", "0:0.6,5:0.4", "--json"]) == 0
    general = json.loads(capsys.readouterr().out)
    assert main(["solve", "-B", "12", "-M", "5", "-C", "5", "--alpha", "0.4", "--json"]) == 0
    paper = json.loads(capsys.readouterr().out)
    for key in ("gain", "delay", "power", "policy", "structure"):
        assert general[key] == paper[key]


@pytest.mark.parametrize(
    ("flags", "text"),
    [
        (["--arrivals", "0:0.6,5:0.3"], "arrivals='0:0.6,5:0.3': probabilities sum to 0.9"),
        (["--arrivals", "0:0.5,-2:0.5"], "batch size '-2': must be an integer >= 0"),
        (["--arrivals", "0:0.5,2.5:0.5"], "batch size '2.5': must be an integer >= 0"),
        (["--arrivals", "0:0.5,5"], "'5' is not size:probability"),
        (["--arrivals", "0:0.9,5:0.1;0:0.3,5:0.7"], "arrival_matrix: missing"),
        (
            ["--arrivals", "0:0.9,5:0.1;0:0.3,5:0.7", "--arrival-matrix", "0.9,0.1;0.3"],
            "arrival_matrix='0.9,0.1;0.3': must be square",
        ),
        (
            ["--arrivals", "0:0.9,5:0.1;0:0.3,5:0.7", "--arrival-matrix", "0.9,0.2;0.3,0.7"],
            "row 0 sums to 1.1",
        ),
        (
            ["--arrivals", "0:0.9,5:0.1;0:0.3,5:0.7", "--arrival-matrix", "1,0;0,1"],
            "closed classes",
        ),
        (["--arrivals", "0:0.6,5:0.4", "-M", "5"], "batch=5: arrivals takes the place of"),
        (["-M", "5", "--alpha", "0.4", "--channel-gains", "1,0"], "gains must be > 0"),
        (["-M", "5", "--alpha", "0.4", "--channel-gains", "1,0.5"], "channel_matrix: missing"),
        (
            [
                "-M",
                "5",
                "--alpha",
                "0.4",
                "--channel-gains",
                "1,0.5",
                "--channel-matrix",
                "0.5,0.5;0.5,0.5;0.5,0.5",
            ],
            "must be square",
        ),
        (
            [
                "-M",
                "5",
                "--alpha",
                "0.4",
                "--channel-gains",
                "1,0.5,0.2",
                "--channel-matrix",
                "0.5,0.5;0.5,0.5",
            ],
            "must be 3 x 3",
        ),
        (["-M", "5", "--alpha", "0.4", "--channel-matrix", "1"], "needs channel_gains"),
        (["-M", "5"], "--alpha: missing"),
    ],
)
def test_bad_input_is_one_line_naming_the_flag_and_value(
    flags: list[str], text: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["solve", "-B", "12", "-C", "5", *flags]) == 2
    err = capsys.readouterr().err
    assert text in err and err.count("\n") == 1


def test_experiment_files_take_the_general_keys_and_sweep_texts() -> None:
    data = {
        "system": {
            "buffer": 10,
            "max_tx": 6,
            "arrivals": [[[0, 0.9], [5, 0.1]], [[0, 0.3], [5, 0.7]]],
            "arrival_matrix": [[0.95, 0.05], [0.1, 0.9]],
            "channel_gains": [1.0, 0.5],
            "channel_matrix": ["0.9,0.1;0.3,0.7", "0.5,0.5;0.5,0.5"],
        },
        "algorithms": [{"name": "certainty"}],
        "run": {"steps": 1000, "seeds": 1},
    }
    exp = parse_experiment(data)
    assert len(exp.runs) == 2
    assert exp.runs[0].queue() == QueueSystem(**MARKOV)
    bad = {**data, "system": {**data["system"], "channel_gains": [1.0, -1.0]}}
    with pytest.raises(QGreedyUCBError, match="channel_gains"):
        parse_experiment(bad)


def test_environment_samples_the_general_law_and_observes_index_or_dict() -> None:
    from qgreedyucb.env import QueueSchedulingEnv, QueueSchedulingVectorEnv

    env = QueueSchedulingEnv(**MARKOV, observation="dict")
    obs, info = env.reset(seed=0)
    assert obs == {"queue": 0, "channel": 0, "arrival_state": 0}
    vec = QueueSchedulingVectorEnv(4000, **MARKOV)
    s, _ = vec.reset(seed=1, options={"queue": 4, "channel": 1, "arrival_state": 1})
    system = QueueSystem(**MARKOV)
    assert (s == system.state_index(4, 1, 1)).all()
    nxt, _, _, _, info = vec.step(np.full(4000, 2))
    mdp = system.mdp()
    start = int(system.state_index(4, 1, 1))
    freq = np.bincount(nxt, minlength=mdp.n_states) / 4000
    want = np.zeros(mdp.n_states)
    np.add.at(want, mdp.next_state[start, 2], mdp.next_prob[start, 2])
    assert np.abs(freq - want).max() < 0.03
    assert np.allclose(info["power"], 4 / 0.5)
    assert set(np.unique(info["batch"])) <= {0, 5}


def test_large_buffer_with_a_four_state_channel_solves() -> None:
    system = QueueSystem(
        2000,
        5,
        8,
        0.4,
        channel_gains="1,0.8,0.5,0.3",
        channel_matrix="0.7,0.1,0.1,0.1;0.1,0.7,0.1,0.1;0.1,0.1,0.7,0.1;0.1,0.1,0.1,0.7",
    )
    sol = policy_iteration(system.mdp())
    assert sol.converged and system.n_states == 2001 * 4


def test_zero_probability_outcomes_between_positive_ones_are_never_drawn() -> None:
    from qgreedyucb.learn.kernel import has_gaps

    # channel state 0 never moves to 1: in context h=0, outcome (b, h'=1) has probability 0
    system = QueueSystem(
        10, 5, 4, 0.4, overflow="drop", channel_gains="1,0.5", channel_matrix="1,0;0.3,0.7"
    )
    mdp = system.mdp()
    assert has_gaps(mdp.next_prob, mdp.valid)
    assert not has_gaps(
        QueueSystem(12, 5, 5, 0.4).mdp().next_prob, QueueSystem(12, 5, 5, 0.4).mdp().valid
    )
    r = Run(mdp, "certainty", steps=50_000, seed=0).advance()
    from qgreedyucb.learn import certainty

    seen = r.state["work"][certainty.SEEN].reshape(system.n_contexts, -1)
    impossible = mdp.exogenous.laws == 0
    assert seen[impossible].sum() == 0 and seen.sum() == 50_000
