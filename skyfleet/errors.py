"""Errors that the CLI reports as one line (exit status 2) instead of a traceback."""

from __future__ import annotations

from skyfleet.config import ScenarioError


class UsageError(Exception):
    """A user's mistake on the command line or in an input file: one line, exit status 2."""


USER_ERRORS: tuple[type[Exception], ...] = (ScenarioError, UsageError)
