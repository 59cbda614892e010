"""The validation study's user-facing error: the CLI turns it into one line and a non-zero exit."""

from __future__ import annotations

from cosim.errors import UserError


class ValidationInputError(UserError):
    """Bad user input to the validation study: a missing data directory, an unreadable or malformed
    storage file, an unknown task or muscle name. The message is one complete line."""
