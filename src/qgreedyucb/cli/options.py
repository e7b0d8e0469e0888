"""Options generated from the declarations (the system's fields, the settings' fields)
and the checks of what the options take."""

from __future__ import annotations

import dataclasses
import functools
import math
import os
import sys
from collections.abc import Callable
from typing import Any

import click

from ..errors import QGreedyUCBError
from ..system import QueueSystem


class WholeNumber(click.ParamType):
    """An integer option that takes the forms ``--steps`` takes: ``10000``, ``10_000`` or
    ``1e4`` (a float that is a whole number); ``1.5`` or ``ten`` are refused by name."""

    name = "integer"

    def convert(self, value: Any, param: click.Parameter | None, ctx: click.Context | None) -> int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        text = str(value).strip().replace("_", "")
        try:
            return int(text)
        except ValueError:
            pass
        try:
            number = float(text)
        except ValueError:
            number = math.nan
        if math.isfinite(number) and number.is_integer():
            return int(number)
        self.fail(f"{value!r} is not a whole number (1e4 and 10_000 are fine)", param, ctx)


WHOLE = WholeNumber()
_TYPES: dict[str, Any] = {"int": WHOLE, "float": float, "str": str}


def parse_power(text: str | None) -> list[float] | None:
    """The ``--power`` text (costs of sending 0..C packets, comma-separated) as numbers, or None."""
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


def _flag(name: str) -> str:
    return "--" + name.replace("_", "-")


def system_options(func: Callable[..., Any] | None = None, *, schedule: bool = False) -> Any:
    """The options that describe a :class:`QueueSystem`, generated from its fields (same
    names, help from the field declarations). ``schedule``: also ``--alpha-schedule``, which
    takes the place of ``--alpha`` (the command then gets ``phases``, a list of
    ``(alpha, steps)`` or None)."""
    if func is None:
        return functools.partial(system_options, schedule=schedule)
    options = [_field_option(f) for f in dataclasses.fields(QueueSystem) if f.init]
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
        values["power"] = parse_power(values["power"])
        if schedule:
            kwargs["phases"] = _schedule(values, kwargs.pop("alpha_schedule"))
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


def _field_option(f: dataclasses.Field[Any]) -> Callable[..., Any]:
    """The option of one field of :class:`QueueSystem`."""
    decls = [f.metadata["short"]] if "short" in f.metadata else []
    decls.append(_flag(f.name))
    required = f.default is dataclasses.MISSING or f.metadata.get("required", False)
    choices = f.metadata.get("choices")
    kind = (
        click.Choice(choices) if choices else _TYPES.get(f.metadata.get("type", str(f.type)), str)
    )
    kwargs: dict[str, Any] = {"type": kind, "required": required, "help": f.metadata["help"]}
    if not required:
        given = f.default is not dataclasses.MISSING
        kwargs["default"] = f.default if given else None
        kwargs["show_default"] = given and f.default is not None
    return click.option(*decls, f.name, **kwargs)


def _schedule(values: dict[str, Any], text: str | None) -> list[tuple[Any, ...]] | None:
    """``--alpha-schedule`` parsed (its first alpha goes into ``values``), or None."""
    from ..learn.phases import parse_schedule

    if text is None:
        return None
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
    return phases


STEPS_HELP = "Override the steps of every run (e.g. 1e5)."


def study_options(
    *, quick: str, full: str, out: str, steps: bool = True, out_help: str | None = None
) -> Callable[[Callable[..., Any]], Callable[..., Any]]:
    """The options every study command (frontier, budget, traffic, reproduce) has: --quick
    (its help ``quick``; the default) and --full (``full``), --out (default ``out``), --steps
    (unless ``steps`` is False) and --seeds to override the mode, --force, --backend,
    --workers, --no-progress and --json."""
    from ..experiments.backends import BACKENDS

    options: list[Callable[..., Any]] = [
        click.option("--quick", is_flag=True, help=quick),
        click.option("--full", is_flag=True, help=full),
        click.option(
            "--out",
            default=out,
            show_default=True,
            type=click.Path(file_okay=False),
            help=out_help or "Folder for results, table, figures.",
        ),
        click.option(
            "--force", is_flag=True, help="Write into a folder the toolkit did not create."
        ),
        click.option("--backend", type=click.Choice(BACKENDS), default="local", show_default=True),
        click.option("--workers", default=None, type=WHOLE, help="Processes [default: all cores]."),
        *(
            [
                click.option(
                    "--steps", default=None, help="Override the steps of every run (e.g. 1e5)."
                )
            ]
            if steps
            else []
        ),
        click.option("--seeds", default=None, type=WHOLE, help="Override the number of seeds."),
        click.option("--no-progress", is_flag=True, help="No progress bar."),
        json_option,
    ]

    def decorate(func: Callable[..., Any]) -> Callable[..., Any]:
        @functools.wraps(func)
        def wrapper(*, quick: bool, full: bool, **kwargs: Any) -> Any:
            if quick and full:
                raise QGreedyUCBError(
                    "--quick and --full: give one of them (--quick is the default)"
                )
            return func(mode="full" if full else "quick", **kwargs)

        for option in reversed(options):
            wrapper = option(wrapper)
        return wrapper

    return decorate


def algorithm_option(help: str) -> Callable[[Callable[..., Any]], Callable[..., Any]]:
    """``--algo NAME``: one of the learners (default qgreedyucb), read into ``algorithm``."""
    from ..learn import ALGORITHMS

    return click.option(
        "--algo",
        "algorithm",
        type=click.Choice(list(ALGORITHMS)),
        default="qgreedyucb",
        show_default=True,
        help=help,
    )


def json_option(func: Callable[..., Any]) -> Callable[..., Any]:
    """The ``--json`` flag: print one JSON object on stdout."""
    return click.option("--json", "as_json", is_flag=True, help="Print one JSON object on stdout.")(
        func
    )


def parse_count(name: str, text: str, maximum: int) -> int:
    """A whole number in 1..maximum that may be written 1e7 or 10_000_000."""
    allowed = f"allowed: a whole number from 1 to {maximum:.0e} (1e7 is fine)"
    try:
        value = float(text.replace("_", ""))
    except ValueError:
        raise QGreedyUCBError(f"{name}={text!r}: {allowed}") from None
    if not math.isfinite(value) or not value.is_integer() or not 1 <= value <= maximum:
        raise QGreedyUCBError(f"{name}={text!r}: {allowed}")
    return int(value)


def check_range(name: str, value: int, low: int, high: int) -> int:
    """``value`` if it lies in low..high, else a one-line error naming it."""
    if not low <= value <= high:
        raise QGreedyUCBError(f"{name}={value!r}: must be an integer from {low} to {high}")
    return value


def check_figure_path(path: str) -> None:
    """Refuse, before any computing, a figure file whose format or folder will not do."""
    from ..io import FIGURE_FORMATS, check_writable

    suffix = os.path.splitext(path)[1].lower().lstrip(".")
    if suffix not in FIGURE_FORMATS:
        raise QGreedyUCBError(
            f"--plot={path!r}: "
            + (f"unknown figure format {suffix!r}" if suffix else "the file name has no extension")
            + f"; allowed: {', '.join('.' + f for f in FIGURE_FORMATS)}"
        )
    check_writable(os.path.dirname(path) or ".")


class Progress:
    """A tqdm bar on stderr over a known number of steps, drawn from the first step on (so
    that a refusal before any step is the one line it is)."""

    def __init__(self, total: int, desc: str, enabled: bool = True) -> None:
        self.total, self.desc, self.enabled = total, desc, enabled
        self.bar: Any = None

    def __call__(self, n: int) -> None:
        if self.bar is None:
            from tqdm import tqdm

            self.bar = tqdm(
                total=self.total,
                desc=self.desc,
                unit="step",
                unit_scale=True,
                file=sys.stderr,
                disable=not self.enabled,
                dynamic_ncols=True,
            )
        self.bar.update(n)

    def close(self) -> None:
        """Close the bar, if one was drawn."""
        if self.bar is not None:
            self.bar.close()


def study_size(steps: str | None, seeds: int | None) -> int | None:
    """A study command's --steps (parsed; None: the mode's) after checking --seeds."""
    from ..learn.runner import MAX_SEEDS, MAX_STEPS

    if seeds is not None:
        check_range("seeds", seeds, 1, MAX_SEEDS)
    return None if steps is None else parse_count("steps", steps, MAX_STEPS)


def _default_text(f: dataclasses.Field[Any]) -> str:
    if f.default is dataclasses.MISSING:
        return ""
    return (
        f" [default: {f.default:g}]"
        if isinstance(f.default, float)
        else (f" [default: {f.default}]")
    )


def settings_options(
    classes: list[tuple[str, type]],
    *,
    owners: bool = False,
    helps: dict[str, str] | None = None,
) -> Callable[[Callable[..., Any]], Callable[..., Any]]:
    """One option per field of the settings ``classes`` (``(owner, class)`` pairs; a field
    many classes declare is one option), read into the command's ``setting_values``: the
    values given, by field name (several of these decorators fill the one dict).

    ``owners``: the help names the owners of each text (``qgreedyucb, qlearning: ...``), as
    for the learners' settings; otherwise it is the field's help and its default. ``helps``
    replaces the help of the fields it names. A new learner's (or form's) settings appear
    here without touching this file."""
    found: dict[str, dict[str, Any]] = {}
    for owner, cls in classes:
        for f in dataclasses.fields(cls):
            entry = found.setdefault(
                f.name, {"field": f, "helps": {}, "choices": f.metadata.get("choices")}
            )
            entry["helps"].setdefault(f.metadata.get("help", ""), []).append(owner)

    def help_of(name: str, entry: dict[str, Any]) -> str:
        if helps and name in helps:
            return helps[name]
        if owners:
            return "; ".join(f"{', '.join(who)}: {text}" for text, who in entry["helps"].items())
        return next(iter(entry["helps"])) + _default_text(entry["field"])

    def decorate(func: Callable[..., Any]) -> Callable[..., Any]:
        @functools.wraps(func)
        def wrapper(**kwargs: Any) -> Any:
            given = {k: kwargs.pop(k) for k in found}
            values = kwargs.setdefault("setting_values", {})
            values.update({k: v for k, v in given.items() if v is not None})
            return func(**kwargs)

        for name, entry in reversed(list(found.items())):
            f = entry["field"]
            kind = (
                click.Choice(entry["choices"]) if entry["choices"] else _TYPES.get(str(f.type), str)
            )
            wrapper = click.option(
                _flag(name), name, type=kind, default=None, help=help_of(name, entry)
            )(wrapper)
        return wrapper

    return decorate
