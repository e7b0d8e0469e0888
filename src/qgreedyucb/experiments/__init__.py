"""Experiments: TOML files, backends (local, Ray), the results store, statistics, figures."""

from .aggregate import bootstrap_band, bootstrap_ci, paired_regret, summarize
from .backends import LocalBackend, RayBackend, make_backend
from .execute import ExperimentReport, run_experiment
from .figures import plot_results
from .spec import Experiment, ExperimentError, RunSpec, load_experiment, parse_experiment
from .store import ResultStore, load_results

__all__ = [
    "Experiment",
    "ExperimentError",
    "ExperimentReport",
    "LocalBackend",
    "RayBackend",
    "ResultStore",
    "RunSpec",
    "bootstrap_band",
    "bootstrap_ci",
    "load_experiment",
    "load_results",
    "make_backend",
    "paired_regret",
    "parse_experiment",
    "plot_results",
    "run_experiment",
    "summarize",
]
