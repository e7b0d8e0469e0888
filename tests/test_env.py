"""The Gymnasium environments: checker, masks, invalid actions, exact gain, determinism."""

from __future__ import annotations

import importlib.util
import re
import subprocess
import sys
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from qgreedyucb import (
    ENV_ID,
    QueueSchedulingEnv,
    QueueSchedulingVectorEnv,
    QueueSystem,
    policy_iteration,
)
from qgreedyucb.errors import QGreedyUCBError

SYSTEMS = [
    dict(buffer=12, batch=5, max_tx=5, alpha=0.4, lam=1.0),
    dict(buffer=6, batch=3, max_tx=3, alpha=0.4, lam=1.0),
    dict(buffer=10, batch=5, max_tx=4, alpha=0.4, overflow="drop"),
    dict(buffer=9, batch=2, max_tx=4, alpha=0.8, lam=0.3),
]


@pytest.mark.parametrize("params", SYSTEMS)
def test_check_env_passes_without_warnings(params: dict[str, object]) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        env = gym.make(ENV_ID, **params)
        check_env(env.unwrapped)
    assert env.spec is not None and env.spec.max_episode_steps == 10_000


def test_masks_and_observations_in_every_state() -> None:
    params = SYSTEMS[2]
    env = QueueSchedulingEnv(**params)  # type: ignore[arg-type]
    mdp = QueueSystem(**params).mdp()  # type: ignore[arg-type]
    obs, info = env.reset(seed=0)
    seen = set()
    for _ in range(20_000):
        assert 0 <= obs <= 10
        np.testing.assert_array_equal(info["action_mask"], mdp.valid[obs].astype(np.int8))
        np.testing.assert_array_equal(env.action_masks(), mdp.valid[obs])
        seen.add(int(obs))
        obs, _, terminated, truncated, info = env.step(env.action_space.sample())
        assert not terminated and not truncated
    assert seen == set(range(11))


def test_invalid_action_modes_in_every_state() -> None:
    mdp = QueueSystem(6, 3, 3, 0.4).mdp()
    for mode in ("clip", "penalty", "raise"):
        env = QueueSchedulingEnv(6, 3, 3, 0.4, invalid_action=mode, invalid_penalty=7.0)
        for q in range(7):
            for a in range(4):
                env.reset(seed=1)
                env._s = q  # put the queue in state q
                ok = mdp.valid_actions(q)
                if a in ok:
                    _, r, *_, info = env.step(a)
                    assert info["action_taken"] == a and not info["invalid_action"]
                    continue
                if mode == "raise":
                    with pytest.raises(
                        ValueError, match=f"action={a}: not valid at queue length {q}"
                    ):
                        env.step(a)
                    continue
                _, r, *_, info = env.step(a)
                nearest = ok[np.abs(ok - a).argmin()]
                assert info["action_taken"] == nearest and info["invalid_action"]
                k = int(info["arrival"])
                expect = mdp.next_reward[q, nearest, k] - (7.0 if mode == "penalty" else 0.0)
                assert r == pytest.approx(expect)


def _optimal_play(params: dict[str, object], steps: int, vector: bool) -> tuple[float, float]:
    mdp = QueueSystem(**params).mdp()  # type: ignore[arg-type]
    sol = policy_iteration(mdp)
    policy = sol.greedy
    if vector:
        env = QueueSchedulingVectorEnv(64, **params)  # type: ignore[arg-type]
        obs, _ = env.reset(seed=3)
        rewards = np.empty((steps // 64, 64))
        for t in range(steps // 64):
            obs, r, *_ = env.step(policy[obs])
            rewards[t] = r
        per_env = rewards[rewards.shape[0] // 10 :].mean(axis=0)  # drop the start-up
        return float(per_env.mean()), float(per_env.std(ddof=1) / np.sqrt(64))
    env1 = QueueSchedulingEnv(**params)  # type: ignore[arg-type]
    obs, _ = env1.reset(seed=3)
    rewards1 = np.empty(steps)
    for t in range(steps):
        obs, rew, *_ = env1.step(int(policy[obs]))
        rewards1[t] = rew
    batches = rewards1.reshape(100, -1).mean(axis=1)
    return float(rewards1.mean()), float(batches.std(ddof=1) / 10)


@pytest.mark.parametrize("vector", [False, True])
def test_optimal_policy_through_env_matches_exact_gain(vector: bool) -> None:
    params = SYSTEMS[0]
    gain = policy_iteration(QueueSystem(**params).mdp()).gain  # type: ignore[arg-type]
    mean, se = _optimal_play(params, 200_000, vector)
    # Bound: 4 standard errors (batch means for the single env, across queues for the vector).
    assert abs(mean - gain) < 4 * se
    assert se < 0.05


def test_determinism_under_reset_seed() -> None:
    def rollout(env: gym.Env, seed: int) -> list[int]:
        obs, _ = env.reset(seed=seed)
        env.action_space.seed(seed)
        out = [int(obs)]
        for _ in range(500):
            obs, *_ = env.step(env.action_space.sample())
            out.append(int(obs))
        return out

    env = QueueSchedulingEnv(12, 5, 5, 0.4)
    assert rollout(env, 4) == rollout(env, 4)
    assert rollout(env, 4) != rollout(env, 5)
    venv = QueueSchedulingVectorEnv(8, 12, 5, 5, 0.4)

    def vroll(seed: int) -> np.ndarray:
        obs, _ = venv.reset(seed=seed)
        rng = np.random.default_rng(seed)
        out = [obs]
        for _ in range(200):
            obs, *_ = venv.step(rng.integers(0, 6, size=8))
            out.append(obs)
        return np.array(out)

    np.testing.assert_array_equal(vroll(2), vroll(2))
    assert not np.array_equal(vroll(2), vroll(3))


def test_vector_env_by_id_and_truncation_autoreset() -> None:
    envs = gym.make_vec(
        ENV_ID,
        num_envs=3,
        vectorization_mode="vector_entry_point",
        buffer=6,
        batch=3,
        max_tx=3,
        alpha=0.9,
        max_episode_steps=5,
    )
    obs, info = envs.reset(seed=0)
    assert obs.shape == (3,) and info["action_mask"].shape == (3, 4)
    for t in range(5):
        obs, r, term, trunc, _ = envs.step(np.full(3, 3))
        assert not term.any()
        assert trunc.all() == (t == 4)
    obs, r, term, trunc, _ = envs.step(np.full(3, 3))
    assert (obs == 0).all() and (r == 0).all() and not trunc.any()


@pytest.mark.parametrize(
    ("kwargs", "text"),
    [
        (dict(buffer=0), "buffer=0: must be an integer >= 2"),
        (dict(alpha=2.0), "alpha=2.0: must lie in (0, 1]"),
        (dict(max_tx=4, batch=5, buffer=10), "overflow='drop'"),
        (dict(invalid_action="ignore"), "invalid_action='ignore': allowed"),
        (dict(max_episode_steps=0), "max_episode_steps=0"),
    ],
)
def test_bad_constructor_arguments(kwargs: dict[str, object], text: str) -> None:
    params: dict[str, object] = dict(buffer=6, batch=3, max_tx=3, alpha=0.4)
    params.update(kwargs)
    for cls in (QueueSchedulingEnv, QueueSchedulingVectorEnv):
        with pytest.raises(ValueError) as info:
            cls(**params)  # type: ignore[arg-type]
        assert text in str(info.value) and "\n" not in str(info.value)


@pytest.mark.skipif(
    importlib.util.find_spec("sb3_contrib") is None,
    reason="the sb3 extra is not installed (pip install 'qgreedyucb[sb3]')",
)
@pytest.mark.parametrize(
    ("script", "args", "says"),
    [
        ("maskable_ppo.py", ["--timesteps", "2048"], ["exact optimum"]),
        ("deep_rl.py", ["--steps", "600"], ["maskable_ppo after 600 steps", "dqn after"]),
    ],
)
def test_the_sb3_examples_run(script: str, args: list[str], says: list[str]) -> None:
    path = Path(__file__).parents[1] / "examples" / script
    proc = subprocess.run(
        [sys.executable, str(path), *args], capture_output=True, text=True, timeout=600
    )
    assert proc.returncode == 0, proc.stderr
    assert all(text in proc.stdout for text in says)


def test_learned_policy_reads_every_state_and_plays_valid_actions() -> None:
    from qgreedyucb.integrations.sb3 import Features, features, learned_policy, make_env

    system = QueueSystem(12, 5, 5, 0.4, channel_gains="1,0.5", channel_matrix="0.9,0.1;0.2,0.8")

    class Greedy:  # asks for C packets everywhere; the environment clips to valid
        def predict(
            self,
            obs: np.ndarray,
            deterministic: bool = True,
            action_masks: np.ndarray | None = None,
        ) -> tuple[np.ndarray, None]:
            if action_masks is not None:
                return np.where(action_masks, np.arange(6), -1).max(axis=1), None
            return np.full(len(obs), 5), None

    mdp = system.mdp()
    for masked in (True, False):
        policy = learned_policy(Greedy(), system, masked)
        assert mdp.valid[np.arange(mdp.n_states), policy].all()
        q = system.state_parts(np.arange(mdp.n_states))[0]
        assert np.array_equal(policy, np.minimum(q, 5))
    env = make_env(system, episode_steps=10)
    assert isinstance(env, Features)
    obs, _ = env.reset(seed=0, options={"queue": 3, "channel": 1})
    assert np.array_equal(obs, features(system, 3, 1, 0)) and obs.tolist() == [0.25, 0, 1, 1]
    assert env.action_masks().tolist() == mdp.valid[system.state_index(3, 1)].tolist()


def test_info_carries_the_slot_costs_apart() -> None:
    """An outside agent can learn under a power budget: each step's info has the slot's
    delay cost and power, and the reward is -(delay + lam power) (no drops here)."""
    lam = 0.7
    env = QueueSchedulingEnv(12, 5, 5, 0.4, lam)
    mdp = QueueSystem(12, 5, 5, 0.4, lam).mdp()
    obs, _ = env.reset(seed=1)
    for step in range(300):
        a = int(np.flatnonzero(mdp.valid[int(obs)])[step % mdp.valid[int(obs)].sum()])
        before = int(obs)
        obs, reward, _, _, info = env.step(a)
        assert info["delay"] == pytest.approx(mdp.delay[before])
        assert info["power"] == pytest.approx(mdp.power[before, a])
        assert reward == pytest.approx(-(info["delay"] + lam * info["power"]))
    venv = QueueSchedulingVectorEnv(4, 12, 5, 5, 0.4, lam)
    venv.reset(seed=0)
    _, rewards, _, _, info = venv.step(np.zeros(4, dtype=np.int64))
    np.testing.assert_allclose(rewards, -(info["delay"] + lam * info["power"]))


@pytest.mark.parametrize(
    ("kwargs", "text"),
    [
        ({"alpha": 0.7, "alpha_schedule": "0.3:10"}, "alpha=0.7: has no effect beside"),
        ({"alpha_schedule": "0.4:5:6,0.4:5:7"}, "alpha_schedule: its phases carry power budgets"),
    ],
)
def test_the_environments_refuse_what_they_would_ignore(kwargs: dict, text: str) -> None:
    with pytest.raises(QGreedyUCBError, match=re.escape(text)):
        QueueSchedulingEnv(**kwargs)
    with pytest.raises(QGreedyUCBError, match=re.escape(text)):
        QueueSchedulingVectorEnv(2, **kwargs)
    with pytest.raises(QGreedyUCBError, match=re.escape("alpha=0.4: has no effect beside")):
        QueueSchedulingEnv(12, 5, 5, 0.4, alpha_schedule="0.3:10")
    QueueSchedulingEnv(12, 5, 5, alpha_schedule="0.3:10")
