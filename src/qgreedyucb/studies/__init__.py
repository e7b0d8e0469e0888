"""The studies: applications of the library that run experiments and read them.

Each is declared once as a :class:`~.base.Study` (its name, modes, experiments, table, figures
and verdict): :mod:`.frontier` (every learner by coupled regret), :mod:`.budget` (every
constrained learner under a power budget), :mod:`.traffic` (changing traffic), :mod:`.stepsize`
(the step-size rules: the paper's open question). The paper's
reproduction (:mod:`.paper`) reads them all beside its own experiments.
"""

from .base import Study, StudyResult, interval_of, interval_text

__all__ = ["STUDIES", "Study", "StudyResult", "interval_of", "interval_text", "study"]

# name -> module; the module's STUDY is the declaration (imported when asked for)
STUDIES = {
    "frontier": "frontier",
    "budget": "budget",
    "traffic": "traffic",
    "stepsize": "stepsize",
    "manyusers": "manyusers",
}


def study(name: str) -> Study:
    """The study called ``name``, or an error naming the studies there are."""
    import importlib

    from ..errors import QGreedyUCBError

    if name not in STUDIES:
        raise QGreedyUCBError(f"study={name!r}: unknown; allowed: {', '.join(STUDIES)}")
    return importlib.import_module(f".{STUDIES[name]}", __name__).STUDY
