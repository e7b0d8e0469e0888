"""The multi-user system as a Gymnasium environment (:class:`MultiUserSchedulingEnv`)."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from ..env import MULTI_USER_ENV_ID
from ..errors import QGreedyUCBError
from .system import MultiUserSystem, system_from_text

__all__ = ["MULTI_USER_ENV_ID", "MultiUserSchedulingEnv"]

INVALID_ACTIONS = ("clip", "penalty", "raise")


class MultiUserSchedulingEnv(gym.Env[np.ndarray, np.ndarray]):
    """N users sharing one transmitter, as a continuing Gymnasium task.

    ## Description
    User n is a single queue (:class:`~qgreedyucb.system.QueueSystem`) with a delay weight;
    each slot the agent sends ``c_n`` packets to every user, at most ``capacity`` in all
    (:class:`~qgreedyucb.users.MultiUserSystem`).

    ## Action Space
    ``MultiDiscrete([C_1 + 1, ..., C_N + 1])``: the packets of every user. Valid for user n
    at queue length q_n: ``0 <= c_n <= min(q_n, C_n)`` (:meth:`action_masks`: the users'
    masks one after the other, as sb3-contrib's MaskablePPO reads a ``MultiDiscrete``
    mask), and ``sum_n c_n <= capacity``, which no per-user mask can say. Any action in the
    space is accepted: ``invalid_action="clip"`` (default) sends each user at most
    ``min(q_n, C_n)`` and then cuts the excess over the capacity from the last users first;
    ``"penalty"`` does so and subtracts ``invalid_penalty`` from the reward; ``"raise"``
    raises ``ValueError``.

    ## Observation Space
    ``MultiDiscrete([S_1, ..., S_N])``: every user's flat state (its queue length, and its
    channel and arrival state in a general system: :meth:`QueueSystem.state_index`).

    ## Starting State
    Every queue empty (channel and arrival state 0).

    ## Reward
    ``-(sum_n w_n (q_n / mu_n + kappa_n drops_n) + lam sum_n power_n)`` per slot, the
    numbers of the exact solvers and the simulator.

    ## Episode End
    Never terminated; truncated after ``max_episode_steps`` slots when given (the
    registration default is 10,000).

    ## Information
    ``action_mask`` (the flat per-user mask of the new state), ``action_taken`` (the
    packets sent), ``invalid_action``, ``delay``, ``drops``, ``power`` of the slot played
    (all users).

    ## Arguments
    ``system``: a :class:`MultiUserSystem`, or ``users`` (a ``--users`` text as ``users
    solve`` reads it) with ``copies``, ``capacity`` and ``lam``; then ``invalid_action``,
    ``invalid_penalty``, ``max_episode_steps``. Registered as
    ``qgreedyucb/MultiUserScheduling-v0`` (:data:`MULTI_USER_ENV_ID`) on ``import qgreedyucb``.
    """

    metadata: dict[str, Any] = {"render_modes": []}  # noqa: RUF012 - Gymnasium convention

    def __init__(
        self,
        system: MultiUserSystem | None = None,
        *,
        users: str | None = None,
        copies: int = 1,
        capacity: int | None = None,
        lam: float = 1.0,
        invalid_action: str = "clip",
        invalid_penalty: float = 10.0,
        max_episode_steps: int | None = None,
    ) -> None:
        if (system is None) == (users is None):
            raise QGreedyUCBError(
                "system: give a MultiUserSystem or users='B=..,M=..; ...', not both, not neither"
            )
        if system is None:
            system = system_from_text(str(users), copies, capacity, lam)
        elif not isinstance(system, MultiUserSystem):
            raise QGreedyUCBError(
                f"system: expected a MultiUserSystem, got {type(system).__name__}"
            )
        if invalid_action not in INVALID_ACTIONS:
            raise QGreedyUCBError(
                f"invalid_action={invalid_action!r}: allowed: {', '.join(INVALID_ACTIONS)}"
            )
        if max_episode_steps is not None and (
            isinstance(max_episode_steps, bool)
            or not isinstance(max_episode_steps, int)
            or max_episode_steps < 1
        ):
            raise QGreedyUCBError(
                f"max_episode_steps={max_episode_steps!r}: must be a whole number >= 1, or None"
            )
        from .simulator import plant_of

        self.system = system
        self.invalid_action = invalid_action
        self.invalid_penalty = float(invalid_penalty)
        self.max_episode_steps = max_episode_steps
        self._plant = plant_of(system)
        self._ty = self._plant.user_type.astype(np.int64)
        sizes = self._plant.n_states[self._ty]
        self._tx = np.array([u.max_tx for u in system.users], dtype=np.int64)
        self.observation_space = spaces.MultiDiscrete(sizes)
        self.action_space = spaces.MultiDiscrete(self._tx + 1)
        self._offsets = np.concatenate([[0], np.cumsum(self._tx + 1)])
        self._s = np.zeros(system.n_users, dtype=np.int64)
        self._t = 0

    def _top(self) -> np.ndarray:
        return self._plant.top[self._ty, self._s].astype(np.int64)

    def action_masks(self) -> np.ndarray:
        """The valid packets of every user in the current state, one user after the other
        (``sum_n (C_n + 1)`` booleans), as sb3-contrib's MaskablePPO reads them."""
        top = self._top()
        j = np.arange(int(self._tx.max()) + 1)
        full = j[None, :] <= top[:, None]
        return np.concatenate([full[n, : self._tx[n] + 1] for n in range(len(top))])

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        if options:
            raise QGreedyUCBError(f"options={options!r}: this environment takes none")
        self._s = self._plant.start[self._ty].astype(np.int64)
        self._t = 0
        return self._s.copy(), {"action_mask": self.action_masks().astype(np.int8)}

    def _allowed(self, action: np.ndarray) -> tuple[np.ndarray, bool]:
        """The packets sent for ``action``: each user's clipped to min(q, C), then the
        excess over the capacity cut from the last users first."""
        top = self._top()
        sent = np.minimum(action, top)
        cap = self.system.capacity
        if cap is not None and sent.sum() > cap:
            before = np.concatenate([[0], np.cumsum(sent)[:-1]])
            sent = np.clip(cap - before, 0, sent)
        changed = bool(np.any(sent != action))
        if changed and self.invalid_action == "raise":
            raise ValueError(
                f"action={action.tolist()}: not valid here; allowed: c_n <= min(q_n, C_n) = "
                f"{top.tolist()} and sum(c) <= capacity={cap}"
            )
        return sent, changed

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        action = np.asarray(action)
        if action.shape != (self.system.n_users,) or not self.action_space.contains(
            action.astype(np.int64)
        ):
            raise QGreedyUCBError(
                f"action={action.tolist()!r}: must be {self.system.n_users} integers, user n's "
                f"in 0..C_n = {self._tx.tolist()}"
            )
        c, changed = self._allowed(action.astype(np.int64))
        p, ty, s = self._plant, self._ty, self._s
        u = self.np_random.random(len(s))
        cum = p.cum_law[ty, p.context[ty, s]]
        o = np.minimum((u[:, None] >= cum).sum(axis=1), cum.shape[1] - 1)
        w, kappa = p.weight[ty], p.penalty[ty]
        delay = float(np.sum(w * p.delay[ty, s]))
        lost = p.lost[ty, s, c, o]
        drops = float(np.sum(w * kappa * lost))
        power = float(np.sum(p.power[ty, s, c]))
        reward = -(delay + drops + self.system.lam * power)
        if changed and self.invalid_action == "penalty":
            reward -= self.invalid_penalty
        self._s = p.next_state[ty, s, c, o].astype(np.int64)
        self._t += 1
        truncated = self.max_episode_steps is not None and self._t >= self.max_episode_steps
        info = {
            "action_mask": self.action_masks().astype(np.int8),
            "action_taken": c,
            "invalid_action": changed,
            "delay": delay,
            "drops": float(lost.sum()),
            "power": power,
        }
        return self._s.copy(), reward, False, truncated, info
