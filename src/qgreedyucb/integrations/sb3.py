"""Deep RL on the Gymnasium environment, scored exactly: Stable-Baselines3's DQN and
sb3-contrib's MaskablePPO against the optimum and the tabular learners (``pip install
"qgreedyucb[sb3]"``).

Function approximation is what the paper's conclusion points to for large state spaces. The
agents see features instead of a state index, so that what they learn at one queue length
carries over to its neighbours: the queue length over B, and one-hot codes of the channel
and arrival states (:class:`Features`). After training, the agent's greedy action in every
state is read off (:func:`learned_policy`) and that policy is evaluated exactly, like every
learner of the toolkit.

Invalid actions: MaskablePPO reads the environment's mask (``action_masks``) and never
picks an invalid action. DQN has no masks; the environment sends the nearest valid action
instead (``invalid_action="clip"``), and the greedy policy read off a DQN maps its argmax
the same way, so the policy evaluated is the one the agent plays.

Both are discounted learners (``gamma``) trained on episodes of ``episode_steps`` slots that
restart from an empty queue; the system's objective is the average reward, which a discount
close to 1 approximates.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np

from ..errors import QGreedyUCBError
from ..system import QueueSystem

AGENTS = ("maskable_ppo", "dqn")


class Features(gym.ObservationWrapper):
    """The Dict observation as features: ``q / B``, one-hot channel state, one-hot arrival
    state (a Box of ``1 + K + Z`` floats); the reward times ``reward_scale``. Forwards the
    action mask."""

    def __init__(self, env: gym.Env[Any, Any], reward_scale: float = 1.0) -> None:
        super().__init__(env)
        system = env.unwrapped.system  # type: ignore[attr-defined]
        self.system = system
        self.reward_scale = float(reward_scale)
        n = 1 + system.n_channel + system.n_arrival_states
        self.observation_space = gym.spaces.Box(0.0, 1.0, (n,), np.float32)

    def observation(self, observation: dict[str, Any]) -> np.ndarray:
        return features(
            self.system,
            int(observation["queue"]),
            int(observation["channel"]),
            int(observation["arrival_state"]),
        )

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = super().step(action)
        return obs, self.reward_scale * float(reward), terminated, truncated, info

    def action_masks(self) -> np.ndarray:
        """The valid actions of the current state (sb3-contrib's MaskablePPO reads them)."""
        return self.env.unwrapped.action_masks()  # type: ignore[attr-defined]


def features(system: QueueSystem, queue: int, channel: int, arrival_state: int) -> np.ndarray:
    """The feature vector of one state."""
    out = np.zeros(1 + system.n_channel + system.n_arrival_states, dtype=np.float32)
    out[0] = queue / system.buffer
    out[1 + channel] = 1.0
    out[1 + system.n_channel + arrival_state] = 1.0
    return out


def make_env(
    system: QueueSystem, episode_steps: int, invalid_action: str = "clip", reward_scale: float = 1.0
) -> Features:
    """The environment of ``system`` with :class:`Features` observations."""
    from ..env import QueueSchedulingEnv

    params = {k: getattr(system, k) for k in QueueSystem.keys()}
    return Features(
        QueueSchedulingEnv(
            **params,
            observation="dict",
            invalid_action=invalid_action,
            max_episode_steps=episode_steps,
        ),
        reward_scale,
    )


def learned_policy(model: Any, system: QueueSystem, masked: bool) -> np.ndarray:
    """The agent's greedy action in every state, as the environment would send it: (S,)."""
    from ..env import _nearest_valid

    mdp = system.mdp()
    q, h, z = system.state_parts(np.arange(mdp.n_states))
    obs = np.stack(
        [features(system, int(a), int(b), int(c)) for a, b, c in zip(q, h, z, strict=True)]
    )
    if masked:
        acts = model.predict(obs, action_masks=mdp.valid, deterministic=True)[0]
    else:
        acts = model.predict(obs, deterministic=True)[0]
    acts = np.asarray(acts, dtype=np.int64)
    return _nearest_valid(mdp.valid)[np.arange(mdp.n_states), acts]


@dataclass(frozen=True)
class Trained:
    """One trained agent, scored exactly."""

    agent: str
    seed: int
    steps: int
    seconds: float
    gain: float
    optimal_gain: float
    policy: np.ndarray

    @property
    def gap(self) -> float:
        """Relative gain gap to the optimum, ``(g* - g) / |g*|``."""
        return (self.optimal_gain - self.gain) / abs(self.optimal_gain)


def train(
    agent: str,
    system: QueueSystem,
    steps: int,
    seed: int = 0,
    episode_steps: int = 1000,
    gamma: float = 0.99,
    reward_scale: float = 1.0,
) -> Trained:
    """Train ``agent`` (``"maskable_ppo"`` or ``"dqn"``) for ``steps`` slots with its
    library's default settings (besides ``gamma``; rewards multiplied by ``reward_scale``
    during training), on one CPU thread, and score it."""
    if agent not in AGENTS:
        raise QGreedyUCBError(f"agent={agent!r}: allowed: {', '.join(AGENTS)}")
    try:
        import torch
        from sb3_contrib import MaskablePPO
        from stable_baselines3 import DQN
    except ImportError:
        raise QGreedyUCBError(
            "deep RL needs the sb3 extra: pip install 'qgreedyucb[sb3]'"
        ) from None
    from ..solve import evaluate, policy_iteration

    torch.set_num_threads(1)
    env = make_env(system, episode_steps, reward_scale=reward_scale)
    start = time.perf_counter()
    model: Any
    if agent == "maskable_ppo":
        model = MaskablePPO("MlpPolicy", env, gamma=gamma, seed=seed, verbose=0, device="cpu")
    else:
        model = DQN("MlpPolicy", env, gamma=gamma, seed=seed, verbose=0, device="cpu")
    model.learn(total_timesteps=steps)
    seconds = time.perf_counter() - start
    mdp = system.mdp()
    policy = learned_policy(model, system, masked=agent == "maskable_ppo")
    return Trained(
        agent, seed, steps, seconds, evaluate(mdp, policy).gain, policy_iteration(mdp).gain, policy
    )
