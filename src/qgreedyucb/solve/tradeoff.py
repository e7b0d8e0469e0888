"""The optimal delay-power trade-off (Chen, Chen, Lee, Shroff 2017) and threshold policies.

The optimal curve ``D*(E)`` of problem P1 is decreasing, convex and piecewise linear; its
vertices are deterministic policies, each optimal for P2 on an interval of lambda. Two ways
to find them (``tradeoff_curve(method=...)``; the default ``"auto"`` walks where states have
at most :data:`WALK_ACTIONS` valid actions on average and searches where they have more):

- the corner walk (Chen, Chen, Lee, Shroff 2017): from the least-delay corner, a
  policy's Q-values are linear in lambda, so the lambda at which some state's other action
  ties with the current one is found exactly from the policy's delay and power biases; the
  tied states switch and the walk goes on to the least-power corner. A switch changes one
  row of the policy's Poisson system: one triangular solve (Woodbury) per step, a new sparse
  LU every 40 switched states;
- parametric lambda by dichotomic search (Aneja and Nair 1979): between two known vertices,
  solve P2 at the lambda of the segment joining them; a strictly better policy (by more than
  ``tol``, relative) is a new vertex between them, otherwise the segment lies on the curve.
  Policy iteration starts from the more-power vertex and its biases (kept from its own
  solve), so a segment on the curve costs one improvement step and no linear solve.

Collinear points are never kept, so the vertices are the corners. The search stops at
improvements below ``tol``; the walk is exact and can keep corners closer together than that
(about 5% more corners at B = 100, each within 1e-8 of the search's curve).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, replace

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp

from ..errors import QGreedyUCBError, QGreedyUCBWarning
from ..mdp import TabularMDP, checked_mdp
from .check import check_p1
from .evaluate import evaluate, long_run_averages
from .graph import closed_classes
from .kernels import SuccessorGroups, all_reach, improvement, next_switch, settle
from .lp import mixing_root
from .pi import policy_iteration
from .poisson import PoissonFactors, Singular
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
        """The point of a solved policy."""
        return cls(sol.power, sol.delay, sol.drops, sol.cost, tuple(int(a) for a in sol.greedy))

    def to_dict(self) -> dict[str, object]:
        """The point as JSON holds it."""
        return {
            "power": self.power,
            "delay": self.delay,
            "drops": self.drops,
            "cost": self.cost,
            "policy": list(self.policy),
        }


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
        """The vertex as JSON holds it, with its range of lambda."""
        return {
            **super().to_dict(),
            "lam_min": self.lam_min,
            "lam_max": None if math.isinf(self.lam_max) else self.lam_max,
        }


def _solve_at(
    mdp: TabularMDP, lam: float, delay_weight: float = 1.0, initial: tuple[int, ...] | None = None
) -> Solution:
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
    if sol.bias is None:  # not communicating (the LP's answer from the start): no tie-break
        return sol
    keep = optimal_action_sets(model, np.asarray(sol.bias), tol)
    if keep.sum() == mdp.valid.sum():
        return sol
    tied = TabularMDP(
        valid=keep,
        next_state=mdp.next_state,
        next_prob=mdp.next_prob,
        delay=mdp.delay,
        power=mdp.power,
        drops=mdp.drops,
        lam=1.0,
        drop_penalty=mdp.drop_penalty,
        start_state=mdp.start_state,
        name=mdp.name,
    )
    # among the tied actions, the other objective alone
    second = tied.with_weights(1.0, delay_weight=0.0) if least_delay else tied.with_weights(0.0)
    broken = policy_iteration(
        second,
        initial=np.where(
            keep[np.arange(mdp.n_states), sol.greedy], sol.greedy, keep.argmax(axis=1)
        ),
    )
    # ``tol`` is relative to the biases, which can dwarf the gain: near the least power of a
    # slowly draining queue, policies 1.5e-8 apart in power passed as tied, and the end was
    # not the least power. A tie-break never gives up the end's own objective.
    first = evaluate(model, broken.greedy, bias=False).gain
    return sol if first < sol.gain - TIE * max(1.0, abs(sol.gain)) else broken


TIE = 1e-12  # how much of an end's own objective (relative) its tie-break may give up


# "auto" walks when states have at most this many valid actions on average: the walk's steps
# grow with the pairs (a state steps through its actions), the search's solves with the
# corners only (measured at B = 1,000, M = 5, one core: walk 2.0 s, search 3.2 s at C = 5;
# 4.2 s and 3.6 s at C = 8; 16.7 s and 4.8 s at C = 20)
WALK_ACTIONS = 8


class _FastPathFailed(Exception):
    """The corner walk, or the search's light solver (:class:`_Lean`), met a case it does
    not handle (several recurrent classes, a singular Poisson system, an end that disagrees):
    the dichotomic search, or :func:`policy_iteration`, takes over."""


def _costs(mdp: TabularMDP) -> np.ndarray:
    """(S, A, 3): each pair's delay, expected drops and power, the three costs whose gains
    and biases the walk and the search solve together."""
    return np.stack(
        [np.broadcast_to(mdp.delay[:, None], mdp.valid.shape), mdp.expected_drops(), mdp.power],
        axis=2,
    )


def _gains_biases(x: np.ndarray, reference: int) -> tuple[np.ndarray, np.ndarray]:
    """(3,) gains and (3, S) biases from an (S, 3) Poisson solution (``g`` in the
    reference's row)."""
    if not np.all(np.isfinite(x)):
        raise _FastPathFailed("non-finite bias")
    gains = x[reference].copy()
    bias = x.copy()
    bias[reference] = 0.0
    return gains, bias.T


class _Poisson:
    """The unichain Poisson system ``g + h = c + P h`` (``h[reference] = 0``) of a policy for
    three costs at once (delay, drops, power), kept up to date as states switch actions.

    One sparse LU of a base policy's matrix; a switch changes one row, so the current matrix
    is the base plus a low-rank term, solved by the Woodbury identity with one triangular
    solve per switched state. After ``refactor`` switched states the current policy becomes
    the base (a new LU). :meth:`stationary` gives the current policy's stationary law the
    same way, from the transposed system (one transposed solve a changed row)."""

    def __init__(
        self, mdp: TabularMDP, policy: np.ndarray, reference: int, refactor: int = 40
    ) -> None:
        self.mdp, self.ref, self.refactor = mdp, reference, refactor
        self.costs = _costs(mdp)
        self.factors = PoissonFactors(mdp, reference)
        K = mdp.next_state.shape[2]
        # the base LU's solutions for the switched rows (by columns: z[:, :k] is contiguous)
        self.z = np.zeros((mdp.n_states, refactor), order="F")
        self.d_cols = np.zeros((refactor, 2 * K), dtype=np.int64)  # row changes, padded
        self.d_vals = np.zeros((refactor, 2 * K))
        self.d_cost = np.zeros((refactor, 3))
        # the base LU's transposed solutions for the row changes, and each column's state
        self.w = np.zeros((mdp.n_states, refactor), order="F")
        self.col_state = np.zeros(refactor, dtype=np.int64)
        self._factor(np.asarray(policy, dtype=np.int64).copy())

    def _factor(self, policy: np.ndarray) -> None:
        try:
            self.lu = self.factors.factor(policy)
        except Singular as exc:
            raise _FastPathFailed(str(exc)) from None
        self.base = policy.copy()
        self.current = policy.copy()
        self.x0 = self.lu.solve(self.costs[np.arange(self.mdp.n_states), policy])
        self.index = np.full(self.mdp.n_states, -1, dtype=np.int64)  # state -> column of z
        self.k = 0
        self.pi0: np.ndarray | None = None  # the base's stationary law, when first asked
        self.stale = np.zeros(self.refactor, dtype=bool)  # w's columns whose row moved
        self.capacitance: tuple[np.ndarray, np.ndarray] | None = None  # its LU, when k > 0

    def _rows(self, states: np.ndarray, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(n, K) the rows' parts that the actions set: ``-p`` at their successors (0 at
        the reference and at impossible ones)."""
        prob, succ = self.mdp.next_prob[states, actions], self.mdp.next_state[states, actions]
        keep = (prob > 0) & (succ != self.ref)
        return np.where(keep, succ, 0), np.where(keep, -prob, 0.0)

    def solve(self, policy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(3,) gains and (3, S) biases of ``policy``."""
        changed = np.flatnonzero(policy != self.current)
        fresh = changed[self.index[changed] < 0]
        if self.k + len(fresh) > self.refactor:
            self._factor(np.asarray(policy, dtype=np.int64).copy())
            return self._result(self.x0)
        if fresh.size:
            unit = np.zeros((self.mdp.n_states, len(fresh)))
            unit[fresh, np.arange(len(fresh))] = 1.0
            self.index[fresh] = self.k + np.arange(len(fresh))
            self.col_state[self.k : self.k + len(fresh)] = fresh
            self.z[:, self.k : self.k + len(fresh)] = self.lu.solve(unit)
            self.k += len(fresh)
        if changed.size:
            i, new, old = self.index[changed], policy[changed], self.base[changed]
            self.stale[i] = True
            new_c, new_v = self._rows(changed, new)
            old_c, old_v = self._rows(changed, old)
            self.d_cols[i] = np.hstack([new_c, old_c])
            self.d_vals[i] = np.hstack([new_v, -old_v])
            self.d_cost[i] = self.costs[changed, new] - self.costs[changed, old]
        self.current = np.asarray(policy, dtype=np.int64).copy()
        k = self.k
        if k == 0:
            return self._result(self.x0)
        z, cols, vals, d_cost = self.z[:, :k], self.d_cols[:k], self.d_vals[:k], self.d_cost[:k]
        dz = np.einsum("ij,ijl->il", vals, z[cols])
        dy = np.einsum("ij,ijm->im", vals, self.x0[cols] + z[cols] @ d_cost)
        capacitance = np.eye(k) + dz
        lu, piv, info = sla.lapack.dgetrf(capacitance)
        rcond = sla.lapack.dgecon(lu, np.abs(capacitance).sum(axis=0).max())[0] if info == 0 else 0
        # singular, or but for rounding (a pivot far below the identity's 1 is singular too,
        # however well conditioned the matrix: 1x1 is): the current policy may have several
        # recurrent classes, which the new LU tells (Singular)
        if not (rcond > 1e-12 and np.abs(np.diag(lu)).min() > 1e-10):
            self._factor(self.current)
            return self._result(self.x0)
        self.capacitance = (lu, piv)
        w = sla.lapack.dgetrs(lu, piv, dy)[0]
        return self._result(self.x0 + z @ (d_cost - w))

    def stationary(self) -> np.ndarray:
        """(S,) the stationary law of the policy last solved: the base's, corrected by the
        Woodbury identity on the transposed system (whose capacitance is the transpose of
        :meth:`solve`'s)."""
        if self.pi0 is None:
            self.pi0 = self.lu.stationary()
        k = self.k
        if k == 0 or self.capacitance is None:
            return self.pi0
        stale = np.flatnonzero(self.stale[:k])
        if stale.size:  # w_i = A0^-T d_i, d_i the i-th row change
            rows = np.zeros((self.mdp.n_states, stale.size))
            np.add.at(
                rows, (self.d_cols[stale], np.arange(stale.size)[:, None]), self.d_vals[stale]
            )
            self.w[:, stale] = self.lu.solve_transposed(rows)
            self.stale[stale] = False
        lu, piv = self.capacitance
        y = sla.lapack.dgetrs(lu, piv, self.pi0[self.col_state[:k]], trans=1)[0]
        return self.pi0 - self.w[:, :k] @ y

    def _result(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return _gains_biases(x, self.ref)


def _narrow(next_state: np.ndarray) -> np.ndarray:
    """The successors as 32-bit indices where they fit: the compiled passes over the pairs
    read a quarter less memory (at B = 10,000, C = 50 the pairs' arrays exceed the cache)."""
    return (
        next_state.astype(np.int32) if next_state.size and next_state.max() < 2**31 else next_state
    )


def _as_tuples(points: list[ThresholdPoint]) -> list[ThresholdPoint]:
    """The walk and the search keep policies as arrays while they go; the corners hold
    tuples."""
    return [replace(p, policy=tuple(np.asarray(p.policy).tolist())) for p in points]


def _next_switch(
    mdp: TabularMDP,
    policy: np.ndarray,
    bias: np.ndarray,
    cost_pair: np.ndarray,
    lam: float,
    tol: float,
    next_state: np.ndarray,
) -> tuple[np.ndarray, float] | None:
    """The walk's next step from ``policy`` at ``lam``: the least lambda above which some
    state's other action ties with its own (exact, from the policy's delay, drop and power
    biases; :func:`.kernels.next_switch`), and the policy with the tied states switched;
    None at the least-power end. ``next_state``: the MDP's, as :func:`_narrow` keeps it."""
    h_cost = bias[0] + mdp.drop_penalty * bias[1]
    args = (mdp.power, mdp.valid, next_state, mdp.next_prob)
    nxt, pick, behind = next_switch(policy, h_cost, bias[2], cost_pair, *args, lam, tol)
    # a crossing below the current lambda means the policy was not optimal there
    if behind:
        raise _FastPathFailed("a crossing below the current lambda")
    if not math.isfinite(nxt):
        return None
    # the switches at nxt: every (s, a) whose crossing ties with it; in a state, the
    # action whose power-to-go falls fastest (the one optimal just above nxt)
    return np.where(pick >= 0, pick, policy), nxt


def _walk(
    mdp: TabularMDP, first: ThresholdPoint, tol: float, max_vertices: int
) -> list[ThresholdPoint]:
    """The corners from least delay to least power by a parametric walk (Chen, Chen, Lee,
    Shroff 2017): a corner's policy stays optimal while lambda grows until some state's
    other action ties with it; that lambda is found exactly from the policy's delay and
    power biases (Q-values are linear in lambda), the tied states switch, and the new policy
    is the next corner (or the same point, when the switch is in a state the policy visits
    finitely often)."""
    policy = np.asarray(first.policy, dtype=np.int64)
    dp = mdp.drop_penalty
    expected_drops = mdp.expected_drops()
    cost_pair = mdp.delay[:, None] + dp * expected_drops  # the cost axis, per pair
    corners: list[ThresholdPoint] = []
    lam = 0.0
    system = _Poisson(mdp, policy, mdp.start_state)
    next_state = _narrow(mdp.next_state)
    # a switch in a state the policy visits finitely often moves no point: steps outnumber
    # corners, about 3 to 1 on the paper's systems (C = 5), about 40 to 1 with C = 50 (each
    # such state steps down through its actions one by one)
    seen = {hash(policy.tobytes())}
    for _ in range(10 * max_vertices + mdp.n_pairs):
        gains, bias = system.solve(policy)
        delay, drops, power = (float(g) for g in gains)
        point = ThresholdPoint(power, delay, drops, delay + dp * drops, policy)  # type: ignore[arg-type]
        if (
            corners
            and abs(corners[-1].power - power) <= tol * max(1.0, abs(power))
            and abs(corners[-1].cost - point.cost) <= tol * max(1.0, abs(point.cost))
        ):
            corners[-1] = point  # the same point: keep the latest policy
        else:
            corners.append(point)
            if len(corners) > max_vertices:
                break
        switched = _next_switch(mdp, policy, bias, cost_pair, lam, tol, next_state)
        if switched is None:
            return _as_tuples(corners)
        if np.array_equal(switched[0], policy):
            # no state switches at the tie found: the policy's biases do not say where it
            # goes (several recurrent classes, e.g. a full buffer kept full by sending
            # nothing once every action is allowed); the search handles it
            raise _FastPathFailed("the walk made no progress")
        policy, lam = switched
        # a policy met again: rounding in the biases of a nearly tied system made the walk
        # go round (it never does in exact arithmetic, where each policy holds an interval)
        key = hash(policy.tobytes())
        if key in seen:
            raise _FastPathFailed(f"the walk came back to a policy at lambda={lam:.6g}")
        seen.add(key)
    raise _FastPathFailed(f"the walk took more steps than max_vertices={max_vertices} allows")


MAX_ITER = 1000  # policy iteration's steps at one lambda of the search (policy_iteration's)
LIGHT = 1e-12  # stationary mass, relative to the largest, below which a state is swept
SETTLES = 8  # a solve's sweeps over the states its policy leaves (:func:`.settle.settle`)


class _Lean:
    """Policy iteration on the family ``delay + drop cost + lam * power`` for the dichotomic
    search, lighter than :func:`policy_iteration` on a re-weighted MDP: no new MDP per lambda;
    one Poisson system for the three costs at once, so a policy's bias at any lambda, and its
    delay, drops and power (the gains), come from one evaluation (one sparse LU kept and
    updated by the Woodbury identity as the policy's rows change, :class:`_Poisson`); a
    corner's evaluation is kept for the solves that start from it. Where only states of no
    visible stationary mass improve, their biases are swept first (:func:`.kernels.settle`),
    and the policy the sweeps give is evaluated and tested as any other. A policy with several
    recurrent classes (or a singular system) ends it: the search falls back to
    :func:`policy_iteration` (:class:`_FastPathFailed`)."""

    def __init__(self, mdp: TabularMDP, tol: float = 1e-10) -> None:
        self.mdp, self.tol = mdp, tol
        self.rows = np.arange(mdp.n_states)
        self.poisson: _Poisson | None = None  # one LU, updated by Woodbury (the walk's)
        self.next_state = _narrow(mdp.next_state)
        self.groups = SuccessorGroups(mdp.next_state, mdp.next_prob, mdp.valid)
        # inf on invalid pairs, so an improvement step needs no mask
        costs = _costs(mdp)
        self.cost_axis = np.where(
            mdp.valid, costs[:, :, 0] + mdp.drop_penalty * costs[:, :, 1], np.inf
        )

    def evaluate(self, policy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(3,) gains (delay, drops, power) and (3, S) biases (``h[start] = 0``)."""
        mdp = self.mdp
        if not all_reach(self.next_state, mdp.next_prob, policy, mdp.start_state):
            S, K = mdp.n_states, mdp.next_state.shape[2]
            P = sp.csr_matrix(
                (
                    mdp.next_prob[self.rows, policy].ravel(),
                    mdp.next_state[self.rows, policy].ravel(),
                    np.arange(0, S * K + 1, K),
                ),
                shape=(S, S),
            )
            P.sum_duplicates()  # two outcomes into one state (a full buffer): csgraph needs one
            P.eliminate_zeros()
            if len(closed_classes(P)) > 1:
                raise _FastPathFailed("several recurrent classes")
        if self.poisson is None:
            self.poisson = _Poisson(mdp, policy, mdp.start_state)
        gains, bias = self.poisson.solve(policy)
        # the states whose stationary mass no figure can see (those the policy leaves, and
        # a large queue's far states, 1e-100 and below) are left to the sweeps
        mass = self.poisson.stationary()
        self.heavy = mass > LIGHT * mass.max()
        return gains, bias

    def point(self, policy: np.ndarray, gains: np.ndarray) -> ThresholdPoint:
        """The point of ``policy`` (kept as an array while the search goes; see
        :func:`_as_tuples`)."""
        delay, drops, power = (float(g) for g in gains)
        return ThresholdPoint(power, delay, drops, delay + self.mdp.drop_penalty * drops, policy)  # type: ignore[arg-type]

    def solve(
        self, lam: float, policy: np.ndarray, bias: np.ndarray, value: float
    ) -> tuple[np.ndarray, np.ndarray | None, np.ndarray]:
        """Policy iteration at ``lam`` from ``policy`` with its (3, S) ``bias`` and its
        ``value`` at ``lam`` (delay + drop cost + lam * power): the optimal policy, its gains
        (None when ``policy`` itself is optimal) and its bias. The improvement test is
        :func:`policy_iteration`'s (keep the action unless another is better by more than
        ``tol``, relative). Should a policy come back (rounding in the biases of a large,
        slowly mixing chain can make iterations cycle among policies of the same value), or
        should it take :data:`MAX_ITER` iterations (a warning), the answer is the policy of
        least value seen, the latest among equal values (within 1e-12, relative)."""
        mdp = self.mdp
        succ = (self.next_state, mdp.next_prob)
        step = self.cost_axis + lam * mdp.power
        gains: np.ndarray | None = None
        best = (value, policy, gains, bias)
        seen = {policy.tobytes()}
        settles = SETTLES
        for _ in range(MAX_ITER):
            h = bias[0] + mdp.drop_penalty * bias[1] + lam * bias[2]
            improve, better = improvement(step, self.groups, h, policy, self.tol)
            if not improve.any():
                return policy, gains, bias
            if settles and gains is not None and not improve[self.heavy].any():
                # only states the policy leaves (or visits too rarely for any figure to
                # see) improve: their biases by sweeps (a proposal, evaluated and tested
                # below as any other step)
                settles -= 1
                h = settle(step, *succ, value, h, self.heavy)
                improve, better = improvement(step, self.groups, h, policy, self.tol)
            policy = np.where(improve, better, policy)
            key = policy.tobytes()
            if key in seen:
                return best[1], best[2], best[3]
            seen.add(key)
            gains, bias = self.evaluate(policy)
            value = float(gains[0] + mdp.drop_penalty * gains[1] + lam * gains[2])
            # among equal values the latest: its states off the recurrent class have moved
            # on (a solve that stops at the limit hands that progress to the next)
            if value <= best[0] + 1e-12 * (1.0 + abs(best[0])):
                best = (min(value, best[0]), policy, gains, bias)
        # as policy_iteration at its max_iter (where this solve would otherwise fall back
        # to and run as long again)
        warnings.warn(
            f"tradeoff_curve: policy iteration at lam={lam:.6g} stopped after "
            f"{MAX_ITER} iterations before the policy was stable; the corner there "
            "is the policy of least value it found",
            QGreedyUCBWarning,
            stacklevel=4,
        )
        return best[1], best[2], best[3]


def _light_solver(mdp: TabularMDP, first: ThresholdPoint) -> tuple[_Lean | None, np.ndarray | None]:
    """The light solver and ``first``'s biases, or (None, None) where ``first`` has several
    recurrent classes (every solve then uses :func:`policy_iteration`)."""
    try:
        lean = _Lean(mdp)
        return lean, lean.evaluate(np.asarray(first.policy, dtype=np.int64))[1]
    except _FastPathFailed:
        return None, None


def _split(
    mdp: TabularMDP,
    lean: _Lean | None,
    left: ThresholdPoint,
    left_bias: np.ndarray | None,
    right: ThresholdPoint,
    tol: float,
) -> tuple[ThresholdPoint, np.ndarray | None, bool]:
    """One step of the dichotomic search on the segment from ``left`` (more power) to
    ``right``: policy iteration at the segment's lambda from ``left``. Returns the candidate,
    its biases (None where unknown) and whether it is a new corner strictly below the
    segment (otherwise the segment lies on the curve)."""
    lam = _slope(left, right)
    cand, cand_bias = None, None
    if lean is not None and left_bias is not None:
        try:
            policy, gains, cand_bias = lean.solve(
                lam,
                np.asarray(left.policy, dtype=np.int64),
                left_bias,
                left.cost + lam * left.power,
            )
            cand = left if gains is None else lean.point(policy, gains)
        except _FastPathFailed:
            cand, cand_bias = None, None
    if cand is None:
        cand = ThresholdPoint.of(_solve_at(mdp, lam, initial=left.policy))
        if lean is not None:  # the segments from cand go back to the light solver
            try:
                cand_bias = lean.evaluate(np.asarray(cand.policy, dtype=np.int64))[1]
            except _FastPathFailed:
                cand_bias = None
    line = left.cost + lam * left.power
    value = cand.cost + lam * cand.power
    # A candidate between the ends has more power than the right end and less than the
    # left: one that rounding puts (almost) on an end's power would give a negative or
    # infinite slope (it happened with -2e14): the segment is the curve.
    distinct = (
        cand.power not in (left.power, right.power)
        and all(0.0 <= s < math.inf for s in (_slope(left, cand), _slope(cand, right)))
        if left.power > cand.power > right.power
        else False
    )
    return cand, cand_bias, bool(value < line - tol * max(1.0, abs(line)) and distinct)


def _search(
    mdp: TabularMDP, first: ThresholdPoint, last: ThresholdPoint, tol: float, max_vertices: int
) -> list[ThresholdPoint]:
    """The corners from ``first`` to ``last`` by dichotomic search (Aneja and Nair 1979): at
    the lambda of a segment, policy iteration from the segment's more-power end; a strictly
    better policy is a new corner between them, otherwise the segment is on the curve. Solved
    by :class:`_Lean`, or by :func:`policy_iteration` where that stops."""
    lean, first_bias = _light_solver(mdp, first)
    result = [first]
    segments = [(first, first_bias, last)]
    while segments:
        left, left_bias, right = segments.pop()
        cand, cand_bias, new = _split(mdp, lean, left, left_bias, right, tol)
        if new:
            segments.append((cand, cand_bias, right))
            segments.append((left, left_bias, cand))  # popped first: corners come out in order
        else:
            result.append(right)
        if len(result) > max_vertices:
            raise RuntimeError(f"tradeoff_curve: more than max_vertices={max_vertices}")
    return _as_tuples(result)


def tradeoff_curve(
    mdp: TabularMDP, *, tol: float = 1e-9, max_vertices: int = 100_000, method: str = "auto"
) -> list[Vertex]:
    """Vertices of the optimal delay-power curve, from least delay to least power.

    Args:
        mdp: the system (its own ``lam`` is ignored).
        tol: relative tolerance below which a point counts as on a segment.
        max_vertices: safety limit on the number of corners.
        method: ``"walk"``: from the least-delay end, the exact lambda at which the next
            state changes its action (:func:`_walk`; a case it does not handle, such as a
            policy with several recurrent classes on the way, falls back to the search);
            ``"dichotomic"``: the search between known corners, about three
            policy evaluations a corner; ``"auto"`` (default): the walk where states
            have at most :data:`WALK_ACTIONS` valid actions on average, else the search.

    Returns:
        Vertices sorted by decreasing power (increasing delay). Consecutive vertices' lambda
        intervals meet at the slope of the segment between them.
    """
    mdp = checked_mdp(mdp)
    # Ends: least delay (lam = 0) and least power (lam = inf, i.e. delay weight 0). Each may
    # be one of several tied policies; a spurious end is removed below. Inside, a solve at
    # lambda keeps delay weight 1, so its delay and power are the original ones, and it starts
    # from the policy of the segment's more-power end (a near-optimal start: policy iteration
    # then takes a few iterations instead of about twenty).
    if method not in ("auto", "walk", "dichotomic"):
        raise QGreedyUCBError(f"method={method!r}: allowed: 'auto', 'walk', 'dichotomic'")
    if method == "auto":
        method = "walk" if mdp.n_pairs <= WALK_ACTIONS * mdp.n_states else "dichotomic"
    first, last = _ends(mdp, tol)
    walked = None
    if method == "walk" and abs(first.power - last.power) > tol * max(1.0, abs(first.power)):
        try:
            walked = _walk(mdp, first, tol, max_vertices)
            end = walked[-1]
            if abs(end.power - last.power) > 1e-7 * max(1.0, abs(last.power)) or abs(
                end.cost - last.cost
            ) > 1e-7 * max(1.0, abs(last.cost)):
                # (the walk stops where no switch saves power beyond ``tol``; corners closer
                # than that in power can still differ in delay: at B = 6,000, C = 5 it
                # stopped 2.5e-9 of power and 0.25 of delay short of the end)
                raise _FastPathFailed("the walk ended away from the least-power end")
        except _FastPathFailed:
            walked = None
    if walked is not None:
        corners = walked
    elif abs(first.power - last.power) <= tol * max(1.0, abs(first.power)):
        corners = [first]
    else:
        corners = _search(mdp, first, last, tol, max_vertices)
    corners = _lower_hull(corners, tol)
    vertices = []
    for i, c in enumerate(corners):
        lam_min = 0.0 if i == 0 else _slope(corners[i - 1], c)
        lam_max = math.inf if i == len(corners) - 1 else _slope(c, corners[i + 1])
        vertices.append(Vertex(c.power, c.delay, c.drops, c.cost, c.policy, lam_min, lam_max))
    return vertices


def _ends(mdp: TabularMDP, tol: float) -> tuple[ThresholdPoint, ThresholdPoint]:
    """The least-delay and the least-power corners, scored on the original weights."""
    return tuple(
        ThresholdPoint.of(evaluate(mdp, _end(mdp, least_delay=end, tol=tol).greedy))
        for end in (True, False)
    )  # type: ignore[return-value]


def _bracket(
    mdp: TabularMDP, budget: float, tol: float
) -> tuple[ThresholdPoint, ThresholdPoint | None]:
    """The two adjacent corners of the curve around ``budget``: ``left`` with power > budget
    and ``right`` with power <= budget (a budget at or below the least power gives the last
    segment); ``right`` is None when the budget does not bind. The dichotomic search of
    :func:`_search`, kept to the segment that holds ``budget``."""
    first, last = _ends(mdp, tol)
    if budget >= first.power:
        return first, None
    lean, left_bias = _light_solver(mdp, first)
    left, right = first, last
    for _ in range(MAX_ITER):
        cand, cand_bias, new = _split(mdp, lean, left, left_bias, right, tol)
        if not new:
            break
        if cand.power > budget:
            left, left_bias = cand, cand_bias
        else:
            right = cand
    # the search's figures come from its own solves; the answer's come from evaluate
    return tuple(
        ThresholdPoint.of(evaluate(mdp, np.asarray(c.policy), bias=False)) for c in (left, right)
    )  # type: ignore[return-value]


def constrained_optimum(mdp: TabularMDP, power_budget: float, *, tol: float = 1e-9) -> Solution:
    """Problem P1 from the trade-off curve: the corners around ``power_budget``, mixed in one
    state (method ``"tradeoff"``).

    The two corners ``left`` (power >= E) and ``right`` (power < E) are both optimal for P2 at
    the slope lambda* of the segment between them. Their actions are first put on the
    optimality equation's action sets at lambda* (policy iteration from ``left``): on a
    policy's recurrent states they are there already, so neither point moves. Every policy
    made of those actions is then optimal at lambda*, so its point lies on the segment.
    Switching ``left``'s states to ``right``'s one at a time walks from one end of the
    segment to the other; bisection finds the switch that crosses E, and that one state is
    mixed so that the power is exactly E (root finding on the exact evaluation).

    Args:
        mdp: the system (its ``lam`` is ignored).
        power_budget: E, at least the least power (:func:`.lp.least_power`).
        tol: the curve's tolerance (:func:`tradeoff_curve`) and the ties' at lambda*.

    Returns:
        A :class:`Solution` whose ``multiplier`` is lambda* (0 when the budget does not bind).
    """
    mdp = checked_mdp(mdp)
    budget = float(power_budget)
    left, right = _bracket(mdp, budget, tol)
    if right is None:
        return evaluate(
            mdp,
            np.asarray(left.policy),
            method="tradeoff",
            multiplier=0.0,
            message="the trade-off curve's least-delay corner (the budget does not bind)",
        )
    budget = max(budget, right.power)
    left, right, lam, a, b = _tied_ends(mdp, left, right, budget, tol)
    differ = np.flatnonzero(a != b)
    if differ.size == 0:  # cannot be for two distinct corners; evaluated, so checked
        return evaluate(mdp, a, method="tradeoff", multiplier=lam)
    s, mixed = _crossing(mdp, a, b, differ, budget)
    sol = evaluate(
        mdp,
        mixed,
        method="tradeoff",
        multiplier=lam,
        message=f"the trade-off curve's corners around E (lambda* = {lam:.10g}), "
        f"mixed in state {s}",
    )
    # checked as every answer: its point is on the segment between the corners, at E
    line = left.cost + (left.power - budget) / (left.power - right.power) * (right.cost - left.cost)
    reason = check_p1(sol, budget, line, slope=lam)
    if reason:
        warnings.warn(f"constrained_optimum: {reason}", QGreedyUCBWarning, stacklevel=2)
        return replace(sol, converged=False, message=f"{sol.message}; {reason}")
    return sol


def _tied_ends(
    mdp: TabularMDP, left: ThresholdPoint, right: ThresholdPoint, budget: float, tol: float
) -> tuple[ThresholdPoint, ThresholdPoint, float, np.ndarray, np.ndarray]:
    """The two ends made exactly optimal at their segment's slope lambda (policy iteration
    from each; a policy that moves replaces the end on its side of E, and lambda is that of
    the new segment), and their policies put on the optimal action sets at lambda, so that
    every mix of their actions is optimal there: ``(left, right, lambda, a, b)``."""
    from .structure import optimal_action_sets

    for _ in range(MAX_ITER):
        lam = _slope(left, right)
        model = mdp.with_weights(lam)
        for end in (left, right):
            opt = policy_iteration(model, initial=np.asarray(end.policy))
            if opt.greedy.tolist() != list(end.policy):
                moved = ThresholdPoint.of(evaluate(mdp, opt.greedy, bias=False))
                if moved.power > budget:
                    left = moved
                else:
                    right = moved
                break
        else:
            break
    keep = (
        optimal_action_sets(model, np.asarray(opt.bias), tol) if opt.bias is not None else mdp.valid
    )
    rows = np.arange(mdp.n_states)

    def on_sets(policy: tuple[int, ...]) -> np.ndarray:
        p = np.asarray(policy, dtype=np.int64)
        return np.where(keep[rows, p], p, opt.greedy)

    return left, right, lam, on_sets(left.policy), on_sets(right.policy)


def _crossing(
    mdp: TabularMDP, a: np.ndarray, b: np.ndarray, differ: np.ndarray, budget: float
) -> tuple[int, np.ndarray]:
    """Switching ``a``'s states to ``b``'s one at a time (in the order of ``differ``) walks
    the segment from power >= E to power <= E: the state whose switch crosses E (by
    bisection) and the policy that mixes its two actions so that the power is exactly E."""
    rows = np.arange(mdp.n_states)

    def switched(k: int) -> np.ndarray:
        out = a.copy()
        out[differ[:k]] = b[differ[:k]]
        return out

    lo, hi = 0, len(differ)  # power(switched(lo)) >= E >= power(switched(hi))
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if evaluate(mdp, switched(mid), bias=False).power >= budget:
            lo = mid
        else:
            hi = mid
    s = int(differ[lo])
    low, high = switched(lo), switched(hi)

    def mixed(p: float) -> np.ndarray:
        out = np.zeros(mdp.valid.shape)
        out[rows, low] = 1.0
        out[s] = 0.0
        out[s, low[s]] += 1.0 - p
        out[s, high[s]] += p
        return out

    def excess(p: float) -> float:
        return evaluate(mdp, mixed(p), bias=False).power - budget

    p = mixing_root(excess)
    if p is None:  # both ends on one side of E (by rounding): the end nearer the budget
        p = 0.0 if excess(0.0) <= 0 else 1.0
    return s, mixed(p)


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
    mdp = checked_mdp(mdp)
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
        limit: refuse (QGreedyUCBError) when there are more policies than this.

    Returns:
        One :class:`ThresholdPoint` per policy, in lexicographic order of the policy.
    """
    mdp = checked_mdp(mdp)
    count = count_threshold_policies(mdp)
    if count > limit:
        raise QGreedyUCBError(
            f"limit={limit}: this system has {count} threshold (monotone) policies, more "
            "than the limit; use a smaller system or raise the limit"
        )
    S = mdp.n_states
    options = [mdp.valid_actions(s) for s in range(S)]
    points: list[ThresholdPoint] = []
    policy = np.zeros(S, dtype=np.int64)
    # delay, drops and power of each pair, averaged in one compiled call a policy
    tables = np.stack(
        [np.broadcast_to(mdp.delay[:, None], mdp.valid.shape), mdp.expected_drops(), mdp.power]
    )
    pi = np.zeros(mdp.valid.shape)
    rows = np.arange(S)

    def point() -> ThresholdPoint:
        pi[:] = 0.0
        pi[rows, policy] = 1.0
        averages = long_run_averages(mdp, pi, tables)
        if averages is None:
            return ThresholdPoint.of(evaluate(mdp, policy, bias=False))
        delay, drops, power = (float(x) for x in averages)
        cost = delay + mdp.drop_penalty * drops
        return ThresholdPoint(power, delay, drops, cost, tuple(int(a) for a in policy))

    def extend(s: int, floor: int) -> None:
        if s == S:
            points.append(point())
            return
        for a in options[s]:
            if a >= floor:
                policy[s] = a
                extend(s + 1, int(a))

    extend(0, 0)
    return points
