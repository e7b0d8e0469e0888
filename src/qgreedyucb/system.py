"""The single-queue, single-server system of the paper (Section 2) and its MDP.

A slot: the scheduler sees the queue length ``q``, sends ``c`` packets, then a batch of ``M``
packets arrives with probability ``alpha``. Eq. (2) of the paper asks
``0 <= q - c <= B - M``, so the valid actions are ``max(0, q - B + M) <= c <= min(q, C)``.
When ``C < M`` the states ``q > B - M + C`` have no valid action; the ``overflow`` rule decides
what happens there instead of a silent choice.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, fields
from typing import Any, Literal

import numpy as np

from .errors import QGreedyUCBError
from .mdp import Exogenous, TabularMDP

Overflow = Literal["error", "drop", "reject"]
OVERFLOW_RULES: tuple[str, ...] = ("error", "drop", "reject")
PowerSpec = Callable[[int], float] | Sequence[float] | None
# The largest cost of one slot: beyond it, sums over 10**12 steps would lose all precision
# (and far beyond it, overflow to inf and give NaN gains).
MAX_COST = 1e12


def _check_int(name: str, value: object, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        if isinstance(value, float) and value.is_integer():
            value = int(value)
        else:
            raise QGreedyUCBError(f"{name}={value!r}: must be an integer >= {minimum}")
    if value < minimum:
        raise QGreedyUCBError(f"{name}={value!r}: must be an integer >= {minimum}")
    return int(value)


def _check_real(name: str, value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise QGreedyUCBError(f"{name}={value!r}: must be a real number")
    out = float(value)
    if not math.isfinite(out):
        raise QGreedyUCBError(f"{name}={value!r}: must be finite")
    return out


def _num(x: float) -> str:
    """The shortest text that reads back as ``x`` (``1.0`` as ``1``)."""
    return repr(float(x)).removesuffix(".0")


def power_table(power: PowerSpec, max_tx: int) -> np.ndarray:
    """The power cost ``e(c)`` for ``c = 0..max_tx``, checked increasing and convex.

    Args:
        power: a function of the packet count, a sequence of ``max_tx + 1`` costs, or None for
            the paper's ``e(c) = c**2``.
        max_tx: the largest packet count C.

    Raises:
        ValueError: wrong length, non-finite, not strictly increasing, or not convex on 0..C.
    """
    if power is None:
        table = np.arange(max_tx + 1, dtype=float) ** 2
    elif callable(power):
        table = np.array([float(power(c)) for c in range(max_tx + 1)])
    else:
        table = np.asarray(power, dtype=float)
        if table.shape != (max_tx + 1,):
            raise QGreedyUCBError(
                f"power={table.ravel().tolist()}: needs max_tx + 1 = {max_tx + 1} costs, one per "
                f"packet count 0..{max_tx}"
            )
    if not np.all(np.isfinite(table)):
        raise QGreedyUCBError(f"power={table.tolist()}: costs must be finite")
    steps = np.diff(table)
    scale = max(1.0, float(np.abs(table).max()))
    if max_tx >= 1 and np.any(steps <= 0):
        raise QGreedyUCBError(
            f"power={table.tolist()}: must be strictly increasing on 0..{max_tx}"
        )
    if max_tx >= 2 and np.any(np.diff(steps) < -1e-12 * scale):
        raise QGreedyUCBError(f"power={table.tolist()}: must be convex on 0..{max_tx}")
    return table


def _check_costs(buffer: int, batch: int, alpha: float, lam: float, drop_penalty: float,
                 table: np.ndarray) -> None:
    """Refuse parameters whose per-slot costs exceed :data:`MAX_COST` (or overflow)."""
    bound = f"per-slot costs up to {MAX_COST:.0e}"
    top = float(table[-1])  # Python floats: an overflow is inf, not a NumPy warning
    if not buffer / (alpha * batch) <= MAX_COST:
        raise QGreedyUCBError(
            f"alpha={alpha!r}: the delay cost q/(alpha M) reaches {buffer / (alpha * batch):.3g} "
            f"at q=B; allowed: alpha >= {buffer / (batch * MAX_COST):.3g} ({bound})")
    if not top <= MAX_COST:
        raise QGreedyUCBError(f"power={table.tolist()}: e(C) = {top:.3g}; allowed: {bound}")
    if not lam * top <= MAX_COST:
        raise QGreedyUCBError(
            f"lam={lam!r}: lam * e(C) = {lam * top:.3g}; allowed: lam <= "
            f"{MAX_COST / top:.6g} ({bound})")
    if not drop_penalty * batch <= MAX_COST:
        raise QGreedyUCBError(
            f"drop_penalty={drop_penalty!r}: a lost batch costs {drop_penalty * batch:.3g}; "
            f"allowed: drop_penalty <= {MAX_COST / batch:.6g} ({bound})")


@dataclass(frozen=True)
class QueueSystem:
    """Validated parameters of the queue (paper Table 1 and Section 2).

    Args:
        buffer: B, the buffer size; queue lengths 0..B.
        batch: M, packets per arrival; ``1 <= M < B``.
        max_tx: C, the most packets sent in one slot; actions 0..C.
        alpha: Bernoulli arrival probability per slot, in (0, 1].
        lam: weight of power against delay in the reward (Lagrange multiplier), >= 0.
        power: power cost per packet count: a function, a sequence of C+1 values, or None for
            ``c**2``. Must be strictly increasing and convex on 0..C.
        overflow: what happens at queue lengths with no action satisfying Eq. (2) (only when
            C < M): ``"error"`` refuses the system, ``"drop"`` sends C packets and loses the
            arrived packets beyond B, ``"reject"`` sends C packets and refuses an arrival that
            does not fit, whole.
        drop_penalty: cost per lost packet in the reward (0 as in the paper), >= 0.

    Example:
        >>> system = QueueSystem(buffer=6, batch=3, max_tx=3, alpha=0.4)
        >>> system.mdp().n_states
        7
    """

    buffer: int = field(metadata={"help": "Buffer size B.", "short": "-B"})
    batch: int = field(metadata={"help": "Packets per arrival M.", "short": "-M"})
    max_tx: int = field(metadata={"help": "Most packets sent per slot C.", "short": "-C"})
    alpha: float = field(metadata={"help": "Arrival probability per slot, in (0, 1]."})
    lam: float = field(default=1.0, metadata={
        "help": "Weight of power against delay (Lagrange multiplier), >= 0."})
    power: PowerSpec = field(default=None, compare=False, metadata={
        "help": "Power of sending 0..C packets, comma-separated [default: c**2]."})
    overflow: str = field(default="error", metadata={
        "help": "Rule where no action keeps 0 <= q-c <= B-M.", "choices": OVERFLOW_RULES})
    drop_penalty: float = field(default=0.0, metadata={
        "help": "Cost per lost packet (overflow drop or reject), >= 0."})
    power_costs: tuple[float, ...] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        buffer = _check_int("buffer", self.buffer, 2)
        batch = _check_int("batch", self.batch, 1)
        max_tx = _check_int("max_tx", self.max_tx, 1)
        if batch >= buffer:
            raise QGreedyUCBError(
                f"batch={batch}: must be smaller than buffer={buffer} (the paper needs B > M)"
            )
        alpha = _check_real("alpha", self.alpha)
        if not 0.0 < alpha <= 1.0:
            raise QGreedyUCBError(f"alpha={self.alpha!r}: must lie in (0, 1]")
        lam = _check_real("lam", self.lam)
        if lam < 0:
            raise QGreedyUCBError(f"lam={self.lam!r}: must be >= 0")
        drop_penalty = _check_real("drop_penalty", self.drop_penalty)
        if drop_penalty < 0:
            raise QGreedyUCBError(f"drop_penalty={self.drop_penalty!r}: must be >= 0")
        if self.overflow not in OVERFLOW_RULES:
            raise QGreedyUCBError(
                f"overflow={self.overflow!r}: unknown rule; allowed: "
                + ", ".join(repr(r) for r in OVERFLOW_RULES)
            )
        if max_tx < batch and self.overflow == "error":
            q = buffer - batch + max_tx + 1
            where = f"queue length {q} is" if q == buffer else f"queue lengths {q}..{buffer} are"
            raise QGreedyUCBError(
                f"max_tx={max_tx}: with max_tx < batch={batch}, {where} reachable and "
                f"{'has' if q == buffer else 'have'} no action keeping 0 <= q - c <= B - M "
                f"(paper Eq. 2); "
                f"choose overflow='drop' (send C, lose packets beyond B) or overflow='reject' "
                f"(send C, refuse an arrival that does not fit)"
            )
        table = power_table(self.power, max_tx)
        _check_costs(buffer, batch, alpha, lam, drop_penalty, table)
        for name, value in (("buffer", buffer), ("batch", batch), ("max_tx", max_tx),
                            ("alpha", alpha), ("lam", lam), ("drop_penalty", drop_penalty)):
            object.__setattr__(self, name, value)
        object.__setattr__(self, "power_costs", tuple(float(x) for x in table))

    # --- the model -------------------------------------------------------------------------

    @property
    def n_states(self) -> int:
        return self.buffer + 1

    @property
    def n_actions(self) -> int:
        return self.max_tx + 1

    def action_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Lowest and highest valid action per queue length: two (S,) int arrays.

        Where Eq. (2) admits no action (C < M, overflow 'drop' or 'reject') both are C.
        """
        q = np.arange(self.n_states)
        lo = np.maximum(0, q - self.buffer + self.batch)
        hi = np.minimum(q, self.max_tx)
        forced = lo > hi
        lo = np.where(forced, hi, lo)
        return lo, hi

    def transitions(
        self, q: np.ndarray, c: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The transition law, Eq. (4), with the overflow rule: the one place it is written.

        Args:
            q: queue lengths (any shape); c: packets sent, same shape, valid for ``q``.

        Returns:
            next_state, next_prob, drops: arrays of shape ``q.shape + (2,)``; successor 0 is
            "no arrival" (probability 1 - alpha), successor 1 is "arrival" (alpha).
        """
        q = np.asarray(q, dtype=np.int64)
        c = np.asarray(c, dtype=np.int64)
        after = q - c
        arrived = after + self.batch
        overflow = np.maximum(0, arrived - self.buffer)
        if self.overflow == "reject":
            with_arrival = np.where(overflow > 0, after, arrived)
            lost = np.where(overflow > 0, self.batch, 0)
        else:
            with_arrival = np.minimum(arrived, self.buffer)
            lost = overflow
        next_state = np.stack([after, with_arrival], axis=-1)
        next_prob = np.broadcast_to(
            np.array([1.0 - self.alpha, self.alpha]), next_state.shape
        ).copy()
        drops = np.stack([np.zeros_like(lost), lost], axis=-1).astype(float)
        return next_state, next_prob, drops

    def delay_costs(self) -> np.ndarray:
        """Per-slot delay ``d(q) = q / (alpha M)`` (Little's law, paper Section 3.1): (S,)."""
        return np.arange(self.n_states) / (self.alpha * self.batch)

    def mdp(self) -> TabularMDP:
        """Build the :class:`TabularMDP` of this system."""
        S, A = self.n_states, self.n_actions
        lo, hi = self.action_bounds()
        actions = np.arange(A)
        valid = (actions[None, :] >= lo[:, None]) & (actions[None, :] <= hi[:, None])
        q = np.broadcast_to(np.arange(S)[:, None], (S, A))
        c = np.where(valid, actions[None, :], lo[:, None])
        next_state, next_prob, drops = self.transitions(q, c)
        next_state = np.where(valid[:, :, None], next_state, q[:, :, None])
        next_prob = np.where(valid[:, :, None], next_prob, np.array([1.0, 0.0]))
        drops = np.where(valid[:, :, None], drops, 0.0)
        power = np.where(valid, np.asarray(self.power_costs)[None, :], 0.0)
        return TabularMDP(
            valid=valid,
            next_state=next_state,
            next_prob=next_prob,
            delay=self.delay_costs(),
            power=power,
            drops=drops,
            lam=self.lam,
            drop_penalty=self.drop_penalty,
            start_state=0,
            name=self.label(),
            exogenous=Exogenous(law=np.array([1.0 - self.alpha, self.alpha]),
                                post=np.where(valid, q - c, 0).astype(np.int64),
                                names=("no batch", "batch")),
        )

    @classmethod
    def keys(cls) -> tuple[str, ...]:
        """The parameters of a system, as in Python, TOML files and JSON output."""
        return tuple(f.name for f in fields(cls) if f.init)

    @classmethod
    def from_arguments(cls, args: Sequence[Any], kwargs: dict[str, Any],
                       defaults: dict[str, Any] | None = None) -> QueueSystem:
        """A system from positional and keyword arguments in the order of :meth:`keys`.

        For constructors that take a system's parameters beside their own (the Gymnasium
        environments): ``args`` fill :meth:`keys` in order, ``kwargs`` name them, ``defaults``
        fills what neither gives.

        Example:
            >>> QueueSystem.from_arguments((6, 3), {"max_tx": 3}, {"alpha": 0.4}).label()
            'B6-M3-C3-a0.4-lam1'
        """
        keys = cls.keys()
        if len(args) > len(keys):
            raise QGreedyUCBError(f"{len(args)} positional system parameters given; at most "
                                  f"{len(keys)} allowed: " + ", ".join(keys))
        unknown = sorted(set(kwargs) - set(keys))
        if unknown:
            raise QGreedyUCBError(f"{unknown[0]}={kwargs[unknown[0]]!r}: unknown parameter; "
                                  "allowed: " + ", ".join(keys))
        given = dict(zip(keys, args, strict=False))
        twice = sorted(set(given) & set(kwargs))
        if twice:
            raise QGreedyUCBError(f"{twice[0]}: given both by position and by name")
        return cls(**{**(defaults or {}), **given, **kwargs})

    def label(self, power_budget: float | None = None) -> str:
        """Short readable name that tells apart any two different systems, e.g.
        ``B12-M5-C5-a0.4-lam1`` (power costs other than c**2 and a drop penalty are added:
        ``B6-M3-C3-a0.4-lam1-e0,2,4,6-drop-dp2``); under a power budget (problem P1, where
        lam is not used) ``B12-M5-C5-a0.4-E6``."""
        weight = f"lam{_num(self.lam)}" if power_budget is None else f"E{_num(power_budget)}"
        text = f"B{self.buffer}-M{self.batch}-C{self.max_tx}-a{_num(self.alpha)}-{weight}"
        if self.power_costs != tuple(float(c * c) for c in range(self.max_tx + 1)):
            text += "-e" + ",".join(_num(c) for c in self.power_costs)
        if self.overflow != "error":
            text += f"-{self.overflow}"
        if self.drop_penalty:
            text += f"-dp{_num(self.drop_penalty)}"
        return text

    def title(self) -> str:
        """A figure title, e.g. ``B=12, M=5, C=5, α=0.4``."""
        text = f"B={self.buffer}, M={self.batch}, C={self.max_tx}, α={self.alpha:g}"
        if self.overflow != "error":
            text += f", overflow={self.overflow}"
        return text

    def as_dict(self) -> dict[str, Any]:
        """Plain parameters (JSON-ready), with the power costs spelled out."""
        return {
            "buffer": self.buffer,
            "batch": self.batch,
            "max_tx": self.max_tx,
            "alpha": self.alpha,
            "lam": self.lam,
            "power": list(self.power_costs),
            "overflow": self.overflow,
            "drop_penalty": self.drop_penalty,
        }
