"""Learning many users (:func:`learn`): every user's learner, one shared price, scored
against the exact answers of the multi-user system.

A run is one of four kinds, by what couples the users:

* ``price``: no budget, no capacity: every user learns its own P2 at the system's lam (the
  price ``fixed``); the users do not interact;
* ``budget``: a power budget E alone: one multiplier lambda_t, learned from the power per
  user against E / N by a rule of the single queue (``pid``, ``queue``, ``dual``), prices
  power for every user; scored against the exact decomposition (D*(E), lambda*);
* ``capacity``: at most C_tot packets a slot: one price nu_t on packets, learned from the
  packets asked per user against C_tot / N (model-free learners), or the learned marginal
  values alone (``wiql``), or the exact index of the estimated laws (``certainty``); scored
  against the index policy and the relaxation bound;
* ``both`` (``certainty`` only): the index policy of the estimate at its bound's lambda*.

The model-free learners and ``wiql`` run in the compiled loops of :mod:`.learners`;
``certainty`` (:mod:`.certainty`) in the simulator between its plans. Every run records, on a
log grid of slots, its cumulative cost and that of the exact reference policy on the same
arrivals (the coupled regret), its price, and the exact or simulated cost of the joint policy
it would follow from there on (:mod:`.scoring`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

from ..caches import Latest
from ..errors import QGreedyUCBError
from .rules import JointRule
from .system import MultiUserSystem

KINDS = ("price", "budget", "capacity", "both")
DEFAULT_ALGO = "qgreedyucb"
PER_DECADE = 4  # checkpoints a decade of slots


def model_free() -> list[str]:
    """The learners that run per user in the priced loop: every one with ``kernels``."""
    from ..learn.registry import ALGORITHMS

    return [n for n, a in ALGORITHMS.items() if a.kernels is not None]


def learners() -> list[str]:
    """Every learner of many users: the model-free ones, ``certainty`` and ``wiql``."""
    return [*model_free(), "certainty", "wiql"]


@dataclass(frozen=True)
class LearnSetup:
    """What is learned, by whom (see the module text).

    Attributes:
        system: the users (with their capacity and price of power).
        algo: a learner of :func:`learners`.
        power_budget: E, the average power of all users together, or None.
        multiplier_rule: the rule of the shared price (``pid``, ``queue``, ``dual``;
            default ``pid``); not given in a ``price`` run.
        settings: the learner's settings and the rule's gains, by name (as ``learn``).
        pool: copies of one system (same queue, costs and weight) share one table or one
            estimate.
    """

    system: MultiUserSystem
    algo: str = DEFAULT_ALGO
    power_budget: float | None = None
    multiplier_rule: str | None = None
    settings: dict[str, Any] = field(default_factory=dict)
    pool: bool = False

    def __post_init__(self) -> None:
        if not isinstance(self.system, MultiUserSystem):
            raise QGreedyUCBError("system: expected a MultiUserSystem")
        allowed = learners()
        if self.algo not in allowed:
            raise QGreedyUCBError(f"algo={self.algo!r}: unknown; allowed: {', '.join(allowed)}")
        if self.power_budget is not None:
            from .exact import _budget, _check_lam

            _check_lam(self.system)
            object.__setattr__(self, "power_budget", _budget(self.power_budget))
        kind = self.kind
        if self.algo == "wiql" and kind != "capacity":
            raise QGreedyUCBError(
                "algo='wiql': Whittle-index Q-learning allocates a capacity; give a capacity "
                "(and no power budget)"
            )
        if kind == "both" and self.algo != "certainty":
            raise QGreedyUCBError(
                f"algo={self.algo!r}: a capacity and a power budget together need two learned "
                "prices; allowed: algo='certainty' (the index policy of its estimate at the "
                "bound's lambda*), or one of the two couplings"
            )
        if self.multiplier_rule is not None:
            self._check_rule()
        self.learner_settings()  # refuses bad settings now, not in a worker

    @property
    def kind(self) -> str:
        """``price``, ``budget``, ``capacity`` or ``both``."""
        cap, budget = self.system.capacity is not None, self.power_budget is not None
        return KINDS[int(budget) + 2 * int(cap)]

    def _check_rule(self) -> None:
        from ..learn.constrained import RULES

        learned = tuple(r for r in RULES if r != "fixed")
        if self.algo in ("certainty", "wiql") or self.kind == "price":
            whose = (
                f"algo={self.algo!r} learns no multiplier"
                if self.algo in ("certainty", "wiql")
                else "without a power budget or a capacity the price of power is --lam"
            )
            raise QGreedyUCBError(f"multiplier_rule={self.multiplier_rule!r}: {whose}; drop it")
        if self.multiplier_rule not in learned:
            raise QGreedyUCBError(
                f"multiplier_rule={self.multiplier_rule!r}: unknown; allowed: {', '.join(learned)}"
            )

    def learner_settings(self) -> tuple[Any, Any]:
        """The learner's settings and the shared price's (a
        :class:`~qgreedyucb.learn.constrained.BudgetSettings` whose budget is per user; None
        for ``certainty``)."""
        from ..learn.constrained import BudgetSettings, split_settings
        from ..learn.registry import make_settings

        values = dict(self.settings)
        budget_values = {k: values.pop(k) for k in list(values) if k in _budget_keys()}
        name = "qlearning" if self.algo == "wiql" else self.algo
        if self.algo in ("certainty", "wiql") and budget_values:
            key = sorted(budget_values)[0]
            raise QGreedyUCBError(f"{key}={budget_values[key]!r}: algo={self.algo!r} has no "
                                  "multiplier rule; drop it")  # fmt: skip
        settings = make_settings(name, **values)
        if self.algo in ("certainty", "wiql"):
            return settings, None
        N = self.system.n_users
        if self.kind == "price":
            if budget_values:
                key = sorted(budget_values)[0]
                raise QGreedyUCBError(
                    f"{key}={budget_values[key]!r}: without a power budget or a capacity the "
                    "price of power is fixed (lam); drop it"
                )
            level, rule = 0.0, "fixed"
            budget_values["multiplier_start"] = self.system.lam
        else:
            total = self.power_budget if self.kind == "budget" else self.system.capacity
            level, rule = float(total or 0) / N, self.multiplier_rule or "pid"
        _, budget = split_settings({"power_budget": level, "multiplier_rule": rule,
                                    **budget_values})  # fmt: skip
        return settings, BudgetSettings(**budget)  # type: ignore[arg-type]

    def to_dict(self) -> dict[str, Any]:
        """The setup as ``users learn --json`` prints it."""
        return {
            "algo": self.algo,
            "kind": self.kind,
            "n_users": self.system.n_users,
            "capacity": self.system.capacity,
            "lam": self.system.lam,
            "power_budget": self.power_budget,
            "multiplier_rule": None
            if self.algo in ("certainty", "wiql")
            else (self.multiplier_rule or ("fixed" if self.kind == "price" else "pid")),
            "settings": dict(self.settings),
            "pool": self.pool,
        }


def _budget_keys() -> tuple[str, ...]:
    from ..learn.constrained import BUDGET_KEYS

    return tuple(k for k in BUDGET_KEYS if k != "power_budget")


def checkpoints(steps: int) -> np.ndarray:
    """The slots a run records at: :data:`PER_DECADE` a decade from 100, and the last."""
    top = math.log10(steps)
    grid = np.round(10.0 ** (np.arange(2 * PER_DECADE, math.floor(top * PER_DECADE) + 1)
                             / PER_DECADE))  # fmt: skip
    return np.unique(np.append(grid[grid < steps], steps)).astype(np.int64)


# --- the model-free learners and wiql: the compiled loops' arrays -------------------------------


class TableLearner:
    """The users' tables and the shared price of one seed's run of a model-free learner or
    ``wiql`` (:mod:`.learners`), advanced in pieces; its joint policy as a rule."""

    def __init__(self, setup: LearnSetup, seed: int) -> None:
        from ..learn.registry import get_algorithm
        from .simulator import _user_keys, plant_of

        system = setup.system
        self.setup, self.system = setup, system
        self.settings, self.budget = setup.learner_settings()
        self.wiql = setup.algo == "wiql"
        self.algo = get_algorithm("qlearning" if self.wiql else setup.algo)
        self.plant = plant = plant_of(system)
        N = system.n_users
        self.table_of = (plant.user_type if setup.pool else np.arange(N)).astype(np.int64)
        self._tables()
        self._costs()
        self._price_state()
        self.keys = _user_keys(int(seed), N)
        self.state = plant.start[plant.user_type].astype(np.int64)
        self.rngs = np.stack(
            [c.generate_state(4, np.uint64) for c in np.random.SeedSequence(int(seed)).spawn(N)]
        )
        self.sums = np.zeros((4, N))
        self.asked = np.zeros(N, dtype=np.int64)
        self.buf = np.zeros(N * max(self.plant.power.shape[2] - 1, 1))
        self.reads, self.count = np.zeros(8, dtype=np.int64), np.zeros(1, dtype=np.int64)
        self.t = 0

    def _tables(self) -> None:
        """The tables, their parameters and valid actions, one row per (table, state)."""
        from ..learn.kernel import valid_lists

        plant, system = self.plant, self.system
        n_types, S, A = plant.power.shape
        P = int(self.table_of.max()) + 1
        mdps = [system.mdps[i] for i in system.distinct()[0]]
        start = float(self.algo.start_tables(self.settings, 1, 1)[0][0, 0])
        # a row's four tables side by side, and its two counts (one pass of memory a user)
        self.Q, self.T, self.Qp = (np.full((P, S, A), start) for k in range(3))
        self.Tp = self.Qp if self.algo.acts_on == "table" else np.full((P, S, A), start)
        self.counts, self.counts_p = (np.zeros((P, S, A), dtype=np.int64) for _ in range(2))
        self.scalars, self.scalars_p = np.zeros((P, 4)), np.zeros((P, 4))
        self.acted = self.T if self.algo.acts_on == "table" else self.Q
        # each table's own parameters, its state settings (reference states) moved to its rows
        kind_of = plant.user_type[np.unique(self.table_of, return_index=True)[1]]
        own = [self.algo.params(self.settings, m.n_states, m.n_actions) for m in mdps]
        pp = [self.algo.power_params(p) if self.algo.power_params else p.copy() for p in own]
        shifted = [i for i, f in enumerate(fields(self.algo.settings)) if f.metadata.get("state")]
        self.params, self.params_p = (np.stack([x[k].copy() for k in kind_of]) for x in (own, pp))
        for x in (self.params, self.params_p):
            x[:, shifted] += (np.arange(P) * S)[:, None]
        valid = np.zeros((n_types, S, A), dtype=np.int64)
        n_valid = np.ones((n_types, S), dtype=np.int64)
        for t, m in enumerate(mdps):
            v, nv = valid_lists(np.asarray(m.valid))
            valid[t, : m.n_states, : v.shape[1]] = v
            n_valid[t, : m.n_states] = nv
        self.valid = valid[kind_of].reshape(P * S, A)
        self.n_valid = n_valid[kind_of].reshape(P * S)
        self.S = S

    def _costs(self) -> None:
        """Each type's cost of a transition (the delay table's) and its resource (the
        priced table's): power, or under a capacity the packets sent."""
        plant, capacity = self.plant, self.system.capacity
        n_types, S, A = plant.power.shape
        lam_in_cost = self.system.lam if capacity is not None else 0.0
        w, kappa = plant.weight[:, None, None, None], plant.penalty[:, None, None, None]
        self.cost = np.ascontiguousarray(
            w * (plant.delay[:, :, None, None] + kappa * plant.lost)
            + lam_in_cost * plant.power[:, :, :, None]
        )
        if capacity is None:
            self.resource = np.ascontiguousarray(plant.power)
        else:
            self.resource = np.broadcast_to(np.arange(A, dtype=float), (n_types, S, A)).copy()
        self.capacity = -1 if capacity is None else int(capacity)

    def _price_state(self) -> None:
        """The shared price's rule state, as the single queue's starts it."""
        from ..learn.constrained import S_INTEGRAL, S_LAMBDA, S_QUEUE, S_SMOOTHED, STATE_SIZE

        self.st = np.zeros(STATE_SIZE)
        self.mparams = np.zeros(0)
        if self.budget is not None:
            lam0 = float(self.budget.multiplier_start)
            self.st[S_LAMBDA], self.st[S_QUEUE] = lam0, lam0 * self.budget.v
            self.st[S_INTEGRAL] = lam0 / self.budget.ki if self.budget.ki > 0 else 0.0
            self.st[S_SMOOTHED] = self.budget.power_budget
            self.mparams = self.budget.to_params()

    def loop(self) -> Any:
        """The compiled loop of this learner (built once per learner and process)."""
        from .learners import priced_loop, wiql_loop

        if self.wiql:
            from ..learn.qlearning import EPSILON

            return wiql_loop(EPSILON)
        return priced_loop(self.algo, self.capacity >= 0)

    def args(self, t_to: int) -> tuple[Any, ...]:
        """The loop's arguments from the current slot to ``t_to``."""
        p = self.plant
        head = (self.t, t_to, self.keys, self.state, p.user_type, self.table_of, self.S,
                p.next_state, p.cum_law, p.context, p.delay, p.power, p.lost,
                self.cost)  # fmt: skip

        def flat(x: np.ndarray) -> np.ndarray:  # (P, S, A) view -> (P * S, A) view
            return x.reshape(-1, x.shape[-1])

        Q, T, counts = flat(self.Q), flat(self.T), flat(self.counts)
        if self.wiql:
            return (*head, p.top, Q, T, counts, self.scalars, self.params, self.valid,
                    self.n_valid, (np.zeros(1),), self.st, self.rngs, self.sums, self.capacity,
                    self.asked, self.buf)  # fmt: skip
        return (*head, self.resource, p.top, Q, T, counts, self.scalars, flat(self.Qp),
                flat(self.Tp), flat(self.counts_p), self.scalars_p, flat(self.acted),
                self.params, self.params_p, self.valid, self.n_valid, self.reads, self.count,
                self.st, self.mparams, self.rngs, self.sums, self.capacity, self.asked,
                self.buf)  # fmt: skip

    def advance(self, t_to: int, python: bool = False) -> None:
        """Play to slot ``t_to`` (``python``: through the loop's plain-Python source, the
        reference the compiled loop is tested and measured against)."""
        loop = self.loop()
        (loop.py_func if python else loop)(*self.args(t_to))
        self.t = t_to

    @property
    def price(self) -> float:
        """lambda_t (power) or nu_t (packets; wiql: the worth of the packets it cuts)."""
        from ..learn.constrained import S_LAMBDA, S_SMOOTHED

        return float(self.st[S_SMOOTHED if self.wiql else S_LAMBDA])

    def rule(self) -> JointRule:
        """The joint policy the tables give now (exploration left out), a row per user: each
        user asks its greedy action at the price (wiql: nothing), ranked by its marginal
        values."""
        from .rules import JointRule, rank_tables

        plant, system = self.plant, self.system
        N = system.n_users
        _, S, A = plant.power.shape
        values = self.acted if self.wiql else self.acted + self.price * self.Qp
        requests = np.zeros((N, S), dtype=np.int32)
        indices = []
        for n in range(N):
            ty, i = int(plant.user_type[n]), int(self.table_of[n])
            m = system.mdps[n]
            if not self.wiql:
                requests[n, : m.n_states] = m.greedy(values[i, : m.n_states, : m.n_actions])
            V = self.acted[i, : m.n_states, : m.n_actions]
            marginal = V[:, 1:] - V[:, :-1]
            top = plant.top[ty, : m.n_states]
            marginal[np.arange(m.n_actions - 1)[None, :] >= top[:, None]] = -np.inf
            indices.append(marginal)
        if self.capacity < 0:
            ranks, n_ranks, positive = np.zeros((N, S, max(A - 1, 1)), dtype=np.int32), 0, 0
        else:
            ranks, n_ranks, positive = rank_tables(indices, S, A - 1)
        return JointRule(
            name=self.setup.algo,
            user_type=np.arange(N, dtype=np.int32),
            requests=requests,
            policy_of=np.arange(N, dtype=np.int32),
            ranks=ranks,
            n_ranks=n_ranks,
            positive=positive,
            capacity=self.capacity,
            price=self.price if self.capacity >= 0 else None,
            multiplier=self.price if self.capacity < 0 else None,
        )


# --- one seed: the learner, the reference on the same arrivals, the scores ---------------------


def reference(setup: LearnSetup) -> tuple[JointRule, float, float]:
    """The exact policy a run is scored against (the decomposition's optimum without a
    capacity; the index policy under one), the price of power in the run's cost (0 under a
    budget) and the price its regret counts power at (lambda* under a budget)."""
    from .run import rule_for

    key = ("reference", setup.system, setup.power_budget)
    found = _EXACT.get(key)
    if found is not None:
        return found
    policy = "decompose" if setup.system.capacity is None else "index"
    rule, lam = rule_for(setup.system, policy, setup.power_budget)
    regret_lam = lam if setup.power_budget is None else float(rule.multiplier or 0.0)
    return _EXACT.keep(key, (rule, lam, regret_lam))


# The exact answers of a system and budget (reference, references), which every seed and
# learner of it shares: the latest 16, a process-wide cache (caches.clear).
_EXACT = Latest("users.learning._EXACT", 16)


def make_learner(setup: LearnSetup, seed: int) -> Any:
    """The run of one seed: a :class:`TableLearner` or a
    :class:`~.certainty.CertaintyLearner`."""
    if setup.algo == "certainty":
        from .certainty import CertaintyLearner

        return CertaintyLearner(setup, seed)
    return TableLearner(setup, seed)


def _cost(system: MultiUserSystem, sums: np.ndarray, lam: float) -> float:
    """The total cost of per-user sums (delay, power, lost): sum w (d + kappa l) + lam p."""
    w = np.asarray(system.weights)
    kappa = np.array([m.drop_penalty for m in system.mdps])
    return float((w * (sums[0] + kappa * sums[2])).sum() + lam * sums[1].sum())


def run_seed(task: tuple[LearnSetup, int, int, int]) -> dict[str, Any]:
    """One seed of a run: ``(setup, seed, steps, score_slots)``, recorded on
    :func:`checkpoints` (a pool task: tick per piece). ``seconds``: the learner's loop;
    ``simulated_seconds``: the reference rule simulated on the same arrivals and the
    learned rules' simulated scores (the run's other simulation)."""
    from .scoring import per_user
    from .simulator import plant_of, simulate_once, start_carry

    setup, seed, steps, score_slots = task
    system = setup.system
    ref_rule, lam, regret_lam = reference(setup)
    plant = plant_of(system)
    carry = start_carry(plant, seed)
    learner = make_learner(setup, seed)
    rec: dict[str, list[float]] = {k: [] for k in ("t", "cost", "ref", "price", "learned")}
    clock = {"learner": 0.0, "simulated": 0.0}
    learner.advance(0)  # compiles its loop (no slot played): kept out of the timing
    piece = max(1, (1 << 20) // system.n_users)
    for stop in checkpoints(steps):
        while learner.t < stop:
            end = min(int(stop), learner.t + piece)
            _timed(clock, "learner", learner.advance, end)
            _timed(clock, "simulated", simulate_once, plant, ref_rule, end - carry["t"], seed,
                   carry=carry)  # fmt: skip
        ref_sums = np.stack([carry["sums"][0], carry["sums"][1], carry["sums"][2]])
        rec["t"].append(int(stop))
        rec["cost"].append(_cost(system, learner.sums, regret_lam))
        rec["ref"].append(_cost(system, ref_sums, regret_lam))
        rec["price"].append(learner.price)
        rec["learned"].append(_score(clock, system, learner.rule(), regret_lam, score_slots,
                                     seed)["cost_per_user"])  # fmt: skip
    final = _score(clock, system, learner.rule(), lam, score_slots, seed)
    best = _score(clock, system, per_user(ref_rule), regret_lam, score_slots, seed)
    return {
        "seed": seed,
        "sums": learner.sums[:3].copy(),
        "sent": learner.sums[3].copy() if learner.sums.shape[0] > 3 else None,
        "path": {k: np.asarray(v) for k, v in rec.items()},
        "final": final,
        "reference": best["cost_per_user"],
        "seconds": clock["learner"],
        "simulated_seconds": clock["simulated"],
        "price": learner.price,
    }


def _timed(clock: dict[str, float], kind: str, fn: Any, *args: Any, **kwargs: Any) -> Any:
    """``fn(*args, **kwargs)``, its seconds added to ``clock[kind]``."""
    import time

    start = time.perf_counter()
    out = fn(*args, **kwargs)
    clock[kind] += time.perf_counter() - start
    return out


def _score(clock: dict[str, float], *args: Any) -> dict[str, Any]:
    """:func:`~.scoring.score` of ``args``, its seconds added to the clock's ``simulated``
    where it was simulated (an exact score is not simulation)."""
    import time

    from .scoring import score

    start = time.perf_counter()
    out = score(*args)
    if out["method"] == "simulated":
        clock["simulated"] += time.perf_counter() - start
    return out


# --- over seeds ---------------------------------------------------------------------------------

SCORE_SLOTS = 20_000  # slots a capacity rule is simulated for where the product does not fit
WITHIN = 0.01  # "learned": the joint policy's cost within 1% of the reference's


@dataclass(frozen=True)
class LearnResult:
    """What :func:`learn` measured: the setup, the exact references, a dict per seed (see
    :func:`run_seed`) and the wall time."""

    setup: LearnSetup
    steps: int
    runs: list[dict[str, Any]]
    references: dict[str, Any]
    seconds: float

    def per_seed(self, run: dict[str, Any]) -> dict[str, Any]:
        """One seed's numbers as ``users learn --json`` prints them."""
        system, T = self.setup.system, self.steps
        sums = run["sums"] / T
        w = np.asarray(system.weights)
        kappa = np.array([m.drop_penalty for m in system.mdps])
        delay_cost = float((w * (sums[0] + kappa * sums[2])).sum())
        lam = 0.0 if self.setup.power_budget is not None else system.lam
        path = run["path"]
        out: dict[str, Any] = {
            "seed": run["seed"],
            "delay": float(sums[0].sum()),
            "power": float(sums[1].sum()),
            "drops": float(sums[2].sum()),
            "delay_cost": delay_cost,
            "cost_per_user": (delay_cost + lam * float(sums[1].sum())) / system.n_users,
            "final_cost_per_user": run["final"]["cost_per_user"],
            "final": _final(run["final"]),
            "coupled_regret": float(path["cost"][-1] - path["ref"][-1]),
            "coupled_regret_per_user": float(path["cost"][-1] - path["ref"][-1]) / system.n_users,
            "price": run["price"],
            "reference_cost_per_user": run["reference"],
            "slots_to_within": slots_within(path["t"], path["learned"], run["reference"]),
            "user_slots_per_second": system.n_users * T / max(run["seconds"], 1e-12),
        }
        if self.setup.power_budget is not None:
            E, D = self.setup.power_budget, self.references["optimal_delay"]
            out["delay_excess"] = delay_cost / D - 1 if D > 0 else float("nan")
            out["power_excess"] = float(sums[1].sum()) / E - 1 if E > 0 else float("nan")
        return out

    def to_dict(self) -> dict[str, Any]:
        """``users learn --json``: means over seeds, the per-seed values under ``runs``."""
        runs = [self.per_seed(r) for r in self.runs]
        keys = [k for k, v in runs[0].items() if isinstance(v, float) and k != "seed"]
        means = {k: float(np.mean([r[k] for r in runs if r[k] is not None])) for k in keys}
        within = [r["slots_to_within"] for r in runs]
        return {
            **self.setup.to_dict(),
            "steps": self.steps,
            "seeds": [r["seed"] for r in runs],
            **means,
            **self.references,
            "slots_to_within": None if None in within else int(np.median(within)),
            "within": WITHIN,
            "seconds": self.seconds,
            "runs": runs,
        }


def _final(parts: dict[str, Any]) -> dict[str, Any]:
    from .scoring import summary

    return summary(parts)


def slots_within(t: np.ndarray, learned: np.ndarray, best: float) -> int | None:
    """The first checkpoint from which the learned policy's cost stays within
    :data:`WITHIN` of ``best`` (None: not by the end)."""
    ok = np.asarray(learned) <= best * (1 + WITHIN) + 1e-12
    if not ok[-1]:
        return None
    bad = np.flatnonzero(~ok)
    return int(t[0] if not len(bad) else t[bad[-1] + 1])


def references(setup: LearnSetup) -> dict[str, Any]:
    """The exact answers a run is measured against: D*(E) and lambda* under a budget; the
    relaxation bound and, where the product fits, the joint optimum under a capacity."""
    from .exact import solve_decomposed, solve_joint
    from .index import relaxation_bound, solve_bound
    from .scoring import fits_product

    system, E = setup.system, setup.power_budget
    key = ("references", system, E)
    found = _EXACT.get(key)
    if found is not None:
        return dict(found)
    N = system.n_users
    out: dict[str, Any] = {}
    if system.capacity is None:
        opt = solve_decomposed(system, E)
        out["optimal_cost_per_user"] = opt.cost / N
        if E is not None:
            out.update(optimal_delay=opt.cost, optimal_multiplier=opt.multiplier)
        return dict(_EXACT.keep(key, out))
    bound = solve_bound(system, E).cost if E is not None else relaxation_bound(system)[0]
    out["bound_per_user"] = float(bound) / N
    if fits_product(system) and E is None:
        out["optimal_cost_per_user"] = solve_joint(system).cost / N
    return dict(_EXACT.keep(key, out))


def learn(
    setup: LearnSetup,
    *,
    steps: int = 100_000,
    seeds: Any = (0,),
    score_slots: int = SCORE_SLOTS,
    workers: int | None = 1,
    backend: str = "local",
    address: str | None = None,
    progress: Any = None,
) -> LearnResult:
    """Learn the users once per seed (seeds spread over ``workers`` processes or Ray tasks;
    the numbers do not depend on how), each seed's run recorded on :func:`checkpoints` and
    scored (:func:`run_seed`).

    Example:
        >>> from qgreedyucb.users.system import system_from_text
        >>> system = system_from_text("B=6,M=2,alpha=0.4,C=2", copies=3)
        >>> r = learn(LearnSetup(system, "qlearning", power_budget=2.0), steps=2000)
        >>> sorted(k for k in r.to_dict() if k.endswith("excess"))
        ['delay_excess', 'power_excess']
    """
    import time

    from ..experiments.backends import map_calls
    from .run import _check_run, _slots

    steps, seeds = _check_run(steps, seeds)
    score_slots = _slots("score_slots", score_slots, 1)
    refs = references(setup)
    tasks = [(setup, s, steps, score_slots) for s in seeds]
    runs: list[Any] = [None] * len(tasks)
    t0 = time.perf_counter()
    for i, out in map_calls(run_seed, tasks, backend=backend, workers=workers, address=address,
                            progress=progress, sizes=[steps] * len(tasks)):  # fmt: skip
        runs[i] = out
    return LearnResult(setup, steps, runs, refs, time.perf_counter() - t0)
