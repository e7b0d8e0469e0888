"""``users``: many users sharing one transmitter and one power budget."""

from __future__ import annotations

from typing import Any

import click

from ..errors import QGreedyUCBError
from .options import WHOLE, Progress, json_option, parse_count
from .render import emit_json

USERS_HELP = (
    "The users, separated by ';': each the single queue's keys as key=value (B, M, C or their "
    "long names, alpha, arrivals, power, drop_penalty, overflow, channel_gains, ...; and "
    "weight, its delay weight), e.g. 'B=8,M=3,alpha=0.3,C=3,drop_penalty=5; B=6,M=2,alpha=0.4,C=2'."
)
INDEXES = ("relaxed", "marginal", "longest")  # users.index.INDEX_POLICIES, kept in step by a test
METHODS = ("joint", "decompose", "bound", "index", *(f"index:{p}" for p in INDEXES))
POLICIES = ("index", *(f"index:{p}" for p in INDEXES), "decompose", "joint")


@click.group()
def users() -> None:
    """Many users sharing one transmitter and one power budget: exact answers, simulation.

    User n is a single queue with a delay weight w_n. Each slot the scheduler sends c_n packets
    to every user (every c_n in 0..min(q_n, C_n); a batch that does not fit loses what is
    beyond the buffer at the user's drop penalty), with at most --capacity packets in all and
    an average power of at most --power-budget (or the price --lam on it). A slot costs
    sum_n w_n (q_n/mu_n + kappa_n drops_n) + lam * sum_n power_n.
    """


def users_options(func: Any) -> Any:
    """The options that make a multi-user system: --users, --copies, --capacity, --lam."""
    for option in reversed(
        [
            click.option("--users", "users_text", required=True, help=USERS_HELP),
            click.option(
                "--copies", default=1, show_default=True, type=WHOLE, help="Repeat the users."
            ),
            click.option(
                "--capacity",
                default=None,
                type=WHOLE,
                help="Most packets sent in one slot, all users.",
            ),
            click.option(
                "--lam", default=1.0, show_default=True, type=float, help="Price of power (P2)."
            ),
        ]
    ):
        func = option(func)
    return func


def system_of(text: str, copies: int, capacity: int | None, lam: float) -> Any:
    """The multi-user system of the command line's options."""
    from ..users.system import system_from_text

    return system_from_text(text, copies, capacity, lam)


@users.command()
@users_options
@click.option(
    "--power-budget", type=float, default=None, help="Solve P1: least cost with power <= this."
)
@click.option(
    "--method",
    type=click.Choice(METHODS),
    default="joint",
    show_default=True,
    help="joint: the product MDP (exact, small N); decompose: the exact decomposition of a "
    "power budget alone (any N; refused with a capacity); bound: the relaxation bound under "
    "the capacity (any N; with --power-budget, over lam too); index: the default index "
    "policy, index:relaxed (index:NAME another: marginal, longest), evaluated exactly on the "
    "product (small N; under a budget at the bound's lambda*).",
)
@json_option
def solve(
    users_text: str,
    copies: int,
    capacity: int | None,
    lam: float,
    power_budget: float | None,
    method: str,
    as_json: bool,
) -> None:
    """Exact answers for many users: the optimum, the decomposition, the bound, an index policy."""
    system = system_of(users_text, copies, capacity, lam)
    if method == "decompose" and capacity is not None:
        raise QGreedyUCBError(
            f"--capacity={capacity}: --method decompose is exact for a power budget alone; "
            "a capacity couples the users in every slot; allowed: --method joint (small N)"
        )
    answer = _solver(method)(system, power_budget)
    if as_json:
        emit_json({"system": system.as_dict(), **answer.to_dict()})
        return
    click.echo(_report(system, answer))


def _solver(method: str) -> Any:
    """The function that answers ``method``."""
    from functools import partial

    from ..users import solve_decomposed, solve_joint
    from ..users.index import solve_bound
    from ..users.rules import solve_index

    if method.startswith("index"):
        from ..users.index import DEFAULT_INDEX

        name = method.partition(":")[2] or DEFAULT_INDEX
        return partial(solve_index, policy=name)
    return {"joint": solve_joint, "decompose": solve_decomposed, "bound": solve_bound}[method]


def _report(system: Any, answer: Any) -> str:
    """The readable answer: the problem, the totals, and the users (decompose)."""
    problem = (
        f"P1 (power budget {answer.power_budget:g})"
        if answer.power_budget is not None
        else f"P2 (lam = {system.lam:g})"
    )
    cap = "no capacity" if system.capacity is None else f"capacity {system.capacity}"
    lines = [
        f"{system.n_users} users, {cap}: {problem}, method {answer.method}",
        f"cost {answer.cost:.6f}   delay {answer.delay:.6f}   drop cost {answer.drop_cost:.6f}"
        f"   drops {answer.drops:.6f}   power {answer.power:.6f}",
    ]
    if answer.multiplier is not None:
        lines.append(f"multiplier lambda* {answer.multiplier:.6f}")
    if not answer.converged and answer.message:
        lines.append(f"note: {answer.message}")
    if answer.bound is not None:
        above = (answer.cost - answer.bound) / abs(answer.bound) if answer.bound else 0.0
        lines.append(
            f"relaxation bound {answer.bound:.6f} at the packet price {answer.price:.6f}"
            + ("" if answer.method == "bound" else f"; this policy is {above:+.2%} above it")
        )
    if answer.users:
        lines.append("user  copies  weight     delay     drops     power  policy (c at q = 0..B)")
        for row in answer.users:
            lines.append(
                f"{row['first_user']:>4}  {row['copies']:>6}  {row['weight']:6g}  "
                f"{row['delay']:8.4f}  {row['drops']:8.4f}  {row['power']:8.4f}  "
                + ",".join(map(str, row["policy"]))
                + (
                    f"  ({row['switched_whole']} copies switch to "
                    f"{','.join(map(str, row['other']['policy']))}"
                    + (
                        f", one more with probability {row['randomised']:.4f})"
                        if row["randomised"]
                        else ")"
                    )
                    if "other" in row
                    else ""
                )
            )
    return "\n".join(lines)


@users.command()
@users_options
@click.option(
    "--power-budget",
    type=float,
    default=None,
    help="P1: the policy for this average power (decompose, joint: exact; index: at the "
    "bound's lambda*).",
)
@click.option(
    "--policy",
    type=click.Choice(POLICIES),
    default="index",
    show_default=True,
    help="index: the default index policy, index:relaxed (every user on its relaxed optimum, "
    "the capacity's excess cut and its room filled by marginal index); index:marginal (the "
    "largest marginal indices first); index:longest (the longest queues first, evenly); "
    "decompose: each user on its own optimum at lambda* (no capacity); joint: the product "
    "MDP's optimum (small N).",
)
@click.option("--steps", default="1e4", show_default=True, help="Slots counted per run.")
@click.option(
    "--burn-in", default="0", show_default=True, help="Slots played from empty before those."
)
@click.option("--seeds", default=2, show_default=True, type=WHOLE, help="Number of seeds.")
@click.option("--seed", "seed0", default=0, show_default=True, type=WHOLE, help="First seed.")
@click.option("--workers", default=None, type=WHOLE, help="Processes [default: all cores].")
@click.option(
    "--backend",
    type=click.Choice(["local", "ray"]),
    default="local",
    show_default=True,
    help="Where the seeds run (the same numbers on either).",
)
@click.option("--address", default=None, help="Ray cluster to join (--backend ray).")
@click.option("--no-progress", is_flag=True, help="No progress bar.")
@json_option
def simulate(
    users_text: str,
    copies: int,
    capacity: int | None,
    lam: float,
    power_budget: float | None,
    policy: str,
    steps: str,
    burn_in: str,
    seeds: int,
    seed0: int,
    workers: int | None,
    backend: str,
    address: str | None,
    no_progress: bool,
    as_json: bool,
) -> None:
    """Simulate the users under a joint policy, every policy on the same arrivals.

    Reports the cost per user (the mean over users, with its interval over seeds) and its
    parts, per distinct user system and in total, with the relaxation bound under a capacity.
    """
    from ..users.index import relaxation_bound, solve_bound
    from ..users.run import simulate as run

    slots, burn = _check_simulation(steps, burn_in, seeds, capacity, power_budget, policy)
    system = system_of(users_text, copies, capacity, lam)
    bar = Progress((burn + slots) * seeds, f"{system.n_users} users", enabled=not no_progress)
    try:
        result = run(
            system,
            policy,
            steps=slots,
            seeds=range(seed0, seed0 + seeds),
            power_budget=power_budget,
            burn_in=burn,
            workers=workers,
            backend=backend,
            address=address,
            progress=bar,
        )
    finally:
        bar.close()
    bound = None
    if capacity is not None:
        bound = (
            relaxation_bound(system)[0]
            if power_budget is None
            else solve_bound(system, power_budget).cost
        )
    out = result.to_dict()
    out["bound_per_user"] = None if bound is None else bound / system.n_users
    out["power_budget"] = power_budget
    if as_json:
        emit_json({"system": _brief(system), **out})
        return
    click.echo(_simulated(system, out, power_budget))


def _check_simulation(
    steps: str,
    burn_in: str,
    seeds: int,
    capacity: int | None,
    power_budget: float | None,
    policy: str,
) -> tuple[int, int]:
    """``users simulate``'s options checked before any work; its slots and burn-in."""
    from ..learn.runner import MAX_SEEDS
    from ..users.simulator import MAX_SLOTS

    slots = parse_count("steps", steps, MAX_SLOTS)
    burn = 0 if burn_in.strip() in ("0", "0.0") else parse_count("burn-in", burn_in, MAX_SLOTS)
    if not 1 <= seeds <= MAX_SEEDS:
        raise QGreedyUCBError(f"seeds={seeds!r}: must be an integer from 1 to {MAX_SEEDS}")
    if policy == "decompose" and capacity is not None:
        raise QGreedyUCBError(
            f"--capacity={capacity}: --policy decompose is exact for a power budget alone; "
            "allowed with a capacity: --policy index, index:NAME, joint (small N)"
        )
    return slots, burn


def _brief(system: Any) -> dict[str, Any]:
    """The system as --json prints it beside a simulation: the distinct users once each."""
    from ..users.rules import types_of

    firsts, user_type = types_of(system)
    return {
        "users": [
            {
                "first_user": i,
                "copies": int((user_type == t).sum()),
                "weight": system.weights[i],
                **system.users[i].as_dict(),
            }
            for t, i in enumerate(firsts)
        ],
        "n_users": system.n_users,
        "capacity": system.capacity,
        "lam": system.lam,
    }


def _simulated(system: Any, out: dict[str, Any], power_budget: float | None) -> str:
    """The readable simulation: the per-user means with intervals, per system, in total."""
    from ..users.run import interval_text_of

    cap = "no capacity" if system.capacity is None else f"capacity {system.capacity}"
    problem = (
        f"power budget {power_budget:g}" if power_budget is not None else f"lam {system.lam:g}"
    )
    lines = [
        f"{system.n_users} users, {cap}, {problem}: policy {out['policy']}, {out['slots']:,} "
        f"slots x {len(out['seeds'])} seeds, after {out['burn_in']:,} from empty",
        "per user (mean over users; interval over seeds):",
    ]
    for key in ("cost", "delay", "drops", "power", "sent"):
        lines.append(f"  {key:<6} {interval_text_of(out[f'{key}_per_user'])}")
    if out["bound_per_user"] is not None:
        b = out["bound_per_user"]
        gap = out["cost_per_user"]["mean"] / b - 1 if b else float("nan")
        lines.append(f"  relaxation bound {b:.5g} per user; this policy {gap:+.2%} above it")
    lines.append("user  copies      cost     delay     drops     power      sent")
    for row in out["users"]:
        lines.append(
            f"{row['first_user']:>4}  {row['copies']:>6}  "
            + "  ".join(f"{row[k]:8.4f}" for k in ("cost", "delay", "drops", "power", "sent"))
        )
    total = out["total"]
    lines.append(
        "total         "
        + "  ".join(f"{total[k]:8.4f}" for k in ("cost", "delay", "drops", "power", "sent"))
        + "  (a slot, all users)"
    )
    lines.append(
        f"{out['user_slots_per_second'] / 1e6:.1f} M user-slots/s ({out['seconds']:.1f} s)"
    )
    return "\n".join(lines)


def _learn_options(func: Any) -> Any:
    from ..learn import ALGORITHMS
    from ..learn.constrained import BudgetSettings
    from .options import settings_options

    func = settings_options([("", BudgetSettings)])(func)
    return settings_options([(a.name, a.settings) for a in ALGORITHMS.values()], owners=True)(func)


LEARN_ALGOS = ("qgreedyucb", "qlearning", "arl", "rlearning", "differential", "certainty", "wiql")


@users.command()
@users_options
@click.option(
    "--algo",
    type=click.Choice(LEARN_ALGOS),
    default="qgreedyucb",
    show_default=True,
    help="Every user's learner: a model-free one (one shared price), certainty (the exact "
    "rule of the estimated laws at slots 1, 2, 4, ...), wiql (Whittle-index Q-learning, "
    "with --capacity).",
)
@click.option("--pool", is_flag=True, help="Copies of one system share one table or estimate.")
@click.option("--steps", default="1e5", show_default=True, help="Slots per run.")
@click.option("--seeds", default=2, show_default=True, type=WHOLE, help="Number of seeds.")
@click.option("--seed", "seed0", default=0, show_default=True, type=WHOLE, help="First seed.")
@click.option("--workers", default=None, type=WHOLE, help="Processes [default: all cores].")
@click.option(
    "--score-slots",
    default="2e4",
    show_default=True,
    help="Slots a learned capacity rule is simulated for where the product is too large.",
)
@_learn_options
@click.option("--no-progress", is_flag=True, help="No progress bar.")
@json_option
def learn(
    users_text: str,
    copies: int,
    capacity: int | None,
    lam: float,
    algo: str,
    pool: bool,
    steps: str,
    seeds: int,
    seed0: int,
    workers: int | None,
    score_slots: str,
    no_progress: bool,
    as_json: bool,
    setting_values: dict[str, Any],
) -> None:
    """Learn the users' schedule: every user's learner, one shared price.

    Under --power-budget E one multiplier lambda_t, learned by --multiplier-rule from the power
    per user against E/N, prices power for every user (scored against the exact
    decomposition: D*(E), lambda*); under --capacity a price nu_t on packets (the asked
    packets per user against C/N), the slot's packets cut by the learned marginal values
    (scored against the index policy and the relaxation bound); with neither, every user
    learns its own problem at --lam. All on the arrivals the exact policies are scored on.
    """
    from ..learn.runner import MAX_SEEDS
    from ..users.learning import LearnSetup
    from ..users.learning import learn as run
    from ..users.simulator import MAX_SLOTS

    slots = parse_count("steps", steps, MAX_SLOTS)
    scored = parse_count("score-slots", score_slots, MAX_SLOTS)
    if not 1 <= seeds <= MAX_SEEDS:
        raise QGreedyUCBError(f"seeds={seeds!r}: must be an integer from 1 to {MAX_SEEDS}")
    values = dict(setting_values)
    budget = values.pop("power_budget", None)
    rule = values.pop("multiplier_rule", None)
    system = system_of(users_text, copies, capacity, lam)
    setup = LearnSetup(system, algo, budget, rule, values, pool)
    bar = Progress(slots * seeds, f"{algo}, {system.n_users} users", enabled=not no_progress)
    try:
        result = run(setup, steps=slots, seeds=range(seed0, seed0 + seeds),
                     score_slots=scored, workers=workers, progress=bar)  # fmt: skip
    finally:
        bar.close()
    out = result.to_dict()
    if as_json:
        emit_json({"system": _brief(system), **out})
        return
    click.echo(_learned(out))


def _learned(out: dict[str, Any]) -> str:
    """The readable run of ``users learn``."""
    price = "nu_t" if out["kind"] == "capacity" else "lambda_t"
    lines = [
        f"{out['algo']} on {out['n_users']} users ({out['kind']}), {out['steps']:,} slots x "
        f"{len(out['seeds'])} seeds{', pooled' if out['pool'] else ''}:",
        f"  cost per user {out['cost_per_user']:.5g} over the run; the learned policy "
        f"{out['final_cost_per_user']:.5g} at the end",
        f"  delay {out['delay']:.5g}, power {out['power']:.5g}, drops {out['drops']:.3g} a slot "
        "(all users)",
        f"  {price} {out['price']:.5g}; coupled regret per user "
        f"{out['coupled_regret_per_user']:.4g}",
    ]
    if out.get("power_budget") is not None:
        lines.append(
            f"  D*(E) {out['optimal_delay']:.5g} (lambda* {out['optimal_multiplier']:.4g}): delay "
            f"{out['delay_excess']:+.2%}, power {out['power_excess']:+.2%} off E"
        )
    if out.get("bound_per_user") is not None:
        lines.append(
            f"  index policy {out['reference_cost_per_user']:.5g} per user, relaxation bound "
            f"{out['bound_per_user']:.5g}"
        )
    within = out["slots_to_within"]
    lines.append(
        f"  learned policy within {out['within']:.0%} of the reference "
        + (f"from slot {within:,} (median over seeds)" if within is not None else "not by the end")
    )
    lines.append(f"  {out['user_slots_per_second'] / 1e6:.3g} M user-slots/s a process")
    return "\n".join(lines)
