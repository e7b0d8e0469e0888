"""The ``qgreedyucb`` command line.

Every command prints a readable report by default and, with ``--json``, exactly one JSON
object on stdout (progress goes to stderr). Bad input is refused with one line naming the
parameter, its value and what is allowed, and exit status 2.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import click

from .. import __version__
from ..errors import QGreedyUCBError

# Every command: the module that defines it, its function, and the line ``qgreedyucb --help``
# shows (kept here so that the group's help imports no command; a test checks that each line
# is its command's own get_short_help_str(limit=60)). A new command: docs/architecture.md.
COMMANDS: dict[str, tuple[str, str, str]] = {
    "tour": ("tour", "tour", "The first minute: the paper's system solved, drawn and..."),
    "solve": ("solving", "solve", "The exact optimal scheduler (problem P2, or P1 with..."),
    "users": ("users", "users", "Many users sharing one transmitter and one power budget:..."),
    "tradeoff": ("solving", "tradeoff", "The optimal delay-power trade-off curve (and the..."),
    "learn": ("learning", "learn", "Run a learner over several seeds and compare it with the..."),
    "bench": ("learning", "bench", "Steps per second of every learner, compiled and as plain..."),
    "run": ("runs", "run_cmd", "Run an experiment file; complete runs are skipped, killed..."),
    "results": ("runs", "results", "What a results folder holds: runs, statistics, and any..."),
    "plot": ("runs", "plot", "Draw every figure of a results folder (PNG and SVG)."),
    "reproduce": (
        "studies",
        "reproduce",
        "Run the paper's Section 5 and write a report of where its...",
    ),
    "frontier": (
        "studies",
        "frontier",
        "Every learner on the paper's systems and a larger one, by...",
    ),
    "budget": ("studies", "budget", "Every constrained learner under a power budget against..."),
    "traffic": ("studies", "traffic", "Changing traffic: every learner, plain and adaptive, on..."),
    "stepsize": ("studies", "stepsize", "Step sizes: the paper's open question on convergence..."),
    "manyusers": (
        "studies",
        "manyusers",
        "Many users, learned: every user's learner with one shared...",
    ),
    "tune": ("tuning", "tune", "Tune a learner's settings on Optuna (TPE, median..."),
}


class LazyGroup(click.Group):
    """A group whose commands are imported when they run or show their own help (click's
    documented pattern for lazily loaded subcommands), so ``qgreedyucb --help`` and
    ``--version`` import no solver, learner or plotting code."""

    def list_commands(self, ctx: click.Context) -> list[str]:
        return list(COMMANDS)

    def get_command(self, ctx: click.Context, cmd_name: str) -> click.Command | None:
        if cmd_name not in COMMANDS:
            return None
        module, attr, _ = COMMANDS[cmd_name]
        import importlib

        command = getattr(importlib.import_module(f".{module}", __name__), attr)
        command.name = cmd_name
        return command

    def format_commands(self, ctx: click.Context, formatter: click.HelpFormatter) -> None:
        rows = [(name, short) for name, (_, _, short) in COMMANDS.items()]
        with formatter.section("Commands"):
            formatter.write_dl(rows)


@click.group(
    cls=LazyGroup,
    context_settings={"help_option_names": ["-h", "--help"], "max_content_width": 100},
)
@click.version_option(__version__, prog_name="qgreedyucb")
def cli() -> None:
    """Exact and learned delay-optimal schedulers for a power-constrained queue.

    The system (Zhao, Lee, Chen): a buffer of B packets, Bernoulli(alpha) arrivals of M
    packets, a transmitter sending up to C packets a slot at power cost e(c) (default c**2).
    Reward per slot: -(q/(alpha M) + lam e(c)).
    """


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
