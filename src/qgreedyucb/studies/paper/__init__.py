"""The paper's reproduction: its experiment files (``experiments/``), its claims
(:mod:`.claims`), the report's document model (:mod:`.document`) and the runner that puts them
together (:mod:`.reproduce`)."""

from .claims import Claim, Evidence, build_claims, claims_rows, exact_answers
from .document import Reproduction, to_html, to_markdown
from .reproduce import MODES, PAPER_FILES, paper_experiment, reproduce

__all__ = [
    "MODES",
    "PAPER_FILES",
    "Claim",
    "Evidence",
    "Reproduction",
    "build_claims",
    "claims_rows",
    "exact_answers",
    "paper_experiment",
    "reproduce",
    "to_html",
    "to_markdown",
]
