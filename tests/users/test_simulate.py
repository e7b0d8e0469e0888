"""The many-user simulator: the compiled kernel against the plain NumPy loop (the same numbers,
bit for bit), against the exact averages of the product chain, the same arrivals for every
policy, the same numbers on any number of workers and on Ray; and the environment."""

from __future__ import annotations

import importlib.util
import warnings

import gymnasium as gym
import numpy as np
import pytest
from test_users import GENERAL, PAIR, THREE, TWO, users_of  # this folder is on the path

import qgreedyucb  # noqa: F401 - registers the environments
from qgreedyucb.env import MULTI_USER_ENV_ID
from qgreedyucb.errors import QGreedyUCBError
from qgreedyucb.users import MultiUserSystem, solve_decomposed, solve_joint
from qgreedyucb.users.env import MultiUserSchedulingEnv
from qgreedyucb.users.index import INDEX_POLICIES
from qgreedyucb.users.rules import allocate, index_rule, solve_index
from qgreedyucb.users.run import rule_for, simulate
from qgreedyucb.users.simulator import plant_of, simulate_numpy, simulate_once

POLICIES = [*(f"index:{p}" for p in INDEX_POLICIES), "joint"]


def system(
    text: str, capacity: int | None = 2, copies: int = 1, lam: float = 0.5
) -> MultiUserSystem:
    users, weights = users_of(text, copies)
    return MultiUserSystem(users, weights, capacity=capacity, lam=lam)


@pytest.mark.parametrize("text", [TWO, THREE, GENERAL])
@pytest.mark.parametrize("policy", POLICIES)
def test_the_kernel_is_the_numpy_loop(text: str, policy: str) -> None:
    s = system(text)
    rule, _ = rule_for(s, policy)
    plant = plant_of(s)
    for got, want in zip(
        simulate_once(plant, rule, 3000, 5), simulate_numpy(plant, rule, 3000, 5), strict=True
    ):
        np.testing.assert_array_equal(got, want)


def test_the_kernel_is_the_numpy_loop_with_many_users_and_a_time_sharing_one() -> None:
    s = system(PAIR, capacity=None, copies=7, lam=1.0)
    answer = solve_decomposed(s, power_budget=6.3)
    rule, _ = rule_for(s, "decompose", 6.3)
    assert rule.switch[0] >= 0  # one user time-shares its two corners
    plant = plant_of(s)
    for got, want in zip(
        simulate_once(plant, rule, 2000, 1), simulate_numpy(plant, rule, 2000, 1), strict=True
    ):
        np.testing.assert_array_equal(got, want)
    long = simulate(s, "decompose", steps=200_000, seeds=(0, 1), power_budget=6.3)
    assert long.power.sum(axis=1).mean() == pytest.approx(6.3, rel=0.02)
    assert long.cost.sum(axis=1).mean() == pytest.approx(answer.cost, rel=0.02)


@pytest.mark.parametrize("text", [TWO, PAIR])
def test_long_runs_meet_the_exact_averages_of_the_product_chain(text: str) -> None:
    s = system(text)
    for policy in POLICIES:
        exact = (
            solve_joint(s).cost
            if policy == "joint"
            else solve_index(s, policy=policy.split(":")[1]).cost
        )
        got = simulate(s, policy, steps=300_000, seeds=(0, 1)).cost.sum(axis=1).mean()
        assert got == pytest.approx(exact, rel=0.01), policy


def test_the_reference_allocation_is_the_greedy_of_largest_index_first() -> None:
    """The sort of the packets' keys allocates as one packet at a time, the largest positive
    index among the users' next packets first, ties to the lower user."""
    from qgreedyucb.users.index import index_tables, relaxation_bound

    s = system(THREE, capacity=2)
    rule = index_rule(s, "marginal")
    tables = index_tables(s, relaxation_bound(s)[1])
    tops = [np.asarray(m.valid).sum(axis=1) - 1 for m in s.mdps]
    product, _ = s.product_mdp()
    for joint_state in range(product.n_states):
        states = s.user_states(joint_state)
        greedy = [0] * s.n_users
        for _ in range(2):
            best, who = 0.0, -1
            for n, (t, x) in enumerate(zip(tables, states, strict=True)):
                k = greedy[n]
                if k < t.shape[1] and t[x, k] > best:
                    best, who = float(t[x, k]), n
            if who < 0:
                break
            greedy[who] += 1
        top = tuple(int(t[x]) for t, x in zip(tops, states, strict=True))
        assert allocate(rule, states, top) == greedy


def test_every_policy_sees_the_same_arrivals_and_respects_the_capacity() -> None:
    s = system(PAIR, capacity=9, copies=6)
    runs = [simulate(s, p, steps=5000, seeds=(3,)) for p in ("index:relaxed", "index:longest")]
    np.testing.assert_array_equal(runs[0].arrived, runs[1].arrived)
    assert not np.array_equal(runs[0].sent, runs[1].sent)
    for r in runs:
        assert r.sent.sum() <= 9 + 1e-9  # packets a slot, all users, on average
        # every packet that arrived was sent, lost, or is still queued
        assert np.all(r.arrived * 5000 - r.sent * 5000 - r.drops * 5000 <= 8 + 1e-6)


def test_the_same_numbers_on_any_number_of_workers() -> None:
    s = system(PAIR, capacity=3, copies=2)
    one = simulate(s, "index", steps=3000, seeds=(0, 1, 2), workers=1)
    two = simulate(s, "index", steps=3000, seeds=(0, 1, 2), workers=2)
    np.testing.assert_array_equal(one.cost, two.cost)
    np.testing.assert_array_equal(one.sent, two.sent)


@pytest.mark.skipif(importlib.util.find_spec("ray") is None, reason="needs the ray extra")
def test_the_same_numbers_on_ray(tmp_path: object) -> None:
    s = system(PAIR, capacity=3, copies=2)
    local = simulate(s, "index", steps=2000, seeds=(0, 1), workers=1)
    ray = simulate(s, "index", steps=2000, seeds=(0, 1), backend="ray", workers=2)
    np.testing.assert_array_equal(local.cost, ray.cost)


def test_the_kernel_is_the_numpy_loop_for_a_learners_rule_under_a_capacity() -> None:
    """Every user ranked by its own row (a learner's rule: :func:`per_user`) on the plant of
    the distinct systems, a tight capacity and one user time-sharing a second table: the
    compiled cut by rows of keys is the NumPy loop's stable sort, bit for bit."""
    from dataclasses import replace

    from qgreedyucb.users.scoring import per_user

    s = system(PAIR, capacity=3, copies=6, lam=0.5)
    rule = per_user(index_rule(s, "marginal"))
    other = rule.requests[:1] + 1  # a second table: one packet more asked in every state
    rule = replace(rule, requests=np.vstack([rule.requests, other]).astype(rule.requests.dtype),
                   switch=(4, 0.3, len(rule.requests)))  # fmt: skip
    plant = plant_of(s)  # a row per distinct system; the rule's ranks a row per user
    got = simulate_once(plant, rule, 4000, 3, 500, report=False)
    for mine, want in zip(got, simulate_numpy(plant, rule, 4000, 3, 500), strict=True):
        np.testing.assert_array_equal(mine, want)
    assert got[3].sum() == 3 * 4000  # the packets sent: the capacity binds in every slot
    by_type = index_rule(s, "marginal")  # the same rule, its ranks a row per system
    for mine, want in zip(
        simulate_once(plant, per_user(by_type), 2000, 3, report=False),
        simulate_once(plant, by_type, 2000, 3, report=False),
        strict=True,
    ):
        np.testing.assert_array_equal(mine, want)


def test_ranks_that_fall_along_a_queue_are_refused() -> None:
    from dataclasses import replace

    s = system(PAIR, capacity=3)
    rule = index_rule(s, "marginal")
    ranks = rule.ranks.copy()
    ranks[0, 4, :2] = ranks[0, 4, 1::-1] + np.array([1, 0])  # the 2nd packet before the 1st
    with pytest.raises(QGreedyUCBError, match=r"rule\.ranks: a user's packets must not gain"):
        simulate_once(plant_of(s), replace(rule, ranks=ranks), 10, 0)


def test_bad_runs_are_refused_by_name() -> None:
    s = system(PAIR)
    for kwargs, says in [
        ({"steps": 0}, "steps=0: must be a whole number >= 1"),
        ({"seeds": ()}, "seeds: an empty list"),
        ({"seeds": (1, 1)}, "a seed twice"),
        ({"seeds": (-1,)}, "must be a whole number in 0..2**63-1"),
    ]:
        with pytest.raises(QGreedyUCBError, match=says.replace("*", r"\*")):
            simulate(s, "index", **kwargs)  # type: ignore[arg-type]
    with pytest.raises(QGreedyUCBError, match="policy='even': unknown; allowed: index, "):
        simulate(s, "even")
    with pytest.raises(QGreedyUCBError, match=r"lam=0\.5: has no effect under a power budget"):
        simulate(s, "index", power_budget=3.0)
    with pytest.raises(QGreedyUCBError, match="the decomposition is exact for a power budget"):
        simulate(s, "decompose")


def test_the_environment_passes_the_checkers_and_applies_the_capacity() -> None:
    from gymnasium.utils.env_checker import check_env

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        env = gym.make(MULTI_USER_ENV_ID, users=PAIR, capacity=3, lam=0.5)
        check_env(env.unwrapped)
    if importlib.util.find_spec("stable_baselines3") is not None:
        from stable_baselines3.common.env_checker import check_env as sb3_check

        sb3_check(env.unwrapped)
    raw = MultiUserSchedulingEnv(system(PAIR, capacity=3))
    obs, info = raw.reset(seed=0)
    assert obs.tolist() == [0, 0] and info["action_mask"].tolist() == [1, 0, 0, 0, 1, 0, 0]
    raw._s = np.array([8, 6])  # both queues full
    _, _, _, _, info = raw.step(np.array([3, 2]))
    assert info["action_taken"].tolist() == [3, 0] and info["invalid_action"]  # the capacity
    strict = MultiUserSchedulingEnv(system(PAIR, capacity=3), invalid_action="raise")
    strict.reset(seed=0)
    with pytest.raises(ValueError, match=r"sum\(c\) <= capacity=3"):
        strict.step(np.array([1, 0]))
    with pytest.raises(QGreedyUCBError, match="must be 2 integers"):
        strict.step(np.array([1, 0, 0]))


@pytest.mark.skipif(importlib.util.find_spec("sb3_contrib") is None, reason="needs the sb3 extra")
def test_maskable_ppo_learns_on_the_environment_a_few_steps() -> None:
    from sb3_contrib import MaskablePPO

    env = MultiUserSchedulingEnv(system(PAIR, capacity=3), max_episode_steps=64)
    model = MaskablePPO("MlpPolicy", env, n_steps=64, batch_size=32, seed=0, verbose=0)
    model.learn(128)
    obs, _ = env.reset(seed=1)
    action, _ = model.predict(obs, action_masks=env.action_masks())
    assert env.action_space.contains(action)


def test_under_a_budget_the_index_policy_at_the_bounds_price_meets_it_at_large_n() -> None:
    from qgreedyucb.users.index import solve_bound

    s = system(PAIR, capacity=90, copies=50, lam=1.0)  # 100 users, 1.7 packets a pair
    budget = 100.0
    bound = solve_bound(s, power_budget=budget)
    assert bound.power == pytest.approx(budget) and bound.multiplier > 0
    run = simulate(s, "index", steps=4000, seeds=(0, 1), power_budget=budget, burn_in=1000)
    assert run.multiplier == pytest.approx(bound.multiplier) and run.lam == 0.0
    assert run.power.sum(axis=1).mean() == pytest.approx(budget, rel=0.03)
    assert bound.cost <= run.cost.sum(axis=1).mean() <= 1.1 * bound.cost


def test_a_burn_in_is_played_and_not_counted() -> None:
    s = system(PAIR, capacity=2, copies=3)
    rule, _ = rule_for(s, "index")
    plant = plant_of(s)
    for got, want in zip(
        simulate_once(plant, rule, 500, 2, burn_in=300),
        simulate_numpy(plant, rule, 500, 2, burn_in=300),
        strict=True,
    ):
        np.testing.assert_array_equal(got, want)
    cold = simulate(s, "index", steps=500, seeds=(2,))
    warm = simulate(s, "index", steps=500, seeds=(2,), burn_in=300)
    assert warm.burn_in == 300 and not np.array_equal(cold.cost, warm.cost)
    with pytest.raises(QGreedyUCBError, match="burn_in=-1: must be a whole number >= 0"):
        simulate(s, "index", burn_in=-1)


def test_the_command_line_offers_every_index_policy() -> None:
    from qgreedyucb.cli.users import INDEXES

    assert INDEXES == INDEX_POLICIES


def test_a_run_in_pieces_is_the_run_in_one(monkeypatch: pytest.MonkeyPatch) -> None:
    import qgreedyucb.users.simulator as sim

    s = system(PAIR, capacity=3, copies=4)
    rule, _ = rule_for(s, "index")
    plant = plant_of(s)
    whole = simulate_once(plant, rule, 700, 4, burn_in=50)
    monkeypatch.setattr(sim, "CHUNK_USER_SLOTS", 8 * 13)  # pieces of 13 slots
    pieces = simulate_once(plant, rule, 700, 4, burn_in=50)
    for a, b in zip(whole, pieces, strict=True):
        np.testing.assert_array_equal(a, b)
    ticks: list[int] = []
    simulate(s, "index", steps=700, seeds=(4,), burn_in=50, progress=ticks.append)
    assert sum(ticks) == 750 and len(ticks) == 58  # 57 pieces of 13 slots and one of 9
