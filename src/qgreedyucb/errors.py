"""The toolkit's own error and warning types.

Every check of user input (a parameter, a file, a command-line value) raises
:class:`QGreedyUCBError` with one line that names the parameter, its value and what is
allowed. It subclasses :class:`ValueError`, so ``except ValueError`` keeps working; the
command line turns it (and only it) into ``error: ...`` with exit status 2, so that an
internal bug is never mistaken for bad input.
"""

from __future__ import annotations


class QGreedyUCBError(ValueError):
    """Bad input: the message names the parameter, its value and what is allowed."""


class QGreedyUCBWarning(UserWarning):
    """Something the user should know that does not stop the work (a solver that did not
    converge, a corrupt run folder set aside)."""
