"""Runs of a learner on an MDP: chunked, resumable, with log-spaced exact learning curves."""

from __future__ import annotations

import math
import time
from collections import OrderedDict
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from ..caches import Latest, register
from ..errors import QGreedyUCBError
from ..mdp import TabularMDP, mdp_key
from ..parallel import check_workers, map_unordered, tick
from ..solve import evaluate, policy_iteration
from .adapt import STATE_SIZE as ADAPT_STATE_SIZE
from .adapt import AdaptSettings, adaptive_kernels, check_without_budget
from .common import PLAIN, Settings
from .constrained import (
    BUDGET_KEYS,
    P_POWER_BUDGET,
    S_LAGRANGE,
    BudgetSettings,
    Form,
    Target,
    budget_target,
)
from .constrained import STATE_SIZE as BUDGET_STATE_SIZE
from .kernel import has_gaps, make_advance, policy_rows, valid_lists
from .phases import Phase, check_steps
from .registry import Algorithm, adaptive_learners, form_of, get_algorithm, make_settings
from .rng import seed_streams

CHUNK = 1 << 20  # most steps between two looks at the run (progress, checkpoints)
# Bounds on what a run may ask for: steps fit int64 with room to spare (10**12 steps is
# about 9 hours at 30 M steps/s); checkpoints stay in memory (13 decades x 1000 each).
MAX_STEPS = 10**12
MAX_SEEDS = 10**5
MAX_CHECKPOINTS_PER_DECADE = 1000


def checkpoint_grid(steps: int, per_decade: int = 20) -> np.ndarray:
    """Log-spaced steps ``round(10**(j/per_decade))`` up to ``steps``, every power of ten
    included, and ``steps`` itself: (n,) int64, increasing."""
    if (
        isinstance(per_decade, bool)
        or not isinstance(per_decade, int | np.integer)
        or not (1 <= per_decade <= MAX_CHECKPOINTS_PER_DECADE)
    ):
        raise QGreedyUCBError(
            f"checkpoints_per_decade={per_decade!r}: must be an integer "
            f"from 1 to {MAX_CHECKPOINTS_PER_DECADE}"
        )
    top = math.log10(steps)
    grid = np.round(10.0 ** (np.arange(0, math.floor(top * per_decade) + 1) / per_decade))
    powers = 10 ** np.arange(0, math.floor(top) + 1)
    grid = np.unique(np.concatenate([grid, powers, [steps]]).astype(np.int64))
    return grid[(grid >= 1) & (grid <= steps)]


def phase_grid(starts: np.ndarray, steps: int, per_decade: int) -> np.ndarray:
    """Checkpoints of a run in phases: each phase's own log-spaced grid from its start (so
    the steps just after a change are seen as closely as the run's start), and every phase
    boundary."""
    ends = [*starts[1:], steps]
    parts = [
        start + checkpoint_grid(int(end - start), per_decade)
        for start, end in zip(starts, ends, strict=True)
    ]
    return np.unique(np.concatenate(parts).astype(np.int64))


@dataclass
class Trace:
    """The learning curve of one run.

    Attributes:
        t: (n,) checkpoint steps.
        average_reward: (n,) running average reward ``sum of rewards / t``.
        regret: (n,) cumulative regret ``t g* - sum of rewards`` (it carries the noise of
            the arrivals: the optimal policy itself scores about +-3e4 on it after 1e7 steps
            on the paper's B=12 system).
        coupled_regret: (n,) the rewards of the exact optimal policy run on the same
            arrivals (the same uniforms) minus the learner's: the arrivals' noise cancels, and
            it is exactly 0 for a learner that follows the optimal policy.
        greedy: (n, S) the greedy policy at each checkpoint (:meth:`.Algorithm.greedy`).
        greedy_gain: (n,) exact gain of each greedy policy (``g* - greedy_gain`` is the
            policy regret).
        optimal_gain: g*; optimal_policy: (S,) the exact optimum (policy iteration).
        converged_at: first checkpoint after which every greedy policy is optimal, or None.
        steps_per_second: simulation throughput of this run (the loop only, without
            Numba's compilation).
        Q: (S, A) the learner's final action values.
        phases: with traffic in phases, one summary per phase (alpha, start, steps,
            optimal_gain, optimal_policy, recovered_after, coupled_regret; see
            :meth:`Run._phase_summaries`), else None; ``phase_gain`` (n,) the optimal gain of
            each checkpoint's phase (regret and coupled regret are then against the
            phase-wise optimum).
        budget: with a power budget (problem P1), the budget's settings and the exact
            target (:meth:`.constrained.Target.to_dict`), else None (in phases: the
            multiplier rule's settings only, and each phase's summary has its budget, its
            target and where the run ended the phase); then also, at each
            checkpoint: ``delay`` and ``power`` the running averages, ``multiplier`` the
            learner's lambda_t, ``policy_delay`` and ``policy_power`` the exact long-run
            delay and power of the policy it follows (rewards, regrets and gains are then
            the Lagrangian ones at lambda*: ``-(delay + lambda* power)``).
    """

    algorithm: str
    settings: dict[str, Any]
    seed: int
    steps: int
    t: np.ndarray
    average_reward: np.ndarray
    regret: np.ndarray
    coupled_regret: np.ndarray
    greedy: np.ndarray
    greedy_gain: np.ndarray
    optimal_gain: float
    optimal_policy: np.ndarray
    converged_at: int | None
    steps_per_second: float
    Q: np.ndarray = field(repr=False, default_factory=lambda: np.zeros((0, 0)))
    phases: list[dict[str, Any]] | None = None
    phase_gain: np.ndarray | None = None
    budget: dict[str, Any] | None = None
    delay: np.ndarray | None = None
    power: np.ndarray | None = None
    multiplier: np.ndarray | None = None
    policy_delay: np.ndarray | None = None
    policy_power: np.ndarray | None = None

    optimal_delay_at: np.ndarray | None = None
    power_budget_at: np.ndarray | None = None

    @property
    def delay_excess(self) -> np.ndarray | None:
        """Average delay over D*(E), minus 1 (with a budget; with phases, since the phase
        began and against the phase's D*(E))."""
        if self.budget is None or self.delay is None:
            return None
        best = (
            self.budget["optimal_delay"] if self.optimal_delay_at is None else self.optimal_delay_at
        )
        return self.delay / best - 1.0

    @property
    def power_excess(self) -> np.ndarray | None:
        """Average power over the budget E, minus 1 (with a budget; with phases, since the
        phase began and against the phase's budget)."""
        if self.budget is None or self.power is None:
            return None
        budget = (
            self.budget["power_budget"] if self.power_budget_at is None else self.power_budget_at
        )
        return self.power / budget - 1.0

    def budget_columns(self) -> dict[str, Any]:
        """The per-checkpoint figures of a run under a budget (empty without one)."""
        if self.budget is None:
            return {}
        return {
            "delay": self.delay,
            "power": self.power,
            "delay_excess": self.delay_excess,
            "power_excess": self.power_excess,
            "multiplier": self.multiplier,
            "policy_delay": self.policy_delay,
            "policy_power": self.policy_power,
        }

    @property
    def final_average_reward(self) -> float:
        """The running average reward at the last checkpoint."""
        return float(self.average_reward[-1])

    @property
    def final_regret(self) -> float:
        """t g* - sum r at the last checkpoint."""
        return float(self.regret[-1])

    @property
    def final_coupled_regret(self) -> float:
        """The coupled regret at the last checkpoint."""
        return float(self.coupled_regret[-1])

    @property
    def policy_regret(self) -> np.ndarray:
        """g* of the checkpoint's phase minus the exact gain of the greedy policy."""
        best = self.optimal_gain if self.phase_gain is None else self.phase_gain
        return best - self.greedy_gain

    def summary(self, checkpoints: bool = True) -> dict[str, Any]:
        """JSON-ready summary (``learn --json`` and the results store both write this),
        with the checkpoint lists unless ``checkpoints=False``."""
        out: dict[str, Any] = {
            "seed": self.seed,
            "final_average_reward": self.final_average_reward,
            "regret": self.final_regret,
            "coupled_regret": self.final_coupled_regret,
            "greedy": self.greedy[-1].tolist(),
            "greedy_gain": float(self.greedy_gain[-1]),
            "policy_regret": float(self.policy_regret[-1]),
            "converged_at": self.converged_at,
            "optimal_gain": self.optimal_gain,
            "optimal_policy": self.optimal_policy.tolist(),
            "steps_per_second": self.steps_per_second,
        }
        columns = self.budget_columns()
        if self.phases is not None:
            out["phases"] = self.phases
        if self.budget is not None:
            out["budget"] = self.budget
        if self.budget is not None and self.phases is None:  # in phases: per phase only
            out.update(
                {
                    k: self.budget[k]
                    for k in ("power_budget", "optimal_delay", "optimal_multiplier", "slack")
                }
            )
            out.update({k: float(v[-1]) for k, v in columns.items()})
        if checkpoints:
            out["checkpoints"] = {
                "t": self.t.tolist(),
                "average_reward": self.average_reward.tolist(),
                "regret": self.regret.tolist(),
                "coupled_regret": self.coupled_regret.tolist(),
                "greedy_gain": self.greedy_gain.tolist(),
                **{k: v.tolist() for k, v in columns.items()},
            }
        return out


def _copy(value: Any) -> Any:
    """A copy of a run-state value: arrays and tuples of arrays copied, scalars as they are."""
    if isinstance(value, np.ndarray):
        return value.copy()
    if isinstance(value, tuple):
        return tuple(_copy(v) for v in value)
    return value


@dataclass(eq=False)
class RunPlan:
    """What a run does, built once and checked by :func:`plan_run`: the same for every seed.

    It holds the learner (its settings, kernels, parameters and recipe), the loop's system
    and its exact optimum, the checkpoints, the budget (its form, target and re-planning
    steps), the phases (their systems, optima and starts) and the adaptation. A :class:`Run`
    takes a plan and a seed and holds only what changes as it advances."""

    algo: Algorithm
    settings: Settings
    steps: int
    grid: np.ndarray
    mdp: TabularMDP  # the loop's system (under a budget: the Lagrangian one at lambda*)
    optimal_gain: float
    optimal_policy: np.ndarray
    act: Any
    update: Any
    recipe: tuple[Any, ...]  # see recipe_kernels
    params: np.ndarray
    budget: BudgetSettings | None = None
    form: Form | None = None
    target: Target | None = None
    adapt: AdaptSettings | None = None
    grid_plans: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    phases: list[Phase] | None = None
    phase_targets: list[Target] = field(default_factory=list)
    phase_mdps: list[TabularMDP] = field(default_factory=list)
    phase_optima: list[tuple[float, np.ndarray]] = field(default_factory=list)
    phase_starts: np.ndarray = field(default_factory=lambda: np.zeros(1, dtype=np.int64))
    base_params: np.ndarray | None = None  # the learner's own, before a form's or adapt's
    gaps: bool = False  # zero-probability outcomes between positive ones, in any system

    def workspace(self) -> Any:
        """A new learner's workspace for a run of this plan (each run has its own)."""
        if self.form is not None and self.budget is not None and self.target is not None:
            assert self.base_params is not None
            work = self.form.workspace(
                self.algo, self.settings, self.budget, self.mdp, self.target, self.base_params
            )
        else:
            work = self.algo.workspace(self.settings, self.mdp, self.optimal_policy)
        if self.adapt is not None:
            return (work, np.zeros(ADAPT_STATE_SIZE))
        return work


def _checked_learner(algorithm: str, settings: Settings | None, steps: int) -> tuple[Any, ...]:
    algo: Algorithm = get_algorithm(algorithm)
    settings = settings if settings is not None else algo.settings()
    if not isinstance(settings, algo.settings):
        raise QGreedyUCBError(
            f"settings: expected {algo.settings.__name__} for "
            f"{algorithm!r}, got {type(settings).__name__}"
        )
    if (
        isinstance(steps, bool)
        or not isinstance(steps, int | np.integer)
        or not (1 <= steps <= MAX_STEPS)
    ):
        raise QGreedyUCBError(f"steps={steps!r}: must be an integer from 1 to {MAX_STEPS:.0e}")
    return algo, settings, int(steps)


def _constrained(
    plan: dict[str, Any], budget: BudgetSettings, target: Target | None
) -> dict[str, Any]:
    """A plan's budget part: the form, its target(s), kernels and re-planning steps."""
    if not isinstance(budget, BudgetSettings):
        raise QGreedyUCBError(f"budget: expected BudgetSettings, got {type(budget).__name__}")
    algo, phases = plan["algo"], plan["phases"]
    form = form_of(algo)
    form.check(plan["settings"], budget)
    out: dict[str, Any] = {"form": form}
    if phases is not None:  # each phase its own budget (or the run's) and P1
        targets = []
        for i, p in enumerate(phases):
            try:
                E = budget.power_budget if p.power_budget is None else p.power_budget
                targets.append(budget_target(p.mdp, E))
            except QGreedyUCBError as exc:
                raise QGreedyUCBError(f"alpha_schedule: phase {i + 1}: {exc}") from None
        out["phase_targets"] = targets
        target = targets[0]
        budget = replace(budget, power_budget=target.power_budget)
    out["budget"] = budget
    out["target"] = target = (
        target if target is not None else budget_target(plan["mdp"], budget.power_budget)
    )
    out["mdp"] = target.lagrangian
    out["act"], out["update"] = form.act, form.update
    out["recipe"] = ("budget", algo.name)
    plans = form.plan_steps(plan["steps"])
    out["grid_plans"] = plans[plans <= plan["steps"]]
    return out


def _staged(
    plan: dict[str, Any],
    per_decade: int,
    optimal: tuple[float, np.ndarray] | None,
    phase_optima: Sequence[tuple[float, np.ndarray]] | None,
) -> tuple[dict[str, Any], tuple[float, np.ndarray] | None]:
    """A plan's phase part: the loop's system in each phase (under a budget: the Lagrangian
    ones), their optima, their starts and their checkpoints; and the first phase's optimum."""
    phases = plan["phases"]
    out: dict[str, Any] = {}
    if phases is not None:
        out["phase_mdps"] = (
            [t.lagrangian for t in plan["phase_targets"]]
            if plan.get("form") is not None
            else [p.mdp for p in phases]
        )
    if phases is not None and len(phases) > 1:
        if phase_optima is None:
            phase_optima = [
                (s.gain, s.greedy) for s in (policy_iteration(m) for m in out["phase_mdps"])
            ]
        out["phase_optima"] = [
            (float(g), np.ascontiguousarray(p, dtype=np.int64)) for g, p in phase_optima
        ]
        out["phase_starts"] = np.cumsum([0] + [p.steps for p in phases[:-1]])
        out["grid"] = phase_grid(out["phase_starts"], plan["steps"], per_decade)
        optimal = out["phase_optima"][0]
    elif phase_optima is not None and optimal is None:
        optimal = phase_optima[0]
    return out, optimal


def _adaptive(plan: dict[str, Any], adapt: AdaptSettings) -> dict[str, Any]:
    """A plan's adapt part: the adaptive kernels, their recipe and parameters (refused where
    the learner or the system has no adaptive form)."""
    algo, mdp = plan["algo"], plan["mdp"]
    if not isinstance(adapt, AdaptSettings):
        raise QGreedyUCBError(f"adapt: expected AdaptSettings, got {type(adapt).__name__}")
    check_without_budget(adapt, plan.get("budget"))
    if algo.kernels is None and algo.outcome_counts is None:
        raise QGreedyUCBError(
            f"adapt={adapt.adapt!r}: {algo.name} has no "
            f"adaptive form; allowed with adapt: "
            f"{', '.join(adaptive_learners())}"
        )
    exo = mdp.exogenous
    if adapt.adapt == "restart" and (
        exo is None or exo.n_contexts > 1 or mdp.next_state.shape[2] != 2
    ):
        raise QGreedyUCBError(
            "adapt='restart': its detector watches whether a batch arrived, which "
            "needs the paper's Bernoulli arrivals and a fixed channel; allowed on "
            "this system: adapt='window' or 'none'"
        )
    base = plan["params"]
    if algo.adapt_params is not None:
        base = algo.adapt_params(base)
    start = 0.0 if algo.start_value is None else float(algo.start_value(plan["settings"]))
    args = (
        len(base),
        algo.acts_on == "table",
        -1 if algo.outcome_counts is None else algo.outcome_counts,
        start,
    )
    act, update = adaptive_kernels(algo.act, algo.update, *args)
    return {
        "adapt": adapt,
        "act": act,
        "update": update,
        "recipe": ("adapt", algo.name, *args),
        "params": np.concatenate([base, adapt.to_params()]),
    }


def _plain(algo: Algorithm, settings: Settings) -> tuple[Any, Any, tuple[Any, ...]]:
    """A learner's own ``act``, ``update`` and recipe: for a model-free learner, its kernels
    compiled for the run's choices (:meth:`.Settings.code_choices`: the loop does not branch
    on a setting that cannot change; 5% of Q-greedyUCB's loop, benchmarks/c_loop.py)."""
    if algo.kernels is None:
        return algo.act, algo.update, ("plain", algo.name)
    fixed = settings.code_choices()
    return (*algo.kernels(PLAIN, fixed), ("plain", algo.name, fixed))


def _check_phases(mdp: TabularMDP, phases: list[Phase], budget: BudgetSettings | None) -> None:
    """Refuse phases that would make a given value have no effect: an ``mdp`` other than the
    first phase's system, phases with budgets but no ``budget`` (their budgets would be
    dropped), or a ``budget`` whose power_budget is not the first phase's own."""
    if mdp is not phases[0].mdp and mdp_key(mdp) != mdp_key(phases[0].mdp):
        raise QGreedyUCBError(
            f"mdp={mdp.name!r}: the phases are built for another system (the first is "
            f"{phases[0].mdp.name!r}); give the first phase's system, phases[0].mdp"
        )
    staged = [p.power_budget for p in phases]
    if staged[0] is not None and budget is None:
        raise QGreedyUCBError(
            "phases: they carry power budgets, which only a learner under a budget reads; "
            f"give budget=BudgetSettings(power_budget={staged[0]:g}, ...) or phases "
            "without budgets"
        )
    if staged[0] is not None and budget is not None and budget.power_budget != staged[0]:
        raise QGreedyUCBError(
            f"power_budget={budget.power_budget!r}: has no effect, the phases carry their "
            f"own budgets; give the first phase's, power_budget={staged[0]:g}"
        )


def plan_run(
    mdp: TabularMDP,
    algorithm: str,
    settings: Settings | None = None,
    *,
    steps: int,
    checkpoints_per_decade: int = 20,
    optimal: tuple[float, np.ndarray] | None = None,
    budget: BudgetSettings | None = None,
    target: Target | None = None,
    adapt: AdaptSettings | None = None,
    phases: Sequence[Phase] | None = None,
    phase_optima: Sequence[tuple[float, np.ndarray]] | None = None,
) -> RunPlan:
    """Check a run's arguments and build its :class:`RunPlan` (the arguments of
    :class:`Run`, but the seed). Bad input is refused here, before any step."""
    algo, settings, steps = _checked_learner(algorithm, settings, steps)
    phases = list(phases) if phases else None
    if phases is not None:
        _check_phases(mdp, phases, budget)
        mdp = phases[0].mdp
        check_steps(steps, [(p.alpha, p.steps) for p in phases])
    settings.check_mdp(mdp)
    gaps = any(
        has_gaps(m.next_prob, m.valid) for m in ([mdp] if not phases else [p.mdp for p in phases])
    )
    plan: dict[str, Any] = {
        "algo": algo,
        "settings": settings,
        "steps": steps,
        "phases": phases,
        "mdp": mdp,
        "grid": checkpoint_grid(steps, checkpoints_per_decade),
        "gaps": gaps,
    }
    plan["act"], plan["update"], plan["recipe"] = _plain(algo, settings)
    if budget is not None:
        plan.update(_constrained(plan, budget, target))
    staged, optimal = _staged(plan, checkpoints_per_decade, optimal, phase_optima)
    plan.update(staged)
    if optimal is None:
        sol = policy_iteration(plan["mdp"])
        optimal = (sol.gain, sol.greedy)
    plan["optimal_gain"] = float(optimal[0])
    plan["optimal_policy"] = np.ascontiguousarray(optimal[1], dtype=np.int64)
    S, A = plan["mdp"].valid.shape
    plan["params"] = plan["base_params"] = algo.params(settings, S, A)
    if plan.get("form") is not None:
        plan["params"] = plan["form"].params(plan["base_params"], plan["budget"])
    if adapt is not None:
        plan.update(_adaptive(plan, adapt))
    return RunPlan(**plan)


class Run:
    """One learner on one MDP from one seed, advanced in chunks.

    The whole state (tables, counts, scalars, the learner's workspace, both random streams,
    the step, the state, the shadow optimal policy's state, both reward sums and the
    checkpoints so far) is in :meth:`snapshot`, so a run can be saved,
    resumed and continued with results identical to an uninterrupted one.

    Args:
        mdp: the system.
        algorithm: learner name (see :data:`ALGORITHMS`).
        settings: its settings (defaults when None).
        steps: total steps, >= 1.
        seed: the run's seed; arrivals and the agent draw from streams spawned from it.
        checkpoints_per_decade: density of the log-spaced checkpoints.
        optimal: the exact optimum, if already known (saves a solve); with a budget, the
            optimum of the Lagrangian system at lambda* (``target.lagrangian``).
        budget: run the learner's constrained form under this power budget (problem P1,
            :mod:`.constrained`); None runs it on ``mdp`` as it is (problem P2).
        target: the budget's exact answer, if already known (:func:`.constrained.budget_target`).
        adapt: run the learner's adaptive form (:mod:`.adapt`); None: the learner as it is.
        phases: traffic that changes (:mod:`.phases`): the run follows these phases (``mdp``
            is the first one's system); the last phase lasts to ``steps``.
        phase_optima: the exact optimum of each phase, if already known.
    """

    def __init__(
        self,
        mdp: TabularMDP,
        algorithm: str,
        settings: Settings | None = None,
        *,
        steps: int,
        seed: int = 0,
        checkpoints_per_decade: int = 20,
        optimal: tuple[float, np.ndarray] | None = None,
        budget: BudgetSettings | None = None,
        target: Target | None = None,
        adapt: AdaptSettings | None = None,
        phases: Sequence[Phase] | None = None,
        phase_optima: Sequence[tuple[float, np.ndarray]] | None = None,
        plan: RunPlan | None = None,
    ) -> None:
        if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
            raise QGreedyUCBError(f"seed={seed!r}: must be an integer >= 0")
        if plan is None:
            plan = plan_run(
                mdp,
                algorithm,
                settings,
                steps=steps,
                checkpoints_per_decade=checkpoints_per_decade,
                optimal=optimal,
                budget=budget,
                target=target,
                adapt=adapt,
                phases=phases,
                phase_optima=phase_optima,
            )
        self.plan = plan
        self.seed = int(seed)
        self._start()

    @classmethod
    def from_plan(cls, plan: RunPlan, seed: int = 0) -> Run:
        """A run of ``plan`` from ``seed`` (the plan is shared, not copied)."""
        return cls(plan.mdp, plan.algo.name, steps=plan.steps, seed=seed, plan=plan)

    def _start(self) -> None:
        """The run's own state at step 0: the plan's values it may change (the phase's
        system, optimum, budget and parameters), the tables, both streams, no records."""
        plan = self.plan
        self.algo, self.settings, self.steps = plan.algo, plan.settings, plan.steps
        self.grid, self.grid_plans, self.recipe = plan.grid.copy(), plan.grid_plans, plan.recipe
        self.act, self.update, self.form, self.adapt = plan.act, plan.update, plan.form, plan.adapt
        self.budget, self.target, self.mdp = plan.budget, plan.target, plan.mdp
        self.phases, self.phase_targets = plan.phases, plan.phase_targets
        self.phase_mdps, self.phase_optima = plan.phase_mdps, plan.phase_optima
        self.phase_starts = plan.phase_starts
        self.optimal_gain, self.optimal_policy = plan.optimal_gain, plan.optimal_policy
        self.params = plan.params.copy()
        self._gaps = plan.gaps
        # A model-free learner's own loop takes its parameters as a tuple, a value the steps
        # cannot write, so they are read once rather than at every step: 0.81 -> 0.85 of the
        # C loop for Q-greedyUCB (benchmarks/c_loop.py). The other loops keep the array: as
        # a tuple they ran up to 7% slower (benchmarks/compare.py: fixed, certainty, psrl and
        # the constrained forms).
        self._params_by_value = self.recipe[0] == "plain" and self.algo.kernels is not None
        mdp = self.mdp
        S, A = mdp.valid.shape
        self.valid, self.n_valid = valid_lists(mdp.valid)
        self.shadow = policy_rows(mdp, self.optimal_policy)
        env_rng, agent_rng = seed_streams(self.seed)
        self.state: dict[str, Any] = {
            "t": 0,
            "s": int(mdp.start_state),
            "reward_sum": 0.0,
            "s_shadow": int(mdp.start_state),
            "shadow_sum": 0.0,
            **dict(zip(("Q", "table"), self.algo.start_tables(self.settings, S, A), strict=True)),
            "counts": np.zeros((S, A), dtype=np.int64),
            "scalars": np.zeros(4),
            "work": plan.workspace(),
            "phase": 0,
            "agent_rng": agent_rng,
            "env_rng": env_rng,
            "elapsed": 0.0,
        }
        self.records: dict[str, list[Any]] = {
            "t": [],
            "reward_sum": [],
            "shadow_sum": [],
            "greedy": [],
        }
        if self.form is not None:
            self.records.update({"power_sum": [], "multiplier": [], "policy": []})
        self._compiled = False

    @property
    def t(self) -> int:
        """The slots played so far."""
        return int(self.state["t"])

    @property
    def done(self) -> bool:
        """Whether the run has played all its steps."""
        return self.t >= self.steps

    def _loop(self, n: int) -> None:
        """``n`` steps of the compiled loop (and of the shadow optimal policy)."""
        st = self.state
        mdp = self.mdp
        loop = make_advance(
            self.act,
            self.update,
            mdp.exogenous is not None,
            self._gaps,
            recipe=self.recipe if _ours(self.algo) else None,
        )
        args = (
            st["t"],
            st["s"],
            st["s_shadow"],
            mdp.next_state,
            mdp.next_prob,
            mdp.next_reward,
            self.valid,
            self.n_valid,
            *self.shadow,
            st["Q"],
            st["table"],
            st["counts"],
            st["scalars"],
            tuple(self.params.tolist()) if self._params_by_value else self.params,
            st["work"],
            st["agent_rng"],
            st["env_rng"],
        )
        if not self._compiled:
            loop(0, *args)  # compiles (zero steps change nothing): kept out of the timing
            self._compiled = True
        start = time.perf_counter()
        t, s, s_shadow, total, shadow_total = loop(n, *args)
        st["elapsed"] += time.perf_counter() - start
        st["t"], st["s"], st["s_shadow"] = int(t), int(s), int(s_shadow)
        st["reward_sum"] += float(total)
        st["shadow_sum"] += float(shadow_total)

    def next_checkpoint(self, max_steps: int = CHUNK) -> int:
        """Advance to the next checkpoint, or by ``max_steps``, whichever is first.

        Returns:
            Steps taken (0 when the run is done).
        """
        if self.done:
            return 0
        nxt = int(self.grid[np.searchsorted(self.grid, self.t, side="right")])
        n = min(nxt - self.t, max_steps)
        form = self.form
        plans = self.grid_plans
        if plans.size:
            i = np.searchsorted(plans, self.t, side="right")
            if i < plans.size:
                n = min(n, int(plans[i]) - self.t)
        self._loop(n)
        if form is not None and self.budget is not None and self.t in plans:
            form.replan(self.state, self.mdp, self.settings, self.budget)
        if self.t == nxt:
            rec = self.records
            rec["t"].append(self.t)
            rec["reward_sum"].append(self.state["reward_sum"])
            rec["shadow_sum"].append(self.state["shadow_sum"])
            if form is None:
                state = self.state
                if self.adapt is not None:  # the learner's own work is inside
                    state = {**state, "work": state["work"][0]}
                rec["greedy"].append(self.algo.greedy(state, self.mdp))
            else:
                policy = form.policy(self.state, self.mdp)
                rec["greedy"].append(policy.argmax(axis=1))
                rec["policy"].append(policy)
                rec["power_sum"].append(form.power_sum(self.state))
                rec["multiplier"].append(form.multiplier(self.state))
            if self.phases is not None and len(self.phases) > 1:
                here = int(np.searchsorted(self.phase_starts, self.t, side="right")) - 1
                if here != self.state["phase"] and self.t == self.phase_starts[here]:
                    self._set_phase(here, enter=True)
        return n

    def _set_phase(self, i: int, enter: bool = False) -> None:
        """Use phase ``i``'s arrays in the loop (``enter``: traffic changes now, so a
        learner that holds the costs it knows gets the new phase's)."""
        assert self.phases is not None
        self.state["phase"] = i
        self.mdp = self.phase_mdps[i]
        self.optimal_gain, self.optimal_policy = self.phase_optima[i]
        self.shadow = policy_rows(self.mdp, self.optimal_policy)
        if self.budget is not None and self.form is not None:  # the phase's budget and P1
            self.target = self.phase_targets[i]
            self.budget = replace(self.budget, power_budget=self.target.power_budget)
            self.params[len(self.params) - len(BUDGET_KEYS) + P_POWER_BUDGET] = (
                self.target.power_budget
            )
            work = self.state["work"]
            if isinstance(work[-1], np.ndarray) and work[-1].shape == (BUDGET_STATE_SIZE,):
                work[-1][S_LAGRANGE] = self.target.multiplier
            if enter:  # the scheduler is told its new budget: a planner plans for it now
                self.form.replan(self.state, self.mdp, self.settings, self.budget)
        # (a constrained form holds its own arrays and reads the phase's costs from self.mdp)
        if enter and self.algo.on_phase is not None and self.form is None:
            work = self.state["work"] if self.adapt is None else self.state["work"][0]
            self.algo.on_phase(work, self.mdp, self.optimal_policy)

    def advance(
        self, progress: Callable[[int], None] | None = None, until: int | None = None
    ) -> Run:
        """Advance to the end (or to step ``until``), calling ``progress(steps)`` per chunk."""
        stop = self.steps if until is None else min(until, self.steps)
        while self.t < stop:
            n = self.next_checkpoint(max_steps=min(CHUNK, stop - self.t))
            if progress is not None:
                progress(n)
        return self

    def snapshot(self) -> dict[str, Any]:
        """Everything needed to resume: plain values and copies of arrays."""
        return {
            "algorithm": self.algo.name,
            "settings": self.settings.as_dict(),
            "steps": self.steps,
            "seed": self.seed,
            "grid": self.grid.copy(),
            "optimal_gain": self.optimal_gain,
            "optimal_policy": self.optimal_policy.copy(),
            "budget": None if self.budget is None else self.budget.as_dict(),
            "adapt": None if self.adapt is None else self.adapt.as_dict(),
            "phase_optima": (
                None
                if self.phases is None or len(self.phases) < 2
                else [(g, p.copy()) for g, p in self.phase_optima]
            ),
            "state": {k: _copy(v) for k, v in self.state.items()},
            "records": {k: list(v) for k, v in self.records.items()},
        }

    @classmethod
    def restore(
        cls, mdp: TabularMDP, snap: dict[str, Any], phases: Sequence[Phase] | None = None
    ) -> Run:
        """Rebuild a run from :meth:`snapshot` (on the same MDP, or the same phases)."""
        settings = make_settings(snap["algorithm"], **snap["settings"])
        budget, adapt = snap.get("budget"), snap.get("adapt")
        optima = snap.get("phase_optima")
        run = cls(
            mdp,
            snap["algorithm"],
            settings,
            steps=snap["steps"],
            seed=snap["seed"],
            optimal=None if optima else (snap["optimal_gain"], snap["optimal_policy"]),
            budget=None if budget is None else BudgetSettings(**budget),
            adapt=None if adapt is None else AdaptSettings(**adapt),
            phases=phases,
            phase_optima=optima,
        )
        run.grid = np.asarray(snap["grid"])
        run.state = {k: _copy(v) for k, v in snap["state"].items()}
        run.records = {k: list(v) for k, v in snap["records"].items()}
        if run.phases is not None and len(run.phases) > 1:
            run._set_phase(int(run.state["phase"]))
        return run

    def _expected_reward(self, t: np.ndarray) -> np.ndarray:
        """Sum of the phase-wise optimal gains over the first ``t`` steps, per checkpoint."""
        starts = self.phase_starts
        gains = np.array([g for g, _ in self.phase_optima])
        out = np.zeros(len(t))
        for i, start in enumerate(starts):
            end = starts[i + 1] if i + 1 < len(starts) else np.inf
            out += gains[i] * np.clip(np.minimum(t, end) - start, 0, None)
        return out

    def _phase_summaries(
        self, t: np.ndarray, which: np.ndarray, optimal: np.ndarray, coupled: np.ndarray
    ) -> list[dict[str, Any]]:
        """Per phase: alpha, start, steps, optimal gain and policy, recovered_after (steps
        from the phase's start until the greedy policy is the phase's optimum and stays so
        to its end; None if it never does, or the phase is not over) and the coupled regret
        within the phase."""
        assert self.phases is not None
        out = []
        ends = [*self.phase_starts[1:], self.steps]
        for i, phase in enumerate(self.phases):
            start, end = int(self.phase_starts[i]), int(ends[i])
            mine = np.flatnonzero(which == i)
            recovered = None
            if mine.size and t[mine[-1]] == end and optimal[mine[-1]]:
                bad = mine[~optimal[mine]]
                first = mine[np.searchsorted(mine, bad[-1]) + 1] if bad.size else mine[0]
                recovered = int(t[first] - start)
            before = coupled[mine[0] - 1] if mine.size and mine[0] > 0 else 0.0
            within = float(coupled[mine[-1]] - before) if mine.size else float("nan")
            gain, policy = self.phase_optima[i]
            out.append(
                {
                    "alpha": phase.alpha,
                    "start": start,
                    "steps": end - start,
                    "optimal_gain": gain,
                    "optimal_policy": policy.tolist(),
                    "recovered_after": recovered,
                    "coupled_regret": within,
                }
            )
        return out

    def _budget_curves(
        self,
        t: np.ndarray,
        sums: np.ndarray,
        which: np.ndarray,
        gains: np.ndarray,
        mdps: list[TabularMDP],
        keys: list[bytes],
    ) -> dict[str, Any]:
        """What a budget run's trace adds: the target, the delay and power since the phase
        began, the multiplier, and the exact delay and power of each recorded policy (a
        randomised form's ``gains`` become its policies' Lagrangian gains, in place)."""
        assert self.form is not None and self.target is not None and self.budget is not None
        staged = self.phases is not None and len(self.phases) > 1
        targets = self.phase_targets if staged else [self.target]
        lam = np.array([tg.multiplier for tg in targets])[which]
        power = np.asarray(self.records["power_sum"], dtype=float)
        # Since the phase began (the run, without phases): reward = -(delay + lambda*
        # power), so the delay sum follows from the two sums.
        start = self.phase_starts[which] if staged else np.zeros(len(t), dtype=np.int64)
        at = {
            0: (0.0, 0.0),
            **{int(x): (float(r), float(p)) for x, r, p in zip(t, sums, power, strict=True)},
        }
        r0 = np.array([at[int(x)][0] for x in start])
        p0 = np.array([at[int(x)][1] for x in start])
        span = np.maximum(t - start, 1)
        delay = (-(sums - r0) - lam * (power - p0)) / span
        pd_, pp_ = np.empty(len(t)), np.empty(len(t))
        for i, pol in enumerate(self.records["policy"]):
            _, pd_[i], pp_[i] = POLICY_SCORES.score(mdps[which[i]], keys[which[i]], np.asarray(pol))
            if self.form.randomised:
                gains[i] = -(pd_[i] + lam[i] * pp_[i])
        first = targets[0]
        rule = {k: v for k, v in self.budget.as_dict().items() if k != "power_budget"}
        extra = {
            # in phases each phase has its own target, in the phases' summaries only
            "budget": rule if staged else {**rule, **first.to_dict()},
            "delay": delay,
            "power": (power - p0) / span,
            "multiplier": np.asarray(self.records["multiplier"], dtype=float),
            "policy_delay": pd_,
            "policy_power": pp_,
        }
        if staged:
            extra["optimal_delay_at"] = np.array([tg.delay for tg in targets])[which]
            extra["power_budget_at"] = np.array([tg.power_budget for tg in targets])[which]
        return extra

    def _phase_budgets(self, extra: dict[str, Any], which: np.ndarray) -> None:
        """Each phase's summary in ``extra`` gets its target and where the run ended it."""
        for i, summary in enumerate(extra["phases"]):
            tg = self.phase_targets[i]
            last = np.flatnonzero(which == i)
            summary.update(tg.to_dict())
            if last.size:
                j = last[-1]
                summary.update(
                    {
                        "delay": float(extra["delay"][j]),
                        "power": float(extra["power"][j]),
                        "delay_excess": float(extra["delay"][j] / tg.delay - 1.0),
                        "power_excess": float(extra["power"][j] / tg.power_budget - 1.0),
                        "multiplier": float(extra["multiplier"][j]),
                        "policy_delay": float(extra["policy_delay"][j]),
                        "policy_power": float(extra["policy_power"][j]),
                    }
                )

    def trace(self, tol: float = 1e-9) -> Trace:
        """The learning curve so far, with the exact gain of every recorded greedy policy."""
        t = np.asarray(self.records["t"], dtype=np.int64)
        sums = np.asarray(self.records["reward_sum"], dtype=float)
        shadow = np.asarray(self.records["shadow_sum"], dtype=float)
        greedy = np.asarray(self.records["greedy"], dtype=np.int64).reshape(len(t), -1)
        staged = self.phases is not None and len(self.phases) > 1
        # the phase of each checkpoint: phase i holds the steps start_i + 1 .. start_{i+1}
        which = (
            (np.searchsorted(self.phase_starts, t, side="left") - 1).clip(0)
            if staged
            else np.zeros(len(t), dtype=np.int64)
        )
        mdps = self.phase_mdps if staged else [self.mdp]
        keys = [mdp_key(m) for m in mdps]
        gains = np.empty(len(t))
        for i, pol in enumerate(greedy):
            gains[i] = POLICY_SCORES.score(mdps[which[i]], keys[which[i]], pol)[0]
        best = (
            np.array([g for g, _ in self.phase_optima])[which]
            if staged
            else np.full(len(t), self.optimal_gain)
        )
        elapsed = self.state["elapsed"]
        extra: dict[str, Any] = {}
        if self.form is not None:
            extra = self._budget_curves(t, sums, which, gains, mdps, keys)
        optimal = gains >= best - tol * (1.0 + np.abs(best))
        converged_at = None
        if len(t) and optimal[-1]:
            bad = np.flatnonzero(~optimal)
            converged_at = int(t[bad[-1] + 1]) if bad.size else int(t[0])
        expected = t * self.optimal_gain
        coupled = shadow - sums
        if staged:
            extra["phase_gain"] = best
            expected = self._expected_reward(t)
            extra["phases"] = self._phase_summaries(t, which, optimal, coupled)
            if self.form is not None:
                self._phase_budgets(extra, which)
        return Trace(
            algorithm=self.algo.name,
            settings=self.settings.as_dict(),
            seed=self.seed,
            steps=self.steps,
            t=t,
            average_reward=sums / np.maximum(t, 1),
            regret=expected - sums,
            coupled_regret=coupled,
            greedy=greedy,
            greedy_gain=gains,
            optimal_gain=self.optimal_gain,
            optimal_policy=self.optimal_policy,
            converged_at=converged_at,
            steps_per_second=self.t / elapsed if elapsed > 0 else float("nan"),
            Q=self.state["Q"].copy(),
            **extra,
        )


class PolicyScores:
    """Exact ``(gain, cost, power)`` of policies, remembered across runs of this process.

    The runs of one system (seeds, learners) record many of the same greedy policies, so a
    worker that runs them evaluates each policy once, not once a run (about half the
    evaluations of a reproduction). Keys are :func:`mdp_key` and the policy's bytes; the
    oldest entries go when the keys pass ``max_bytes``."""

    def __init__(self, max_bytes: int = 64 << 20) -> None:
        self.max_bytes = max_bytes
        self.entries: OrderedDict[tuple[bytes, bytes], tuple[float, float, float]] = OrderedDict()
        self.bytes = 0
        self.tables = Latest(None, 64)  # each MDP's reward, cost and power tables

    def clear(self) -> None:
        """Forget every score."""
        self.entries.clear()
        self.tables.clear()
        self.bytes = 0

    def score(self, mdp: TabularMDP, key: bytes, policy: np.ndarray) -> tuple[float, float, float]:
        """The exact ``(gain, cost, power)`` of ``policy`` on ``mdp`` (``key``: its
        :func:`mdp_key`), evaluated once a process."""
        arr = np.ascontiguousarray(policy)  # (S,) actions or (S, A) probabilities
        entry = (key, f"{arr.dtype.str}{arr.shape}".encode() + arr.tobytes())
        found = self.entries.get(entry)
        if found is not None:
            self.entries.move_to_end(entry)
            return found
        found = self.entries[entry] = self._evaluated(mdp, key, arr)
        self.bytes += len(entry[1]) + 100
        while self.bytes > self.max_bytes and self.entries:
            old, _ = self.entries.popitem(last=False)
            self.bytes -= len(old[1]) + 100
        return found

    def _evaluated(
        self, mdp: TabularMDP, key: bytes, policy: np.ndarray
    ) -> tuple[float, float, float]:
        """``(gain, cost, power)`` of ``policy``: in one compiled call where the chain is
        small (:func:`.evaluate.long_run_averages`), else by :func:`.evaluate.evaluate`."""
        from ..solve.evaluate import long_run_averages

        tables = self.tables.get(key)
        if tables is None:
            cost = mdp.delay[:, None] + mdp.drop_penalty * mdp.expected_drops()
            tables = self.tables.keep(key, np.stack([mdp.reward, cost, mdp.power]))
        averages = long_run_averages(mdp, mdp.policy_matrix(policy), tables)
        if averages is not None:
            return float(averages[0]), float(averages[1]), float(averages[2])
        sol = evaluate(mdp, policy, bias=False)
        return sol.gain, sol.cost, sol.power


# A process-wide cache (qgreedyucb.caches lists it; caches.clear() empties it).
POLICY_SCORES = PolicyScores()
register("learn.runner.POLICY_SCORES", POLICY_SCORES.clear)


def run(
    mdp: TabularMDP,
    algorithm: str = "qgreedyucb",
    settings: Settings | None = None,
    *,
    steps: int,
    seed: int = 0,
    checkpoints_per_decade: int = 20,
    progress: Callable[[int], None] | None = None,
) -> Trace:
    """Run one learner for ``steps`` slots and return its :class:`Trace`.

    Example:
        >>> from qgreedyucb import QueueSystem
        >>> trace = run(QueueSystem(6, 3, 3, 0.4).mdp(), "qlearning", steps=10_000, seed=1)
        >>> int(trace.t[-1])
        10000
    """
    r = Run(
        mdp,
        algorithm,
        settings,
        steps=steps,
        seed=seed,
        checkpoints_per_decade=checkpoints_per_decade,
    )
    return r.advance(progress).trace()


# --- many seeds on many cores -------------------------------------------------------------


def _one(args: tuple[Any, ...]) -> Trace:
    mdp, algorithm, settings, steps, seed, per_decade, optimal, extra = args
    r = Run(
        mdp,
        algorithm,
        settings,
        steps=steps,
        seed=seed,
        checkpoints_per_decade=per_decade,
        optimal=optimal,
        **extra,
    )
    return r.advance(tick).trace()


def _ours(algo: Algorithm) -> bool:
    """Whether a learner's kernels are the toolkit's own (``qgreedyucb.learn``): only those
    loops are cached on disk, whose key is a digest of that code; a learner defined
    elsewhere is compiled in memory, so an edit to it is never hidden by a cached loop."""
    return all(
        getattr(getattr(f, "py_func", f), "__module__", "").startswith("qgreedyucb.learn.")
        for f in (algo.act, algo.update)
    )


def recipe_kernels(recipe: tuple[Any, ...]) -> tuple[Any, Any]:
    """A learner's ``act`` and ``update`` from a recipe that any process can follow:
    ``("plain", name)`` (``("plain", name, fixed)`` for a model-free learner: its kernels
    for the choices ``fixed``), ``("budget", name)`` (its constrained form) or ``("adapt", name,
    offset, relax_table, seen_index, table_start)`` (its adaptive form). The disk-cached
    loops (:func:`.kernel._cached_loop`) are built around these."""
    kind, algo = recipe[0], get_algorithm(recipe[1])
    if kind == "plain":
        if len(recipe) > 2 and algo.kernels is not None:  # compiled for these choices
            return algo.kernels(PLAIN, recipe[2])
        return algo.act, algo.update
    if kind == "budget":
        form = form_of(algo)
        return form.act, form.update
    if kind == "adapt":
        return adaptive_kernels(algo.act, algo.update, *recipe[2:])
    raise QGreedyUCBError(f"recipe={recipe!r}: unknown kind; allowed: plain, budget, adapt")


def warm_up(
    algorithm: str,
    budget: bool = False,
    adapt: bool = False,
    choices: tuple[tuple[str, str], ...] = (),
) -> None:
    """Compile the loop for ``algorithm`` (before forking workers, so they inherit it;
    ``budget``: its constrained form; ``adapt``: its adaptive form; ``choices``: the
    learner's choices its loop is compiled for, :meth:`.Settings.choice_items`, default
    its defaults)."""
    from ..system import QueueSystem

    mdp = QueueSystem(3, 1, 1, 0.5).mdp()
    Run(
        mdp,
        algorithm,
        get_algorithm(algorithm).settings(**dict(choices)),
        steps=2,
        optimal=(0.0, np.zeros(4, dtype=np.int64)),
        budget=BudgetSettings(power_budget=1.0) if budget else None,
        adapt=AdaptSettings(adapt="restart") if adapt else None,
    ).advance()


def run_seeds(
    mdp: TabularMDP,
    algorithm: str,
    settings: Settings | None = None,
    *,
    steps: int,
    seeds: Sequence[int],
    workers: int | None = None,
    checkpoints_per_decade: int = 20,
    progress: Callable[[int], None] | None = None,
    budget: BudgetSettings | None = None,
    adapt: AdaptSettings | None = None,
    phases: Sequence[Phase] | None = None,
) -> list[Trace]:
    """Run one learner from several seeds, in parallel over ``workers`` processes
    (``budget``: its constrained form under that power budget; ``adapt``: its adaptive
    form; ``phases``: traffic in phases, ``mdp`` their first; see :class:`Run`).

    Results do not depend on ``workers``: each seed's run is self-contained. ``progress`` is
    called with the number of steps done since its last call.
    """
    algo = get_algorithm(algorithm)
    settings = settings if settings is not None else algo.settings()
    check_workers(workers)
    target = None
    if budget is not None:
        form_of(algo).check(settings, budget)
        target = budget_target(mdp, budget.power_budget)
    sol = policy_iteration(mdp if target is None else target.lagrangian)
    optimal = (sol.gain, sol.greedy)
    extra: dict[str, Any] = {"budget": budget, "target": target, "adapt": adapt}
    if phases is not None:
        extra["phases"] = list(phases)
        if budget is None:  # under a budget each run solves its phases' Lagrangian systems
            extra["phase_optima"] = [
                (s.gain, s.greedy) for s in (policy_iteration(p.mdp) for p in phases)
            ]
    plan_run(mdp, algorithm, settings, steps=steps, optimal=optimal, **extra)  # refuse bad input
    if progress is not None:
        progress(0)  # the input is good: a bar may show from here
    tasks = [
        (mdp, algorithm, settings, steps, int(s), checkpoints_per_decade, optimal, extra)
        for s in seeds
    ]
    results = dict(
        map_unordered(
            _one,
            tasks,
            workers=workers,
            progress=progress,
            warm=lambda: warm_up(
                algorithm, budget is not None, adapt is not None, settings.choice_items()
            ),
        )
    )
    return [results[i] for i in range(len(tasks))]
