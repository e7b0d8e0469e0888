"""qgreedyucb: learning delay-optimal, power-constrained transmission schedulers.

Exact answers (policy iteration, relative value iteration, linear programs, the optimal
delay-power trade-off) and learned ones (Q-greedyUCB and its baselines) for the single-queue
system of Zhao, Lee and Chen, "Q-greedyUCB: a New Exploration Policy for Adaptive and
Resource-efficient Scheduling".
"""

from . import env as _env
from .env import ENV_ID, QueueSchedulingEnv, QueueSchedulingVectorEnv
from .mdp import TabularMDP
from .solve import (
    Solution,
    ThresholdPoint,
    Vertex,
    evaluate,
    least_power,
    linear_program,
    policy_iteration,
    relative_value_iteration,
    solve,
    threshold_policies,
    tradeoff_curve,
)
from .system import OVERFLOW_RULES, QueueSystem

__version__ = "0.1.0"

_env.register()

__all__ = [
    "ENV_ID",
    "OVERFLOW_RULES",
    "QueueSchedulingEnv",
    "QueueSchedulingVectorEnv",
    "QueueSystem",
    "Solution",
    "TabularMDP",
    "ThresholdPoint",
    "Vertex",
    "__version__",
    "evaluate",
    "least_power",
    "linear_program",
    "policy_iteration",
    "relative_value_iteration",
    "solve",
    "threshold_policies",
    "tradeoff_curve",
]
