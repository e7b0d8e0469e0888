"""Many users: one transmitter, one power budget (:mod:`.system`); their exact answers
(:mod:`.exact`: the joint optimum of the product MDP for small N, the exact decomposition of a
power budget alone at any N); under a capacity the relaxation bound and index policies
(:mod:`.index`, :mod:`.rules`); the compiled simulator (:mod:`.simulator`; over seeds,
:mod:`.run`); files of many users (:mod:`.sweep`, :mod:`.figures`); and the Gymnasium
environment (:mod:`.env`)."""

from .exact import UsersAnswer, solve_decomposed, solve_joint
from .run import SimulationResult, simulate
from .system import MultiUserSystem, parse_users, user_system

__all__ = [
    "MultiUserSystem",
    "SimulationResult",
    "UsersAnswer",
    "parse_users",
    "simulate",
    "solve_decomposed",
    "solve_joint",
    "user_system",
]
