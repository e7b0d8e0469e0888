"""Learners: Q-greedyUCB and its baselines over one compiled loop."""

from .arl import ARLSettings
from .common import Algorithm, Settings, setting
from .differential import DifferentialSettings
from .qgreedyucb import QGreedyUCBSettings
from .qlearning import QLearningSettings
from .registry import ALGORITHMS, get_algorithm, make_settings, setting_names
from .rlearning import RLearningSettings
from .runner import Run, Trace, checkpoint_grid, run, run_seeds

__all__ = [
    "ALGORITHMS",
    "ARLSettings",
    "Algorithm",
    "DifferentialSettings",
    "QGreedyUCBSettings",
    "QLearningSettings",
    "RLearningSettings",
    "Run",
    "Settings",
    "Trace",
    "checkpoint_grid",
    "get_algorithm",
    "make_settings",
    "run",
    "run_seeds",
    "setting",
    "setting_names",
]
