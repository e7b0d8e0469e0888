"""The optimal delay-power trade-off (Chen, Chen, Lee, Shroff 2017) and threshold policies.

The optimal curve ``D*(E)`` of problem P1 is decreasing, convex and piecewise linear; its
vertices are deterministic policies, each optimal for P2 on an interval of lambda. We find
them by parametric lambda (dichotomic search, Aneja and Nair 1979): between two known
vertices, solve P2 at the lambda of the segment joining them; a strictly better policy is a
new vertex between them, otherwise the segment lies on the curve. Collinear points are never
added, so the vertices are exactly the corners.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import QGreedyUCBError
from ..mdp import TabularMDP
from .evaluate import evaluate
from .pi import policy_iteration
from .result import Solution


@dataclass(frozen=True)
class ThresholdPoint:
    """A deterministic policy and its point in the delay-power plane.

    Attributes:
        power, delay, drops: its long-run averages (``delay`` is the queueing delay alone,
            as in :class:`Solution`).
        cost: ``delay + drop_penalty * drops``, the curve's vertical axis (P1's objective;
            equal to ``delay`` without a drop penalty).
        policy: (S,) deterministic actions.
    """

    power: float
    delay: float
    drops: float
    cost: float
    policy: tuple[int, ...]

    @classmethod
    def of(cls, sol: Solution) -> ThresholdPoint:
        return cls(sol.power, sol.delay, sol.drops, sol.cost,
                   tuple(int(a) for a in sol.greedy))

    def to_dict(self) -> dict[str, object]:
        return {"power": self.power, "delay": self.delay, "drops": self.drops,
                "cost": self.cost, "policy": list(self.policy)}


@dataclass(frozen=True)
class Vertex(ThresholdPoint):
    """A corner of the optimal delay-power curve (fields of :class:`ThresholdPoint`).

    Attributes:
        lam_min, lam_max: the lambda interval on which this policy is optimal for P2
            (``lam_max = inf`` for the least-power corner).
    """

    lam_min: float = 0.0
    lam_max: float = math.inf

    def to_dict(self) -> dict[str, object]:
        return {**super().to_dict(), "lam_min": self.lam_min,
                "lam_max": None if math.isinf(self.lam_max) else self.lam_max}


def _solve_at(mdp: TabularMDP, lam: float, delay_weight: float = 1.0,
              initial: tuple[int, ...] | None = None) -> Solution:
    start = None if initial is None else np.asarray(initial, dtype=np.int64)
    return policy_iteration(mdp.with_weights(lam, delay_weight), initial=start)


def _end(mdp: TabularMDP, least_delay: bool, tol: float) -> Solution:
    """An end of the curve, tie-broken: the least delay and, among the policies that have
    it, the least power (``least_delay``); or the least power and, among those, the least
    delay. Solving at lam = 0 (or at delay weight 0) alone may return any of the tied
    policies, and a tied one with more delay (power) lies off the curve."""
    from .structure import optimal_action_sets

    model = mdp.with_weights(0.0) if least_delay else mdp.with_weights(1.0, delay_weight=0.0)
    sol = policy_iteration(model)
    keep = optimal_action_sets(model, np.asarray(sol.bias), tol)
    if keep.sum() == mdp.valid.sum():
        return sol
    tied = TabularMDP(valid=keep, next_state=mdp.next_state, next_prob=mdp.next_prob,
                      delay=mdp.delay, power=mdp.power, drops=mdp.drops, lam=1.0,
                      drop_penalty=mdp.drop_penalty, start_state=mdp.start_state,
                      name=mdp.name)
    # among the tied actions, the other objective alone
    second = tied.with_weights(1.0, delay_weight=0.0) if least_delay else tied.with_weights(0.0)
    return policy_iteration(second, initial=np.where(keep[np.arange(mdp.n_states),
                                                          sol.greedy], sol.greedy,
                                                     keep.argmax(axis=1)))


def tradeoff_curve(mdp: TabularMDP, *, tol: float = 1e-9, max_vertices: int = 10_000
                   ) -> list[Vertex]:
    """Vertices of the optimal delay-power curve, from least delay to least power.

    Args:
        mdp: the system (its own ``lam`` is ignored).
        tol: relative tolerance below which a point counts as on a segment.
        max_vertices: safety limit on the number of corners.

    Returns:
        Vertices sorted by decreasing power (increasing delay). Consecutive vertices' lambda
        intervals meet at the slope of the segment between them.
    """
    def point(sol: Solution) -> ThresholdPoint:
        return ThresholdPoint.of(evaluate(mdp, sol.greedy))  # on the original weights

    # Ends: least delay (lam = 0) and least power (lam = inf, i.e. delay weight 0). Each may
    # be one of several tied policies; a spurious end is removed below. Inside, a solve at
    # lambda keeps delay weight 1, so its delay and power are the original ones, and it starts
    # from the policy of the segment's more-power end (a near-optimal start: policy iteration
    # then takes a few iterations instead of about twenty).
    first = point(_end(mdp, least_delay=True, tol=tol))
    last = point(_end(mdp, least_delay=False, tol=tol))
    if abs(first.power - last.power) <= tol * max(1.0, abs(first.power)):
        corners = [first]
    else:
        result = [first]
        segments = [(first, last)]
        while segments:
            left, right = segments.pop()
            lam = _slope(left, right)
            cand = ThresholdPoint.of(_solve_at(mdp, lam, initial=left.policy))
            line = left.cost + lam * left.power
            value = cand.cost + lam * cand.power
            # A candidate between the ends has more power than the right end and less than
            # the left: one that rounding puts (almost) on an end's power would give a
            # negative or infinite slope (it happened with -2e14): the segment is the curve.
            distinct = cand.power not in (left.power, right.power) and all(
                0.0 <= s < math.inf for s in (_slope(left, cand), _slope(cand, right))
            ) if left.power > cand.power > right.power else False
            if value < line - tol * max(1.0, abs(line)) and distinct:
                segments.append((cand, right))
                segments.append((left, cand))  # popped first: corners come out in order
            else:
                result.append(right)
            if len(result) > max_vertices:
                raise RuntimeError(f"tradeoff_curve: more than max_vertices={max_vertices}")
        corners = result
    corners = _lower_hull(corners, tol)
    vertices = []
    for i, c in enumerate(corners):
        lam_min = 0.0 if i == 0 else _slope(corners[i - 1], c)
        lam_max = math.inf if i == len(corners) - 1 else _slope(c, corners[i + 1])
        vertices.append(Vertex(c.power, c.delay, c.drops, c.cost, c.policy, lam_min, lam_max))
    return vertices


def _slope(a: ThresholdPoint, b: ThresholdPoint) -> float:
    """Lambda at which corners a (more power) and b (less power) tie: (D_b - D_a)/(E_a - E_b)."""
    return (b.cost - a.cost) / (a.power - b.power)


def _lower_hull(points: list[ThresholdPoint], tol: float) -> list[ThresholdPoint]:
    """Keep the corners of the lower-left convex hull (sorted by decreasing power).

    Removes a tied end (same cost with more power, or same power with more cost) and any
    point on or above the segment of its neighbours.
    """
    hull: list[ThresholdPoint] = []
    for p in points:
        while hull and p.cost <= hull[-1].cost + tol * max(1.0, abs(p.cost)):
            hull.pop()  # p has less power and no more cost: it dominates
        while len(hull) >= 2:
            a, b = hull[-2], hull[-1]
            # b is kept only if it lies strictly below the segment a-p.
            t = (a.power - b.power) / (a.power - p.power)
            on_line = a.cost + t * (p.cost - a.cost)
            if b.cost < on_line - tol * max(1.0, abs(on_line)):
                break
            hull.pop()
        hull.append(p)
    return hull


def count_threshold_policies(mdp: TabularMDP) -> int:
    """How many monotone deterministic policies :func:`threshold_policies` would list."""
    S, _A = mdp.valid.shape
    ways = mdp.valid[0].astype(object) * 1
    for s in range(1, S):
        cum = np.cumsum(ways)
        ways = np.where(mdp.valid[s], cum, 0)
    return int(sum(ways))


def threshold_policies(mdp: TabularMDP, *, limit: int = 200_000) -> list[ThresholdPoint]:
    """Every deterministic policy with ``c(q)`` valid and nondecreasing in ``q``, evaluated.

    Args:
        mdp: the system.
        limit: refuse (ValueError) when there are more policies than this.

    Returns:
        One :class:`ThresholdPoint` per policy, in lexicographic order of the policy.
    """
    count = count_threshold_policies(mdp)
    if count > limit:
        raise QGreedyUCBError(
            f"limit={limit}: this system has {count} threshold (monotone) policies, more "
            "than the limit; use a smaller system or raise the limit")
    S = mdp.n_states
    options = [mdp.valid_actions(s) for s in range(S)]
    points: list[ThresholdPoint] = []
    policy = np.zeros(S, dtype=np.int64)

    def extend(s: int, floor: int) -> None:
        if s == S:
            points.append(ThresholdPoint.of(evaluate(mdp, policy)))
            return
        for a in options[s]:
            if a >= floor:
                policy[s] = a
                extend(s + 1, int(a))

    extend(0, 0)
    return points
