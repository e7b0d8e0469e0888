"""Shared fixtures: the paper's systems, a tiny MDP, and the --runslow switch for long
experiments. The builders behind them are plain functions in ``shared.py``."""

from __future__ import annotations

import pytest
from hypothesis import settings

import shared
from qgreedyucb import QueueSystem
from qgreedyucb.mdp import TabularMDP

# A script run in a child process by test_learn.py, not a test module (doctests are collected
# from every module under testpaths).
collect_ignore = ["learn/_interpreted.py", "shared.py"]

# Property tests draw the same examples on every run (same code, same verdict, in CI as
# here); `pytest --hypothesis-profile=explore` draws new ones, to look for cases to pin.
settings.register_profile("default", derandomize=True)
settings.register_profile("explore", derandomize=False, max_examples=200)
settings.load_profile("default")


def pytest_addoption(parser: pytest.Parser) -> None:
    parser.addoption("--runslow", action="store_true", help="also run tests marked slow")


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    if config.getoption("--runslow"):
        return
    skip = pytest.mark.skip(reason="slow: run with --runslow")
    for item in items:
        if "slow" in item.keywords:
            item.add_marker(skip)


@pytest.fixture
def paper_b12() -> QueueSystem:
    return QueueSystem(buffer=12, batch=5, max_tx=5, alpha=0.4, lam=1.0)


@pytest.fixture
def paper_b6() -> QueueSystem:
    return QueueSystem(buffer=6, batch=3, max_tx=3, alpha=0.4, lam=1.0)


@pytest.fixture
def tiny_mdp() -> TabularMDP:
    """Two states, two actions (:func:`shared.tiny_mdp`)."""
    return shared.tiny_mdp()
