"""The learners by name."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from . import arl, differential, qgreedyucb, qlearning, rlearning
from .common import Settings


@dataclass(frozen=True)
class Algorithm:
    """A learner: its settings type, compiled act/update pair and citation.

    Attributes:
        in_paper: whether the paper compares against it.
    """

    name: str
    settings: type[Settings]
    act: Any
    update: Any
    citation: str
    in_paper: bool
    prepare: Callable[..., np.ndarray] | None = None

    def params(self, settings: Settings, n_states: int, n_actions: int) -> np.ndarray:
        if self.prepare is not None:
            return self.prepare(settings, n_states, n_actions)
        return settings.to_params()


ALGORITHMS: dict[str, Algorithm] = {
    "qgreedyucb": Algorithm("qgreedyucb", qgreedyucb.QGreedyUCBSettings, qgreedyucb.act,
                            qgreedyucb.update, qgreedyucb.CITATION, True, qgreedyucb.prepare),
    "qlearning": Algorithm("qlearning", qlearning.QLearningSettings, qlearning.act,
                           qlearning.update, qlearning.CITATION, True),
    "arl": Algorithm("arl", arl.ARLSettings, arl.act, arl.update, arl.CITATION, True),
    "rlearning": Algorithm("rlearning", rlearning.RLearningSettings, rlearning.act,
                           rlearning.update, rlearning.CITATION, False),
    "differential": Algorithm("differential", differential.DifferentialSettings,
                              differential.act, differential.update, differential.CITATION,
                              False),
}


def get_algorithm(name: str) -> Algorithm:
    """Look up a learner by name, with an error listing the known ones."""
    try:
        return ALGORITHMS[name]
    except KeyError:
        raise ValueError(
            f"algorithm={name!r}: unknown; allowed: {', '.join(ALGORITHMS)}") from None


def make_settings(name: str, **values: Any) -> Settings:
    """Settings of learner ``name`` from keyword values (unknown keys are refused)."""
    algo = get_algorithm(name)
    known = set(algo.settings.__dataclass_fields__)
    unknown = sorted(set(values) - known)
    if unknown:
        raise ValueError(f"{name}: unknown setting {unknown[0]!r}; allowed: "
                         + ", ".join(sorted(known)))
    return algo.settings(**values)
