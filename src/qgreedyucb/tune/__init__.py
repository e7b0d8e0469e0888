"""Tuning a learner's settings on Optuna (``qgreedyucb tune``; extra ``qgreedyucb[tune]``).

The search space comes from the settings' own declarations (:mod:`.space`), the trials are
ordinary runs in a results store reported at the decades for pruning (:mod:`.trials`), and a
study ends with the best settings against the defaults on held-out seeds (:mod:`.study`).
"""

from .space import Dimension, Space, default_space, parse_space
from .study import TuneResult, tune
from .trials import OBJECTIVES, TuneSetup

__all__ = [
    "OBJECTIVES",
    "Dimension",
    "Space",
    "TuneResult",
    "TuneSetup",
    "default_space",
    "parse_space",
    "tune",
]
