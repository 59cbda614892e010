"""The one exception family of user-facing errors: :mod:`cosim.cli` prints each as one line.

Every command-level error is a :class:`UserError` (a problem with the user's input, FMUs, files or
environment that they can act on). The CLI's error boundary catches it, prints ``error: ...`` and
exits with :attr:`UserError.exit_code`; anything else is a bug and keeps its traceback.
"""

from __future__ import annotations

from cosim.defaults import EXIT_FAILURE


class UserError(Exception):
    """A problem with the user's input that is reported as one line."""

    #: process exit code when this error ends a command
    exit_code = EXIT_FAILURE


__all__ = ["UserError"]
