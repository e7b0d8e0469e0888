"""Finite average-reward MDPs in a compact sparse form, and policy helpers.

Every consumer of a system (exact solvers, compiled learners, the Gymnasium environment) reads
the same arrays of a :class:`TabularMDP`. A valid state-action pair has at most ``K`` successors,
stored padded in ``(S, A, K)`` arrays (the paper's queue has ``K = 2``: no arrival, arrival; the
general system one per batch size, next arrival state and next channel state), so memory is
linear in the number of pairs; a dense ``(S, S, A)`` array is never built.
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Literal, NoReturn, overload

import numpy as np
import scipy.sparse as sp

from .errors import QGreedyUCBError


def _failing(where: str) -> Callable[[str], NoReturn]:
    """A function that raises a one-line :class:`QGreedyUCBError` starting with ``where``."""

    def fail(text: str) -> NoReturn:
        raise QGreedyUCBError(f"{where}: {text}")

    return fail


@dataclass(frozen=True, eq=False)
class Exogenous:
    """The successor slot ``k`` read as an exogenous outcome (the queue: no batch, batch).

    A scheduler knows the post-decision map and the costs; it does not know ``law``. The
    learners that use this structure (``certainty``, ``pds``) read ``post``, ``context`` and
    the MDP's successor and reward arrays, count the outcomes they see in each context, and
    never read ``law``.

    The law of the outcome may depend on a *context*: the part of the state that no action
    moves (the channel state and the arrival state of the general system; the paper's
    system has one context). Outcome ``k`` means the same thing in every context (for the
    queue: the batch size and the next channel and arrival states), and the next context
    depends on the context and the outcome only, so two copies of the system that start in
    the same context and see the same outcomes stay in the same context whatever they do.

    Attributes:
        law: (G, K) probability of outcome ``k`` in context ``g`` (a (K,) law is one
            context), the same for every valid pair of that context.
        post: (S, A) int64, the post-decision state of each valid pair (the queue: ``q - c``
            with the channel and arrival state kept); the successor ``next_state[s, a, k]``
            and the outcome's part of the reward ``next_reward[s, a, k] - next_reward[s, a,
            0]`` depend on ``(post[s, a], k)`` only.
        names: a name per outcome.
        context: (S,) int64, the context of each state (None: all 0).
    """

    law: np.ndarray
    post: np.ndarray
    names: tuple[str, ...]
    context: np.ndarray | None = None

    @property
    def n_post(self) -> int:
        """The number of post-decision states."""
        return int(self.post.max()) + 1

    @property
    def laws(self) -> np.ndarray:
        """The law as a (G, K) array."""
        return np.atleast_2d(np.asarray(self.law, dtype=float))

    @property
    def n_contexts(self) -> int:
        """The number of contexts (channel and arrival states) the outcome's law depends on."""
        return int(self.laws.shape[0])

    def contexts(self, n_states: int) -> np.ndarray:
        """(S,) int64 context of each state."""
        if self.context is None:
            return np.zeros(n_states, dtype=np.int64)
        return np.asarray(self.context, dtype=np.int64)


@dataclass(frozen=True, eq=False)
class TabularMDP:
    """A finite MDP with per-transition rewards and a valid-action mask.

    Attributes:
        valid: (S, A) bool, ``valid[s, a]`` is True when action ``a`` may be taken in ``s``.
        next_state: (S, A, K) int64, successor states of each pair (padding repeats ``s``).
        next_prob: (S, A, K) float64, their probabilities (padding has 0; rows sum to 1 on
            valid pairs).
        next_reward: (S, A, K) float64, reward of each transition ``(s, a, s')``.
        delay: (S,) float64, delay cost of being in state ``s`` for one slot.
        power: (S, A) float64, power cost of action ``a`` in ``s``.
        drops: (S, A, K) float64, packets lost on each transition (0 without overflow).
        lam: weight of power in the reward.
        drop_penalty: cost per lost packet in the reward.
        start_state: the state every run and every evaluation starts from.
        name: readable description.
        exogenous: the successor slot as an exogenous outcome with a known post-decision
            map, when the system has that structure (:class:`Exogenous`), else None.

    The reward of a transition is ``-(delay[s] + lam * power[s, a] + drop_penalty * drops)``.
    """

    valid: np.ndarray
    next_state: np.ndarray
    next_prob: np.ndarray
    delay: np.ndarray
    power: np.ndarray
    drops: np.ndarray
    lam: float = 1.0
    drop_penalty: float = 0.0
    start_state: int = 0
    name: str = "mdp"
    exogenous: Exogenous | None = None
    next_reward: np.ndarray = field(init=False, repr=False)
    reward: np.ndarray = field(init=False, repr=False)
    _post_after: np.ndarray = field(init=False, repr=False)  # see post_decision()
    _post_reward: np.ndarray = field(init=False, repr=False)
    _post_context: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self._own_arrays()
        self._validate()
        with np.errstate(over="ignore", invalid="ignore"):
            cost = (
                self.delay[:, None, None]
                + self.lam * self.power[:, :, None]
                + self.drop_penalty * self.drops
            )
        if not np.all(np.isfinite(cost[self.valid])):
            raise QGreedyUCBError(
                f"TabularMDP: lam={self.lam!r}, drop_penalty={self.drop_penalty!r}: the cost "
                "delay + lam * power + drop_penalty * drops is not finite on some valid pair; "
                "allowed: weights and costs whose sum is a finite number"
            )
        next_reward = np.where(self.valid[:, :, None], -cost, 0.0)
        object.__setattr__(self, "next_reward", next_reward)
        object.__setattr__(self, "reward", np.einsum("sak,sak->sa", self.next_prob, next_reward))
        if self.exogenous is not None:
            self._check_exogenous(self.exogenous)
        self._freeze()

    def _check_exogenous(self, exo: Exogenous) -> None:
        """Refuse an :class:`Exogenous` that does not describe these arrays; keep the
        post-decision tables it implies."""
        law, post, context = self._exogenous_arrays(exo)
        after, part, post_context = self._post_tables(law, post, context)
        object.__setattr__(self, "_post_after", after)
        object.__setattr__(self, "_post_reward", part)
        object.__setattr__(self, "_post_context", post_context)

    def _exogenous_arrays(self, exo: Exogenous) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The outcome laws (one row a context), post-decision states and contexts, checked
        against the arrays: every valid pair's row is its context's law."""
        fail = _failing("TabularMDP.exogenous")
        S, _, K = self.next_state.shape
        law, post = np.atleast_2d(np.asarray(exo.law, dtype=float)), np.asarray(exo.post)
        if (
            law.ndim != 2
            or law.shape[1] != K
            or law.min() < 0
            or np.any(np.abs(law.sum(axis=1) - 1.0) > 1e-9)
        ):
            fail(
                f"law: must be {K} probabilities summing to 1 (one row per context), got "
                f"{law.tolist()}"
            )
        G = law.shape[0]
        context = exo.contexts(S)
        if context.shape != (S,) or context.min() < 0 or context.max() >= G:
            fail(f"context: must be an (S,) = ({S},) array of contexts 0..{G - 1}")
        if (
            post.shape != self.valid.shape
            or not np.issubdtype(post.dtype, np.integer)
            or post.min() < 0
        ):
            fail(
                f"post: must be an (S, A) array of post-decision states >= 0, got shape "
                f"{post.shape}"
            )
        if len(exo.names) != K:
            fail(f"names: need {K}, one per outcome, got {len(exo.names)}")
        v = self.valid
        bad = np.argwhere(
            v & np.any(np.abs(self.next_prob - law[context][:, None, :]) > 1e-12, axis=2)
        )
        if bad.size:
            s, a = (int(x) for x in bad[0])
            fail(
                f"next_prob[{s}, {a}] = {self.next_prob[s, a].tolist()} is not the law "
                f"{law[context[s]].tolist()} of its context {int(context[s])}"
            )
        return law, post, context

    def _post_tables(
        self, law: np.ndarray, post: np.ndarray, context: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """What each post-decision state leads to by outcome, the outcome's part of the
        reward, and its context, checked: pairs sharing a post-decision state agree, and the
        next context depends on the context and the outcome only."""
        fail = _failing("TabularMDP.exogenous")
        K = self.next_state.shape[2]
        v = self.valid
        P = int(post.max()) + 1
        pairs = np.argwhere(v)
        ps = post[pairs[:, 0], pairs[:, 1]]
        succ = self.next_state[pairs[:, 0], pairs[:, 1]]
        rew = self.next_reward[pairs[:, 0], pairs[:, 1]]
        part_of = rew - rew[:, :1]
        first = np.full(P, -1, dtype=np.int64)  # a representative pair per post state
        first[ps[::-1]] = np.arange(len(ps))[::-1]
        seen = first >= 0
        after = np.full((P, K), -1, dtype=np.int64)
        part = np.zeros((P, K))
        after[seen] = succ[first[seen]]
        part[seen] = part_of[first[seen]]
        wrong = np.flatnonzero(
            np.any(succ != after[ps], axis=1)
            | np.any(np.abs(part_of - part[ps]) > 1e-9 * (1 + np.abs(part_of)), axis=1)
        )
        if wrong.size:
            s_, a_ = (int(x) for x in pairs[wrong[0]])
            fail(
                f"pairs with post-decision state {int(ps[wrong[0]])} disagree on their "
                f"successors or the outcome's reward (at state {s_}, action {a_})"
            )
        post_context = np.zeros(P, dtype=np.int64)
        post_context[ps] = context[pairs[:, 0]]
        if np.any(post_context[ps] != context[pairs[:, 0]]):
            fail("post: a post-decision state is reached from states of different contexts")
        # the next context is a function of (context, outcome) wherever the outcome can happen
        g_of, k_of = np.nonzero(law > 0)
        for g, k in zip(g_of.tolist(), k_of.tolist(), strict=True):
            nxt = context[after[seen & (post_context == g), k]]
            if nxt.size and np.any(nxt != nxt[0]):
                fail(
                    f"outcome {k} leads from context {g} to different contexts; the next "
                    "context must depend on the context and the outcome only"
                )
        return after, part, post_context

    def post_decision(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The known part of a system with exogenous outcomes, as arrays.

        Returns:
            ``post`` (S, A) post-decision state of each pair, ``after`` (P, K) the state
            outcome ``k`` leads to from post-decision state ``p``, ``pre`` (S, A) the reward
            of the decision (``next_reward[s, a, 0]``), ``post_reward`` (P, K) the outcome's
            part (``next_reward[s, a, k] = pre[s, a] + post_reward[post[s, a], k]``).

        Raises:
            QGreedyUCBError: the MDP has no exogenous structure.
        """
        if self.exogenous is None:
            raise QGreedyUCBError(
                f"{self.name}: has no exogenous outcome structure "
                "(TabularMDP.exogenous is None); learners that use it "
                "need a system built by QueueSystem"
            )
        post = np.where(self.valid, self.exogenous.post, 0).astype(np.int64)
        return (
            post,
            self._post_after.copy(),
            self.next_reward[:, :, 0].copy(),
            self._post_reward.copy(),
        )

    def contexts(self) -> tuple[np.ndarray, np.ndarray]:
        """The context of each state and of each post-decision state: (S,) and (P,) int64
        (all 0 for the paper's system; see :class:`Exogenous`).

        Raises:
            QGreedyUCBError: the MDP has no exogenous structure.
        """
        self.post_decision()
        assert self.exogenous is not None
        return self.exogenous.contexts(self.n_states).copy(), self._post_context.copy()

    def _own_arrays(self) -> None:
        """Take a copy of every array given (the MDP makes its arrays read-only, never the
        caller's), lists and NumPy arrays alike, in the dtype each holds; text where a number
        belongs is refused by name."""
        kinds = {"valid": bool, "next_state": np.int64}
        for name in ("valid", "next_state", "next_prob", "delay", "power", "drops"):
            value = getattr(self, name)
            if isinstance(value, np.ndarray) and not value.flags.writeable:
                continue  # frozen already (another MDP's, as with_weights passes them): shared
            try:
                arr = np.array(value, copy=True)
            except (TypeError, ValueError):
                raise QGreedyUCBError(f"TabularMDP: {name}: not an array of numbers") from None
            if arr.dtype.kind in "USO":
                raise QGreedyUCBError(
                    f"TabularMDP: {name}: holds {(arr.dtype.kind == 'O' and 'objects') or 'text'}"
                    "; allowed: numbers"
                )
            if name in kinds and arr.dtype.kind in "biu" and name != "valid":
                arr = arr.astype(kinds[name])
            elif name not in kinds and arr.dtype.kind in "biuf":
                arr = arr.astype(np.float64)
            object.__setattr__(self, name, arr)

    def _validate(self) -> None:
        """Refuse arrays that do not describe an MDP, with one line naming the array."""
        S, A, shape = self._validate_transitions()
        self._validate_costs(S, A, shape)

    def _validate_transitions(self) -> tuple[int, int, tuple[int, ...]]:
        """valid, next_state and next_prob checked: (S, A) and the (S, A, K) shape."""
        fail = _failing("TabularMDP")
        valid = np.asarray(self.valid)
        if valid.ndim != 2 or valid.dtype != bool or 0 in valid.shape:
            fail(
                f"valid: must be a non-empty (S, A) bool array, got shape {valid.shape} "
                f"dtype {valid.dtype}"
            )
        S, A = valid.shape
        empty = np.flatnonzero(~valid.any(axis=1))
        if empty.size:
            fail(f"valid: state {int(empty[0])} has no valid action")
        ns, p = np.asarray(self.next_state), np.asarray(self.next_prob)
        if ns.ndim == 3 and ns.shape[2] == 0:
            fail("next_state: K = 0 successors a pair; allowed: K >= 1")
        if ns.ndim != 3 or ns.shape[:2] != (S, A) or not np.issubdtype(ns.dtype, np.integer):
            fail(
                f"next_state: must be an (S, A, K) = ({S}, {A}, K) integer array, got shape "
                f"{ns.shape} dtype {ns.dtype}"
            )
        if p.shape != ns.shape or not np.issubdtype(p.dtype, np.floating):
            fail(
                f"next_prob: must be a float array of next_state's shape {ns.shape}, got "
                f"{p.shape} dtype {p.dtype}"
            )
        if ns.min() < 0 or ns.max() >= S:
            fail(f"next_state: holds {int(ns.min())}..{int(ns.max())}; allowed: states 0..{S - 1}")
        if not np.all(np.isfinite(p)) or p.min() < 0:
            fail("next_prob: probabilities must be finite and >= 0")
        sums = p.sum(axis=2)
        bad = np.argwhere(valid & (np.abs(sums - 1.0) > 1e-9))
        if bad.size:
            s, a = (int(x) for x in bad[0])
            fail(
                f"next_prob[{s}, {a}] sums to {float(sums[s, a]):.12g}; allowed: rows that "
                "sum to 1 (within 1e-9) on valid pairs"
            )
        return S, A, ns.shape

    def _validate_costs(self, S: int, A: int, succ_shape: tuple[int, ...]) -> None:
        """The costs, the weights and the start state checked."""
        fail = _failing("TabularMDP")
        for name, arr, shape in (
            ("delay", self.delay, (S,)),
            ("power", self.power, (S, A)),
            ("drops", self.drops, succ_shape),
        ):
            arr = np.asarray(arr)
            if arr.shape != shape:
                fail(f"{name}: must have shape {shape}, got {arr.shape}")
            if not np.all(np.isfinite(arr)):
                fail(f"{name}: costs must be finite")
        for name, value in (("lam", self.lam), ("drop_penalty", self.drop_penalty)):
            if not (
                isinstance(value, int | float | np.number)
                and not isinstance(value, bool | np.bool_)
                and math.isfinite(value)
                and value >= 0
            ):
                fail(f"{name}={value!r}: must be a finite number >= 0")
        if np.any(np.asarray(self.drops) < 0):
            fail("drops: packets lost must be >= 0")
        start = self.start_state
        if (
            isinstance(start, bool)
            or not isinstance(start, int | np.integer)
            or not (0 <= start < S)
        ):
            fail(f"start_state={start!r}: must be a state, 0..{S - 1}")

    def check_state(self, name: str, value: object) -> int:
        """``value`` as a state index of this MDP, or a one-line error naming ``name``."""
        if (
            isinstance(value, bool)
            or not isinstance(value, int | np.integer)
            or not (0 <= value < self.n_states)
        ):
            raise QGreedyUCBError(f"{name}={value!r}: must be a state, 0..{self.n_states - 1}")
        return int(value)

    def _freeze(self) -> None:
        for arr in (
            self.valid,
            self.next_state,
            self.next_prob,
            self.delay,
            self.power,
            self.drops,
            self.next_reward,
            self.reward,
        ):
            arr.setflags(write=False)

    def __setstate__(self, state: dict[str, object]) -> None:
        # Unpickled arrays come back writeable; keep them read-only, as built, so a worker
        # process reuses the loop compiled for read-only arrays instead of compiling another.
        self.__dict__.update(state)
        self._freeze()

    @property
    def n_states(self) -> int:
        """S, the number of states."""
        return int(self.valid.shape[0])

    @property
    def n_actions(self) -> int:
        """A, the number of actions (some invalid in some states)."""
        return int(self.valid.shape[1])

    @property
    def n_pairs(self) -> int:
        """Number of valid state-action pairs."""
        return int(self.valid.sum())

    def with_weights(self, lam: float, delay_weight: float = 1.0) -> TabularMDP:
        """The same system with reward ``-(delay_weight * (delay + drop cost) + lam * power)``.

        Used to move along the delay-power trade-off, including its ``lam = inf`` end
        (``delay_weight = 0``, ``lam = 1``).
        """
        out = TabularMDP(
            valid=self.valid,
            next_state=self.next_state,
            next_prob=self.next_prob,
            delay=self.delay * delay_weight,
            power=self.power,
            drops=self.drops,
            lam=lam,
            drop_penalty=self.drop_penalty * delay_weight,
            start_state=self.start_state,
            name=self.name,
        )
        if self.exogenous is not None:
            # The structure is unchanged (checked once, when self was built); the outcome's
            # part of the reward is the drop cost alone, scaled with the drop penalty.
            object.__setattr__(out, "exogenous", self.exogenous)
            object.__setattr__(out, "_post_after", self._post_after)
            object.__setattr__(out, "_post_reward", self._post_reward * delay_weight)
            object.__setattr__(out, "_post_context", self._post_context)
        return out

    def expected(self, values: np.ndarray) -> np.ndarray:
        """Expected next-state value ``sum_k p[s,a,k] * values[next_state[s,a,k]]``: (S, A)."""
        return np.einsum("sak,sak->sa", self.next_prob, values[self.next_state])

    def expected_drops(self) -> np.ndarray:
        """Expected packets lost per slot for each pair: (S, A)."""
        return np.einsum("sak,sak->sa", self.next_prob, self.drops)

    def valid_actions(self, s: int) -> np.ndarray:
        """The valid actions of state ``s``, ascending."""
        return np.flatnonzero(self.valid[s])

    def policy_matrix(self, policy: np.ndarray) -> np.ndarray:
        """Normalise a policy to (S, A) probabilities and check it against the mask.

        Args:
            policy: (S,) integer actions (deterministic) or (S, A) probabilities.

        Raises:
            QGreedyUCBError: wrong shape, an invalid action, or probabilities that do not sum to 1.
        """
        S, A = self.valid.shape
        arr = np.asarray(policy)
        if arr.shape == (S,):
            mat = np.zeros((S, A))
            mat[np.arange(S), self._actions(arr)] = 1.0
            return mat
        if arr.shape != (S, A):
            raise QGreedyUCBError(f"policy: expected shape ({S},) or ({S}, {A}), got {arr.shape}")
        mat = np.asarray(arr, dtype=float)
        if np.any(mat < -1e-12) or np.any(mat[~self.valid] > 1e-12):
            raise QGreedyUCBError("policy: probabilities must be >= 0 and 0 on invalid actions")
        if not np.allclose(mat.sum(axis=1), 1.0, atol=1e-9):
            raise QGreedyUCBError("policy: each state's probabilities must sum to 1")
        return np.where(self.valid, np.clip(mat, 0.0, None), 0.0)

    def _actions(self, arr: np.ndarray) -> np.ndarray:
        """A deterministic (S,) policy as checked int64 actions."""
        S, A = self.valid.shape
        if not np.issubdtype(arr.dtype, np.integer):
            if not np.all(np.equal(np.mod(arr, 1), 0)):
                raise QGreedyUCBError(f"policy: deterministic policies hold integers, got {arr}")
            arr = arr.astype(np.int64)
        if arr.min() < 0 or arr.max() >= A:
            raise QGreedyUCBError(f"policy: actions must lie in 0..{A - 1}, got {arr.tolist()}")
        bad = ~self.valid[np.arange(S), arr]
        if bad.any():
            s = int(np.flatnonzero(bad)[0])
            raise QGreedyUCBError(
                f"policy: action {int(arr[s])} is not valid in state {s}; "
                f"valid actions there: {self.valid_actions(s).tolist()}"
            )
        return arr

    @overload
    def transition_matrix(
        self, policy: np.ndarray, dense: Literal[False] = False
    ) -> sp.csr_matrix: ...

    @overload
    def transition_matrix(self, policy: np.ndarray, dense: bool) -> sp.csr_matrix | np.ndarray: ...

    def transition_matrix(self, policy: np.ndarray, dense: bool = False) -> Any:
        """The (S, S) transition matrix of a stationary policy: sparse, or with ``dense`` an
        array (for small chains)."""
        S = self.n_states
        arr = np.asarray(policy)
        if arr.shape == (S,):  # deterministic: only the chosen pairs' rows are read
            rows = np.arange(S)
            actions = self._actions(arr)
            prob = self.next_prob[rows, actions]
            to = self.next_state[rows, actions]
            if dense:
                at = (rows[:, None] * S + to).ravel()
                return np.bincount(at, prob.ravel(), minlength=S * S).reshape(S, S)
            keep = prob > 0
            return sp.csr_matrix(
                (prob[keep], (np.broadcast_to(rows[:, None], prob.shape)[keep], to[keep])),
                shape=(S, S),
            )
        pi = self.policy_matrix(arr)
        weight = pi[:, :, None] * self.next_prob
        if dense:
            at = (np.arange(S)[:, None, None] * S + self.next_state).ravel()
            return np.bincount(at, weight.ravel(), minlength=S * S).reshape(S, S)
        keep = weight > 0
        rows = np.broadcast_to(np.arange(S)[:, None, None], weight.shape)[keep]
        return sp.csr_matrix((weight[keep], (rows, self.next_state[keep])), shape=(S, S))

    def greedy(self, values: np.ndarray) -> np.ndarray:
        """Greedy deterministic policy of an (S, A) table over valid actions (lowest on ties)."""
        return np.where(self.valid, values, -np.inf).argmax(axis=1)


def greedy_actions(policy: np.ndarray) -> np.ndarray:
    """Most likely action per state of an (S, A) policy (lowest index on ties): (S,)."""
    return np.asarray(policy).argmax(axis=1)


def mdp_key(mdp: TabularMDP) -> bytes:
    """A digest of everything an evaluation of ``mdp`` reads: equal digests, equal MDPs."""
    digest = hashlib.blake2b(digest_size=16)
    for array in (mdp.valid, mdp.next_state, mdp.next_prob, mdp.delay, mdp.power, mdp.drops):
        digest.update(np.ascontiguousarray(array).data)
    digest.update(repr((mdp.lam, mdp.drop_penalty, mdp.start_state)).encode())
    return digest.digest()


def checked_mdp(value: object, name: str = "mdp") -> TabularMDP:
    """``value`` if it is a :class:`TabularMDP`, else one line naming what it is and how to
    get one (a :class:`~qgreedyucb.system.QueueSystem` builds its own with ``.mdp()``)."""
    if isinstance(value, TabularMDP):
        return value
    kind = type(value).__name__
    hint = "; give its .mdp()" if hasattr(value, "mdp") else ""
    raise QGreedyUCBError(f"{name}: expected a TabularMDP, got a {kind}{hint}")
