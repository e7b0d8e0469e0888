"""``users``: many users sharing one transmitter and one power budget."""

from __future__ import annotations

from typing import Any

import click

from ..errors import QGreedyUCBError
from .options import WHOLE, json_option
from .render import emit_json

USERS_HELP = (
    "The users, separated by ';': each the single queue's keys as key=value (B, M, C or their "
    "long names, alpha, arrivals, power, drop_penalty, overflow, channel_gains, ...; and "
    "weight, its delay weight), e.g. 'B=8,M=3,alpha=0.3,C=3,drop_penalty=5; B=6,M=2,alpha=0.4,C=2'."
)
METHODS = ("joint", "decompose", "bound", "index", "index:marginal")


@click.group()
def users() -> None:
    """Many users sharing one transmitter and one power budget: exact answers.

    User n is a single queue with a delay weight w_n. Each slot the scheduler sends c_n packets
    to every user (every c_n in 0..min(q_n, C_n); a batch that does not fit loses what is
    beyond the buffer at the user's drop penalty), with at most --capacity packets in all and
    an average power of at most --power-budget (or the price --lam on it). A slot costs
    sum_n w_n (q_n/mu_n + kappa_n drops_n) + lam * sum_n power_n.
    """


def system_of(text: str, copies: int, capacity: int | None, lam: float) -> Any:
    """The multi-user system of the command line's options."""
    from ..users import MultiUserSystem, parse_users, user_system

    pairs = [user_system(i, u) for i, u in enumerate(parse_users(text, copies))]
    return MultiUserSystem(
        tuple(u for u, _ in pairs), tuple(w for _, w in pairs), capacity=capacity, lam=lam
    )


@users.command()
@click.option("--users", "users_text", required=True, help=USERS_HELP)
@click.option("--copies", default=1, show_default=True, type=WHOLE, help="Repeat the users.")
@click.option(
    "--capacity", default=None, type=WHOLE, help="Most packets sent in one slot, all users."
)
@click.option("--lam", default=1.0, show_default=True, type=float, help="Price of power (P2).")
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
    "the capacity (any N); index: the default index policy (index:NAME another), evaluated "
    "exactly on the product (small N).",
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
    """The exact optimum of the multi-user system (P2, or P1 with --power-budget)."""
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
    from ..users.index import solve_bound, solve_index

    if method.startswith("index"):
        name = method.partition(":")[2] or "marginal"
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
