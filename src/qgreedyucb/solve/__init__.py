"""Exact average-reward solvers: evaluation, PI, RVI, LPs and the delay-power trade-off."""

from .evaluate import ChainStructure, chain_structure, evaluate, long_run_distribution
from .graph import closed_classes, reachable_states, route_to
from .lp import least_power
from .pi import policy_iteration
from .result import Solution
from .rvi import relative_value_iteration
from .solve import METHODS, linear_program, solve
from .tradeoff import (
    ThresholdPoint,
    Vertex,
    count_threshold_policies,
    threshold_policies,
    tradeoff_curve,
)

__all__ = [
    "METHODS",
    "ChainStructure",
    "Solution",
    "ThresholdPoint",
    "Vertex",
    "chain_structure",
    "closed_classes",
    "count_threshold_policies",
    "evaluate",
    "least_power",
    "linear_program",
    "long_run_distribution",
    "policy_iteration",
    "reachable_states",
    "relative_value_iteration",
    "route_to",
    "solve",
    "threshold_policies",
    "tradeoff_curve",
]
