"""The ``qgreedyucb`` command line.

Every command prints a readable report by default and, with ``--json``, exactly one JSON
object on stdout (progress goes to stderr). Bad input is refused with one line naming the
parameter, its value and what is allowed, and exit status 2.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import os
import sys
from collections.abc import Callable
from typing import Any

import click
import numpy as np

from . import __version__
from .errors import QGreedyUCBError
from .experiments.backends import BACKENDS
from .learn import ALGORITHMS
from .solve import METHODS
from .system import QueueSystem


def _jsonable(value: Any) -> Any:
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return _jsonable(value.tolist())
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, float | np.floating):
        v = float(value)
        return v if math.isfinite(v) else None
    return value


def emit_json(obj: dict[str, Any]) -> None:
    """Print one JSON object on stdout (non-finite numbers become null)."""
    click.echo(json.dumps(_jsonable(obj), allow_nan=False))


def _parse_power(text: str | None) -> list[float] | None:
    if text is None:
        return None
    try:
        return [float(x) for x in text.split(",")]
    except ValueError:
        raise click.BadParameter(
            f"{text!r}: give the power cost of sending 0, 1, ..., C packets as numbers "
            "separated by commas, e.g. 0,1,4,9",
            param_hint="--power",
        ) from None


_TYPES: dict[str, Any] = {"int": int, "float": float, "str": str}


def _flag(name: str) -> str:
    return "--" + name.replace("_", "-")


def system_options(func: Callable[..., Any] | None = None, *, schedule: bool = False) -> Any:
    """The options that describe a :class:`QueueSystem`, generated from its fields (same
    names, help from the field declarations). ``schedule``: also ``--alpha-schedule``, which
    takes the place of ``--alpha`` (the command then gets ``phases``, a list of
    ``(alpha, steps)`` or None)."""
    if func is None:
        return functools.partial(system_options, schedule=schedule)
    options = []
    for f in dataclasses.fields(QueueSystem):
        if not f.init:
            continue
        decls = [f.metadata["short"]] if "short" in f.metadata else []
        decls.append(_flag(f.name))
        required = f.default is dataclasses.MISSING or f.metadata.get("required", False)
        choices = f.metadata.get("choices")
        kind = (
            click.Choice(choices)
            if choices
            else _TYPES.get(f.metadata.get("type", str(f.type)), str)
        )
        kwargs: dict[str, Any] = {"type": kind, "required": required, "help": f.metadata["help"]}
        if not required:
            given = f.default is not dataclasses.MISSING
            kwargs["default"] = f.default if given else None
            kwargs["show_default"] = given and f.default is not None
        options.append(click.option(*decls, f.name, **kwargs))

    if schedule:
        options.append(
            click.option(
                "--alpha-schedule",
                "alpha_schedule",
                default=None,
                help="Traffic in phases instead of --alpha: alpha:steps,alpha:steps,... (e.g. "
                "0.3:3e6,0.5:3e6,0.4:3e6); --steps defaults to their sum.",
            )
        )

    @functools.wraps(func)
    def wrapper(**kwargs: Any) -> Any:
        values = {k: kwargs.pop(k) for k in QueueSystem.keys()}
        values["power"] = _parse_power(values["power"])
        if schedule:
            from .learn.phases import parse_schedule

            text = kwargs.pop("alpha_schedule")
            phases = None
            if text is not None:
                if values["alpha"] is not None:
                    raise QGreedyUCBError("--alpha and --alpha-schedule: give one of them")
                if values["arrivals"] is not None:
                    raise QGreedyUCBError(
                        "--alpha-schedule: changes alpha, the rate of the "
                        "paper's Bernoulli batches; give it with -M, not "
                        "with --arrivals"
                    )
                phases = parse_schedule(text)
                values["alpha"] = phases[0][0]
            kwargs["phases"] = phases
        if values["arrivals"] is None:
            for name, flag in (("batch", "-M/--batch"), ("alpha", "--alpha")):
                if values[name] is None:
                    raise QGreedyUCBError(
                        f"{flag}: missing; give -M and --alpha"
                        + (" (or --alpha-schedule)" if schedule else "")
                        + ", or --arrivals (a batch-size pmf)"
                    )
        kwargs["system"] = QueueSystem(**values)
        return func(**kwargs)

    for option in reversed(options):
        wrapper = option(wrapper)
    return wrapper


def learner_options(func: Callable[..., Any]) -> Callable[..., Any]:
    """One option per learner setting, generated from the registered settings classes: a new
    learner's settings appear here without touching this file."""
    from .learn import ALGORITHMS

    found: dict[str, dict[str, Any]] = {}
    for algo in ALGORITHMS.values():
        for f in dataclasses.fields(algo.settings):
            entry = found.setdefault(
                f.name, {"type": str(f.type), "helps": {}, "choices": f.metadata.get("choices")}
            )
            entry["helps"].setdefault(f.metadata.get("help", ""), []).append(algo.name)
    options = []
    for name, entry in found.items():
        helps = "; ".join(f"{', '.join(names)}: {text}" for text, names in entry["helps"].items())
        kind = (
            click.Choice(entry["choices"]) if entry["choices"] else _TYPES.get(entry["type"], str)
        )
        options.append(click.option(_flag(name), name, type=kind, default=None, help=helps))

    @functools.wraps(func)
    def wrapper(**kwargs: Any) -> Any:
        given = {k: kwargs.pop(k) for k in found}
        kwargs["setting_values"] = {k: v for k, v in given.items() if v is not None}
        return func(**kwargs)

    for option in reversed(options):
        wrapper = option(wrapper)
    return wrapper


def adapt_options(func: Callable[..., Any]) -> Callable[..., Any]:
    """One option per field of :class:`~.learn.adapt.AdaptSettings` (``--adapt``,
    ``--window``, ``--detector-*``), read as ``adapt_values``."""
    from .learn.adapt import AdaptSettings

    names = []
    options = []
    for f in dataclasses.fields(AdaptSettings):
        choices = f.metadata.get("choices")
        kind = click.Choice(choices) if choices else _TYPES.get(str(f.type), str)
        default = (
            f" [default: {f.default:g}]"
            if isinstance(f.default, float)
            else f" [default: {f.default}]"
        )
        names.append(f.name)
        options.append(
            click.option(
                _flag(f.name),
                f.name,
                type=kind,
                default=None,
                help=f.metadata.get("help", "") + default,
            )
        )

    @functools.wraps(func)
    def wrapper(**kwargs: Any) -> Any:
        given = {k: kwargs.pop(k) for k in names}
        kwargs["adapt_values"] = {k: v for k, v in given.items() if v is not None}
        return func(**kwargs)

    for option in reversed(options):
        wrapper = option(wrapper)
    return wrapper


def budget_options(func: Callable[..., Any]) -> Callable[..., Any]:
    """One option per field of :class:`~.learn.constrained.BudgetSettings` (``--power-budget``,
    ``--multiplier-rule``, ...), read as ``budget_values``."""
    from .learn.constrained import BudgetSettings

    names = []
    options = []
    for f in dataclasses.fields(BudgetSettings):
        choices = f.metadata.get("choices")
        kind = click.Choice(choices) if choices else _TYPES.get(str(f.type), str)
        help_ = f.metadata.get("help", "")
        if f.name == "power_budget":
            help_ = (
                "Learn problem P1: least delay with average power <= this budget "
                "(the learner's constrained form; lam is then learned)."
            )
        elif f.default is not dataclasses.MISSING:
            help_ += (
                f" [default: {f.default:g}]"
                if isinstance(f.default, float)
                else f" [default: {f.default}]"
            )
        names.append(f.name)
        options.append(click.option(_flag(f.name), f.name, type=kind, default=None, help=help_))

    @functools.wraps(func)
    def wrapper(**kwargs: Any) -> Any:
        given = {k: kwargs.pop(k) for k in names}
        kwargs["budget_values"] = {k: v for k, v in given.items() if v is not None}
        return func(**kwargs)

    for option in reversed(options):
        wrapper = option(wrapper)
    return wrapper


def study_options(func: Callable[..., Any]) -> Callable[..., Any]:
    """The options every study command (frontier, budget, traffic) shares: --force,
    --backend, --workers, --no-progress, --json."""
    options: list[Callable[..., Any]] = [
        click.option(
            "--force", is_flag=True, help="Write into a folder the toolkit did not create."
        ),
        click.option("--backend", type=click.Choice(BACKENDS), default="local", show_default=True),
        click.option("--workers", default=None, type=int, help="Processes [default: all cores]."),
        click.option("--no-progress", is_flag=True, help="No progress bar."),
        json_option,
    ]
    for option in reversed(options):
        func = option(func)
    return func


def json_option(func: Callable[..., Any]) -> Callable[..., Any]:
    return click.option("--json", "as_json", is_flag=True, help="Print one JSON object on stdout.")(
        func
    )


def policy_table(
    policy: np.ndarray, optimal: np.ndarray | None = None, system: QueueSystem | None = None
) -> str:
    """A readable table: queue length, packets sent, probability (and the optimum). For a
    general ``system`` (a channel or arrival states) a deterministic policy is a grid: one
    row per queue length, one column per (channel state h, arrival state z)."""
    policy = np.asarray(policy)
    if system is not None and system.n_contexts > 1:
        G = system.n_contexts
        cols = [
            f"h{h}z{z}" if system.n_arrival_states > 1 else f"h{h}"
            for h in range(system.n_channel)
            for z in range(system.n_arrival_states)
        ]
        if np.all((policy > 1e-12).sum(axis=1) == 1):
            acts = policy.argmax(axis=1).reshape(-1, G)
            lines = ["  q  " + " ".join(f"{c:>6}" for c in cols)]
            lines += [f"{q:>3}  " + " ".join(f"{a:>6}" for a in row) for q, row in enumerate(acts)]
            return "\n".join(lines)
        lines = ["  q   h   z  send  prob"]
        for s, row in enumerate(policy):
            q, h, z = (int(x) for x in system.state_parts(s))
            for i, a in enumerate(np.flatnonzero(row > 1e-12)):
                head = f"{q:>3} {h:>3} {z:>3}" if i == 0 else " " * 11
                lines.append(f"{head}  {a:>4}  {row[a]:.4f}")
        return "\n".join(lines)
    lines = ["  q  send  prob" + ("  optimal" if optimal is not None else "")]
    for q, row in enumerate(np.asarray(policy)):
        acts = np.flatnonzero(row > 1e-12)
        for i, a in enumerate(acts):
            head = f"{q:>3}" if i == 0 else "   "
            line = f"{head}  {a:>4}  {row[a]:.4f}"
            if optimal is not None and i == 0:
                line += f"  {int(optimal[q]):>7}"
            lines.append(line)
    return "\n".join(lines)


@click.group(context_settings={"help_option_names": ["-h", "--help"], "max_content_width": 100})
@click.version_option(__version__, prog_name="qgreedyucb")
def cli() -> None:
    """Exact and learned delay-optimal schedulers for a power-constrained queue.

    The system (Zhao, Lee, Chen): a buffer of B packets, Bernoulli(alpha) arrivals of M
    packets, a transmitter sending up to C packets a slot at power cost e(c) (default c**2).
    Reward per slot: -(q/(alpha M) + lam e(c)).
    """


@cli.command()
@system_options
@click.option(
    "--power-budget",
    type=float,
    default=None,
    help="Solve P1: least delay with average power <= this budget.",
)
@click.option(
    "--method",
    type=click.Choice(METHODS),
    default="pi",
    show_default=True,
    help="Solver for P2 (P1 always uses the LP). Every answer is checked; an LP "
    "answer that fails is replaced by policy iteration (P2) or the trade-off "
    "curve (P1), with a warning.",
)
@json_option
def solve(system: QueueSystem, power_budget: float | None, method: str, as_json: bool) -> None:
    """The exact optimal scheduler (problem P2, or P1 with --power-budget)."""
    from .solve import solve as solve_mdp
    from .solve.structure import policy_structure, structure_text

    mdp = system.mdp()
    sol = solve_mdp(mdp, method=method, power_budget=power_budget)
    method_used = sol.method  # the method that answered (the LP's may be set aside)
    # P2 answers of PI and of the LP (completed by PI) solve the optimality equation
    certified = power_budget is None and method_used in ("pi", "lp")
    structure = policy_structure(
        system, mdp, sol.greedy, lam=sol.multiplier, solution=sol if certified else None
    )
    if as_json:
        out: dict[str, Any] = {"system": system.as_dict(), "power_budget": power_budget}
        out.update(sol.to_dict())
        out["method"] = method_used
        out["structure"] = structure
        emit_json(out)
        return
    problem = (
        f"P1 (least delay, power budget {power_budget:g})"
        if power_budget is not None
        else f"P2 (lam = {system.lam:g})"
    )
    click.echo(f"system {system.label()}: {problem}, method {method_used}")
    click.echo(
        f"gain  {sol.gain:.6f}   delay {sol.delay:.6f}   power {sol.power:.6f}"
        + (f"   drops {sol.drops:.6f}" if system.overflow != "error" else "")
    )
    if sol.multiplier is not None:
        click.echo(f"multiplier lambda* {sol.multiplier:.6f}")
    click.echo(policy_table(sol.policy, system=system))
    click.echo(structure_text(structure))


@cli.command()
@system_options
@click.option(
    "--plot",
    "plot_file",
    type=click.Path(dir_okay=False),
    default=None,
    help="Draw the delay-power plane (paper Fig. 2) to this file (.png, .svg, .pdf).",
)
@click.option(
    "--points/--no-points",
    default=None,
    help="List every threshold policy's point [default: when there are at most --limit of them].",
)
@click.option(
    "--limit",
    type=click.IntRange(min=0),
    default=2000,
    show_default=True,
    help="Most threshold policies to enumerate for the points.",
)
@json_option
def tradeoff(
    system: QueueSystem, plot_file: str | None, points: bool | None, limit: int, as_json: bool
) -> None:
    """The optimal delay-power trade-off curve (and the threshold policies' points)."""
    from .solve import count_threshold_policies, threshold_policies, tradeoff_curve

    if plot_file:
        check_figure_path(plot_file)
    mdp = system.mdp()
    if system.n_contexts > 1:  # a policy per channel and arrival state: no single threshold
        if points:
            raise QGreedyUCBError(
                "--points: threshold policies (nondecreasing in the queue "
                "length) are listed for a fixed channel and one arrival "
                "state; drop --points"
            )
        points = False
    count = count_threshold_policies(mdp) if system.n_contexts == 1 else 0
    if points and count > limit:
        raise QGreedyUCBError(
            f"--points: this system has {count} threshold policies, more "
            f"than --limit={limit}; raise --limit or drop --points"
        )
    vertices = tradeoff_curve(mdp)
    listed = (
        threshold_policies(mdp, limit=limit)
        if (points or (points is None and count <= limit))
        else []
    )
    if plot_file:
        from .plots import save, tradeoff_plot

        save(tradeoff_plot(vertices, listed, title=system.title()), plot_file)
    if as_json:
        emit_json(
            {
                "system": system.as_dict(),
                "vertices": [v.to_dict() for v in vertices],
                "threshold_policies": count,
                "points": [p.to_dict() for p in listed],
                "plot": plot_file,
            }
        )
        return
    click.echo(
        f"system {system.label()}: {len(vertices)} vertices on the optimal curve"
        + ("" if system.n_contexts > 1 else f", {count} threshold policies")
        + ("" if listed or not count else " (not listed: use --points)")
    )
    click.echo("   power      delay   lam range            policy")
    for v in vertices:
        hi = "inf" if math.isinf(v.lam_max) else f"{v.lam_max:.4f}"
        click.echo(
            f"{v.power:8.4f}  {v.cost:9.4f}   [{v.lam_min:.4f}, {hi:>7}]   "
            + ",".join(map(str, v.policy))
        )
    if plot_file:
        click.echo(f"plot written to {plot_file}")


def _parse_count(name: str, text: str, maximum: int) -> int:
    """A whole number in 1..maximum that may be written 1e7 or 10_000_000."""
    allowed = f"allowed: a whole number from 1 to {maximum:.0e} (1e7 is fine)"
    try:
        value = float(text.replace("_", ""))
    except ValueError:
        raise QGreedyUCBError(f"{name}={text!r}: {allowed}") from None
    if not math.isfinite(value) or not value.is_integer() or not 1 <= value <= maximum:
        raise QGreedyUCBError(f"{name}={text!r}: {allowed}")
    return int(value)


def _check_range(name: str, value: int, low: int, high: int) -> int:
    if not low <= value <= high:
        raise QGreedyUCBError(f"{name}={value!r}: must be an integer from {low} to {high}")
    return value


def check_figure_path(path: str) -> None:
    """Refuse, before any computing, a figure file whose format or folder will not do."""
    from .io import FIGURE_FORMATS, check_writable

    suffix = os.path.splitext(path)[1].lower().lstrip(".")
    if suffix not in FIGURE_FORMATS:
        raise QGreedyUCBError(
            f"--plot={path!r}: "
            + (f"unknown figure format {suffix!r}" if suffix else "the file name has no extension")
            + f"; allowed: {', '.join('.' + f for f in FIGURE_FORMATS)}"
        )
    check_writable(os.path.dirname(path) or ".")


class _Progress:
    """A tqdm bar on stderr over a known number of steps."""

    def __init__(self, total: int, desc: str, enabled: bool = True) -> None:
        from tqdm import tqdm

        self.bar = tqdm(
            total=total,
            desc=desc,
            unit="step",
            unit_scale=True,
            file=sys.stderr,
            disable=not enabled,
            dynamic_ncols=True,
        )

    def __call__(self, n: int) -> None:
        self.bar.update(n)

    def close(self) -> None:
        self.bar.close()


@cli.command()
@system_options(schedule=True)
@click.option(
    "--algo",
    "algorithm",
    type=click.Choice(list(ALGORITHMS)),
    default="qgreedyucb",
    show_default=True,
    help="Learner.",
)
@click.option(
    "--steps",
    default=None,
    help="Steps per run (1e7 is fine) [default: 1e6, or the --alpha-schedule's].",
)
@click.option("--seeds", default=1, show_default=True, type=int, help="Number of seeds.")
@click.option("--seed", "seed0", default=0, show_default=True, type=int, help="First seed.")
@click.option("--workers", default=None, type=int, help="Processes [default: all cores].")
@click.option("--checkpoints-per-decade", default=20, show_default=True, type=int)
@learner_options
@budget_options
@adapt_options
@click.option("--no-progress", is_flag=True, help="No progress bar.")
@json_option
def learn(
    system: QueueSystem,
    algorithm: str,
    steps: str | None,
    seeds: int,
    seed0: int,
    workers: int | None,
    checkpoints_per_decade: int,
    no_progress: bool,
    as_json: bool,
    setting_values: dict[str, Any],
    budget_values: dict[str, Any],
    adapt_values: dict[str, Any],
    phases: list[tuple[Any, ...]] | None,
) -> None:
    """Run a learner over several seeds and compare it with the exact optimum.

    Learner settings (the options below --checkpoints-per-decade) belong to the learners
    named in their help; giving one the chosen learner does not have is refused.

    With --power-budget E the learner runs in its constrained form (problem P1: least
    delay with average power <= E, the multiplier learned by --multiplier-rule) and is
    measured against the exact P1 optimum D*(E), lambda* (the linear program).

    With --alpha-schedule the traffic changes by phase; each run reports, per phase, its
    optimum, recovered_after (steps until the greedy policy is the phase's optimum for
    good) and the coupled regret against the phase-wise optimum. --adapt window|restart
    runs the learner's adaptive form.
    """
    from .learn import make_settings, run_seeds
    from .learn.adapt import AdaptSettings, split_adapt
    from .learn.constrained import BudgetSettings, split_settings
    from .learn.phases import build_phases, check_steps, has_budgets, schedule_steps
    from .learn.runner import MAX_CHECKPOINTS_PER_DECADE, MAX_SEEDS, MAX_STEPS

    schedule = phases
    if steps is None:
        steps = "1e6" if schedule is None else str(schedule_steps(schedule))
    n_steps = _parse_count("steps", steps, MAX_STEPS)
    staged = None
    if schedule is not None:
        check_steps(n_steps, schedule)
        staged = build_phases(system, schedule)
    _check_range("seeds", seeds, 1, MAX_SEEDS)
    _check_range("seed", seed0, 0, 2**63 - 1 - seeds)
    _check_range("checkpoints_per_decade", checkpoints_per_decade, 1, MAX_CHECKPOINTS_PER_DECADE)
    settings = make_settings(algorithm, **setting_values)
    if has_budgets(schedule) and "power_budget" not in budget_values:
        assert schedule is not None  # the phases' budgets make the run a constrained one
        budget_values = {**budget_values, "power_budget": schedule[0][2]}
    _, budget_given = split_settings(budget_values)
    budget = None if budget_given is None else BudgetSettings(**budget_given)
    _, adapt_given = split_adapt(adapt_values)
    adapt = None if adapt_given is None else AdaptSettings(**adapt_given)
    mdp = system.mdp() if staged is None else staged[0].mdp
    bar = _Progress(n_steps * seeds, algorithm, enabled=not no_progress)
    try:
        traces = run_seeds(
            mdp,
            algorithm,
            settings,
            steps=n_steps,
            seeds=range(seed0, seed0 + seeds),
            workers=workers,
            checkpoints_per_decade=checkpoints_per_decade,
            progress=bar,
            budget=budget,
            adapt=adapt,
            phases=staged,
        )
    finally:
        bar.close()
    first = traces[0]
    if as_json:
        out: dict[str, Any] = {
            "algorithm": algorithm,
            "settings": settings.as_dict(),
            "system": system.as_dict(),
            "steps": n_steps,
            "optimal_gain": first.optimal_gain,
            "optimal_policy": first.optimal_policy.tolist(),
            "runs": [t.summary() for t in traces],
        }
        if first.budget is not None:
            out["budget"] = first.budget
            out.update(
                {
                    k: first.budget[k]
                    for k in ("power_budget", "optimal_delay", "optimal_multiplier", "slack")
                }
            )
        if adapt is not None:
            out["adapt"] = adapt.as_dict()
        if schedule is not None:
            out["alpha_schedule"] = [list(p) for p in schedule]
        emit_json(out)
        return
    if first.budget is not None:
        _budget_report(algorithm, system, n_steps, traces)
        return
    if first.phases is not None:
        _phase_report(algorithm, system, n_steps, traces, adapt)
        return
    g = first.optimal_gain
    click.echo(
        f"{algorithm} on {system.label()}: {n_steps:,} steps x {seeds} seeds; optimal gain {g:.6f}"
    )
    click.echo(" seed  avg reward     regret    coupled   greedy gain  converged at  steps/s")
    for t in traces:
        conv = "-" if t.converged_at is None else f"{t.converged_at:,}"
        click.echo(
            f"{t.seed:>5}  {t.final_average_reward:10.5f}  {t.final_regret:9.4g}  "
            f"{t.final_coupled_regret:9.4g}  {t.greedy_gain[-1]:12.6f}  {conv:>12}  "
            f"{t.steps_per_second:8.3g}"
        )
    optimal = sum(t.converged_at is not None for t in traces)
    click.echo(
        f"final greedy policy optimal in {optimal}/{seeds} seeds; mean regret "
        f"{np.mean([t.final_regret for t in traces]):.6g} (t g* - sum r), mean coupled "
        f"regret {np.mean([t.final_coupled_regret for t in traces]):.6g} (against the "
        "optimal policy on the same arrivals)"
    )
    general = system.n_contexts > 1
    click.echo(("  q   h   z" if general else "  q") + "  optimal  learned (one column per seed)")
    for s in range(mdp.n_states):
        learned = " ".join(str(int(t.greedy[-1][s])) for t in traces)
        head = " ".join(f"{int(x):>3}" for x in system.state_parts(s)) if general else f"{s:>3}"
        click.echo(f"{head}  {int(first.optimal_policy[s]):>7}  {learned}")


def _phase_report(
    algorithm: str, system: QueueSystem, steps: int, traces: list[Any], adapt: Any
) -> None:
    """The text of ``learn --alpha-schedule``: per phase and seed, when the learner recovered
    and what the phase cost it."""
    from .learn.phases import schedule_text

    phases = traces[0].phases
    label = algorithm if adapt is None else f"{algorithm} (adapt={adapt.adapt})"
    click.echo(
        f"{label} on {system.label()} with alpha schedule "
        f"{schedule_text([(p['alpha'], p['steps']) for p in phases])}: {steps:,} "
        f"steps x {len(traces)} seeds"
    )
    click.echo("phase  alpha  optimal gain  recovered after (per seed)  coupled regret (mean)")
    for i, p in enumerate(phases):
        rec = " ".join(
            "-"
            if t.phases[i]["recovered_after"] is None
            else f"{t.phases[i]['recovered_after']:.3g}"
            for t in traces
        )
        mean = np.mean([t.phases[i]["coupled_regret"] for t in traces])
        click.echo(f"{i + 1:>5}  {p['alpha']:5g}  {p['optimal_gain']:12.6f}  {rec:<26}  {mean:.4g}")
    click.echo(
        "total coupled regret (against the phase-wise optimum) per seed: "
        + ", ".join(f"{t.final_coupled_regret:.4g}" for t in traces)
        + "; '-': never back on the phase's optimum for good"
    )


def _budget_report(algorithm: str, system: QueueSystem, steps: int, traces: list[Any]) -> None:
    """The text of ``learn --power-budget``: the target and, per seed, where the run is."""
    b = traces[0].budget
    rule = b["multiplier_rule"] if algorithm != "certainty" else "the P1 linear program"
    click.echo(
        f"{algorithm} under power budget E={b['power_budget']:g} on "
        f"{system.label(b['power_budget'])}: {steps:,} steps x {len(traces)} seeds; "
        f"lambda by {rule}"
    )
    click.echo(
        f"optimum (LP): delay D*(E) = {b['optimal_delay']:.6f}, power "
        f"{b['optimal_power']:.6f}, lambda* = {b['optimal_multiplier']:.6f}"
        + ("; the budget is slack (sending as fast as allowed meets it)" if b["slack"] else "")
    )
    click.echo(
        " seed     delay     power  delay excess  power excess  lambda_t  "
        "policy delay  policy power  steps/s"
    )
    for t in traces:
        click.echo(
            f"{t.seed:>5}  {t.delay[-1]:8.5f}  {t.power[-1]:8.5f}  "
            f"{t.delay_excess[-1]:+12.4%}  {t.power_excess[-1]:+12.4%}  "
            f"{t.multiplier[-1]:8.4f}  {t.policy_delay[-1]:12.5f}  "
            f"{t.policy_power[-1]:12.5f}  {t.steps_per_second:7.3g}"
        )
    de = np.array([t.delay_excess[-1] for t in traces])
    pe = np.array([t.power_excess[-1] for t in traces])
    click.echo(
        f"mean delay excess {de.mean():+.4%} (largest {de.max():+.4%}); mean power "
        f"excess {pe.mean():+.4%} (largest |.| {np.abs(pe).max():.4%}); "
        "excess = average / optimum - 1"
    )


@cli.command()
@click.option("--steps", default="1e7", show_default=True, help="Compiled steps per run.")
@click.option(
    "--python-steps", default="2e4", show_default=True, help="Steps of the plain-Python loop."
)
@click.option("--repeats", default=3, show_default=True, type=click.IntRange(1, 100))
@json_option
def bench(steps: str, python_steps: str, repeats: int, as_json: bool) -> None:
    """Steps per second of every learner, compiled and as plain Python (same run)."""
    from .learn.bench import bench as run_bench

    result = run_bench(
        _parse_count("steps", steps, 10**10),
        _parse_count("python_steps", python_steps, 10**8),
        repeats,
        progress=lambda name: click.echo(f"  measured {name}", err=True),
    )
    if as_json:
        emit_json(result)
        return
    click.echo(
        "B=12, M=5, C=5, alpha=0.4, lam=1; one core; median of "
        f"{repeats} runs; 'under E=6': the constrained form, power budget 6, "
        "multiplier rule pid (certainty: its LP re-plans included)"
    )
    click.echo("| learner | compiled (M steps/s) | plain Python (k steps/s) | speed-up |")
    click.echo("|---|---|---|---|")
    for row in result["algorithms"]:
        click.echo(
            f"| {row['algorithm']} | {row['steps_per_second'] / 1e6:.1f} | "
            f"{row['python_steps_per_second'] / 1e3:.1f} | {row['speedup']:.0f}x |"
        )
    par = result["parallel"]
    click.echo(
        f"qgreedyucb, 2 seeds: {par['workers_1'] / 1e6:.1f} M steps/s on 1 worker, "
        f"{par['workers_2'] / 1e6:.1f} M on 2 ({par['speedup']:.2f}x)"
    )


def _summary_table(summary: Any) -> str:
    """Readable per-group table from :func:`summarize` output."""
    lines = [
        f"{'system':<24} {'learner':<24} {'steps':>8} {'seeds':>5}  "
        f"{'final avg reward [95% CI]':<32} {'policy regret':>13} {'optimal':>8}"
    ]
    for _, g in summary.groupby("group", sort=False):
        m = g.set_index("metric")
        far = m.loc["final_average_reward"]
        pr = m.loc["policy_regret"]
        fo = m.loc["fraction_optimal"]
        lines.append(
            f"{far['system']:<24} {far['variant']:<24} {int(far['t']):>8.0e} "
            f"{int(far['n']):>5}  "
            + _interval(far["mean"], far["low"], far["high"]).ljust(32)
            + f" {pr['mean']:13.3g} {fo['mean']:8.0%}"
        )
    return "\n".join(lines)


def _interval(mean: float, low: float, high: float) -> str:
    if not (math.isfinite(low) and math.isfinite(high)) or low == high:
        return f"{mean:9.4f}"
    return f"{mean:9.4f} [{low:.4f}, {high:.4f}]"


@cli.command("run")
@click.argument("experiment_file", type=click.Path(dir_okay=False))
@click.option(
    "--backend",
    type=click.Choice(BACKENDS),
    default="local",
    show_default=True,
    help="Local processes, or Ray (pip install 'qgreedyucb[ray]').",
)
@click.option("--address", default=None, help="Ray cluster address to join.")
@click.option("--workers", default=None, type=int, help="Processes [default: all cores].")
@click.option(
    "--out",
    default="results",
    show_default=True,
    type=click.Path(file_okay=False),
    help="Results folder (one folder per run inside).",
)
@click.option(
    "--force",
    is_flag=True,
    help="Recompute runs that are already complete, and "
    "write into a folder the toolkit did not create.",
)
@click.option("--no-plots", is_flag=True, help="Skip the figures.")
@click.option("--no-progress", is_flag=True, help="No progress bar.")
@json_option
def run_cmd(
    experiment_file: str,
    backend: str,
    address: str | None,
    workers: int | None,
    out: str,
    force: bool,
    no_plots: bool,
    no_progress: bool,
    as_json: bool,
) -> None:
    """Run an experiment file; complete runs are skipped, killed ones resume."""
    from .experiments import load_experiment, load_results, plot_results, run_experiment
    from .experiments.run import write_tables
    from .experiments.store import claim_output

    experiment = load_experiment(experiment_file)
    with claim_output(out, force=force):
        report = run_experiment(
            experiment,
            out,
            backend=backend,
            workers=workers,
            address=address,
            force=force,
            progress=not no_progress,
        )
        runs, checkpoints = load_results(out, ids=[r.id for r in experiment.runs])
        summary, _ = write_tables(out, runs, checkpoints)
        figures = [] if no_plots else plot_results(out, runs=runs, checkpoints=checkpoints)
    if as_json:
        emit_json(
            {
                **report.to_dict(),
                "experiment": experiment.name,
                "runs": len(experiment.runs),
                "figures": [str(p) for p in figures],
            }
        )
        return
    click.echo(
        f"{experiment.name}: {len(experiment.runs)} runs; computed "
        f"{len(report.computed)}, already complete {len(report.skipped)}, "
        f"corrupt and redone {len(report.corrupt)}"
        + (
            f", asked for twice and computed once {experiment.duplicates}"
            if experiment.duplicates
            else ""
        )
        + f"; results in {out}"
    )
    click.echo(_summary_table(summary))
    if figures:
        click.echo(f"{len(figures)} figure files in {figures[0].parent}")


@cli.command()
@click.argument("results_dir", type=click.Path(file_okay=False, exists=True))
@json_option
def results(results_dir: str, as_json: bool) -> None:
    """What a results folder holds: runs, statistics, and any corrupt folders."""
    from .experiments import ResultStore, load_results, paired_regret, summarize

    _, problems = ResultStore(results_dir).scan()
    runs, checkpoints = load_results(results_dir, warn=False)
    if runs.empty:
        summary = paired = None
    else:
        summary, paired = summarize(runs, checkpoints), paired_regret(runs, checkpoints)
    if as_json:
        emit_json(
            {
                "runs": [] if runs.empty else runs.to_dict("records"),
                "summary": [] if summary is None else summary.to_dict("records"),
                "paired_regret": [] if paired is None else paired.to_dict("records"),
                "problems": [{"id": p.run_id, "reason": p.reason} for p in problems],
            }
        )
        return
    click.echo(f"{results_dir}: {len(runs)} complete runs, {len(problems)} unusable folders")
    for p in problems:
        click.echo(f"  unusable {p.run_id}: {p.reason}")
    if summary is not None:
        click.echo(_summary_table(summary))
        if paired is not None and not paired.empty:
            click.echo(
                "regret reduction of qgreedyucb, 1 - R_qgreedyucb / R_baseline "
                "[95% CI] (regret: t g* - sum r; coupled: against the optimal policy "
                "on the same arrivals):"
            )
            for _, row in paired.iterrows():
                measure = "coupled" if row["measure"] == "coupled_regret" else "regret"
                click.echo(
                    f"  {row['system']:<24} vs {row['baseline']:<24} {measure:<7} "
                    f"t={row['t']:<9.0e} {row['reduction']:+7.1%} "
                    f"[{row['reduction_low']:+.1%}, {row['reduction_high']:+.1%}]"
                )


@cli.command()
@click.argument("results_dir", type=click.Path(file_okay=False, exists=True))
@click.option(
    "--out",
    default=None,
    type=click.Path(file_okay=False),
    help="Folder for the figures [default: RESULTS_DIR/figures].",
)
@json_option
def plot(results_dir: str, out: str | None, as_json: bool) -> None:
    """Draw every figure of a results folder (PNG and SVG)."""
    from .experiments import load_results, plot_results
    from .io import check_writable

    runs, checkpoints = load_results(results_dir)
    if runs.empty:
        raise QGreedyUCBError(f"{results_dir}: no complete runs, nothing to plot")
    target = out if out is not None else os.path.join(results_dir, "figures")
    check_writable(target)
    files = plot_results(results_dir, out, runs=runs, checkpoints=checkpoints)
    if as_json:
        emit_json({"figures": [str(p) for p in files]})
        return
    for f in files:
        click.echo(str(f))


@cli.command()
@click.option(
    "--quick",
    "mode",
    flag_value="quick",
    default=True,
    help="10^7 steps, 5 seeds (under 2 minutes on 2 cores) [default].",
)
@click.option("--full", "mode", flag_value="full", help="10^7 steps, 20 seeds, as the paper.")
@click.option(
    "--out",
    default="reproduction",
    show_default=True,
    type=click.Path(file_okay=False),
    help="Folder for results, figures, report.",
)
@click.option("--force", is_flag=True, help="Write into a folder the toolkit did not create.")
@click.option("--backend", type=click.Choice(BACKENDS), default="local", show_default=True)
@click.option("--workers", default=None, type=int, help="Processes [default: all cores].")
@click.option("--steps", default=None, help="Override the steps of every run (e.g. 1e5).")
@click.option("--seeds", default=None, type=int, help="Override the number of seeds.")
@click.option("--no-progress", is_flag=True, help="No progress bar.")
@json_option
def reproduce(
    mode: str,
    out: str,
    force: bool,
    backend: str,
    workers: int | None,
    steps: str | None,
    seeds: int | None,
    no_progress: bool,
    as_json: bool,
) -> None:
    """Run the paper's Section 5 and write a report of where its claims hold."""
    from .experiments.store import claim_output
    from .learn.runner import MAX_SEEDS, MAX_STEPS
    from .report import claims_rows
    from .report import reproduce as run_reproduction

    if seeds is not None:
        _check_range("seeds", seeds, 1, MAX_SEEDS)
    n_steps = None if steps is None else _parse_count("steps", steps, MAX_STEPS)
    with claim_output(out, force=force):
        rep = run_reproduction(
            out,
            mode=mode,
            backend=backend,
            workers=workers,
            steps=n_steps,
            seeds=seeds,
            progress=not no_progress,
        )
    if as_json:
        emit_json(
            {
                "report": str(rep.report_md),
                "html": str(rep.report_html),
                "seconds": rep.seconds,
                "claims": [c.__dict__ for c in rep.claims],
                "figures": {k: str(v) for k, v in rep.figures.items()},
            }
        )
        return
    for row in claims_rows(rep.claims):
        click.echo(f"- {row[0]}\n    paper: {row[1]}\n    here:  {row[2]}\n    {row[3]}")
    click.echo(f"report: {rep.report_md} and {rep.report_html} ({rep.seconds:.0f} s)")


@cli.command()
@click.option(
    "--quick",
    "mode",
    flag_value="quick",
    default=True,
    help="10^6 steps, 5 seeds (under a minute on 2 cores) [default].",
)
@click.option(
    "--full", "mode", flag_value="full", help="10^7 steps, 20 seeds (about 10 minutes on 2 cores)."
)
@click.option(
    "--out",
    default="frontier",
    show_default=True,
    type=click.Path(file_okay=False),
    help="Folder for results, table, figures.",
)
@click.option(
    "--system",
    "systems",
    multiple=True,
    help="Only these systems (repeatable): B12, B10-drop, B50 [default: all].",
)
@click.option(
    "--learner",
    "learners",
    multiple=True,
    help="Only these learners (repeatable) [default: all but 'fixed'].",
)
@click.option("--steps", default=None, help="Override the steps of every run (e.g. 1e5).")
@click.option("--seeds", default=None, type=int, help="Override the number of seeds.")
@study_options
def frontier(
    mode: str,
    out: str,
    systems: tuple[str, ...],
    learners: tuple[str, ...],
    steps: str | None,
    seeds: int | None,
    force: bool,
    backend: str,
    workers: int | None,
    no_progress: bool,
    as_json: bool,
) -> None:
    """Every learner on the paper's systems and a larger one, by coupled regret.

    Coupled regret: the rewards of the exact optimal policy run on the same arrivals minus
    the learner's (no arrival noise). The table (frontier.md, .csv, .json) gives it at each
    decade with 95% intervals, its log-log slope over the last two decades, the share of
    seeds ending optimal and the speed; figures/frontier_<system>.png draws it. Finished
    runs are kept: running again resumes.
    """
    from .frontier import run_frontier, to_markdown

    n_steps = _study_size(steps, seeds)
    result = run_frontier(
        out,
        mode=mode,
        steps=n_steps,
        seeds=seeds,
        systems=list(systems) or None,
        learners=list(learners) or None,
        backend=backend,
        workers=workers,
        progress=not no_progress,
        force=force,
    )
    _show_study(result, to_markdown(result.rows), as_json)


def _study_size(steps: str | None, seeds: int | None) -> int | None:
    """A study command's --steps (parsed; None: the mode's) after checking --seeds."""
    from .learn.runner import MAX_SEEDS, MAX_STEPS

    if seeds is not None:
        _check_range("seeds", seeds, 1, MAX_SEEDS)
    return None if steps is None else _parse_count("steps", steps, MAX_STEPS)


def _show_study(result: Any, table: str, as_json: bool) -> None:
    """What a study command prints: its JSON, or its table, its verdict and where it wrote."""
    if as_json:
        emit_json(result.to_dict())
        return
    click.echo(table)
    if result.verdict:
        click.echo(result.verdict)
    click.echo(
        f"table: {result.out / result.table}; figures: {result.out / 'figures'} "
        f"({result.seconds:.0f} s)"
    )


@cli.command("budget")
@click.option(
    "--quick",
    "mode",
    flag_value="quick",
    default=True,
    help="10^6 steps, 3 seeds (about a minute on 2 cores) [default].",
)
@click.option(
    "--full",
    "mode",
    flag_value="full",
    help="10^7 steps, 10 seeds: the targets (about 3 minutes on 2 cores).",
)
@click.option(
    "--out",
    default="budget",
    show_default=True,
    type=click.Path(file_okay=False),
    help="Folder for results, table, figures.",
)
@click.option(
    "--learner",
    "learners",
    multiple=True,
    help="Only these learners (repeatable): qgreedyucb, qlearning, arl, rlearning, "
    "differential, certainty [default: all].",
)
@click.option(
    "--rule",
    "rules",
    multiple=True,
    type=click.Choice(["queue", "dual", "pid"]),
    help="Only these multiplier rules (repeatable) [default: all three].",
)
@click.option("--steps", default=None, help="Override the steps of every run (e.g. 1e5).")
@click.option("--seeds", default=None, type=int, help="Override the number of seeds.")
@study_options
def budget(
    mode: str,
    out: str,
    learners: tuple[str, ...],
    rules: tuple[str, ...],
    steps: str | None,
    seeds: int | None,
    force: bool,
    backend: str,
    workers: int | None,
    no_progress: bool,
    as_json: bool,
) -> None:
    """Every constrained learner under a power budget against the exact P1 optimum.

    On B=12, M=5, C=5, alpha=0.4 with E = 6 and E = 7: each model-free learner under each
    multiplier rule and certainty (the P1 LP of its estimate). The table (budget.md, .csv,
    .json) gives the delay and power excess over D*(E) and E with 95% intervals, the worst
    seed, the learned multiplier against lambda*, the speed and whether the targets hold;
    figures/budget_delay_power.png and budget_multiplier.png draw the paths. Finished runs
    are kept: running again resumes.
    """
    from .powerbudget import run_budget, to_markdown

    n_steps = _study_size(steps, seeds)
    result = run_budget(
        out,
        mode=mode,
        steps=n_steps,
        seeds=seeds,
        learners=list(learners) or None,
        rules=list(rules) or None,
        backend=backend,
        workers=workers,
        progress=not no_progress,
        force=force,
    )
    _show_study(result, to_markdown(result.rows), as_json)


@cli.command("traffic")
@click.option(
    "--quick",
    "mode",
    flag_value="quick",
    default=True,
    help="3 seeds, phases of 3e5 slots (under a minute on 2 cores) [default].",
)
@click.option(
    "--full",
    "mode",
    flag_value="full",
    help="10 seeds, the shipped phases of 3e6 slots: the targets.",
)
@click.option(
    "--out",
    default="traffic",
    show_default=True,
    type=click.Path(file_okay=False),
    help="Folder for results, table, figure.",
)
@click.option(
    "--learner",
    "learners",
    multiple=True,
    help="Only these learners (repeatable): qgreedyucb, qlearning, arl, rlearning, "
    "differential, certainty [default: all].",
)
@click.option(
    "--adapt",
    "variants",
    multiple=True,
    type=click.Choice(["none", "window", "restart"]),
    help="Only these adapt variants (repeatable) [default: all three].",
)
@click.option("--seeds", default=None, type=int, help="Override the number of seeds.")
@study_options
def traffic(
    mode: str,
    out: str,
    learners: tuple[str, ...],
    variants: tuple[str, ...],
    seeds: int | None,
    force: bool,
    backend: str,
    workers: int | None,
    no_progress: bool,
    as_json: bool,
) -> None:
    """Changing traffic: every learner, plain and adaptive, on the shipped schedule.

    B=12, M=5, C=5 with alpha 0.3, 0.5, 0.4 for 3e6 slots each (experiments/
    changing_traffic.toml). The table (traffic.md, .csv, .json) gives, per phase, the seeds
    back on the phase's optimum within 1e5 slots, the total coupled regret against the
    phase-wise optimum, and on how many seeds an adaptive variant beats the plain learner;
    figures/phases_*.png draws the average reward since each phase began. Finished runs are
    kept: running again resumes.
    """
    from .traffic import run_traffic, to_markdown

    _study_size(None, seeds)
    result = run_traffic(
        out,
        mode=mode,
        seeds=seeds,
        learners=list(learners) or None,
        variants=list(variants) or None,
        backend=backend,
        workers=workers,
        progress=not no_progress,
        force=force,
    )
    _show_study(result, to_markdown(result.rows), as_json)


BUG_HINT = (
    "this is a bug in qgreedyucb, not a problem with your input: please report it "
    "with the command you ran and the traceback above"
)


def _one_line_warnings() -> Callable[..., None]:
    """``warnings.showwarning`` for the command line: ``warning: message``, each once."""
    seen: set[str] = set()

    def show(message: Warning | str, category: type[Warning], *args: Any, **kwargs: Any) -> None:
        text = str(message).replace("\n", " ")
        if text not in seen:
            seen.add(text)
            click.echo(f"warning: {text}", err=True)

    return show


def main(argv: list[str] | None = None) -> int:
    """Entry point: bad input and unusable paths are one line (exit 2 and 1), a bug is a
    traceback with a hint to report it."""
    import traceback
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("always")
        warnings.showwarning = _one_line_warnings()
        try:
            cli.main(args=argv, prog_name="qgreedyucb", standalone_mode=False)
        except click.exceptions.NoArgsIsHelpError as exc:
            click.echo(exc.ctx.get_help() if exc.ctx else str(exc))
            return 0
        except click.UsageError as exc:
            hint = f" (see '{exc.ctx.command_path} --help')" if exc.ctx else ""
            click.echo(f"error: {exc.format_message()}{hint}".replace("\n", " "), err=True)
            return 2
        except QGreedyUCBError as exc:
            click.echo(f"error: {exc}".replace("\n", " "), err=True)
            return 2
        except OSError as exc:
            where = f"{exc.filename}: " if exc.filename else ""
            click.echo(f"error: {where}{exc.strerror or exc}", err=True)
            return 1
        except click.exceptions.Abort:
            click.echo("aborted", err=True)
            return 130
        except click.exceptions.Exit as exc:
            return int(exc.exit_code)
        except Exception:
            traceback.print_exc()
            click.echo(f"error: {BUG_HINT}", err=True)
            return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
