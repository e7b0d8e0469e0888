"""The multi-user system: N queues sharing one transmitter and one power budget.

User ``n`` is a single-queue :class:`~qgreedyucb.system.QueueSystem` (its buffer, arrivals,
channel, power costs and drop penalty) with a delay weight ``w_n >= 0``. Each slot the
scheduler sends ``c_n`` packets to every user, with two optional couplings: a **capacity**
``sum_n c_n <= C_tot`` in every slot, and a **power budget**, the long-run average of
``sum_n e_n(c_n) / g_n`` at most E (or a price lam on it, problem P2). A slot costs
``sum_n w_n (q_n / mu_n + kappa_n drops_n) + lam sum_n power_n``.

In the multi-user system every ``c_n`` in ``0..min(q_n, C_n)`` is allowed, with or without a
capacity (under a shared capacity the paper's Eq. (2) cannot be guaranteed for every user at
once, and one rule for both cases keeps them one model): a batch that does not fit loses its
packets beyond the buffer at the user's drop penalty, or, with ``overflow="reject"``, is
refused whole. A user's single-queue MDP under that rule is ``QueueSystem.mdp(actions="all")``.
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from ..errors import QGreedyUCBError
from ..mdp import TabularMDP
from ..system import QueueSystem, memory_limit

_NEXT_USER = re.compile(r";(?=\s*(?:[A-Za-z_]+\s*=|$|;))")
_NEXT_KEY = re.compile(r",(?=\s*[A-Za-z_]+\s*=)")
# the short forms of a user's keys in a --users text, as the single queue's options
SHORT = {"B": "buffer", "M": "batch", "C": "max_tx"}
USER_KEYS = (*QueueSystem.keys(), "weight")
MAX_USERS = 10**6


@dataclass(frozen=True)
class MultiUserSystem:
    """N users sharing one transmitter (see the module text).

    Attributes:
        users: each user's single-queue system (its ``lam`` is not used: the price of power
            is the whole system's ``lam``).
        weights: each user's delay weight w_n >= 0 (default 1 each).
        capacity: C_tot, the most packets sent in one slot in all, or None (no capacity).
        lam: the price of power against delay (problem P2), >= 0.
    """

    users: tuple[QueueSystem, ...]
    weights: tuple[float, ...] = ()
    capacity: int | None = None
    lam: float = 1.0
    mdps: tuple[TabularMDP, ...] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        users = tuple(self.users)
        if not users:
            raise QGreedyUCBError("users: an empty list; allowed: one user or more")
        if len(users) > MAX_USERS:
            raise QGreedyUCBError(f"users: {len(users):,} users; allowed: at most {MAX_USERS:,}")
        for i, u in enumerate(users):
            if not isinstance(u, QueueSystem):
                raise QGreedyUCBError(f"users[{i}]: expected a QueueSystem, got {type(u).__name__}")
        weights = tuple(self.weights) if self.weights else (1.0,) * len(users)
        if len(weights) != len(users):
            raise QGreedyUCBError(
                f"weights: {len(weights)} weights for {len(users)} users; allowed: one a user"
            )
        weights = tuple(_weight(i, w) for i, w in enumerate(weights))
        object.__setattr__(self, "users", users)
        object.__setattr__(self, "weights", weights)
        object.__setattr__(self, "capacity", _capacity(self.capacity))
        object.__setattr__(self, "lam", _lam(self.lam))
        built: dict[QueueSystem, TabularMDP] = {}  # copies of one system share its MDP
        for u in users:
            if u not in built:
                built[u] = _user_mdp(u)
        object.__setattr__(self, "mdps", tuple(built[u] for u in users))

    @property
    def n_users(self) -> int:
        """N, the number of users."""
        return len(self.users)

    def product_size(self) -> tuple[int, int, int]:
        """States, joint actions and joint outcomes of the product MDP (Python integers, so
        that a product too large to build is still counted)."""
        S = math.prod(m.n_states for m in self.mdps)
        A = math.prod(m.n_actions for m in self.mdps)
        K = math.prod(m.next_state.shape[2] for m in self.mdps)
        return S, A, K

    def product_bytes(self) -> int:
        """About how much memory :meth:`product_mdp` takes (its (S, A, K) arrays and the
        temporaries that build them)."""
        S, A, K = self.product_size()
        return S * A * (K * 8 * 8 + 8 * 6)

    def check_fits(self, limit: int | None = None) -> None:
        """Refuse, before allocating, a product MDP that does not fit in memory (``limit``:
        bytes; default half of this machine's memory), with its size in the message."""
        need, whose = self.product_bytes(), " (half of this machine's memory)"
        if limit is not None:
            whose = ""
        limit = memory_limit() if limit is None else limit
        if need > limit:
            S, A, K = self.product_size()
            raise QGreedyUCBError(
                f"users: the product of {self.n_users} users has {S:,} states x {A:,} joint "
                f"actions x {K:,} outcomes and needs about {need / 2**30:.3g} GiB; allowed: at "
                f"most {limit / 2**30:.3g} GiB{whose}; give fewer users, or --method decompose "
                "(a power budget alone) or simulate"
            )

    def product_mdp(self) -> tuple[TabularMDP, np.ndarray]:
        """The joint system as one :class:`TabularMDP`, and its packets lost per transition.

        State ``s = sum_n s_n * prod_{m > n} S_m`` (user 0 the most significant), joint
        action ``a`` likewise over the users' ``c_n``, outcome likewise over theirs (the
        users' arrivals and channels are independent). A joint action is valid where every
        user's is and, with a capacity, ``sum_n c_n <= C_tot``. The MDP's ``drops`` are the
        weighted drop costs ``sum_n w_n kappa_n drops_n`` (its ``drop_penalty`` is 1, so its
        cost is the system's); the second array is the packets lost, unweighted.
        """
        self.check_fits()
        parts = _fold(self.mdps, self.weights)
        valid, next_state, next_prob, power, delay, cost, lost, sent = parts
        if self.capacity is not None:
            valid = valid & (sent[None, :] <= self.capacity)
        if not valid.any(axis=1).all():
            raise QGreedyUCBError("capacity: some joint state has no valid action")
        S, _, K = next_state.shape
        states = np.arange(S)
        padding = np.zeros(K)
        padding[0] = 1.0
        next_state = np.where(valid[:, :, None], next_state, states[:, None, None])
        next_prob = np.where(valid[:, :, None], next_prob, padding)
        mdp = TabularMDP(
            valid=valid,
            next_state=next_state,
            next_prob=next_prob,
            delay=delay,
            power=np.where(valid, power, 0.0),
            drops=np.where(valid[:, :, None], cost, 0.0),
            lam=self.lam,
            drop_penalty=1.0,
            start_state=0,
            name=self.label(),
        )
        return mdp, np.where(valid[:, :, None], lost, 0.0)

    def distinct(self) -> tuple[list[int], np.ndarray]:
        """The first user of every distinct (system, weight), in the order of first
        appearance, and each user's index into that list (its type)."""
        seen: dict[tuple[QueueSystem, float], int] = {}
        firsts: list[int] = []
        user_type = np.empty(self.n_users, dtype=np.int32)
        for i, key in enumerate(zip(self.users, self.weights, strict=True)):
            if key not in seen:
                seen[key] = len(firsts)
                firsts.append(i)
            user_type[i] = seen[key]
        return firsts, user_type

    def user_states(self, s: int) -> tuple[int, ...]:
        """Each user's state in joint state ``s``."""
        out = []
        for m in reversed(self.mdps):
            s, part = divmod(s, m.n_states)
            out.append(part)
        return tuple(reversed(out))

    def joint_action(self, c: Sequence[int]) -> int:
        """The joint action index of the users' packets ``c``."""
        a = 0
        for m, c_n in zip(self.mdps, c, strict=True):
            a = a * m.n_actions + int(c_n)
        return a

    def label(self) -> str:
        """Short readable name: the users' labels, then the capacity and the price."""
        names = " | ".join(u.label().rsplit("-lam", 1)[0] for u in self.users[:4])
        more = f" | ... ({self.n_users} users)" if self.n_users > 4 else ""
        cap = "" if self.capacity is None else f" Ctot={self.capacity}"
        return f"[{names}{more}]{cap} lam={self.lam:g}"

    def as_dict(self) -> dict[str, Any]:
        """The system as files and JSON hold it."""
        return {
            "users": [u.as_dict() for u in self.users],
            "weights": list(self.weights),
            "capacity": self.capacity,
            "lam": self.lam,
        }


def _fold(mdps: Sequence[TabularMDP], weights: Sequence[float]) -> tuple[np.ndarray, ...]:
    """The users' arrays combined into the product's: valid (S, A), successors and their
    probabilities (S, A, K), power (S, A), delay (S,), weighted drop cost and packets lost
    (S, A, K), and the packets each joint action sends (A,)."""
    first, w0 = mdps[0], weights[0]
    acc = [
        first.valid,
        first.next_state,
        first.next_prob,
        first.power,
        w0 * first.delay,
        w0 * first.drop_penalty * first.drops,
        first.drops,
        np.arange(first.n_actions),
    ]
    for m, w in zip(mdps[1:], weights[1:], strict=True):
        acc = _fold_one(acc, m, w)
    return tuple(acc)


def _fold_one(acc: list[np.ndarray], m: TabularMDP, w: float) -> list[np.ndarray]:
    """One more user folded into the product so far (it becomes the least significant)."""
    valid, ns, prob, power, delay, cost, lost, sent = acc
    S0, A0, K0 = ns.shape
    S1, A1, K1 = m.next_state.shape

    def both(x: np.ndarray, y: np.ndarray, op: Any) -> np.ndarray:
        """``op`` of every pair: (S0, A0[, K0]) with (S1, A1[, K1]), flattened."""
        if x.ndim == 2:
            out = op(x[:, None, :, None], y[None, :, None, :])
            return out.reshape(S0 * S1, A0 * A1)
        out = op(x[:, None, :, None, :, None], y[None, :, None, :, None, :])
        return out.reshape(S0 * S1, A0 * A1, K0 * K1)

    return [
        both(valid, m.valid, np.logical_and),
        both(ns * S1, m.next_state, np.add),
        both(prob, m.next_prob, np.multiply),
        both(power, m.power, np.add),
        (delay[:, None] + w * m.delay[None, :]).reshape(-1),
        both(cost, w * m.drop_penalty * m.drops, np.add),
        both(lost, m.drops, np.add),
        (sent[:, None] + np.arange(A1)[None, :]).reshape(-1),
    ]


def _user_mdp(user: QueueSystem) -> TabularMDP:
    """A user's MDP under the multi-user rule (every ``c`` in ``0..min(q, C)``), at lam 1
    (the system's lam is applied to the whole)."""
    return replace(user, lam=1.0).mdp(actions="all")


def _weight(i: int, w: Any) -> float:
    if isinstance(w, bool) or not isinstance(w, int | float | np.number):
        raise QGreedyUCBError(f"weights[{i}]={w!r}: must be a number >= 0")
    if not (math.isfinite(float(w)) and float(w) >= 0):
        raise QGreedyUCBError(f"weights[{i}]={w!r}: must be a finite number >= 0")
    return float(w)


def _capacity(c: Any) -> int | None:
    if c is None:
        return None
    if isinstance(c, bool) or not isinstance(c, int | np.integer):
        raise QGreedyUCBError(f"capacity={c!r}: must be a whole number >= 0, or None")
    if c < 0:
        raise QGreedyUCBError(f"capacity={c!r}: must be a whole number >= 0, or None")
    return int(c)


def _lam(lam: Any) -> float:
    if isinstance(lam, bool) or not isinstance(lam, int | float | np.number):
        raise QGreedyUCBError(f"lam={lam!r}: must be a number >= 0")
    if not (math.isfinite(float(lam)) and float(lam) >= 0):
        raise QGreedyUCBError(f"lam={lam!r}: must be a finite number >= 0")
    return float(lam)


def parse_users(text: str, copies: int = 1) -> list[dict[str, Any]]:
    """The users of a ``--users`` text: users separated by ``;``, each a list of
    ``key=value`` (the single queue's keys, or their short forms B, M, C; and ``weight``),
    e.g. ``"B=8,M=3,alpha=0.3,C=3,drop_penalty=5; B=6,M=2,alpha=0.4,C=2"``; the list
    repeated ``copies`` times. Values stay text for :func:`user_system` to convert."""
    if not isinstance(text, str) or not text.strip():
        raise QGreedyUCBError(
            f"users={text!r}: an empty list; give users separated by ';', e.g. "
            "'B=8,M=3,alpha=0.3,C=3; B=6,M=2,alpha=0.4,C=2'"
        )
    if isinstance(copies, bool) or not isinstance(copies, int) or copies < 1:
        raise QGreedyUCBError(f"copies={copies!r}: must be a whole number >= 1")
    out = []
    # a user ends at a ';' and a key at a ',' followed by the next key=: values keep their own
    # ',' and ';' (arrivals=0:0.5,1:0.5, channel_matrix=0.9,0.1;0.3,0.7)
    for i, part in enumerate(p.strip() for p in re.split(_NEXT_USER, text)):
        if not part:
            raise QGreedyUCBError(f"users: user {i + 1} is empty (two ';' in a row?)")
        user: dict[str, Any] = {}
        for item in re.split(_NEXT_KEY, part):
            key, sep, value = (x.strip() for x in item.partition("="))
            key = SHORT.get(key, key)
            if not sep or not value:
                raise QGreedyUCBError(f"users: user {i + 1}: {item.strip()!r}: give key=value")
            if key not in USER_KEYS:
                raise QGreedyUCBError(
                    f"users: user {i + 1}: {key!r}: unknown key; allowed: B, M, C, "
                    + ", ".join(k for k in USER_KEYS if k not in ("buffer", "batch", "max_tx"))
                )
            user[key] = value
        out.append(user)
    if len(out) * copies > MAX_USERS:
        raise QGreedyUCBError(
            f"copies={copies!r}: {len(out) * copies:,} users; allowed: at most {MAX_USERS:,}"
        )
    return out * copies


_INTS = ("buffer", "batch", "max_tx")
_FLOATS = ("alpha", "lam", "drop_penalty", "weight")


def system_from_text(
    text: str, copies: int = 1, capacity: int | None = None, lam: float = 1.0
) -> MultiUserSystem:
    """The multi-user system of a ``--users`` text (:func:`parse_users`), repeated ``copies``
    times, with its capacity and price of power."""
    pairs = [user_system(i, u) for i, u in enumerate(parse_users(text, copies))]
    return MultiUserSystem(
        tuple(u for u, _ in pairs), tuple(w for _, w in pairs), capacity=capacity, lam=lam
    )


def user_system(i: int, values: dict[str, Any]) -> tuple[QueueSystem, float]:
    """User ``i``'s system and weight from its keys (text or numbers); a user's overflow
    rule defaults to ``"drop"`` (a batch that does not fit loses what is beyond the buffer),
    the multi-user system's rule."""
    kwargs: dict[str, Any] = {"overflow": "drop"}
    for key, value in values.items():
        kwargs[key] = _number(i, key, value)
    weight = kwargs.pop("weight", 1.0)
    if kwargs["overflow"] == "error":
        kwargs["overflow"] = "drop"  # every c is allowed: nothing to refuse
    try:
        return QueueSystem(**kwargs), weight
    except (TypeError, ValueError) as exc:
        raise QGreedyUCBError(f"users: user {i + 1}: {exc}") from None


def _number(i: int, key: str, value: Any) -> Any:
    if not isinstance(value, str) or key not in (*_INTS, *_FLOATS):
        return value
    try:
        number = float(value.replace("_", ""))
    except ValueError:
        raise QGreedyUCBError(f"users: user {i + 1}: {key}={value!r}: must be a number") from None
    if key in _INTS:
        if not (math.isfinite(number) and number.is_integer()):
            raise QGreedyUCBError(f"users: user {i + 1}: {key}={value!r}: must be a whole number")
        return int(number)
    return number
