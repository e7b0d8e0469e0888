"""Many users: one transmitter, one power budget (:mod:`.system`), and their exact answers
(:mod:`.exact`): the joint optimum of the product MDP for small N, and the exact
decomposition of a power budget alone at any N."""

from .exact import UsersAnswer, solve_decomposed, solve_joint
from .system import MultiUserSystem, parse_users, user_system

__all__ = [
    "MultiUserSystem",
    "UsersAnswer",
    "parse_users",
    "solve_decomposed",
    "solve_joint",
    "user_system",
]
