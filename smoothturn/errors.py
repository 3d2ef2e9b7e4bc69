"""The error a user can fix: every command prints it as one line, without a traceback."""
from __future__ import annotations


class UserError(Exception):
    """An error the user can fix (a bad argument, file or setting); printed as one line, no traceback."""
