"""Simulating many users over seeds (:func:`simulate`): the joint rule of a policy, its runs
spread over local processes or Ray tasks, and what they measured (:class:`SimulationResult`).
The compiled kernel is :mod:`.simulator`."""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from ..errors import QGreedyUCBError
from ..experiments.backends import map_calls
from ..studies.base import interval_of, interval_text
from .rules import JointRule
from .simulator import MAX_SLOTS, Plant, plant_of, simulate_once
from .system import MultiUserSystem

SIM_POLICIES = ("index", "decompose", "joint")


@dataclass(frozen=True)
class SimulationResult:
    """What :func:`simulate` measured.

    Attributes:
        policy: the rule's name (``index:relaxed``, ``index:marginal``, ``decompose``,
            ``joint``).
        n_users, slots, seeds: the run's size and its seeds.
        lam: the price of power in ``cost`` (0 under a power budget: the cost is then the
            weighted delay and drop cost, as ``users solve`` under ``--power-budget``).
        delay, power, drops, sent, arrived: (seeds, N) per user and seed, the averages per
            slot of its delay ``q / mu``, power, packets lost, packets sent and packets that
            arrived (the same for every policy: common random numbers).
        cost: (seeds, N) each user's ``w (delay + kappa drops) + lam power`` per slot.
        seconds: the wall time of the runs; burn_in: the slots played before the counted
            ones (from empty); price: the packet price of an index rule; multiplier: under a
            power budget, the price of power the policy was built at (lambda*).
    """

    policy: str
    n_users: int
    slots: int
    seeds: tuple[int, ...]
    lam: float
    delay: np.ndarray
    power: np.ndarray
    drops: np.ndarray
    sent: np.ndarray
    arrived: np.ndarray
    cost: np.ndarray
    seconds: float
    burn_in: int = 0
    price: float | None = None
    multiplier: float | None = None
    types: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int32), repr=False)

    @property
    def user_slots_per_second(self) -> float:
        """Users times slots simulated per second of wall time (all seeds)."""
        played = self.slots + self.burn_in
        return self.n_users * played * len(self.seeds) / max(self.seconds, 1e-12)

    def per_user(self, key: str) -> dict[str, float]:
        """The mean over users of ``key`` (cost, delay, power, drops, sent), its mean over
        seeds with a bootstrap interval over the seeds."""

        return interval_of(getattr(self, key).mean(axis=1))

    def to_dict(self) -> dict[str, Any]:
        """What ``users simulate --json`` prints: per user (mean over users) the cost and its
        parts with intervals over seeds, the totals a slot, and a row per distinct system."""
        rows = []
        for t in np.unique(self.types):
            who = self.types == t
            rows.append(
                {
                    "first_user": int(np.flatnonzero(who)[0]),
                    "copies": int(who.sum()),
                    **{k: float(getattr(self, k)[:, who].mean()) for k in _PARTS},
                }
            )
        return {
            "policy": self.policy,
            "n_users": self.n_users,
            "slots": self.slots,
            "burn_in": self.burn_in,
            "seeds": list(self.seeds),
            "lam": self.lam,
            "price": self.price,
            "multiplier": self.multiplier,
            **{f"{k}_per_user": self.per_user(k) for k in _PARTS},
            "total": {k: float(getattr(self, k).sum(axis=1).mean()) for k in _PARTS},
            "users": rows,
            "seconds": self.seconds,
            "user_slots_per_second": self.user_slots_per_second,
        }


_PARTS = ("cost", "delay", "drops", "power", "sent", "arrived")


def rule_for(
    system: MultiUserSystem, policy: str, power_budget: float | None = None
) -> tuple[JointRule, float]:
    """The joint rule of ``policy`` (``index``, ``index:NAME``, ``decompose``, ``joint``) and
    the price of power its cost counts (0 under a budget)."""
    from .exact import solve_decomposed, solve_joint
    from .index import DEFAULT_INDEX, INDEX_POLICIES
    from .rules import at_budget, decomposed_rule, index_rule, joint_rule

    name, _, variant = str(policy).partition(":")
    allowed = ", ".join(["index", *(f"index:{p}" for p in INDEX_POLICIES), "decompose", "joint"])
    if name not in SIM_POLICIES or (variant and name != "index"):
        raise QGreedyUCBError(f"policy={policy!r}: unknown; allowed: {allowed}")
    lam = 0.0 if power_budget is not None else system.lam
    if name == "index":
        if power_budget is not None:  # the index policy at the bound's lambda*
            system, price = at_budget(system, power_budget)
            rule = index_rule(system, variant or DEFAULT_INDEX)
            return replace(rule, multiplier=price), lam
        return index_rule(system, variant or DEFAULT_INDEX), lam
    if name == "decompose":
        answer = solve_decomposed(system, power_budget)
        return replace(decomposed_rule(system, answer), multiplier=answer.multiplier), lam
    answer = solve_joint(system, power_budget)
    return replace(joint_rule(system, np.asarray(answer.policy)), multiplier=answer.multiplier), lam


def _slots(name: str, value: Any, minimum: int) -> int:
    """A count of slots: a whole number from ``minimum`` to :data:`MAX_SLOTS`."""
    if isinstance(value, float) and value.is_integer():
        value = int(value)
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < minimum:
        raise QGreedyUCBError(f"{name}={value!r}: must be a whole number >= {minimum}")
    if value > MAX_SLOTS:
        raise QGreedyUCBError(f"{name}={value:,}: allowed: at most {MAX_SLOTS:,}")
    return int(value)


def _check_run(slots: Any, seeds: Any) -> tuple[int, tuple[int, ...]]:
    slots = _slots("steps", slots, 1)
    seeds = tuple(seeds)
    if not seeds:
        raise QGreedyUCBError("seeds: an empty list; allowed: one seed or more")
    for s in seeds:
        if isinstance(s, bool) or not isinstance(s, int | np.integer) or not 0 <= s < 2**63:
            raise QGreedyUCBError(f"seeds: {s!r}: must be a whole number in 0..2**63-1")
    if len(set(seeds)) != len(seeds):
        raise QGreedyUCBError(f"seeds={list(seeds)}: a seed twice; allowed: distinct seeds")
    return int(slots), tuple(int(s) for s in seeds)


def _seed_task(task: tuple[Plant, JointRule, int, int, int]) -> tuple[np.ndarray, ...]:
    plant, rule, slots, seed, burn_in = task
    return simulate_once(plant, rule, slots, seed, burn_in)


def simulate(
    system: MultiUserSystem,
    policy: str = "index",
    *,
    steps: int = 10_000,
    seeds: Sequence[int] = (0,),
    power_budget: float | None = None,
    burn_in: int = 0,
    workers: int | None = 1,
    backend: str = "local",
    address: str | None = None,
    progress: Callable[[int], None] | None = None,
) -> SimulationResult:
    """Simulate the users under ``policy`` for ``steps`` slots after ``burn_in`` uncounted
    ones from an empty system, once per seed (seeds spread over ``workers`` local processes,
    or Ray tasks with ``backend="ray"``; the numbers do not depend on either).

    Example:
        >>> from qgreedyucb.users import MultiUserSystem
        >>> from qgreedyucb import QueueSystem
        >>> user = QueueSystem(buffer=4, batch=2, max_tx=2, alpha=0.3, overflow="drop")
        >>> system = MultiUserSystem((user,) * 10, capacity=7, lam=0.5)
        >>> r = simulate(system, "index", steps=2000, seeds=(0, 1))
        >>> r.cost.shape
        (2, 10)
    """
    slots, seeds = _check_run(steps, seeds)
    burn_in = _slots("burn_in", burn_in, 0)
    rule, lam = rule_for(system, policy, power_budget)
    plant = plant_of(system)
    tasks = [(plant, rule, slots, s, burn_in) for s in seeds]
    t0 = time.perf_counter()
    results: list[Any] = [None] * len(seeds)
    sizes = [burn_in + slots] * len(tasks)
    for i, out in map_calls(
        _seed_task,
        tasks,
        backend=backend,
        workers=workers,
        address=address,
        progress=progress,
        sizes=sizes,
    ):
        results[i] = out
    return _result(system, plant, rule, results, slots, seeds, lam, burn_in,
                   time.perf_counter() - t0)  # fmt: skip


def _result(
    system: MultiUserSystem,
    plant: Plant,
    rule: JointRule,
    results: list[Any],
    slots: int,
    seeds: tuple[int, ...],
    lam: float,
    burn_in: int,
    seconds: float,
) -> SimulationResult:
    """The seeds' sums as the averages a slot of every user and seed."""
    d, p, lost, sent, arrived = (np.stack([r[k] for r in results]) / slots for k in range(5))
    ty = plant.user_type
    w, kappa = plant.weight[ty][None, :], plant.penalty[ty][None, :]
    name = rule.name if rule.name in ("decompose", "joint") else f"index:{rule.name}"
    return SimulationResult(
        policy=name,
        n_users=system.n_users,
        slots=slots,
        seeds=seeds,
        lam=lam,
        delay=d,
        power=p,
        drops=lost,
        sent=sent,
        arrived=arrived,
        cost=w * (d + kappa * lost) + lam * p,
        seconds=seconds,
        burn_in=burn_in,
        price=rule.price,
        multiplier=rule.multiplier,
        types=ty,
    )


def warm() -> None:
    """Compile the kernel (a tiny run), so that pool workers inherit it."""
    from ..system import QueueSystem

    user = QueueSystem(buffer=2, batch=1, max_tx=1, alpha=0.5, overflow="drop")
    system = MultiUserSystem((user, user), capacity=1, lam=1.0)
    simulate(system, "index:marginal", steps=2, seeds=(0,))


def interval_text_of(cell: dict[str, float]) -> str:
    """``mean [low, high]`` of a per-user cell."""

    return interval_text(cell, "{:.5g}")
