"""qgreedyucb: learning delay-optimal, power-constrained transmission schedulers.

Exact answers (policy iteration, relative value iteration, linear programs, the optimal
delay-power trade-off) and learned ones (Q-greedyUCB and its baselines) for the single-queue
system of Zhao, Lee and Chen, "Q-greedyUCB: a New Exploration Policy for Adaptive and
Resource-efficient Scheduling".

The names below are loaded on first use (PEP 562), so that ``import qgreedyucb`` and the
command line's ``--help`` stay light and a worker process imports only what it runs. The
Gymnasium environment id is registered when :mod:`qgreedyucb.env` is imported, which
``qgreedyucb`` does at once when Gymnasium is already loaded (``import gymnasium`` first, as
the README does), and which ``gymnasium.make("qgreedyucb:qgreedyucb/QueueScheduling-v0")``
does by itself.
"""

from __future__ import annotations

import importlib
import sys
import types
from importlib.metadata import PackageNotFoundError, version
from typing import TYPE_CHECKING, Any

try:
    __version__ = version("qgreedyucb")
except PackageNotFoundError:  # a source tree on sys.path, not installed
    __version__ = "0+unknown"

# public name -> the module that defines it
_LAZY = {
    "ENV_ID": "env",
    "QueueSchedulingEnv": "env",
    "QueueSchedulingVectorEnv": "env",
    "TabularMDP": "mdp",
    "OVERFLOW_RULES": "system",
    "QueueSystem": "system",
    **{
        name: "solve"
        for name in (
            "Solution",
            "ThresholdPoint",
            "Vertex",
            "evaluate",
            "least_power",
            "linear_program",
            "policy_iteration",
            "relative_value_iteration",
            "solve",
            "threshold_policies",
            "tradeoff_curve",
        )
    },
}

if TYPE_CHECKING:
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


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        value = getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))


class _Package(types.ModuleType):
    """``qgreedyucb.solve`` is the function, as it always was, though ``qgreedyucb.solve`` is
    also the solvers' subpackage: when the import system binds the subpackage to this name,
    the function is bound instead (the subpackage stays ``sys.modules["qgreedyucb.solve"]``)."""

    def __setattr__(self, name: str, value: Any) -> None:
        if name in _LAZY and isinstance(value, types.ModuleType) and _LAZY[name] == name:
            value = getattr(value, name)
        super().__setattr__(name, value)


sys.modules[__name__].__class__ = _Package

if "gymnasium" in sys.modules:  # register the environment id where Gymnasium is in use
    importlib.import_module(".env", __name__)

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
