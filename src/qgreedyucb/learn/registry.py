"""The learners by name.

A learner is one module that declares its settings (with :func:`~.common.setting`), its
compiled ``act`` and ``update`` and an :class:`~.common.Algorithm` named ``ALGORITHM``; listing
the module in :data:`MODULES` is all it takes for it to appear on the command line, in
experiment files and in JSON output.
"""

from __future__ import annotations

import warnings
from dataclasses import fields
from typing import Any

from ..errors import QGreedyUCBError, QGreedyUCBWarning
from . import (
    arl,
    certainty,
    differential,
    fixed,
    optimistic_q,
    pds,
    psrl,
    qgreedyucb,
    qlearning,
    rlearning,
    ucrl2,
)
from .common import Algorithm, Settings

MODULES = (
    qgreedyucb,
    qlearning,
    arl,
    rlearning,
    differential,
    fixed,
    certainty,
    pds,
    ucrl2,
    psrl,
    optimistic_q,
)
ALGORITHMS: dict[str, Algorithm] = {m.ALGORITHM.name: m.ALGORITHM for m in MODULES}

# Settings renamed so that one idea has one name; the old name is still read, with a warning.
RENAMED = {"ref_state": "reference"}


def get_algorithm(name: str) -> Algorithm:
    """Look up a learner by name, with an error listing the known ones."""
    try:
        return ALGORITHMS[name]
    except KeyError:
        raise QGreedyUCBError(
            f"algorithm={name!r}: unknown; allowed: {', '.join(ALGORITHMS)}"
        ) from None


def form_of(algo: Algorithm) -> Any:
    """The constrained form of a learner (:mod:`.constrained`; one per learner, built once)."""
    from .constrained import model_free_form

    if algo.kernels is not None:
        return model_free_form(algo)
    if algo.constrained is not None:
        return algo.constrained()
    raise QGreedyUCBError(
        f"power_budget: {algo.name} has no constrained form; allowed "
        f"with a budget: {', '.join(constrained_learners())}"
    )


def constrained_learners() -> list[str]:
    """Names of the learners that can run under a power budget."""
    return [n for n, a in ALGORITHMS.items() if a.kernels is not None or a.constrained is not None]


def adaptive_learners() -> list[str]:
    """Names of the learners with an adaptive form (``adapt`` other than 'none')."""
    return [
        n for n, a in ALGORITHMS.items() if a.kernels is not None or a.outcome_counts is not None
    ]


def setting_names(name: str) -> list[str]:
    """The settings of learner ``name``, in declaration order."""
    return [f.name for f in fields(get_algorithm(name).settings)]


def make_settings(name: str, **values: Any) -> Settings:
    """Settings of learner ``name`` from keyword values (unknown keys are refused)."""
    algo = get_algorithm(name)
    known = setting_names(name)
    for old, new in RENAMED.items():
        if old in values and new in known and new not in values:
            warnings.warn(
                f"{name}: setting {old!r} is now called {new!r}", QGreedyUCBWarning, stacklevel=2
            )
            values[new] = values.pop(old)
    unknown = sorted(set(values) - set(known))
    if unknown:
        raise QGreedyUCBError(
            f"{name}: unknown setting {unknown[0]!r}; allowed: " + ", ".join(sorted(known))
        )
    return algo.settings(**values)
