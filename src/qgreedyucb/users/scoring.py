"""Scoring the joint policies of many learners as the exact answers are scored.

A learner's joint policy at a checkpoint is a :class:`~.rules.JointRule` with one row per
user (:func:`per_user`): its tables say what each user asks, its ranks order the packets a
capacity cuts. Without a capacity the users do not interact under a rule, and its cost is
exact at any N, user by user (:func:`exact_by_user`: each distinct table evaluated once on
its user's MDP; the user that time-shares two tables counted in their proportion). Under a
capacity the rule is evaluated exactly on the product chain where it fits
(:data:`PRODUCT_STATES`), else simulated (:func:`simulated`) on common seeds, the same for
every policy it is compared with.
"""

from __future__ import annotations

import hashlib
from dataclasses import fields, replace
from typing import Any

import numpy as np

from ..caches import Latest
from .rules import JointRule, joint_actions
from .simulator import plant_of, simulate_once
from .system import MultiUserSystem

PRODUCT_STATES = 5_000  # the largest product chain a capacity rule is evaluated exactly on
# (its joint actions are allocated state by state in Python: about a second at this size)
SCORE_SEED = 1_000_003  # score seeds: the run's seed plus this (not the run's own arrivals)


def per_user(rule: JointRule) -> JointRule:
    """The rule with one rank row per user (its type's): a learner's rules have one."""
    n = len(rule.user_type)
    return replace(rule, ranks=rule.ranks[rule.user_type], user_type=np.arange(n, dtype=np.int32))


def _parts(system: MultiUserSystem, delay: Any, power: Any, lost: Any, lam: float) -> dict:
    """Per-user averages and their costs ``w (d + kappa l) + lam p``, totals and per user."""
    w = np.asarray(system.weights)
    kappa = np.array([m.drop_penalty for m in system.mdps])
    delay, power, lost = (np.asarray(x, dtype=float) for x in (delay, power, lost))
    cost = w * (delay + kappa * lost) + lam * power
    return {
        "cost": cost,
        "delay": delay,
        "power": power,
        "drops": lost,
        "delay_cost": float((w * (delay + kappa * lost)).sum()),
        "cost_per_user": float(cost.mean()),
    }


def exact_by_user(system: MultiUserSystem, rule: JointRule, lam: float) -> dict[str, Any]:
    """A rule without a capacity, exactly: every user's table evaluated on its MDP."""
    from ..solve import evaluate

    cache: dict[tuple[int, bytes], tuple[float, float, float]] = {}

    def value(n: int, table: np.ndarray) -> tuple[float, float, float]:
        mdp = system.mdps[n]
        a = np.asarray(table[: mdp.n_states], dtype=np.int64)
        key = (id(mdp), a.tobytes())
        if key not in cache:
            pi = np.zeros(mdp.valid.shape)
            pi[np.arange(mdp.n_states), a] = 1.0
            sol = evaluate(mdp, pi, bias=False)
            cache[key] = (float(sol.delay), float(sol.power), float(sol.drops))
        return cache[key]

    N = system.n_users
    out = np.zeros((3, N))
    for n in range(N):
        out[:, n] = value(n, rule.requests[rule.policy_of[n]])
    who, share, other = rule.switch
    if who >= 0:
        out[:, who] = share * np.array(value(who, rule.requests[other])) + (1 - share) * out[:, who]
    return _parts(system, out[0], out[1], out[2], lam)


def exact_on_product(system: MultiUserSystem, rule: JointRule, lam: float) -> dict[str, Any]:
    """A rule under a capacity, exactly on the product chain (small N)."""
    from ..solve import evaluate
    from .exact import _with_drops

    product, lost = system.product_mdp()
    pi = joint_actions(system, rule, product.n_states)
    priced = evaluate(product, pi, bias=False)  # weighted delay and drop cost
    lost_per_slot = float(evaluate(_with_drops(product, lost), pi, bias=False).drops)
    delay_cost = float(priced.delay + priced.drops)
    return {
        "cost": None,  # the product's parts are weighted sums: no per-user split is kept
        "delay_cost": delay_cost,
        "power": float(priced.power),
        "drops": lost_per_slot,
        "cost_per_user": (delay_cost + lam * float(priced.power)) / system.n_users,
    }


def simulated(
    system: MultiUserSystem, rule: JointRule, lam: float, slots: int, seed: int
) -> dict[str, Any]:
    """A rule's averages from ``slots`` simulated slots after ``slots // 10`` uncounted ones
    from seed ``seed + SCORE_SEED``. The same rule on the same system, slots and seed is
    simulated once a process, whatever ``lam`` prices its power at (a learner's joint policy
    often stays put between checkpoints, a run's last checkpoint is its final rule, and the
    reference rule of a seed is every learner's): the latest :data:`SCORES_KEPT` are
    remembered."""
    key = (system, rule_digest(rule), int(slots), int(seed))
    found = _SCORES.get(key)
    if found is None:
        d, p, lost, _, _ = simulate_once(
            _plant(system), rule, slots, seed + SCORE_SEED, slots // 10, report=False
        )
        found = _SCORES.keep(key, (d / slots, p / slots, lost / slots))
    delay, power, lost = found
    return _parts(system, delay, power, lost, lam)


SCORES_KEPT = 256
_SCORES = Latest("users.scoring._SCORES", SCORES_KEPT)
_PLANTS = Latest("users.scoring._PLANTS", 4)


def _plant(system: MultiUserSystem) -> Any:
    """The simulator's arrays of ``system``'s distinct users (every rule runs on them: its
    ranks are read by its own rows), built once for the latest few systems."""
    found = _PLANTS.get(system)
    return _PLANTS.keep(system, plant_of(system)) if found is None else found


def rule_digest(rule: JointRule) -> bytes:
    """A digest of every field of ``rule``: equal digests, equal rules."""
    digest = hashlib.blake2b(digest_size=16)
    for f in fields(rule):
        value = getattr(rule, f.name)
        if isinstance(value, np.ndarray):
            digest.update(f"{f.name}{value.dtype.str}{value.shape}".encode())
            digest.update(np.ascontiguousarray(value).data)
        else:
            digest.update(f"{f.name}={value!r};".encode())
    return digest.digest()


def fits_product(system: MultiUserSystem) -> bool:
    """Whether the product chain is small enough to evaluate a capacity rule on exactly."""
    S, _, _ = system.product_size()
    return S <= PRODUCT_STATES


def score(
    system: MultiUserSystem, rule: JointRule, lam: float, slots: int, seed: int
) -> dict[str, Any]:
    """A joint rule's averages, as exactly as its size allows (see the module text), with
    ``"method"``: ``exact`` or ``simulated``."""
    if rule.capacity < 0:
        return {**exact_by_user(system, rule, lam), "method": "exact"}
    if fits_product(system):
        return {**exact_on_product(system, rule, lam), "method": "exact"}
    return {**simulated(system, rule, lam, slots, seed), "method": "simulated"}


def summary(parts: dict[str, Any]) -> dict[str, float]:
    """The totals of a score (JSON): cost per user, delay cost, power and drops in all."""
    total = {k: float(np.sum(parts[k])) for k in ("power", "drops")}
    return {"cost_per_user": parts["cost_per_user"], "delay_cost": parts["delay_cost"],
            **total, "method": parts.get("method", "")}  # fmt: skip
