"""One learner's whole configuration: its settings, its power budget and its adaptation.

Experiment files, run specs, the command line and the results' variant labels all hold a
learner's settings as one flat mapping (``sigma``, ``power_budget``, ``multiplier_rule``,
``adapt``, ...). :class:`LearnerConfig` is the one place that splits that mapping into its three
parts and checks them (:meth:`LearnerConfig.from_flat`), checks the parts against a system
(:meth:`LearnerConfig.check_system`), and joins them again (:meth:`LearnerConfig.to_flat`).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from ..mdp import TabularMDP
from .adapt import ADAPT_KEYS, AdaptSettings, check_without_budget, split_adapt
from .common import Settings
from .constrained import BUDGET_KEYS, BudgetSettings, split_settings
from .registry import (
    ALGORITHMS,
    adaptive_learners,
    constrained_learners,
    form_of,
    make_settings,
    setting_names,
)


@dataclass(frozen=True)
class LearnerConfig:
    """A learner by name with its settings, its power budget (None: problem P2 as given)
    and its adaptation to changing traffic (None: the learner as it is)."""

    algorithm: str
    settings: Settings
    budget: BudgetSettings | None = None
    adapt: AdaptSettings | None = None

    def __post_init__(self) -> None:
        """The parts together: a budget and an adaptation are not combined; the constrained
        form accepts the settings and reads every one given (:meth:`.Form.check`)."""
        check_without_budget(self.adapt, self.budget)
        if self.budget is not None:
            form_of(ALGORITHMS[self.algorithm]).check(self.settings, self.budget)

    @classmethod
    def from_flat(cls, algorithm: str, values: Mapping[str, Any]) -> LearnerConfig:
        """Split and check a flat mapping of settings (an unknown key, a bad value, a
        multiplier setting without a budget or an adapt setting without adapt are refused)."""
        plain, budget = split_settings(dict(values))
        plain, adapt = split_adapt(plain)
        return cls(
            algorithm,
            make_settings(algorithm, **plain),
            None if budget is None else BudgetSettings(**budget),
            None if adapt is None else AdaptSettings(**adapt),
        )

    def to_flat(self) -> dict[str, Any]:
        """The flat mapping again, every setting by name (budget and adapt ones only when
        given; see :meth:`.Settings.as_stored`), as files, run specs and JSON hold it."""
        out = dict(self.settings.as_stored())
        if self.budget is not None:
            out.update(self.budget.as_dict())
        if self.adapt is not None:
            out.update(self.adapt.as_dict())
        return out

    def check_system(self, mdp: TabularMDP) -> None:
        """Checks that need the system: state settings name a state of ``mdp``."""
        self.settings.check_mdp(mdp)

    def label(self) -> str:
        """``algorithm`` or, with settings other than the defaults, e.g.
        ``qlearning(epsilon=0.1)`` (a budget and an adaptation are always named)."""
        return variant_label(self.algorithm, self.to_flat())


def known_keys(algorithm: str) -> list[str]:
    """Every key a flat mapping for ``algorithm`` may hold: its settings, then the budget's
    (if it has a constrained form) and the adaptation's (if it has an adaptive form)."""
    known = setting_names(algorithm)
    if algorithm in constrained_learners():
        known = known + list(BUDGET_KEYS)
    if algorithm in adaptive_learners():
        known = known + list(ADAPT_KEYS)
    return known


def variant_label(algorithm: str, settings: Mapping[str, Any]) -> str:
    """``algorithm`` or, with non-default settings, e.g. ``qlearning(epsilon=0.1)``."""
    defaults = ALGORITHMS[algorithm].settings().as_dict()
    if "adapt" in settings:  # adapt is always named, its other settings when not default
        defaults.update(AdaptSettings().as_dict())
        defaults.pop("adapt")
    if "power_budget" in settings:  # the budget is always named, its rule when not default
        defaults.update(BudgetSettings(power_budget=settings["power_budget"]).as_dict())
        defaults.pop("power_budget")
    changed = [
        f"{k}={v:g}" if isinstance(v, float) else f"{k}={v}"
        for k, v in settings.items()
        if defaults.get(k) != v
    ]
    return f"{algorithm}({', '.join(changed)})" if changed else algorithm
