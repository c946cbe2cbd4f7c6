"""User-facing errors.

A :class:`CorkitError` is a user mistake or bad input (unknown id, wrong dimension, corrupt
file). The CLI prints its message as one line and exits with ``exit_code``; library users
catch it like any exception. Bugs stay ordinary exceptions with tracebacks.
"""

from __future__ import annotations


class CorkitError(Exception):
    """A clear, one-line problem with the user's input."""

    exit_code: int = 2

    def __init__(self, message: str, *, exit_code: int | None = None) -> None:
        super().__init__(message)
        if exit_code is not None:
            self.exit_code = exit_code


class UnknownIdError(CorkitError, KeyError):
    """An id (env, dataset, algorithm, stage …) that corkit does not know."""

    def __str__(self) -> str:  # KeyError would quote the message
        return str(self.args[0])
