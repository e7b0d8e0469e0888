"""Learning under a power budget: problem P1 online, the arrival rate unknown.

P1 asks for the least average delay with average power at most ``E``. Its Lagrangian form
(P2 at the multiplier lambda* of the budget) has the same optimum, so a learner that knows
lambda* learns P1 by learning P2; nobody knows lambda* in advance, since it depends on the
traffic. The constrained form of a learner therefore learns two things at once:

* its tables, once for the delay cost and once for the power cost (:class:`ModelFreeForm`:
  two copies of the learner's own update, sharing one greedy policy on
  ``delay table + lambda * power table``, so a new lambda takes effect at once, in every
  state; the TD targets of both tables read the action that policy picks), and
* the multiplier ``lambda_t``, by one of :data:`RULES` (``multiplier_rule``):

  - ``queue``: a virtual power queue ``Z <- max(0, Z + p_t - E)``, ``lambda = Z / V``
    (drift-plus-penalty, Neely 2010);
  - ``dual``: projected dual ascent ``lambda <- [lambda + eta_t (p_t - E)]+`` with
    ``eta_t = eta0 / t**eta_exponent``, slower than the tables' steps;
  - ``pid``: the PID Lagrangian of Stooke, Achiam, Abbeel (ICML 2020) on the running power
    ``P_t <- P_t + smoothing (p_t - P_t)``: with the error ``e = P_t - E``, the integral
    ``I <- max(0, I + e)`` and the derivative ``D = max(0, P_t - P_{t-1})``,
    ``lambda = max(0, kp e + ki I + kd D)``;
  - ``fixed``: ``lambda`` held at ``multiplier_start`` (a learner held at lambda* is the
    learner on P2 at lambda*: the bookkeeping check).

``certainty`` knows the queue and the costs and estimates the arrival law; its constrained
form (:class:`LinearProgramForm`) solves the P1 linear program of its estimate at steps
1, 2, 4, ... and follows the LP's randomised policy.

Bookkeeping: the run's rewards are the Lagrangian ones at the true lambda*,
``-(delay + lambda* power)``, so its regret and coupled regret measure the Lagrangian gap
``(D - D*) + lambda* (P - E)``; the learner never reads lambda*: it recovers its delay cost
from the reward and the known power of its action.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from typing import TYPE_CHECKING, Any

import numpy as np
from numba import njit

from ..caches import Latest, process_cache
from ..errors import QGreedyUCBError
from .common import Algorithm, Settings, check_positive, check_unit, ix, setting
from .rng import randint, uniform

if TYPE_CHECKING:
    from ..mdp import TabularMDP
    from ..solve import Solution

RULES = ("queue", "dual", "pid", "fixed")
# work[STATE][...] of every constrained form
# the rule's state (a float array of STATE_SIZE): S_ names a slot of it
S_LAMBDA, S_QUEUE, S_POWER_SUM, S_LAGRANGE, S_INTEGRAL, S_SMOOTHED = range(6)
STATE_SIZE = 6


def _check_nonnegative(name: str, value: float) -> None:
    if (
        isinstance(value, bool)
        or not isinstance(value, int | float)
        or not (math.isfinite(value) and value >= 0)
    ):
        raise QGreedyUCBError(f"{name}={value!r}: must be a finite number >= 0")


MAX_GAIN = 1e12  # bound on the multiplier rules' gains and start (as on per-slot costs)
_DUAL = ("multiplier_rule", ("dual",))  # the settings each rule reads (setting's needs=)
_PID = ("multiplier_rule", ("pid",))


@dataclass(frozen=True)
class BudgetSettings(Settings):
    """A power budget and the rule that learns its multiplier (see the module text).

    On the command line these are ``learn --power-budget E --multiplier-rule ...``; in
    experiment files they sit beside a learner's settings (``power_budget = [6, 7]``) and
    cross like any value.
    """

    power_budget: float = field(
        metadata={
            "help": "average power budget E of problem P1, >= the least power of the system",
            "choices": None,
            "state": False,
            "kernel": True,
        }
    )
    multiplier_rule: str = setting(
        "pid",
        "how lambda_t is learned (pid: the closest to the optimum in the budget study)",
        choices=RULES,
    )
    v: float = setting(
        1e4,
        "queue: lambda = Z / V, V > 0 (larger: smoother lambda, slower to meet the budget)",
        needs=("multiplier_rule", ("queue",)),
        search=(1e2, 1e6, "log"),
    )
    eta0: float = setting(
        0.1,
        "dual: step eta_t = eta0 / t**eta_exponent, eta0 > 0",
        needs=_DUAL,
        search=(1e-3, 10.0, "log"),
    )
    eta_exponent: float = setting(
        0.6,
        "dual: exponent of the step, in [0, 1] (0: a constant step)",
        needs=_DUAL,
        search=(0.3, 1.0, "linear"),
    )
    kp: float = setting(0.05, "pid: proportional gain, >= 0", needs=_PID, search=(1e-3, 1.0, "log"))
    ki: float = setting(1e-5, "pid: integral gain, >= 0", needs=_PID, search=(1e-7, 1e-3, "log"))
    kd: float = setting(0.0, "pid: derivative gain, >= 0", needs=_PID)
    smoothing: float = setting(
        1e-3,
        "pid: weight of the newest slot in the running power, in (0, 1]",
        needs=_PID,
        search=(1e-4, 0.1, "log"),
    )
    multiplier_start: float = setting(
        0.0, "lambda at the start, >= 0 (the held value of multiplier_rule='fixed')"
    )

    def validate(self) -> None:
        _check_nonnegative("power_budget", self.power_budget)
        check_positive("v", self.v)
        check_positive("eta0", self.eta0)
        check_unit("eta_exponent", self.eta_exponent)
        for name in ("kp", "ki", "kd", "multiplier_start"):
            _check_nonnegative(name, getattr(self, name))
        # the multiplier prices power in the learner's costs, which are bounded at 1e12 a
        # slot; gains beyond the bound only print lambda_t with 300 digits, or overflow
        for name, value in (
            ("eta0", self.eta0),
            ("kp", self.kp),
            ("ki", self.ki),
            ("kd", self.kd),
            ("multiplier_start", self.multiplier_start),
            ("v", self.v),
            ("1/v", 1.0 / self.v),
        ):
            if value > MAX_GAIN:
                shown = f"v={self.v!r}" if name == "1/v" else f"{name}={value!r}"
                allowed = (
                    f"v >= {1 / MAX_GAIN:g}"
                    if name == "1/v"
                    else f"{name.split('/')[-1]} <= {MAX_GAIN:g}"
                )
                raise QGreedyUCBError(
                    f"{shown}: out of range for the multiplier rule (lambda prices power in "
                    f"costs bounded at {MAX_GAIN:g} a slot); allowed: {allowed}"
                )
        if self.multiplier_rule == "pid" and self.kp == self.ki == self.kd == 0:
            raise QGreedyUCBError("kp=0, ki=0, kd=0: multiplier_rule='pid' needs a gain > 0")
        check_unit("smoothing", self.smoothing, open_low=True)


BUDGET_KEYS = tuple(f.name for f in fields(BudgetSettings))


def _default_of(cls: type, name: str) -> Any:
    return next(f.default for f in fields(cls) if f.name == name)


# where each budget setting sits in the kernel parameters (after the learner's own): P_ names
# the parameter of the setting of the same name
(
    P_POWER_BUDGET,
    P_RULE,
    P_V,
    P_ETA0,
    P_ETA_EXPONENT,
    P_KP,
    P_KI,
    P_KD,
    P_SMOOTHING,
    P_START,
) = BudgetSettings.index(*BUDGET_KEYS)


def split_settings(values: dict[str, Any]) -> tuple[dict[str, Any], dict[str, Any] | None]:
    """A learner's settings and its budget settings (None without ``power_budget``)."""
    budget = {k: v for k, v in values.items() if k in BUDGET_KEYS}
    rest = {k: v for k, v in values.items() if k not in BUDGET_KEYS}
    if budget and "power_budget" not in budget:
        key = sorted(budget)[0]
        raise QGreedyUCBError(f"{key}={budget[key]!r}: a multiplier setting needs a power_budget")
    return rest, (budget or None)


# --- what the budget asks for ----------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Target:
    """The exact answer a constrained learner is measured against.

    Attributes:
        power_budget: E.
        delay: D*(E), the least average delay (P1's objective, with the drop cost if any).
        multiplier: lambda*, the Lagrange multiplier of the budget (0 when it is slack).
        power: the optimum's average power (E, or less when the budget is slack).
        least_power: the least average power of any policy.
        slack: whether sending as fast as allowed already meets the budget.
        solution: the P1 optimum (the LP's policy randomises in at most one state).
        lagrangian: the system with reward ``-(delay + lambda* power)``, on which runs are
            scored.
    """

    power_budget: float
    delay: float
    multiplier: float
    power: float
    least_power: float
    slack: bool
    solution: Solution
    lagrangian: TabularMDP

    def to_dict(self) -> dict[str, Any]:
        """The target as JSON and the stored runs hold it (``optimal_delay``,
        ``optimal_multiplier``, ...)."""
        return {
            "power_budget": self.power_budget,
            "optimal_delay": self.delay,
            "optimal_multiplier": self.multiplier,
            "optimal_power": self.power,
            "least_power": self.least_power,
            "slack": self.slack,
        }


def check_lam_unused(lam: float) -> None:
    """Refuse a power weight ``lam`` away from its default under a power budget, where it has
    no effect: P1 weighs power by the multiplier of the budget (learned, or lambda* exactly)."""
    if lam != 1.0:
        raise QGreedyUCBError(
            f"lam={lam!r}: has no effect under a power budget, where power is weighed by the "
            "budget's multiplier (learned by the run, lambda* in its scores); drop lam"
        )


def budget_target(mdp: TabularMDP, power_budget: float) -> Target:
    """Solve P1 for ``mdp`` and ``power_budget`` (the LP); refuses an infeasible budget with
    the error ``solve --power-budget`` gives (it names the least power), and a system whose
    ``lam`` is not the default (:func:`check_lam_unused`). The answer is remembered for the
    process (the runs of one system and budget share it; the latest :data:`TARGETS_KEPT`)."""
    from ..mdp import mdp_key

    check_lam_unused(mdp.lam)
    key = (mdp_key(mdp), float(power_budget))
    found = _TARGETS.get(key)
    return found if found is not None else _TARGETS.keep(key, _solved_target(mdp, power_budget))


TARGETS_KEPT = 64
_TARGETS = Latest("learn.constrained._TARGETS", TARGETS_KEPT)


def _solved_target(mdp: TabularMDP, power_budget: float) -> Target:
    """:func:`budget_target`, solved."""
    from ..solve import evaluate, linear_program
    from ..solve.lp import least_power

    sol = linear_program(mdp, power_budget=power_budget)
    lam = float(sol.multiplier or 0.0)
    fastest = evaluate(mdp.with_weights(0.0), linear_program(mdp.with_weights(0.0)).policy)
    slack = bool(power_budget >= fastest.power - 1e-12 * max(1.0, fastest.power))
    if slack:
        lam = 0.0
    return Target(
        power_budget=float(power_budget),
        delay=float(sol.cost),
        multiplier=lam,
        power=float(sol.power),
        least_power=least_power(mdp),
        slack=slack,
        solution=sol,
        lagrangian=mdp.with_weights(lam),
    )


# --- the multiplier rules --------------------------------------------------------------------


def multiplier_update(offset: int) -> Any:
    """The compiled rule ``(p, t, state, params) -> lambda`` for budget parameters that start
    at ``offset`` in the kernel parameters. It updates the rule's own state (Z, the integral,
    the running power, the power sum) but not ``state[S_LAMBDA]``, which the caller writes: the
    tables' updates of the same step read the old lambda, so the processor computes the rule
    beside them instead of after them (measured: 3-4 ns a step)."""
    e_, rule_, v_, eta0_, kappa_ = (
        offset + P_POWER_BUDGET,
        offset + P_RULE,
        offset + P_V,
        offset + P_ETA0,
        offset + P_ETA_EXPONENT,
    )
    kp_, ki_, kd_, smooth_ = offset + P_KP, offset + P_KI, offset + P_KD, offset + P_SMOOTHING

    @njit(inline="always")
    def update(p, t, st, params):
        rule = params[rule_]
        error = p - params[e_]
        if rule == 0.0:  # queue
            z = st[S_QUEUE] + error
            if z < 0.0:
                z = 0.0
            st[S_QUEUE] = z
            lam = z / params[v_]
        elif rule == 1.0:  # dual
            lam = st[S_LAMBDA] + params[eta0_] * math.exp(-params[kappa_] * math.log(t)) * error
            if lam < 0.0:
                lam = 0.0
        elif rule == 2.0:  # pid
            old = st[S_SMOOTHED]
            new = old + params[smooth_] * (p - old)
            st[S_SMOOTHED] = new
            err = new - params[e_]
            integral = st[S_INTEGRAL] + err
            if integral < 0.0:
                integral = 0.0
            st[S_INTEGRAL] = integral
            rise = new - old
            if rise < 0.0:
                rise = 0.0
            lam = params[kp_] * err + params[ki_] * integral + params[kd_] * rise
            if lam < 0.0:
                lam = 0.0
        else:  # fixed
            lam = st[S_LAMBDA]
        st[S_POWER_SUM] += p
        return lam

    return update


def start_state(budget: BudgetSettings, target: Target) -> np.ndarray:
    """``work[STATE]`` as a run starts: lambda, the queue Z and the integral all give
    ``multiplier_start``; the running power starts at the budget."""
    st = np.zeros(STATE_SIZE)
    lam0 = float(budget.multiplier_start)
    st[S_LAMBDA] = lam0
    st[S_QUEUE] = lam0 * budget.v
    st[S_INTEGRAL] = lam0 / budget.ki if budget.ki > 0 else 0.0
    st[S_SMOOTHED] = budget.power_budget
    st[S_LAGRANGE] = target.multiplier
    return st


# --- two tables read as one -------------------------------------------------------------------
# The readers of common.PLAIN, for a learner whose table ``T`` (its Q or its second table) has
# a partner ``U`` (the same table of the power cost): ``work = ((U for Q, U for table), state,
# ...)`` with ``state[S_LAMBDA]`` the multiplier, and the combined value of (x, a) is
# ``T[x, a] + lambda U[x, a]``, delay + lambda * power.


@njit(inline="always")
def _combined_max(T, U, lam, x, valid, n_valid):
    """The valid action of ``x`` with the largest ``T + lam U`` (lowest on ties) and that
    value."""
    arg = valid[ix(x), 0]
    best = T[ix(x), ix(arg)] + lam * U[ix(x), ix(arg)]
    for j in range(1, n_valid[ix(x)]):
        a = valid[ix(x), ix(j)]
        v = T[ix(x), ix(a)] + lam * U[ix(x), ix(a)]
        if v > best:
            best = v
            arg = a
    return arg, best


@njit(inline="always")
def combined_best(Q, x, valid, n_valid, work, which):
    """``Q[x, a*]`` at the action ``a*`` maximising the combined value (lowest on ties:
    tied actions have the same combined value, so the sum of both tables does not depend on
    which one is read)."""
    arg, _ = _combined_max(Q, work[0][which], work[1][S_LAMBDA], x, valid, n_valid)
    return Q[ix(x), ix(arg)]


@njit(inline="always")
def combined_argmax(table, x, valid, n_valid, random_ties, rng, work, which):
    """The greedy valid action of ``x`` on the combined value (ties as argmax_valid)."""
    U, lam = work[0][which], work[1][S_LAMBDA]
    n = n_valid[ix(x)]
    arg = valid[ix(x), 0]
    best = table[ix(x), ix(arg)] + lam * U[ix(x), ix(arg)]
    count = 1
    for j in range(1, n):
        a = valid[ix(x), ix(j)]
        v = table[ix(x), ix(a)] + lam * U[ix(x), ix(a)]
        if v > best:
            best = v
            arg = a
            count = 1
        elif v == best:
            count += 1
    if count > 1 and random_ties:
        pick = randint(rng, count)
        for j in range(n):
            a = valid[ix(x), ix(j)]
            if table[ix(x), ix(a)] + lam * U[ix(x), ix(a)] == best:
                if pick == 0:
                    arg = a
                    break
                pick -= 1
    return arg


@njit(inline="always")
def combined_is_greedy(Q, x, a, valid, n_valid, work, which):
    """Whether ``a`` maximises the combined value of ``x``."""
    U, lam = work[0][which], work[1][S_LAMBDA]
    _, best = _combined_max(Q, U, lam, x, valid, n_valid)
    return Q[ix(x), ix(a)] + lam * U[ix(x), ix(a)] == best


COMBINED = (combined_best, combined_argmax, combined_is_greedy)

# The power table's update reads the tables at the same states, in the same order, as the
# delay table's did (the same learner code on the same tables as they were before the step),
# so the actions the delay update found are recorded, ``work[2][i]`` for its i-th read
# (``work[3][0]`` counts), and the power update replays them instead of searching again.


@njit(inline="always")
def recorded_best(Q, x, valid, n_valid, work, which):
    """:func:`combined_best`, recording the action it read."""
    arg, _ = _combined_max(Q, work[0][which], work[1][S_LAMBDA], x, valid, n_valid)
    work[2][work[3][0]] = arg
    work[3][0] += 1
    return Q[ix(x), ix(arg)]


@njit(inline="always")
def recorded_is_greedy(Q, x, a, valid, n_valid, work, which):
    """:func:`combined_is_greedy`, recording its answer."""
    answer = combined_is_greedy(Q, x, a, valid, n_valid, (work[0], work[1]), which)
    work[2][work[3][0]] = 1 if answer else 0
    work[3][0] += 1
    return answer


@njit(inline="always")
def replayed_best(Q, x, valid, n_valid, work, which):
    """``Q[x, a]`` at the action the delay update's read of the same turn found."""
    arg = work[2][work[3][0]]
    work[3][0] += 1
    return Q[ix(x), ix(arg)]


@njit(inline="always")
def replayed_is_greedy(Q, x, a, valid, n_valid, work, which):
    """Is-greedy reader of the power table's replay: whether ``a`` is the action the delay update
    found."""
    answer = work[2][work[3][0]] == 1
    work[3][0] += 1
    return answer


RECORDED = (recorded_best, combined_argmax, recorded_is_greedy)
REPLAYED = (replayed_best, combined_argmax, replayed_is_greedy)


# --- the forms ----------------------------------------------------------------------------------


class Form:
    """A learner's constrained form: the kernels the loop inlines and how to read a run.

    Attributes:
        act, update: the compiled pair (same signatures as a learner's own).
        randomised: whether the policy it follows may randomise.
    """

    act: Any
    update: Any
    randomised = False
    # what the form does not read: budget settings (all but power_budget) and learner ones
    unused_budget: tuple[str, ...] = ()
    unused: tuple[str, ...] = ()
    reads: str = ""  # what it does instead, for the refusal

    def check(self, settings: Settings, budget: BudgetSettings | None = None) -> None:
        """Refuse learner settings the form cannot honour, and settings away from their
        default that it does not read (they would have no effect)."""
        given = [(n, settings) for n in self.unused]
        if budget is not None:
            given += [(n, budget) for n in self.unused_budget]
        for name, owner in given:
            value = getattr(owner, name)
            if value != _default_of(type(owner), name):
                raise QGreedyUCBError(
                    f"{name}={value!r}: has no effect under a power budget, where the "
                    f"learner {self.reads}; drop {name}"
                )

    def params(self, params: np.ndarray, budget: BudgetSettings) -> np.ndarray:
        """The kernel parameters: the learner's, then the budget's."""
        return np.concatenate([params, budget.to_params()])

    def workspace(
        self,
        algo: Algorithm,
        settings: Settings,
        budget: BudgetSettings,
        mdp: TabularMDP,
        target: Target,
        params: np.ndarray,
    ) -> tuple[np.ndarray, ...]:
        """The form's ``work`` arrays for a run: the learner's own, and the rule's state."""
        raise NotImplementedError

    def policy(self, state: dict[str, Any], mdp: TabularMDP) -> np.ndarray:
        """The policy followed now, (S, A) probabilities."""
        raise NotImplementedError

    def plan_steps(self, steps: int) -> np.ndarray:
        """Steps after which :meth:`replan` runs (none unless the form plans in Python)."""
        return np.zeros(0, dtype=np.int64)

    def replan(
        self, state: dict[str, Any], mdp: TabularMDP, settings: Settings, budget: BudgetSettings
    ) -> None:
        """Re-plan between chunks of the loop (the forms that plan in Python)."""

    @staticmethod
    def multiplier(state: dict[str, Any]) -> float:
        """The multiplier lambda_t of a run's state."""
        return float(state["work"][-1][S_LAMBDA])

    @staticmethod
    def power_sum(state: dict[str, Any]) -> float:
        """The power spent so far in a run's state."""
        return float(state["work"][-1][S_POWER_SUM])


# work[...] of ModelFreeForm; STATE is always last
QP, TP, COUNTS_P, SCALARS_P, POWER, PARAMS_P, READS, COUNT, STATE = range(9)


class ModelFreeForm(Form):
    """Two copies of a model-free learner's update (delay and power tables) under one
    greedy policy, and a multiplier rule; built from the learner's ``kernels`` (see
    :data:`COMBINED`), not a copy of it.

    Each step updates the delay table (reward: the delay cost, with the learner's bonus if
    it has one) and then the power table (reward: minus the power, no bonus) at the actions
    the delay update read (:data:`RECORDED`, :data:`REPLAYED`: the combined greedy actions
    before the step), so with lambda held fixed the sum
    ``delay + lambda * power`` follows the learner's own update on P2 at that lambda
    exactly (up to rounding). Q-greedyUCB keeps its running minimum and its bonus for the
    delay table and acts on ``min delay Q + lambda * power Q`` (a running minimum of the
    power table, which has no bonus, would only lock in its earliest, noisiest values).
    """

    def __init__(self, algo: Algorithm) -> None:
        assert algo.kernels is not None
        self.acts_on = algo.acts_on
        base_act, _ = algo.kernels(COMBINED)
        _, delay_update = algo.kernels(RECORDED)
        _, power_update = algo.kernels(REPLAYED)
        rule = multiplier_update(len(fields(algo.settings)))

        # A learner that acts on a running minimum of its Q (Q-greedyUCB) keeps it, with its
        # bonus, for the delay table; the power table has neither, so it is Q alone: the
        # learner's update gets the power Q as both of its tables.
        minimum = algo.acts_on == "table"

        @njit(inline="always")
        def act(s, t, Q, table, counts, scalars, valid, n_valid, params, work, rng):
            Qp = work[QP]
            partners = (Qp, Qp) if minimum else (Qp, work[TP])
            return base_act(
                s,
                t,
                Q,
                table,
                counts,
                scalars,
                valid,
                n_valid,
                params,
                (partners, work[STATE]),
                rng,
            )

        @njit(inline="always")
        def update(
            s,
            a,
            outcome,
            r,
            s_next,
            t,
            Q,
            table,
            counts,
            scalars,
            valid,
            n_valid,
            params,
            work,
            rng,
        ):
            Qp, st, reads, count = work[QP], work[STATE], work[READS], work[COUNT]
            Tp = Qp if minimum else work[TP]
            p = work[POWER][s, a]
            lam = rule(p, t, st, params)  # kept aside: this step's updates read the old one
            count[0] = 0
            delay_update(
                s,
                a,
                outcome,
                r + st[S_LAGRANGE] * p,
                s_next,
                t,
                Q,
                table,
                counts,
                scalars,
                valid,
                n_valid,
                params,
                ((Qp, Tp), st, reads, count),
                rng,
            )
            count[0] = 0  # the power update replays the delay update's reads
            power_update(
                s,
                a,
                outcome,
                -p,
                s_next,
                t,
                Qp,
                Tp,
                work[COUNTS_P],
                work[SCALARS_P],
                valid,
                n_valid,
                work[PARAMS_P],
                ((Q, table), st, reads, count),
                rng,
            )
            st[S_LAMBDA] = lam

        self.act, self.update = act, update

    def workspace(
        self,
        algo: Algorithm,
        settings: Settings,
        budget: BudgetSettings,
        mdp: TabularMDP,
        target: Target,
        params: np.ndarray,
    ) -> tuple[np.ndarray, ...]:
        S, A = mdp.valid.shape
        n_base = len(fields(algo.settings))
        base = params[:n_base]
        Qp, Tp = algo.start_tables(settings, S, A)
        st = start_state(budget, target)
        power_params = algo.power_params(base) if algo.power_params else base.copy()
        return (
            Qp,
            Tp,
            np.zeros((S, A), dtype=np.int64),
            np.zeros(4),
            np.ascontiguousarray(mdp.power, dtype=np.float64),
            np.ascontiguousarray(power_params),
            np.zeros(8, dtype=np.int64),
            np.zeros(1, dtype=np.int64),
            st,
        )

    def values(self, state: dict[str, Any]) -> np.ndarray:
        """The Lagrangian action values the recorded policy is greedy on: the table the
        learner acts on plus ``lambda_t`` times the power table (Q-greedyUCB: its running
        minimum of the delay table; see :meth:`.Algorithm.greedy`)."""
        work = state["work"]
        lam = work[STATE][S_LAMBDA]
        if self.acts_on == "table":
            return state["table"] + lam * work[QP]
        return state["Q"] + lam * work[QP]

    def policy(self, state: dict[str, Any], mdp: TabularMDP) -> np.ndarray:
        greedy = mdp.greedy(self.values(state))
        out = np.zeros(mdp.valid.shape)
        out[np.arange(mdp.n_states), greedy] = 1.0
        return out


# work[...] of LinearProgramForm
SEEN, BASE, ALT, MIX, LP_POWER, LP_OFFSET, LP_STATE = range(7)  # LP_STATE last


@njit(inline="always")
def _lp_act(s, t, Q, table, counts, scalars, valid, n_valid, params, work, rng):
    a = work[BASE][s]
    if work[MIX][s] > 0.0 and uniform(rng) < work[MIX][s]:
        a = work[ALT][s]
    return a


class LinearProgramForm(Form):
    """``certainty`` under a budget: the arrival law estimated from the outcomes seen
    (Dirichlet prior ``prior``), the P1 linear program of the estimate solved at steps
    1, 2, 4, ... (HiGHS, between chunks of the loop), its randomised policy followed, its
    multiplier reported as lambda_t. A budget below the estimate's least power is met as
    closely as the estimate allows (its least-power policy)."""

    randomised = True

    def __init__(self) -> None:
        @njit(inline="always")
        def update(
            s,
            a,
            outcome,
            r,
            s_next,
            t,
            Q,
            table,
            counts,
            scalars,
            valid,
            n_valid,
            params,
            work,
            rng,
        ):
            counts[ix(s), ix(a)] += 1
            work[SEEN][ix(work[LP_OFFSET][ix(s)] + outcome)] += 1.0  # counts per context
            work[LP_STATE][S_POWER_SUM] += work[LP_POWER][ix(s), ix(a)]

        self.act, self.update = _lp_act, update

    unused_budget = tuple(k for k in BUDGET_KEYS if k != "power_budget")
    unused = ("tol",)
    reads = "solves the P1 linear program of its estimate (no multiplier rule, no value iteration)"

    def check(self, settings: Settings, budget: BudgetSettings | None = None) -> None:
        super().check(settings, budget)
        for name, plain in (("schedule", "doubling"), ("optimism", "none")):
            value = getattr(settings, name)
            if value != plain:
                raise QGreedyUCBError(
                    f"{name}={value!r}: with a power budget, certainty "
                    f"plans the P1 linear program at steps 1, 2, 4, ...; "
                    f"allowed: {name}={plain!r}"
                )

    def workspace(
        self,
        algo: Algorithm,
        settings: Settings,
        budget: BudgetSettings,
        mdp: TabularMDP,
        target: Target,
        params: np.ndarray,
    ) -> tuple[np.ndarray, ...]:
        context, _ = mdp.contexts()  # refuses a system without exogenous outcomes
        S, _, K = mdp.next_state.shape
        first_valid = mdp.greedy(np.zeros(mdp.valid.shape))
        st = start_state(budget, target)
        st[S_LAMBDA] = 0.0
        return (
            np.zeros((int(context.max()) + 1) * K),
            first_valid,
            first_valid.copy(),
            np.zeros(S),
            np.ascontiguousarray(mdp.power, dtype=np.float64),
            context * K,
            st,
        )

    def plan_steps(self, steps: int) -> np.ndarray:
        return 2 ** np.arange(0, int(math.log2(steps)) + 1, dtype=np.int64)

    def estimate(self, state: dict[str, Any], mdp: TabularMDP, prior: float) -> TabularMDP:
        """The system with the estimated arrival law (what the scheduler plans on)."""
        from ..mdp import TabularMDP

        K = mdp.next_state.shape[2]
        seen = state["work"][SEEN].reshape(-1, K)  # one row per context
        law = (seen + prior) / (seen.sum(axis=1, keepdims=True) + K * prior)
        prob = np.where(mdp.valid[:, :, None], law[state["work"][LP_OFFSET] // K][:, None, :], 0.0)
        return TabularMDP(
            valid=mdp.valid,
            next_state=mdp.next_state,
            next_prob=prob,
            delay=mdp.delay,
            power=mdp.power,
            drops=mdp.drops,
            lam=0.0,
            drop_penalty=mdp.drop_penalty,
            start_state=mdp.start_state,
            name=f"{mdp.name} (estimate)",
        )

    def replan(
        self, state: dict[str, Any], mdp: TabularMDP, settings: Settings, budget: BudgetSettings
    ) -> None:
        from ..solve import linear_program
        from ..solve.lp import least_power

        model = self.estimate(state, mdp, float(settings.prior))  # type: ignore[attr-defined]
        E = float(budget.power_budget)
        floor = least_power(model)
        sol = linear_program(model, power_budget=max(E, floor), exact_budget=False)
        pi = np.asarray(sol.policy)
        work = state["work"]
        masked = np.where(mdp.valid, pi, -1.0)
        base = masked.argmax(axis=1)
        alt = base.copy()
        mix = np.zeros(mdp.n_states)
        for s in np.flatnonzero((pi > 1e-12).sum(axis=1) > 1):
            low, high = np.flatnonzero(pi[s] > 1e-12)[[0, -1]]
            base[s], alt[s], mix[s] = low, high, pi[s, high]
        work[BASE][:] = base
        work[ALT][:] = alt
        work[MIX][:] = mix
        work[LP_STATE][S_LAMBDA] = float(sol.multiplier or 0.0)

    def policy(self, state: dict[str, Any], mdp: TabularMDP) -> np.ndarray:
        work = state["work"]
        out = np.zeros(mdp.valid.shape)
        rows = np.arange(mdp.n_states)
        out[rows, work[BASE]] += 1.0 - work[MIX]
        out[rows, work[ALT]] += work[MIX]
        return out


@process_cache
def model_free_form(algo: Algorithm) -> ModelFreeForm:
    """The constrained form of a learner with ``kernels`` (built once per learner)."""
    return ModelFreeForm(algo)
