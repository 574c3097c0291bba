"""Errors shared by the stages."""

from __future__ import annotations


class UserError(Exception):
    """Bad input a user can fix: the CLI prints it as one line, without a traceback."""
