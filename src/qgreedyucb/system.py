"""The single-queue, single-server system of the paper (Section 2) and its MDP.

A slot: the scheduler sees the queue length ``q``, sends ``c`` packets, then a batch of ``M``
packets arrives with probability ``alpha``. Eq. (2) of the paper asks
``0 <= q - c <= B - M``, so the valid actions are ``max(0, q - B + M) <= c <= min(q, C)``.
When ``C < M`` the states ``q > B - M + C`` have no valid action; the ``overflow`` rule decides
what happens there instead of a silent choice.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, fields
from typing import Any, Literal

import numpy as np
import scipy.sparse as sp

from . import chains
from .errors import QGreedyUCBError
from .mdp import Exogenous, TabularMDP
from .solve.graph import closed_classes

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
        QGreedyUCBError: wrong length, non-finite, not strictly increasing, or not convex on 0..C.
    """
    if power is None:
        table = np.arange(max_tx + 1, dtype=float) ** 2
    elif callable(power):
        table = np.array([float(power(c)) for c in range(max_tx + 1)])
    else:
        if isinstance(power, str):  # the command line's text: "0,1,4,9"
            try:
                power = [float(x) for x in power.split(",")]
            except ValueError:
                raise QGreedyUCBError(
                    f"power={power!r}: give the power cost of sending 0, 1, ..., C packets as "
                    "numbers separated by commas, e.g. 0,1,4,9"
                ) from None
        try:
            table = np.asarray(power, dtype=float)
        except (TypeError, ValueError):
            raise QGreedyUCBError(
                f"power={power!r}: must be max_tx + 1 numbers (a list, or text such as "
                "'0,1,4,9'), a function of the packet count, or None for c**2"
            ) from None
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
        raise QGreedyUCBError(f"power={table.tolist()}: must be strictly increasing on 0..{max_tx}")
    if max_tx >= 2 and np.any(np.diff(steps) < -1e-12 * scale):
        raise QGreedyUCBError(f"power={table.tolist()}: must be convex on 0..{max_tx}")
    return table


def memory_limit() -> int:
    """Half of this machine's physical memory, in bytes (the most one MDP may take)."""
    try:
        return int(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")) // 2
    except (ValueError, OSError, AttributeError):  # not a POSIX system: assume 8 GiB
        return 4 * 2**30


def _check_costs(system: QueueSystem, table: np.ndarray) -> None:
    """Refuse parameters whose per-slot costs exceed :data:`MAX_COST` (or overflow)."""
    bound = f"per-slot costs up to {MAX_COST:.0e}"
    buffer, mu, lam = system.buffer, system.mean_arrivals, system.lam
    top = float(table[-1]) / min(system.gains)  # Python floats: an overflow is inf
    if not buffer / mu <= MAX_COST:
        if buffer > mu * MAX_COST and mu >= 1e-6:  # the buffer is what is out of range
            raise QGreedyUCBError(
                f"buffer={buffer!r}: the delay cost q/mu reaches {buffer / mu:.3g} at q=B "
                f"(mu = {mu:.3g} packets per slot); allowed: buffer <= {mu * MAX_COST:.3g} "
                f"({bound})"
            )
        if system.arrivals is None:
            raise QGreedyUCBError(
                f"alpha={system.alpha!r}: the delay cost q/(alpha M) reaches {buffer / mu:.3g} "
                f"at q=B; allowed: alpha >= {buffer / (system.max_batch * MAX_COST):.3g} ({bound})"
            )
        raise QGreedyUCBError(
            f"arrivals={system.arrivals!r}: the delay cost q/mu reaches {buffer / mu:.3g} at "
            f"q=B (mu = {mu:.3g} packets per slot); allowed: mu >= {buffer / MAX_COST:.3g} "
            f"({bound})"
        )
    if not top <= MAX_COST:
        raise QGreedyUCBError(f"power={table.tolist()}: e(C)/g = {top:.3g}; allowed: {bound}")
    if not lam * top <= MAX_COST:
        raise QGreedyUCBError(
            f"lam={lam!r}: lam * e(C)/g = {lam * top:.3g}; allowed: lam <= "
            f"{MAX_COST / top:.6g} ({bound})"
        )
    largest = system.max_batch
    if not system.drop_penalty * largest <= MAX_COST:
        raise QGreedyUCBError(
            f"drop_penalty={system.drop_penalty!r}: a lost batch costs "
            f"{system.drop_penalty * largest:.3g}; allowed: drop_penalty <= "
            f"{MAX_COST / largest:.6g} ({bound})"
        )


def _row_text(rows: tuple[tuple[float, ...], ...]) -> str:
    return "+".join(",".join(_num(x) for x in row) for row in rows)


@dataclass(frozen=True)
class QueueSystem:
    """Validated parameters of the queue (paper Table 1 and Section 2, and its
    generalisation: any batch law, Markov-modulated arrivals, a Markov channel).

    The paper's system: Bernoulli(``alpha``) arrivals of ``batch`` packets and a fixed
    channel. The general system (``arrivals`` in place of ``batch`` and ``alpha``): a
    finite arrival state ``z`` with a batch-size pmf per state and the transition matrix
    ``arrival_matrix``, and a channel state ``h`` with gains ``channel_gains`` and the
    transition matrix ``channel_matrix``. A slot: observe ``(q, h, z)``; send ``c`` with
    ``0 <= q - c <= B - M`` (``M`` the largest batch) and ``c <= C``; pay
    ``q / mu + lam * e(c) / g_h`` (``mu`` the long-run mean packets per slot, so ``q / mu``
    is the delay by Little's law); then the batch drawn from ``z``'s pmf joins the queue and
    ``z`` and ``h`` move, independently of each other and of the queue. The state index is
    ``(q * K + h) * Z + z`` (``K`` channel states, ``Z`` arrival states); the paper's system
    has ``K = Z = 1``, so the index is the queue length, and the general description of it
    (``arrivals="0:0.6,5:0.4"``) gives the same numbers, bit for bit, as
    ``batch=5, alpha=0.4``.

    Args:
        buffer: B, the buffer size; queue lengths 0..B.
        batch: M, packets per arrival; ``1 <= M < B`` (with ``alpha``; or give
            ``arrivals``).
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
        arrivals: batch-size pmf(s) in place of ``batch`` and ``alpha``: ``"0:0.6,5:0.4"``
            (size:probability), one pmf per arrival state separated by ``;``, or a table
            ``{size: probability}`` or a list of ``[size, probability]`` pairs (or a list of
            those, one per arrival state).
        arrival_matrix: the arrival states' transition matrix (needed with more than one
            pmf): ``"0.95,0.05;0.1,0.9"`` or a list of rows. Its chain must have one closed
            class (so that ``mu`` does not depend on where it starts).
        channel_gains: gains ``g_h > 0`` of the channel states (``"1.0,0.5"`` or a list);
            sending ``c`` in state ``h`` costs ``e(c) / g_h``. Default: one state, gain 1.
        channel_matrix: the channel states' transition matrix (needed with more than one
            gain).

    Every run starts empty, in channel state 0 and arrival state 0.

    Example:
        >>> system = QueueSystem(buffer=6, batch=3, max_tx=3, alpha=0.4)
        >>> system.mdp().n_states
        7
        >>> QueueSystem(buffer=6, max_tx=3, channel_gains="1,0.5", batch=3, alpha=0.4,
        ...             channel_matrix="0.9,0.1;0.3,0.7").mdp().n_states
        14
    """

    buffer: int = field(metadata={"help": "Buffer size B.", "short": "-B"})
    batch: int | None = field(
        default=None,
        metadata={
            "help": "Packets per arrival M (with --alpha; or give --arrivals).",
            "short": "-M",
            "type": "int",
        },
    )
    max_tx: int = field(
        default=None,
        metadata={  # type: ignore[assignment]
            "help": "Most packets sent per slot C.",
            "short": "-C",
            "required": True,
            "type": "int",
        },
    )
    alpha: float | None = field(
        default=None,
        metadata={"help": "Arrival probability per slot, in (0, 1] (with -M).", "type": "float"},
    )
    lam: float = field(
        default=1.0, metadata={"help": "Weight of power against delay (Lagrange multiplier), >= 0."}
    )
    power: PowerSpec = field(
        default=None,
        compare=False,
        metadata={"help": "Power of sending 0..C packets, comma-separated [default: c**2]."},
    )
    overflow: str = field(
        default="error",
        metadata={"help": "Rule where no action keeps 0 <= q-c <= B-M.", "choices": OVERFLOW_RULES},
    )
    drop_penalty: float = field(
        default=0.0, metadata={"help": "Cost per lost packet (overflow drop or reject), >= 0."}
    )
    arrivals: Any = field(
        default=None,
        compare=False,
        metadata={
            "help": "Batch-size pmf in place of -M/--alpha, size:prob,... (e.g. 0:0.6,5:0.4); "
            "one per arrival state, separated by ';'."
        },
    )
    arrival_matrix: Any = field(
        default=None,
        compare=False,
        metadata={
            "help": "Transition matrix of the arrival states, rows separated by ';' (e.g. "
            "0.95,0.05;0.1,0.9)."
        },
    )
    channel_gains: Any = field(
        default=None,
        compare=False,
        metadata={
            "help": "Gains g_h > 0 of the channel states, comma-separated; power is e(c)/g_h "
            "[default: one state, gain 1]."
        },
    )
    channel_matrix: Any = field(
        default=None,
        compare=False,
        metadata={
            "help": "Transition matrix of the channel states, rows separated by ';' (e.g. "
            "0.9,0.1;0.3,0.7)."
        },
    )
    power_costs: tuple[float, ...] = field(init=False, repr=False)
    batch_sizes: tuple[int, ...] = field(init=False, repr=False)
    batch_pmfs: tuple[tuple[float, ...], ...] = field(init=False, repr=False)
    arrival_chain: tuple[tuple[float, ...], ...] = field(init=False, repr=False)
    gains: tuple[float, ...] = field(init=False, repr=False)
    channel_chain: tuple[tuple[float, ...], ...] = field(init=False, repr=False)
    mean_arrivals: float = field(init=False, repr=False, compare=False)
    max_batch: int = field(init=False, repr=False, compare=False)  # M of Eq. 2: the largest
    # batch of positive probability

    def __post_init__(self) -> None:
        buffer, max_tx, lam, drop_penalty = self._scalars()
        batch, alpha, sizes, pmfs, arrival_chain = self._arrivals()
        largest, mu = self._arrival_rate(buffer, batch, sizes, pmfs, arrival_chain)
        gains, channel_chain = self._channel()
        self._check_overflow(buffer, max_tx, largest)
        table = power_table(self.power, max_tx)
        values: tuple[tuple[str, Any], ...] = (
            ("buffer", buffer),
            ("batch", batch),
            ("max_tx", max_tx),
            ("alpha", alpha),
            ("lam", lam),
            ("drop_penalty", drop_penalty),
            ("power_costs", tuple(float(x) for x in table)),
            ("batch_sizes", sizes),
            ("batch_pmfs", pmfs),
            ("arrival_chain", arrival_chain),
            ("gains", gains),
            ("channel_chain", channel_chain),
            ("mean_arrivals", mu),
            ("max_batch", largest),
        )
        for name, value in values:
            object.__setattr__(self, name, value)
        _check_costs(self, table)

    def _scalars(self) -> tuple[int, int, float, float]:
        """buffer, max_tx, lam and drop_penalty checked; the overflow rule known."""
        buffer = _check_int("buffer", self.buffer, 2)
        if self.max_tx is None:
            raise QGreedyUCBError(
                "max_tx: missing; give C, the most packets sent per slot (an integer >= 1)"
            )
        max_tx = _check_int("max_tx", self.max_tx, 1)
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
        return buffer, max_tx, lam, drop_penalty

    def _arrivals(self) -> tuple[Any, Any, Any, Any, tuple[tuple[float, ...], ...]]:
        """The batch law: (batch, alpha) for the paper's Bernoulli batches, else (None,
        None); the batch sizes, one pmf per arrival state and the arrival states' chain."""
        if self.arrivals is None:
            if self.arrival_matrix is not None:
                raise QGreedyUCBError(
                    f"arrival_matrix={self.arrival_matrix!r}: needs "
                    "arrivals, one batch-size pmf per arrival state"
                )
            if self.batch is None or self.alpha is None:
                missing = "batch" if self.batch is None else "alpha"
                raise QGreedyUCBError(
                    f"{missing}: missing; give batch (M) and alpha, or arrivals (a batch-size pmf)"
                )
            batch = _check_int("batch", self.batch, 1)
            alpha = _check_real("alpha", self.alpha)
            if not 0.0 < alpha <= 1.0:
                raise QGreedyUCBError(f"alpha={self.alpha!r}: must lie in (0, 1]")
            return batch, alpha, (0, batch), ((1.0 - alpha, alpha),), ((1.0,),)
        for name, value in (("batch", self.batch), ("alpha", self.alpha)):
            if value is not None:
                raise QGreedyUCBError(
                    f"{name}={value!r}: arrivals takes the place of batch and alpha "
                    "(the paper's Bernoulli batch of M is arrivals='0:1-alpha,M:alpha'); "
                    "give one or the other"
                )
        sizes, pmfs = chains.parse_pmfs("arrivals", self.arrivals)
        if self.arrival_matrix is None:
            if len(pmfs) > 1:
                raise QGreedyUCBError(
                    f"arrival_matrix: missing; arrivals gives {len(pmfs)} pmfs, one per "
                    "arrival state, so their transition matrix is needed"
                )
            return None, None, sizes, pmfs, ((1.0,),)
        arrival_chain = chains.parse_matrix("arrival_matrix", self.arrival_matrix, len(pmfs))
        n_closed = len(closed_classes(sp.csr_matrix(np.asarray(arrival_chain) > 0)))
        if n_closed > 1:
            raise QGreedyUCBError(
                f"arrival_matrix={self.arrival_matrix!r}: its chain has {n_closed} "
                "closed classes, so the long-run arrival rate would depend on the "
                "start; allowed: a chain with one closed class"
            )
        return None, None, sizes, pmfs, arrival_chain

    def _arrival_rate(
        self, buffer: int, batch: Any, sizes: Any, pmfs: Any, arrival_chain: Any
    ) -> tuple[int, float]:
        """The largest batch of positive probability (below the buffer) and the mean
        arrivals per slot (above 0)."""
        possible = [b for i, b in enumerate(sizes) if any(p[i] > 0 for p in pmfs)]
        largest = max(possible)
        if largest >= buffer:
            if self.arrivals is None:
                raise QGreedyUCBError(
                    f"batch={batch}: must be smaller than buffer={buffer} (the paper needs B > M)"
                )
            raise QGreedyUCBError(
                f"arrivals={self.arrivals!r}: the largest batch {largest} must be smaller "
                f"than buffer={buffer} (the paper needs B > M)"
            )
        pi = chains.stationary(arrival_chain)
        mu = 0.0
        for z, pmf in enumerate(pmfs):
            mu += float(pi[z]) * sum(b * p for b, p in zip(sizes, pmf, strict=True))
        if not mu > 0:
            raise QGreedyUCBError(
                f"arrivals={self.arrivals!r}: no packet ever arrives (mean "
                "0 per slot); allowed: a law with some arrivals"
            )
        return largest, mu

    def _channel(self) -> tuple[tuple[float, ...], tuple[tuple[float, ...], ...]]:
        """The channel states' gains and chain (one state of gain 1 by default)."""
        if self.channel_gains is None:
            if self.channel_matrix is not None:
                raise QGreedyUCBError(
                    f"channel_matrix={self.channel_matrix!r}: needs "
                    "channel_gains, one gain per channel state"
                )
            return (1.0,), ((1.0,),)
        gains = chains.parse_gains("channel_gains", self.channel_gains)
        if self.channel_matrix is None:
            if len(gains) > 1:
                raise QGreedyUCBError(
                    f"channel_matrix: missing; channel_gains gives {len(gains)} states, "
                    "so their transition matrix is needed"
                )
            return gains, ((1.0,),)
        channel_chain = chains.parse_matrix("channel_matrix", self.channel_matrix, len(gains))
        n_closed = len(closed_classes(sp.csr_matrix(np.asarray(channel_chain) > 0)))
        if n_closed > 1:
            raise QGreedyUCBError(
                f"channel_matrix={self.channel_matrix!r}: its chain has {n_closed} closed "
                "classes, so the long-run power and delay would depend on the start; allowed: "
                "a chain with one closed class"
            )
        return gains, channel_chain

    def _check_overflow(self, buffer: int, max_tx: int, largest: int) -> None:
        """overflow='error' needs an action keeping Eq. 2 in every reachable state."""
        if max_tx < largest and self.overflow == "error":
            q = buffer - largest + max_tx + 1
            where = f"queue length {q} is" if q == buffer else f"queue lengths {q}..{buffer} are"
            m_text = f"batch={largest}" if self.arrivals is None else f"the largest batch {largest}"
            raise QGreedyUCBError(
                f"max_tx={max_tx}: with max_tx < {m_text}, {where} reachable and "
                f"{'has' if q == buffer else 'have'} no action keeping 0 <= q - c <= B - M "
                f"(paper Eq. 2); "
                f"choose overflow='drop' (send C, lose packets beyond B) or overflow='reject' "
                f"(send C, refuse an arrival that does not fit)"
            )

    # --- the model -------------------------------------------------------------------------

    @property
    def n_channel(self) -> int:
        """K, the number of channel states."""
        return len(self.gains)

    @property
    def n_arrival_states(self) -> int:
        """Z, the number of arrival states."""
        return len(self.batch_pmfs)

    @property
    def n_contexts(self) -> int:
        """K * Z: the exogenous states (channel and arrival) beside the queue."""
        return self.n_channel * self.n_arrival_states

    @property
    def general(self) -> bool:
        """True unless this is the paper's system (Bernoulli batches, a fixed channel)."""
        return self.arrivals is not None or self.n_channel > 1

    @property
    def n_states(self) -> int:
        """S = (B + 1) x the channel and arrival states."""
        return (self.buffer + 1) * self.n_contexts

    @property
    def n_actions(self) -> int:
        """A = C + 1 (sending 0..C packets)."""
        return self.max_tx + 1

    def state_index(self, queue: Any, channel: Any = 0, arrival_state: Any = 0) -> Any:
        """The flat state index of ``(q, h, z)``: ``(q * K + h) * Z + z``."""
        return (
            np.asarray(queue) * self.n_channel + channel
        ) * self.n_arrival_states + arrival_state

    def state_parts(self, s: Any) -> tuple[Any, Any, Any]:
        """``(q, h, z)`` of flat state index(es) ``s``."""
        s = np.asarray(s)
        Z, K = self.n_arrival_states, self.n_channel
        return s // (K * Z), (s // Z) % K, s % Z

    def action_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Lowest and highest valid action per queue length: two (B+1,) int arrays.

        Where Eq. (2) admits no action (C < M, overflow 'drop' or 'reject') both are C.
        """
        q = np.arange(self.buffer + 1)
        lo = np.maximum(0, q - self.buffer + self.max_batch)
        hi = np.minimum(q, self.max_tx)
        forced = lo > hi
        lo = np.where(forced, hi, lo)
        return lo, hi

    def outcomes(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The exogenous outcomes ``k = (i * Z + z') * K + h'``: the batch size, the next
        arrival state and the next channel state of each, three (n_outcomes,) arrays."""
        Z, K = self.n_arrival_states, self.n_channel
        i, z, h = np.meshgrid(
            np.arange(len(self.batch_sizes)), np.arange(Z), np.arange(K), indexing="ij"
        )
        return np.asarray(self.batch_sizes)[i.ravel()], z.ravel(), h.ravel()

    def outcome_law(self) -> np.ndarray:
        """(G, n_outcomes) probability of each outcome in each context ``g = h * Z + z``:
        ``pmf_z(b) * P_arrival[z, z'] * P_channel[h, h']``."""
        Z, K = self.n_arrival_states, self.n_channel
        pmfs, pz, ph = (
            np.asarray(x) for x in (self.batch_pmfs, self.arrival_chain, self.channel_chain)
        )
        law = np.zeros((K, Z, len(self.batch_sizes), Z, K))
        for h in range(K):
            for z in range(Z):
                law[h, z] = pmfs[z][:, None, None] * pz[z][None, :, None] * ph[h][None, None, :]
        return law.reshape(K * Z, -1)

    def transitions(self, q: np.ndarray, c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The queue update, Eq. (4), with the overflow rule: the one place it is written.

        Args:
            q: queue lengths (any shape); c: packets sent, same shape, valid for ``q``.

        Returns:
            next_queue, drops: arrays of shape ``q.shape + (n_outcomes,)``, the queue length
            after each outcome of :meth:`outcomes` and the packets it loses.
        """
        q = np.asarray(q, dtype=np.int64)
        c = np.asarray(c, dtype=np.int64)
        size = self.outcomes()[0]
        after = (q - c)[..., None]
        arrived = after + size
        overflow = np.maximum(0, arrived - self.buffer)
        if self.overflow == "reject":
            nxt = np.where(overflow > 0, after, arrived)
            lost = np.where(overflow > 0, size, 0)
        else:
            nxt = np.minimum(arrived, self.buffer)
            lost = overflow
        return nxt, lost.astype(float)

    def delay_costs(self) -> np.ndarray:
        """Per-slot delay ``d(q) = q / mu`` per queue length (Little's law, paper Section
        3.1; ``mu = alpha M`` in the paper's system): (B+1,)."""
        return np.arange(self.buffer + 1) / self.mean_arrivals

    def mdp_bytes(self) -> int:
        """About how much memory :meth:`mdp` takes: its (S, A, K) arrays (successors,
        probabilities, rewards, drops, and the temporaries that build them) and (S, A) ones."""
        S, A = self.n_states, self.n_actions
        K = len(self.batch_sizes) * self.n_arrival_states * self.n_channel
        return S * A * (K * 8 * 7 + 8 * 6)

    def check_fits(self, limit: int | None = None) -> None:
        """Refuse, before allocating, a system whose MDP does not fit in memory (``limit``:
        bytes; default half of this machine's memory), with its size in the message."""
        need = self.mdp_bytes()
        whose = " (half of this machine's memory)" if limit is None else ""
        limit = memory_limit() if limit is None else limit
        if need > limit:
            raise QGreedyUCBError(
                f"buffer={self.buffer!r}: this system has {self.n_states:,} states x "
                f"{self.n_actions} actions, and its MDP needs about {need / 2**30:.3g} GiB; "
                f"allowed: at most {limit / 2**30:.3g} GiB{whose}"
            )

    def mdp(self, actions: str = "paper") -> TabularMDP:
        """Build the :class:`TabularMDP` of this system (refused first when it does not fit
        in memory: :meth:`check_fits`).

        Args:
            actions: ``"paper"``: the actions of Eq. (2), ``0 <= q - c <= B - M`` (with the
                overflow rule where none is); ``"all"``: every ``c`` in ``0..min(q, C)``, a
                batch that does not fit losing its packets beyond B (``overflow="reject"``:
                refused whole) at the drop penalty, as a user of the multi-user system
                (:mod:`qgreedyucb.users`), where a shared capacity cannot guarantee Eq. (2).
        """
        if actions not in ("paper", "all"):
            raise QGreedyUCBError(f"actions={actions!r}: allowed: 'paper', 'all'")
        every = actions == "all"
        self.check_fits()
        G, Z, A = self.n_contexts, self.n_arrival_states, self.n_actions
        S = self.n_states
        q_of, h_of, _ = self.state_parts(np.arange(S))
        g_of = np.arange(S) % G
        lo, hi = (x[q_of] for x in self.action_bounds())
        if every:
            lo = np.zeros_like(lo)
        choices = np.arange(A)
        valid = (choices[None, :] >= lo[:, None]) & (choices[None, :] <= hi[:, None])
        q = np.broadcast_to(q_of[:, None], (S, A))
        c = np.where(valid, choices[None, :], lo[:, None])
        next_queue, drops = self.transitions(q, c)
        _, z_next, h_next = self.outcomes()
        law = self.outcome_law()
        K = law.shape[1]
        next_state = next_queue * G + (h_next * Z + z_next)
        states = np.arange(S)
        next_state = np.where(valid[:, :, None], next_state, states[:, None, None])
        padding = np.zeros(K)
        padding[0] = 1.0
        next_prob = np.where(valid[:, :, None], law[g_of][:, None, :], padding)
        drops = np.where(valid[:, :, None], drops, 0.0)
        costs = np.asarray(self.power_costs)[None, :]
        if G > 1 or self.gains != (1.0,):
            costs = costs / np.asarray(self.gains)[h_of][:, None]
        power = np.where(valid, costs, 0.0)
        return TabularMDP(
            valid=valid,
            next_state=next_state.astype(np.int64),
            next_prob=next_prob,
            delay=self.delay_costs()[q_of],
            power=power,
            drops=drops,
            lam=self.lam,
            drop_penalty=self.drop_penalty,
            start_state=0,
            name=self.label() + ("-all" if every else ""),
            exogenous=Exogenous(
                law=law,
                post=np.where(valid, (q - c) * G + g_of[:, None], 0).astype(np.int64),
                names=self.outcome_names(),
                context=g_of.astype(np.int64),
            ),
        )

    def outcome_names(self) -> tuple[str, ...]:
        """A name per outcome (``no batch``, ``batch`` for the paper's system)."""
        if not self.general:
            return ("no batch", "batch")
        size, z, h = self.outcomes()
        return tuple(
            f"b={b}"
            + (f",z={zz}" if self.n_arrival_states > 1 else "")
            + (f",h={hh}" if self.n_channel > 1 else "")
            for b, zz, hh in zip(size.tolist(), z.tolist(), h.tolist(), strict=True)
        )

    @classmethod
    def keys(cls) -> tuple[str, ...]:
        """The parameters of a system, as in Python, TOML files and JSON output."""
        return tuple(f.name for f in fields(cls) if f.init)

    @classmethod
    def from_arguments(
        cls, args: Sequence[Any], kwargs: dict[str, Any], defaults: dict[str, Any] | None = None
    ) -> QueueSystem:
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
            raise QGreedyUCBError(
                f"{len(args)} positional system parameters given; at most "
                f"{len(keys)} allowed: " + ", ".join(keys)
            )
        unknown = sorted(set(kwargs) - set(keys))
        if unknown:
            raise QGreedyUCBError(
                f"{unknown[0]}={kwargs[unknown[0]]!r}: unknown parameter; "
                "allowed: " + ", ".join(keys)
            )
        given = dict(zip(keys, args, strict=False))
        twice = sorted(set(given) & set(kwargs))
        if twice:
            raise QGreedyUCBError(f"{twice[0]}: given both by position and by name")
        values = {**given, **kwargs}
        base = dict(defaults or {})
        if values.get("arrivals") is not None:  # in place of the default batch and alpha
            base.pop("batch", None)
            base.pop("alpha", None)
        return cls(**{**base, **values})

    def _arrivals_text(self, sep: str, row: str) -> str:
        return row.join(
            ",".join(
                f"{b}{sep}{_num(p)}" for b, p in zip(self.batch_sizes, pmf, strict=True) if p > 0
            )
            for pmf in self.batch_pmfs
        )

    def label(self, power_budget: float | None = None) -> str:
        """Short readable name that tells apart any two different systems, e.g.
        ``B12-M5-C5-a0.4-lam1`` (power costs other than c**2 and a drop penalty are added:
        ``B6-M3-C3-a0.4-lam1-e0,2,4,6-drop-dp2``); under a power budget (problem P1, where
        lam is not used) ``B12-M5-C5-a0.4-E6``. The general system names its batch law
        (``B12-C5-b0=0.6,5=0.4-lam1``; arrival states separated by ``+``, then ``-z`` and
        their transition matrix) and its channel (``-g1,0.5-h0.9,0.1+0.3,0.7``)."""
        weight = f"lam{_num(self.lam)}" if power_budget is None else f"E{_num(power_budget)}"
        if self.arrivals is None:
            text = f"B{self.buffer}-M{self.batch}-C{self.max_tx}-a{_num(self.alpha or 0)}-{weight}"
        else:
            text = f"B{self.buffer}-C{self.max_tx}-b{self._arrivals_text('=', '+')}"
            if self.n_arrival_states > 1:
                text += f"-z{_row_text(self.arrival_chain)}"
            text += f"-{weight}"
        if self.n_channel > 1 or self.gains != (1.0,):
            text += "-g" + ",".join(_num(g) for g in self.gains)
            if self.n_channel > 1:
                text += f"-h{_row_text(self.channel_chain)}"
        if self.power_costs != tuple(float(c * c) for c in range(self.max_tx + 1)):
            text += "-e" + ",".join(_num(c) for c in self.power_costs)
        if self.overflow != "error":
            text += f"-{self.overflow}"
        if self.drop_penalty:
            text += f"-dp{_num(self.drop_penalty)}"
        return text

    def title(self) -> str:
        """A figure title, e.g. ``B=12, M=5, C=5, α=0.4``."""
        if self.arrivals is None:
            text = f"B={self.buffer}, M={self.batch}, C={self.max_tx}, α={self.alpha:g}"
        else:
            text = f"B={self.buffer}, C={self.max_tx}, batches {self._arrivals_text(':', '; ')}"
        if self.n_channel > 1:
            text += ", gains " + ",".join(_num(g) for g in self.gains)
        if self.overflow != "error":
            text += f", overflow={self.overflow}"
        return text

    def as_dict(self) -> dict[str, Any]:
        """Plain parameters (JSON-ready), with the power costs spelled out (and, for the
        general system, the batch law and the chains as lists)."""
        out: dict[str, Any] = {
            "buffer": self.buffer,
            "batch": self.batch,
            "max_tx": self.max_tx,
            "alpha": self.alpha,
            "lam": self.lam,
            "power": list(self.power_costs),
            "overflow": self.overflow,
            "drop_penalty": self.drop_penalty,
        }
        if self.arrivals is not None:
            out["arrivals"] = [
                [[b, p] for b, p in zip(self.batch_sizes, pmf, strict=True)]
                for pmf in self.batch_pmfs
            ]
            out["arrival_matrix"] = [list(r) for r in self.arrival_chain]
        if self.channel_gains is not None:
            out["channel_gains"] = list(self.gains)
            out["channel_matrix"] = [list(r) for r in self.channel_chain]
        return out
