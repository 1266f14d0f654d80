"""Errors a user can act on; the command line prints them without a traceback."""

from __future__ import annotations


class SilError(Exception):
    """Something the user can fix or should know about: the message says what and what to do."""
