"""Gymnasium environments over the same :class:`TabularMDP` the solvers and learners use.

Registered on import of this module (and of :mod:`qgreedyucb` once Gymnasium is loaded) as
``qgreedyucb/QueueScheduling-v0``::

    env = gymnasium.make("qgreedyucb/QueueScheduling-v0", buffer=12, batch=5, max_tx=5,
                         alpha=0.4, lam=1.0)
    envs = gymnasium.make_vec("qgreedyucb/QueueScheduling-v0", num_envs=1024,
                              vectorization_mode="vector_entry_point", buffer=12, batch=5,
                              max_tx=5, alpha=0.4)
"""

from __future__ import annotations

import dataclasses
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from .errors import QGreedyUCBError
from .system import QueueSystem

ENV_ID = "qgreedyucb/QueueScheduling-v0"
MULTI_USER_ENV_ID = "qgreedyucb/MultiUserScheduling-v0"  # qgreedyucb.users.env
# The paper's B=12 system (Fig. 3), the environments' defaults; any QueueSystem key overrides.
DEFAULT_SYSTEM: dict[str, Any] = {"buffer": 12, "batch": 5, "max_tx": 5, "alpha": 0.4}
DEFAULT_MAX_EPISODE_STEPS = 10_000
INVALID_ACTION_MODES = ("clip", "raise", "penalty")
# reset(options={"queue": q}) starts from queue length q; {"alpha": a} plays the episode at
# arrival rate a (in place of the constructor's alpha or alpha_schedule)
# {"channel": h, "arrival_state": z} start the general system in that channel / arrival state
RESET_OPTIONS = ("queue", "alpha", "channel", "arrival_state")
SLOT_FIELDS = ("action_taken", "invalid_action", "delay", "power", "arrival", "batch", "drops")
OBSERVATIONS = ("index", "dict")


def _nearest_valid(valid: np.ndarray) -> np.ndarray:
    """(S, A) table: the valid action nearest to each action (lower on a tie)."""
    S, A = valid.shape
    out = np.zeros((S, A), dtype=np.int64)
    acts = np.arange(A)
    for s in range(S):
        ok = np.flatnonzero(valid[s])
        out[s] = ok[np.abs(acts[:, None] - ok[None, :]).argmin(axis=1)]
    return out


def _one_rate(args: tuple[Any, ...], kwargs: dict[str, Any], schedule: Any) -> None:
    """Refuse an ``alpha`` given beside an ``alpha_schedule``, whose phases set alpha."""
    given = "alpha" in kwargs or len(args) > QueueSystem.keys().index("alpha")
    if schedule is not None and given:
        alpha = kwargs.get("alpha", args[QueueSystem.keys().index("alpha")] if args else None)
        raise QGreedyUCBError(
            f"alpha={alpha!r}: has no effect beside alpha_schedule, whose phases set alpha; "
            "give one of them"
        )


def _phases_of(system: QueueSystem, alpha_schedule: Any) -> tuple[QueueSystem, list[Any]]:
    """The system at the schedule's first alpha and its phases (budgets refused: the
    environment's reward weighs power by lam)."""
    from .learn.phases import build_phases, has_budgets, parse_schedule

    schedule = parse_schedule(alpha_schedule)
    if has_budgets(schedule):
        raise QGreedyUCBError(
            "alpha_schedule: its phases carry power budgets (alpha:steps:budget), which the "
            "environment has no use for (its reward weighs power by lam); give alpha:steps "
            "phases, or learn under the budgets with qgreedyucb learn --alpha-schedule"
        )
    system = dataclasses.replace(system, alpha=schedule[0][0])
    return system, build_phases(system, schedule)


class _QueueModel:
    """What both environments share: the validated system and its arrays."""

    def _build(
        self,
        system: QueueSystem,
        invalid_action: str,
        invalid_penalty: float,
        max_episode_steps: int | None,
        alpha_schedule: Any = None,
        observation: str = "index",
    ) -> None:
        if observation not in OBSERVATIONS:
            raise QGreedyUCBError(
                f"observation={observation!r}: allowed: " + ", ".join(repr(m) for m in OBSERVATIONS)
            )
        self.observation = observation

        self._phases: list[Any] | None = None
        if alpha_schedule is not None:
            system, self._phases = _phases_of(system, alpha_schedule)
            self._ends = np.cumsum([p.steps for p in self._phases])
        self._phase = 0
        self.system = system
        if invalid_action not in INVALID_ACTION_MODES:
            raise QGreedyUCBError(
                f"invalid_action={invalid_action!r}: allowed: "
                + ", ".join(repr(m) for m in INVALID_ACTION_MODES)
            )
        if not (
            isinstance(invalid_penalty, int | float)
            and np.isfinite(invalid_penalty)
            and invalid_penalty >= 0
        ):
            raise QGreedyUCBError(
                f"invalid_penalty={invalid_penalty!r}: must be a finite number >= 0"
            )
        if max_episode_steps is not None and (
            isinstance(max_episode_steps, bool)
            or not isinstance(max_episode_steps, int | np.integer)
            or max_episode_steps < 1
        ):
            raise QGreedyUCBError(
                f"max_episode_steps={max_episode_steps!r}: must be an integer >= 1 or None"
            )
        self.invalid_action = invalid_action
        self.invalid_penalty = float(invalid_penalty)
        self.max_episode_steps = None if max_episode_steps is None else int(max_episode_steps)
        self._base_mdp = self.system.mdp()
        self._use(self._base_mdp)
        self._mask = self.mdp.valid.astype(np.int8)
        self._nearest = _nearest_valid(self.mdp.valid)
        self._fixed_alpha = False
        self._batch_of = self.system.outcomes()[0]  # packets arriving with each outcome
        self._parts = np.stack(self.system.state_parts(np.arange(self.mdp.n_states)))

    def _space(self) -> spaces.Space[Any]:
        """One queue's observation space: the flat state index, or a Dict of its parts."""
        if self.observation == "index":
            return spaces.Discrete(self.mdp.n_states)
        return spaces.Dict(
            {
                "queue": spaces.Discrete(self.system.buffer + 1),
                "channel": spaces.Discrete(self.system.n_channel),
                "arrival_state": spaces.Discrete(self.system.n_arrival_states),
            }
        )

    def _observe(self, s: Any) -> Any:
        """The observation of state(s) ``s``."""
        if self.observation == "index":
            return np.int64(s) if np.ndim(s) == 0 else np.asarray(s).copy()
        q, h, z = self._parts[:, s]
        return {
            "queue": np.int64(q) if np.ndim(s) == 0 else q,
            "channel": np.int64(h) if np.ndim(s) == 0 else h,
            "arrival_state": np.int64(z) if np.ndim(s) == 0 else z,
        }

    def _use(self, mdp: Any) -> None:
        """Play the slots on ``mdp`` (a phase's, or the episode's alpha)."""
        self.mdp = mdp
        # The outcome is one uniform draw against the row's cumulative probabilities (the
        # paper's system: successor 0 "no arrival" against 1 - alpha); a draw above a row's
        # rounded sum takes its last outcome of positive probability.
        self._cum = np.cumsum(mdp.next_prob, axis=2)[:, :, :-1]
        K = mdp.next_prob.shape[2]
        self._last = K - 1 - np.argmax(mdp.next_prob[:, :, ::-1] > 0, axis=2)

    def _outcome(self, s: Any, a: Any, u: Any) -> Any:
        """The outcome index the uniform(s) ``u`` pick for pair(s) ``(s, a)``."""
        k = (
            (u[..., None] >= self._cum[s, a]).sum(axis=-1)
            if np.ndim(u)
            else int((u >= self._cum[s, a]).sum())
        )
        return np.minimum(k, self._last[s, a])

    def _traffic_at(self, slots: int) -> None:
        """Before the slot after ``slots`` slots: enter the next phase when it is due."""
        if self._phases is None or self._fixed_alpha:
            return
        while self._phase + 1 < len(self._phases) and slots >= self._ends[self._phase]:
            self._phase += 1
            self._use(self._phases[self._phase].mdp)

    def _reset_traffic(self, options: dict[str, Any] | None) -> None:
        """A reset: back to the first phase, or the episode's own alpha."""
        self._phase = 0
        alpha = None if not isinstance(options, dict) else options.get("alpha")
        self._fixed_alpha = alpha is not None
        if alpha is not None:
            try:
                self._use(dataclasses.replace(self.system, alpha=alpha).mdp())
            except QGreedyUCBError as exc:
                raise QGreedyUCBError(f"options['alpha']={alpha!r}: {exc}") from None
        else:
            self._use(self._phases[0].mdp if self._phases else self._base_mdp)

    def _start(self, options: dict[str, Any] | None, n: int | None = None) -> Any:
        """The start state(s) of a reset: the MDP's, or ``options["queue"]``."""
        if options is None:
            return self.mdp.start_state
        if not isinstance(options, dict):
            raise QGreedyUCBError(
                f"options={options!r}: must be a dict; allowed keys: " + ", ".join(RESET_OPTIONS)
            )
        unknown = sorted(set(options) - set(RESET_OPTIONS))
        if unknown:
            raise QGreedyUCBError(
                f"options: unknown key {unknown[0]!r}; allowed: " + ", ".join(RESET_OPTIONS)
            )
        parts: list[Any] = []
        for key, top in (
            ("queue", self.system.buffer),
            ("channel", self.system.n_channel - 1),
            ("arrival_state", self.system.n_arrival_states - 1),
        ):
            if key not in options:
                parts.append(0)
                continue
            q = np.asarray(options[key])
            shape_ok = q.shape == () or (n is not None and q.shape == (n,))
            if (
                not shape_ok
                or not np.issubdtype(q.dtype, np.integer)
                or q.min() < 0
                or q.max() > top
            ):
                what = "a queue length" if key == "queue" else f"a {key.replace('_', ' ')}"
                raise QGreedyUCBError(
                    f"options[{key!r}]={options[key]!r}: must be {what}, "
                    f"an integer in 0..{top}" + (f" (or {n} of them)" if n is not None else "")
                )
            parts.append(q)
        if all(key not in options for key in ("queue", "channel", "arrival_state")):
            return self.mdp.start_state
        return self.system.state_index(*parts)

    def _check_actions(self, s: np.ndarray, a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The action actually sent and whether it differed from the one asked for."""
        changed = self.mdp.valid[s, a] == 0
        if changed.any() and self.invalid_action == "raise":
            i = int(np.flatnonzero(changed)[0])
            q = int(self._parts[0, s[i]])
            raise QGreedyUCBError(
                f"action={int(a[i])}: not valid at queue length {q}; valid actions: "
                f"{self.mdp.valid_actions(int(s[i])).tolist()} (invalid_action='raise')"
            )
        return self._nearest[s, a], changed


class QueueSchedulingEnv(_QueueModel, gym.Env[np.int64, np.int64]):
    """The paper's single queue as a continuing Gymnasium task.

    ## Description
    A buffer of ``buffer`` (B) packets; each slot the agent chooses how many packets to send
    (at most ``max_tx``, C), then a batch of ``batch`` (M) packets arrives with probability
    ``alpha``. Zhao, Lee, Chen, "Q-greedyUCB", Section 2.

    ## Action Space
    ``Discrete(C + 1)``: packets to send. Valid at queue length q:
    ``max(0, q - B + M) <= c <= min(q, C)`` (``info["action_mask"]``, :meth:`action_masks`).
    Any action in the space is accepted: ``invalid_action="clip"`` (default) sends the
    nearest valid action, ``"penalty"`` does so and subtracts ``invalid_penalty`` from the
    reward, ``"raise"`` raises ``ValueError``.

    ## Observation Space
    ``Discrete(B + 1)``: the queue length. In the general system (``channel_gains``,
    ``arrivals`` with arrival states: :class:`QueueSystem`) ``Discrete((B + 1) K Z)``, the
    flat state index ``(q K + h) Z + z`` of queue length q, channel state h of K and arrival
    state z of Z (:meth:`QueueSystem.state_index`, :meth:`QueueSystem.state_parts`); with
    ``observation="dict"`` a ``Dict`` of ``queue``, ``channel`` and ``arrival_state``.

    ## Starting State
    An empty queue (channel state 0, arrival state 0), or ``reset(options={"queue": q})``
    (and ``"channel"``, ``"arrival_state"``); ``options={"alpha": a}`` plays the episode at
    arrival rate ``a`` instead; any other option is refused.

    ## Changing traffic
    ``alpha_schedule="0.3:3e6,0.5:3e6,0.4:3e6"`` (or a list of ``[alpha, steps]``) in place
    of ``alpha``: the arrival rate follows these phases, counted in slots since the last
    reset (the last phase lasts); each phase's reward has its own alpha in the delay term,
    so it stays the true delay. The vector environment counts the slots of the whole vector
    since its last ``reset()``: every queue sees the same traffic at the same time.

    ## Reward
    ``-(q / (alpha M) + lam * e(c))`` per slot (the general system: ``-(q / mu + lam *
    e(c) / g_h)``, mu the mean packets per slot) (plus ``drop_penalty`` per lost packet under
    overflow ``"drop"`` or ``"reject"``), the same numbers as the exact solvers use.

    ## Episode End
    Never terminated (the task is continuing); truncated after ``max_episode_steps`` slots
    when given (the registration default is 10,000 through Gymnasium's ``TimeLimit``).

    ## Information
    ``action_mask`` (int8, valid actions of the new state), ``action_taken``,
    ``invalid_action`` (the asked action was changed), ``delay``, ``power`` (``e(c)/g_h``),
    ``arrival`` (a batch arrived), ``batch`` (its packets), ``drops`` of the slot just
    played.

    ## Arguments
    The system's parameters, by position in the order of :meth:`QueueSystem.keys`
    (``buffer, batch, max_tx, alpha, ...``) or by name, defaulting to :data:`DEFAULT_SYSTEM`
    (the paper's B=12, M=5, C=5, alpha=0.4); then, by name only, ``invalid_action``,
    ``invalid_penalty``, ``max_episode_steps``, ``alpha_schedule``, ``observation``
    (``"index"`` or ``"dict"``).

    Action masks through wrappers: ``gymnasium.make`` wraps the environment (``TimeLimit``,
    ...), and wrappers do not forward methods; use ``env.unwrapped.action_masks()`` or
    ``env.get_wrapper_attr("action_masks")()``, or ``info["action_mask"]``.
    sb3-contrib's ``get_action_masks`` finds the method through its vector environments.

    ## References
    Zhao, Lee, Chen, "Q-greedyUCB: a New Exploration Policy for Adaptive and
    Resource-efficient Scheduling".
    """

    metadata: dict[str, Any] = {"render_modes": []}  # noqa: RUF012 - Gymnasium convention

    def __init__(
        self,
        *system_args: Any,
        invalid_action: str = "clip",
        invalid_penalty: float = 10.0,
        max_episode_steps: int | None = None,
        alpha_schedule: Any = None,
        observation: str = "index",
        **system: Any,
    ) -> None:
        _one_rate(system_args, system, alpha_schedule)
        self._build(
            QueueSystem.from_arguments(system_args, system, DEFAULT_SYSTEM),
            invalid_action,
            invalid_penalty,
            max_episode_steps,
            alpha_schedule,
            observation,
        )
        self.observation_space = self._space()
        self.action_space = spaces.Discrete(self.mdp.n_actions)
        self._s = 0
        self._t = 0

    def action_masks(self) -> np.ndarray:
        """Valid actions of the current state, as sb3-contrib's MaskablePPO reads them."""
        return self._mask[self._s].astype(bool)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.int64, dict[str, Any]]:
        super().reset(seed=seed)
        self._s = int(self._start(options))
        self._t = 0
        self._reset_traffic(options)
        return self._observe(self._s), {"action_mask": self._mask[self._s].copy()}

    def step(self, action: Any) -> tuple[np.int64, float, bool, bool, dict[str, Any]]:
        if not self.action_space.contains(action):
            top = self.mdp.n_actions - 1
            raise QGreedyUCBError(f"action={action!r}: must be an integer in 0..{top}")
        s = self._s
        self._traffic_at(self._t)
        sent, changed = self._check_actions(np.array([s]), np.array([int(action)]))
        a = int(sent[0])
        k = int(self._outcome(s, a, self.np_random.random()))
        batch = int(self._batch_of[k])
        s_next = int(self.mdp.next_state[s, a, k])
        reward = float(self.mdp.next_reward[s, a, k])
        if changed[0] and self.invalid_action == "penalty":
            reward -= self.invalid_penalty
        self._s = s_next
        self._t += 1
        truncated = self.max_episode_steps is not None and self._t >= self.max_episode_steps
        info = {
            "action_mask": self._mask[s_next].copy(),
            "action_taken": a,
            "invalid_action": bool(changed[0]),
            "delay": float(self.mdp.delay[s]),
            "power": float(self.mdp.power[s, a]),
            "arrival": batch > 0,
            "batch": batch,
            "drops": float(self.mdp.drops[s, a, k]),
        }
        return self._observe(s_next), reward, False, truncated, info


class QueueSchedulingVectorEnv(_QueueModel, VectorEnv[np.ndarray, np.ndarray, np.ndarray]):
    """``num_envs`` independent queues stepped together with NumPy (same model as above).

    Sub-environments truncated at ``max_episode_steps`` are reset on the next call to
    :meth:`step` (Gymnasium's next-step autoreset), which then reports reward 0 for them and
    plays no slot: ``infos["autoreset"]`` is True there, and the slot fields are absent for
    them in Gymnasium's way (``infos["_delay"]`` etc. False; the value NaN, -1 or False).
    ``infos`` holds arrays: ``action_mask`` (N, C+1), ``autoreset``, and the slot fields
    ``action_taken``, ``invalid_action``, ``delay``, ``power``, ``arrival``, ``drops``.
    ``reset(options={"queue": q})`` takes one queue length or N of them.
    """

    metadata: dict[str, Any] = {  # noqa: RUF012 - Gymnasium convention
        "render_modes": [],
        "autoreset_mode": AutoresetMode.NEXT_STEP,
    }

    def __init__(
        self,
        num_envs: int = 1,
        *system_args: Any,
        invalid_action: str = "clip",
        invalid_penalty: float = 10.0,
        max_episode_steps: int | None = None,
        alpha_schedule: Any = None,
        observation: str = "index",
        **system: Any,
    ) -> None:
        if isinstance(num_envs, bool) or not isinstance(num_envs, int | np.integer) or num_envs < 1:
            raise QGreedyUCBError(f"num_envs={num_envs!r}: must be an integer >= 1")
        num_envs = int(num_envs)
        _one_rate(system_args, system, alpha_schedule)
        self._build(
            QueueSystem.from_arguments(system_args, system, DEFAULT_SYSTEM),
            invalid_action,
            invalid_penalty,
            max_episode_steps,
            alpha_schedule,
            observation,
        )
        self._slots = 0  # slots since the last reset(): the traffic's clock
        self.num_envs = num_envs
        self.single_observation_space = self._space()
        self.single_action_space = spaces.Discrete(self.mdp.n_actions)
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self._s = np.zeros(num_envs, dtype=np.int64)
        self._t = np.zeros(num_envs, dtype=np.int64)
        self._needs_reset = np.zeros(num_envs, dtype=bool)
        self._A = self.mdp.n_actions

    def _use(self, mdp: Any) -> None:
        super()._use(mdp)
        self._flat_state = mdp.next_state.reshape(-1)
        self._flat_reward = mdp.next_reward.reshape(-1)
        self._K = mdp.next_state.shape[2]

    def action_masks(self) -> np.ndarray:
        """(N, C+1) bool valid actions of every queue's current state."""
        return self._mask[self._s].astype(bool)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        self._s[:] = self._start(options, self.num_envs)
        self._t[:] = 0
        self._needs_reset[:] = False
        self._slots = 0
        self._reset_traffic(options)
        return self._observe(self._s), {"action_mask": self._mask[self._s]}

    def step(
        self, actions: Any
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        acts = np.asarray(actions)
        allowed = f"need {self.num_envs} integers in 0..{self._A - 1}"
        if acts.shape != (self.num_envs,) or not np.issubdtype(acts.dtype, np.integer):
            raise QGreedyUCBError(f"actions: {allowed}, got shape {acts.shape} dtype {acts.dtype}")
        bad = np.flatnonzero((acts < 0) | (acts >= self._A))
        if bad.size:
            shown = ", ".join(f"actions[{i}]={int(acts[i])}" for i in bad[:5])
            raise QGreedyUCBError(
                f"actions: {shown}" + (" ..." if bad.size > 5 else "") + f"; {allowed}"
            )
        s = self._s
        self._traffic_at(self._slots)
        self._slots += 1
        sent, changed = self._check_actions(s, acts.astype(np.int64))
        k = self._outcome(s, sent, self.np_random.random(self.num_envs))
        batch = self._batch_of[k]
        flat = (s * self._A + sent) * self._K + k
        s_next = self._flat_state[flat]
        reward = self._flat_reward[flat]
        if self.invalid_action == "penalty":
            reward = reward - self.invalid_penalty * changed
        info = {
            "action_taken": sent,
            "invalid_action": changed,
            "delay": self.mdp.delay[s],
            "power": self.mdp.power[s, sent],
            "arrival": batch > 0,
            "batch": batch,
            "drops": self.mdp.drops.reshape(-1)[flat],
        }
        r = self._needs_reset
        info["autoreset"] = r.copy()
        if r.any():
            s_next = np.where(r, self.mdp.start_state, s_next)
            reward = np.where(r, 0.0, reward)
            for key in SLOT_FIELDS:
                v = info[key]
                empty = np.nan if v.dtype.kind == "f" else (-1 if v.dtype.kind == "i" else False)
                info[key] = np.where(r, empty, v)
        for key in SLOT_FIELDS:
            info[f"_{key}"] = ~r
        self._s = s_next
        self._t += 1
        self._t[self._needs_reset] = 0  # an autoreset step is not a slot of the new episode
        if self.max_episode_steps is not None:
            truncated = self._t >= self.max_episode_steps
        else:
            truncated = np.zeros(self.num_envs, dtype=bool)
        self._needs_reset = truncated.copy()
        info["action_mask"] = self._mask[s_next]
        return (self._observe(s_next), reward, np.zeros(self.num_envs, dtype=bool), truncated, info)


def register() -> None:
    """Register the environment id with Gymnasium (done on import of this module)."""
    if ENV_ID in gym.registry:
        return
    gym.register(
        id=ENV_ID,
        entry_point="qgreedyucb.env:QueueSchedulingEnv",
        vector_entry_point="qgreedyucb.env:QueueSchedulingVectorEnv",
        max_episode_steps=DEFAULT_MAX_EPISODE_STEPS,
    )
    gym.register(  # the multi-user environment (loaded when made)
        id=MULTI_USER_ENV_ID,
        entry_point="qgreedyucb.users.env:MultiUserSchedulingEnv",
        max_episode_steps=DEFAULT_MAX_EPISODE_STEPS,
    )


register()
