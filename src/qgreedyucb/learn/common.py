"""Pieces every learner shares: greedy choices over valid actions and the step size.

``valid`` is the (S, A) array of each state's valid actions (padded), ``n_valid`` (S,) their
count; a learner only ever looks at ``valid[s, :n_valid[s]]``. The helpers index the 2-D
tables directly instead of taking row views: in the compiled loop that is several times
faster.

Names: ``Q`` is a learner's (S, A) table of action values; ``q`` is always a queue length.
"""

from __future__ import annotations

import math
import operator
from collections.abc import Callable
from dataclasses import dataclass, field, fields
from typing import TYPE_CHECKING, Any

import numba
import numpy as np
from numba import njit

from ..caches import process_cache
from ..errors import QGreedyUCBError
from .rng import randint, uniform

if TYPE_CHECKING:
    from ..mdp import TabularMDP

TIES = ("random", "lowest")

# The compiled loops index with ``ix(i)``: an unsigned index skips Numba's negative-index
# wraparound (a compare and a select at every index), and every index here is non-negative.
# It is a cast, free in machine code; in the loop it is worth about 25% (measured:
# benchmarks/c_loop.py). Array indices written without it stay correct, only slower. With
# Numba disabled (the plain-Python loop of ``bench``, coverage) it is the cheapest identity
# on integers, so the interpreted loop pays no NumPy scalar for it.
ix: Callable[[Any], Any] = (
    operator.index
    if numba.config.DISABLE_JIT  # type: ignore[attr-defined]
    else np.uintp
)


@njit(inline="always")
def max_valid(table: np.ndarray, s: int, valid: np.ndarray, n_valid: np.ndarray) -> float:
    """``max_a table[s, a]`` over the valid actions of ``s``."""
    row = ix(s)
    best = table[row, ix(valid[row, 0])]
    for j in range(1, n_valid[row]):
        v = table[row, ix(valid[row, ix(j)])]
        if v > best:
            best = v
    return best


@njit(inline="always")
def argmax_valid(
    table: np.ndarray,
    s: int,
    valid: np.ndarray,
    n_valid: np.ndarray,
    random_ties: bool,
    rng: np.ndarray,
) -> int:
    """Greedy valid action of ``s``; ties broken uniformly at random (one draw) or lowest."""
    # One exit point: inlined early returns compile to much slower code here.
    row = ix(s)
    n = n_valid[row]
    best = table[row, ix(valid[row, 0])]
    arg = valid[row, 0]
    count = 1
    for j in range(1, n):
        v = table[row, ix(valid[row, ix(j)])]
        if v > best:
            best = v
            arg = valid[row, ix(j)]
            count = 1
        elif v == best:
            count += 1
    if count > 1 and random_ties:
        pick = randint(rng, count)
        for j in range(n):
            if table[row, ix(valid[row, ix(j)])] == best:
                if pick == 0:
                    arg = valid[row, ix(j)]
                    break
                pick -= 1
    return arg


# --- how a model-free learner reads its tables -------------------------------------------
# A model-free learner reads its tables only through three functions, so that one learner can
# run on one cost (these, PLAIN) or on two costs at once, delay and power, whose tables are
# read as one (``budget.COMBINED``: the learner's constrained form). ``work`` is what the
# reader needs besides the table (unused here) and ``which`` says which of the learner's two
# tables is read (0: ``Q``, 1: ``table``).


@njit(inline="always")
def plain_best(Q, x, valid, n_valid, work, which):
    """``max_a Q[x, a]`` over the valid actions of ``x``."""
    return max_valid(Q, x, valid, n_valid)


@njit(inline="always")
def plain_argmax(table, x, valid, n_valid, random_ties, rng, work, which):
    """The greedy valid action of ``x`` (see :func:`argmax_valid`)."""
    return argmax_valid(table, x, valid, n_valid, random_ties, rng)


@njit(inline="always")
def plain_is_greedy(Q, x, a, valid, n_valid, work, which):
    """Whether ``a`` maximises ``Q[x, .]``."""
    return Q[ix(x), ix(a)] == max_valid(Q, x, valid, n_valid)


PLAIN = (plain_best, plain_argmax, plain_is_greedy)


Fixed = tuple[tuple[int, float], ...]  # (kernel index, value) compiled in: Settings.code_choices


@process_cache
def param_reader(index: int, fixed: Fixed = ()) -> Any:
    """A compiled ``read(params)``: the value ``fixed`` gives the kernel index ``index``,
    as a constant of the machine code, or else ``params[index]``.

    A learner's kernels read their choices (:meth:`Settings.code_choices`) through it, so
    the loop of a run is compiled for the run's choices: a branch on a setting that cannot
    change costs the loop about 5% even when it is always taken the same way (measured:
    ``benchmarks/c_loop.py``). With ``fixed=()`` (the kernels every process shares) every
    setting is read from ``params``."""
    values = dict(fixed)
    if index in values:
        value = values[index]

        @njit(inline="always")
        def read(params):
            return value

    else:

        @njit(inline="always")
        def read(params):
            return params[index]

    return read


@process_cache
def epsilon_greedy_act(
    epsilon_index: int, ties_index: int, readers: tuple[Any, ...] = PLAIN, fixed: Fixed = ()
) -> Any:
    """The ``act`` of an epsilon-greedy learner whose settings hold epsilon and the tie rule
    (0 = random) at these kernel indices (learners with the same layout share one function,
    and so one compiled loop per update); ``readers`` as in :data:`PLAIN`, ``fixed`` as in
    :func:`param_reader`."""
    argmax = readers[1]
    ties = param_reader(ties_index, fixed)

    @njit(inline="always")
    def act(s, t, Q, table, counts, scalars, valid, n_valid, params, work, rng):
        if uniform(rng) < params[epsilon_index]:
            a = valid[ix(s), ix(randint(rng, n_valid[ix(s)]))]
        else:
            a = argmax(Q, s, valid, n_valid, ties(params) == 0.0, rng, work, 0)
        return a

    return act


@process_cache
def follow_work_policy(index: int) -> tuple[Any, Callable[..., np.ndarray]]:
    """``(act, policy)`` of a learner that keeps the policy it follows in ``work[index]``
    (an (S,) array of actions): the compiled ``act`` and :attr:`Algorithm.policy`."""

    @njit(inline="always")
    def act(s, t, Q, table, counts, scalars, valid, n_valid, params, work, rng):
        return work[index][ix(s)]

    def policy(state: dict[str, Any], mdp: TabularMDP) -> np.ndarray:
        return np.asarray(state["work"][index])

    return act, policy


# The step-size rules (the setting ``step``), in the kernel by their index here.
STEP_RULES = ("harmonic", "power", "constant", "global")


@njit(inline="always")
def step_size(k: float, t: float, rule: float, phi: float, theta: float, omega: float) -> float:
    """The step size of an update whose pair has ``k`` visits, in slot ``t``, by the rule
    of index ``rule`` in :data:`STEP_RULES`:

    - ``harmonic``: ``phi / (k + theta)`` (paper Section 3.2, with phi = theta = 1);
    - ``power``: ``phi / (k + theta)**omega``, omega in (0.5, 1] (the Robbins-Monro range;
      Even-Dar and Mansour 2003's polynomial rates);
    - ``constant``: ``phi`` (tracking: never settles);
    - ``global``: ``phi / (t + theta)``, the global clock in place of the pair's count.
    """
    if rule == 0.0:
        gamma = phi / (k + theta)
    elif rule == 1.0:
        gamma = phi / (k + theta) ** omega
    elif rule == 2.0:
        gamma = phi
    else:
        gamma = phi / (t + theta)
    return gamma


def setting(
    default: Any,
    help: str,
    *,
    choices: tuple[str, ...] | None = None,
    state: bool = False,
    kernel: bool = True,
    needs: tuple[str, tuple[str, ...]] | None = None,
    search: tuple[float, float, str] | bool | None = None,
    named_when_set: bool = False,
) -> Any:
    """Declare one learner setting: its default, its help text (shown by ``--help``) and,
    for a string setting, its allowed values; ``state=True`` marks a state index (checked
    against the MDP); ``kernel=False`` a setting the kernel does not read from its
    parameters (such as a policy, turned into arrays by the learner's workspace);
    ``needs=(other, values)``: the setting has an effect only while the setting ``other``
    is one of ``values`` (:func:`check_applies` refuses it away from its default
    otherwise); ``search``: where a tuner looks for it (``qgreedyucb tune``): ``(low, high,
    "log" | "linear")`` for a number (inside its allowed values), True for a string setting
    (all its choices); None: it is not tuned unless asked for. ``named_when_set``: a
    setting added after runs were stored, left out of :meth:`Settings.as_stored` at its
    default, so that those runs keep their ids."""
    return field(
        default=default,
        metadata={
            "help": help,
            "choices": choices,
            "state": state,
            "kernel": kernel,
            "needs": needs,
            "search": search,
            "named_when_set": named_when_set,
        },
    )


def check_applies(settings: Any) -> None:
    """Refuse a setting that has no effect in the combination given: one set away from its
    default while the setting it ``needs`` has another value (``multiplier_rule='pid'`` with
    ``v=100``). At its default a setting is taken anywhere, since it then changes nothing
    either way (and a run's stored settings name every field)."""
    for f in fields(settings):
        need = f.metadata.get("needs")
        if need is None:
            continue
        other, values = need
        value, current = getattr(settings, f.name), getattr(settings, other)
        if current not in values and value != f.default:
            wanted = " or ".join(f"{other}={v!r}" for v in values)
            raise QGreedyUCBError(
                f"{f.name}={value!r}: has an effect only with {wanted}, and {other} is "
                f"{current!r}; drop {f.name} or set {other}"
            )


def _normalise(settings: Any, f: Any, only: str) -> None:
    """One value, one form: a ``float`` setting given a whole number (or a NumPy number) is
    that float, and an ``int`` setting given a whole float (``1e4``, as TOML reads it) or a
    NumPy integer is that int, so that equal settings give equal run ids. Anything else is
    left for the checks to refuse by name."""
    value = getattr(settings, f.name)
    if isinstance(value, bool) or not isinstance(value, int | float | np.number):
        return
    kind = str(f.type)
    if kind != only:
        return
    if kind == "float":
        object.__setattr__(settings, f.name, float(value))
    elif kind == "int" and float(value).is_integer() and math.isfinite(float(value)):
        object.__setattr__(settings, f.name, int(value))


@dataclass(frozen=True)
class Settings:
    """Base of every learner's settings: validated, frozen, packed into a float array.

    Each field is declared once with :func:`setting`; the command line, experiment files and
    JSON output all read their options from these declarations, and the kernel's parameter
    indices come from :meth:`index`, so a reordered field cannot make the kernel read the
    wrong value.
    """

    def __post_init__(self) -> None:
        for f in fields(self):
            _normalise(self, f, "int")  # 1e4 for a count, before it is checked
            choices = f.metadata.get("choices")
            if choices is not None:
                check_choice(f.name, getattr(self, f.name), choices)
            elif f.metadata.get("state"):
                check_index(f.name, getattr(self, f.name))
        self.validate()
        check_applies(self)
        for f in fields(self):
            _normalise(self, f, "float")  # after: a refusal names the value as given

    def validate(self) -> None:  # overridden
        """Refuse bad values, each with a message naming the setting, its value and what is
        allowed."""

    @classmethod
    def index(cls, *names: str) -> tuple[int, ...]:
        """Positions of the named fields in :meth:`to_params` (the kernel's indices)."""
        order = [f.name for f in fields(cls)]
        missing = [n for n in names if n not in order]
        if missing:
            raise AttributeError(f"{cls.__name__} has no setting {missing[0]!r}")
        return tuple(order.index(n) for n in names)

    def to_params(self) -> np.ndarray:
        """The settings as a float64 array for the compiled kernel (a string setting as the
        index of its value among its choices; a ``kernel=False`` setting as NaN)."""
        out = []
        for f in fields(self):
            v = getattr(self, f.name)
            choices = f.metadata.get("choices")
            if not f.metadata.get("kernel", True):
                out.append(float("nan"))
            else:
                out.append(float(choices.index(v) if choices is not None else v))
        return np.array(out, dtype=np.float64)

    def choice_items(self) -> tuple[tuple[str, str], ...]:
        """``(name, value)`` of each setting with choices that the kernel reads: what a
        learner's compiled loop depends on besides the learner (see :meth:`code_choices`)."""
        return tuple(
            (f.name, getattr(self, f.name))
            for f in fields(self)
            if f.metadata.get("choices") is not None and f.metadata.get("kernel", True)
        )

    def code_choices(self) -> tuple[tuple[int, float], ...]:
        """``(kernel index, value)`` of each setting with choices (ties, target, step, ...):
        a choice selects code, so a learner's loop is compiled for the run's choices
        (:func:`param_reader`) rather than branching on them at every step."""
        names = dict(self.choice_items())
        params = self.to_params()
        return tuple((i, float(params[i])) for i, f in enumerate(fields(self)) if f.name in names)

    def as_dict(self) -> dict[str, object]:
        """Every setting by name."""
        return {f.name: getattr(self, f.name) for f in fields(self)}

    def as_stored(self) -> dict[str, object]:
        """The settings as run specs and files hold them (a run's id hashes these): every
        one by name, but a ``named_when_set`` setting only away from its default."""
        return {
            f.name: getattr(self, f.name)
            for f in fields(self)
            if not (f.metadata.get("named_when_set") and getattr(self, f.name) == f.default)
        }

    def check_mdp(self, mdp: TabularMDP) -> None:
        """Checks that need the system: every state setting names a state of ``mdp``."""
        S = mdp.n_states
        for f in fields(self):
            value = getattr(self, f.name)
            if f.metadata.get("state") and value >= S:
                raise QGreedyUCBError(
                    f"{f.name}={value!r}: must be a state of the system, 0..{S - 1}"
                )


@dataclass(frozen=True)
class Algorithm:
    """A learner, declared once in its own module: name, settings type, the compiled
    ``act``/``update`` pair the loop inlines, and its citation.

    Attributes:
        in_paper: whether the paper compares against it.
        prepare: builds the kernel parameters from the settings and (S, A) when they need
            the MDP (default: :meth:`Settings.to_params`).
        make_workspace: builds the learner's ``work`` arrays from the settings, the MDP and
            the exact optimal policy (see :meth:`workspace`); a learner that uses known
            structure reads it here, from :attr:`TabularMDP.exogenous`, never the law it has
            to learn.
        policy: the learner's greedy policy from its run state, for a learner whose policy
            is not the argmax of ``Q`` (default: argmax of Q, lowest on ties; see
            :meth:`greedy`).
        start_value: the value ``Q`` and ``table`` start from (default 0).
        kernels: for a model-free learner, ``kernels(readers, fixed=()) -> (act, update)``
            builds its kernels around the table readers (:data:`PLAIN` gives ``act`` and
            ``update``), with the choices ``fixed`` compiled in (:func:`param_reader`; a run
            passes its own, :meth:`Settings.code_choices`); a learner with it has a
            constrained form (:mod:`.constrained`).
        acts_on: which table the learner is greedy on, ``"Q"`` or ``"table"``.
        power_params: the kernel parameters of the learner's power table in its
            constrained form, from its own (default: the same; Q-greedyUCB adds its bonus to
            the delay table only).
        constrained: for a learner without ``kernels``, builds its own constrained form
            (a :class:`~.budget.Form`; ``certainty``: the P1 linear program).
        outcome_counts: the position in ``work`` of the learner's counts of the exogenous
            outcomes, for a learner that counts them (its adaptive form forgets them,
            :mod:`.adapt`); None for the others.
        adapt_params: its kernel parameters in its adaptive form, from its own.
        on_phase: called as ``on_phase(work, mdp, optimal_policy)`` when traffic enters a
            new phase, for a learner that holds what it knows of the system: ``certainty``
            its costs, ``fixed`` (policy 'optimal') the phase's optimum.
    """

    name: str
    settings: type[Settings]
    act: Any
    update: Any
    citation: str
    in_paper: bool = False
    prepare: Callable[..., np.ndarray] | None = None
    make_workspace: Callable[..., tuple[np.ndarray, ...]] | None = None
    policy: Callable[[dict[str, Any], TabularMDP], np.ndarray] | None = None
    start_value: Callable[..., float] | None = None
    kernels: Callable[..., tuple[Any, Any]] | None = None
    acts_on: str = "Q"
    power_params: Callable[[np.ndarray], np.ndarray] | None = None
    constrained: Callable[[], Any] | None = None
    outcome_counts: int | None = None
    adapt_params: Callable[[np.ndarray], np.ndarray] | None = None
    on_phase: Callable[[tuple[np.ndarray, ...], TabularMDP, np.ndarray], None] | None = None

    def params(self, settings: Settings, n_states: int, n_actions: int) -> np.ndarray:
        """The kernel's parameters for these settings on an (S, A) system."""
        if self.prepare is not None:
            return self.prepare(settings, n_states, n_actions)
        return settings.to_params()

    def start_tables(
        self, settings: Settings, n_states: int, n_actions: int
    ) -> tuple[np.ndarray, np.ndarray]:
        """``Q`` and ``table`` as a run starts them: (S, A) each."""
        value = 0.0 if self.start_value is None else float(self.start_value(settings))
        return (np.full((n_states, n_actions), value), np.full((n_states, n_actions), value))

    def workspace(
        self, settings: Settings, mdp: TabularMDP, optimal_policy: np.ndarray
    ) -> tuple[np.ndarray, ...]:
        """The learner's own arrays (the ``work`` tuple its kernels get), built from the
        settings and what the learner may know of the MDP (default: one unused array)."""
        if self.make_workspace is not None:
            return tuple(self.make_workspace(settings, mdp, optimal_policy))
        return (np.zeros(1),)

    def greedy(self, state: dict[str, Any], mdp: TabularMDP) -> np.ndarray:
        """The learner's greedy policy, recorded at every checkpoint (``Trace.greedy``).

        One meaning in every form: the argmax over valid actions (lowest on ties) of the
        table the learner acts on, with its exploration draws left out: ``Q`` for the
        epsilon-greedy learners, Q-greedyUCB's running minimum ``Q-hat`` (``table``; the paper's
        Alg. 1 acts on argmax Q-hat, its optimism is inside it); in a constrained form, that
        table plus ``lambda_t`` times the power table
        (:meth:`.constrained.ModelFreeForm.values`). A learner that declares ``policy`` (a
        model-based one: its model's policy) records that instead."""
        if self.policy is not None:  # a copy: the learner goes on changing its own array
            return np.array(self.policy(state, mdp), dtype=np.int64, copy=True)
        return mdp.greedy(state["table" if self.acts_on == "table" else "Q"])


@dataclass(frozen=True)
class StepSettings(Settings):
    """The step-size settings of every learner that learns by stochastic approximation (the
    model-free ones and ``pds``), declared once here; they come first in a learner's settings,
    so the kernel finds them at the same positions (:func:`learning_rate`). The defaults are
    the paper's ``1/(k+1)``."""

    phi: float = setting(
        1.0, "step-size scale phi > 0 (paper: 1; see step)", search=(0.1, 10.0, "log")
    )
    theta: float = setting(
        1.0, "step-size offset theta > 0 (paper: 1; see step)", search=(0.1, 100.0, "log")
    )
    step: str = setting(
        "harmonic",
        "step-size rule, k the pair's visits and t the slot: harmonic phi/(k+theta) (the "
        "paper's), power phi/(k+theta)^omega, constant phi, global phi/(t+theta)",
        choices=STEP_RULES,
        search=True,
        named_when_set=True,
    )
    omega: float = setting(
        0.8,
        "exponent omega of step='power', in (0.5, 1]",
        needs=("step", ("power",)),
        search=(0.55, 1.0, "linear"),
        named_when_set=True,
    )

    def validate(self) -> None:
        check_step(self)


def check_step(settings: Any) -> None:
    """phi and theta finite and > 0, omega in (0.5, 1]."""
    check_positive("phi", settings.phi)
    check_positive("theta", settings.theta)
    omega = settings.omega
    if isinstance(omega, bool) or not isinstance(omega, int | float) or not 0.5 < omega <= 1:
        raise QGreedyUCBError(
            f"omega={omega!r}: must lie in (0.5, 1] (the range in which the steps sum to "
            "infinity and their squares do not)"
        )


PHI, THETA, STEP, OMEGA = StepSettings.index("phi", "theta", "step", "omega")


@process_cache
def step_rate(fixed: Fixed = ()) -> Any:
    """``rate(params, k, t)``: the step size of a learner whose settings start with
    :class:`StepSettings`' (its ``params`` hold them first), for an update with ``k`` visits
    in slot ``t``; the rule compiled in where ``fixed`` gives it (:func:`param_reader`). The
    default rule is written out, so that an update reads no more than it did before the
    rules were settings; the others are one call away."""
    rule = param_reader(STEP, fixed)

    @njit(inline="always")
    def rate(params, k, t):
        """The step size of an update with ``k`` visits in slot ``t`` (:func:`step_rate`)."""
        if rule(params) == 0.0:
            gamma = params[PHI] / (k + params[THETA])
        else:
            gamma = _other_rate(rule(params), params[PHI], params[THETA], params[OMEGA], k, t)
        return gamma

    return rate


learning_rate = step_rate()  # every rule read from params


@njit(inline="never")
def _other_rate(rule: float, phi: float, theta: float, omega: float, k: int, t: int) -> float:
    return step_size(float(k), float(t), rule, phi, theta, omega)


@dataclass(frozen=True)
class EpsilonGreedySettings(StepSettings):
    """The settings every epsilon-greedy learner shares: the step size's, then these two;
    a learner's own settings follow."""

    epsilon: float = setting(
        0.01,
        "exploration probability, in [0, 1] (the paper's baselines: 0.01)",
        search=(1e-4, 0.3, "log"),
    )
    ties: str = setting("random", "tie-breaking among maximisers", choices=TIES)

    def validate(self) -> None:
        check_exploration(self)


def check_exploration(settings: Settings) -> None:
    """The checks every epsilon-greedy-style learner shares: epsilon in [0, 1] and the step
    size's (:func:`check_step`)."""
    check_unit("epsilon", settings.epsilon)  # type: ignore[attr-defined]
    check_step(settings)


def check_positive(name: str, value: float) -> None:
    """Refuse, by name, a value that is not a finite number > 0."""
    if (
        not (isinstance(value, int | float) and not isinstance(value, bool))
        or not value > 0
        or value != value
        or value == float("inf")
    ):
        raise QGreedyUCBError(f"{name}={value!r}: must be a finite number > 0")


def check_reward_range(value: float) -> None:
    """``reward_range`` of a learner that scales rewards to [0, 1]: finite and >= 0."""
    if isinstance(value, bool) or not (
        isinstance(value, int | float) and value >= 0 and value < float("inf")
    ):
        raise QGreedyUCBError(
            f"reward_range={value!r}: must be a finite number >= 0 (0: from the system's costs)"
        )


def check_unit(name: str, value: float, *, open_low: bool = False, open_high: bool = False) -> None:
    """Refuse, by name, a value outside [0, 1] (its ends open when asked)."""
    ok = isinstance(value, int | float) and not isinstance(value, bool) and value == value
    if ok:
        ok = (value > 0 if open_low else value >= 0) and (value < 1 if open_high else value <= 1)
    if not ok:
        lo, hi = ("(" if open_low else "["), (")" if open_high else "]")
        raise QGreedyUCBError(f"{name}={value!r}: must lie in {lo}0, 1{hi}")


def check_choice(name: str, value: str, allowed: tuple[str, ...]) -> None:
    """Refuse, by name, a value that is not one of ``allowed``."""
    if value not in allowed:
        raise QGreedyUCBError(f"{name}={value!r}: allowed: {', '.join(repr(a) for a in allowed)}")


def check_whole(name: str, value: int) -> None:
    """A count that may be 0: a whole number >= 0."""
    if isinstance(value, bool) or not isinstance(value, int) or value < 0:
        raise QGreedyUCBError(f"{name}={value!r}: must be a whole number >= 0")


def check_index(name: str, value: int) -> None:
    """A setting that names a state or an action, before the system is known: a whole number
    >= 0 (its upper bound is checked against the MDP by :meth:`Settings.check_mdp`; a solver's
    ``reference`` state, whose MDP is known, is checked by :meth:`.TabularMDP.check_state`)."""
    if isinstance(value, bool) or not isinstance(value, int) or value < 0:
        raise QGreedyUCBError(f"{name}={value!r}: must be a state index >= 0")
