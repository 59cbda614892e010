"""The master's error: a co-simulation problem the user can act on (one clear line)."""

from __future__ import annotations

from cosim.defaults import EXIT_INTERRUPTED
from cosim.errors import UserError


class MasterError(UserError, RuntimeError):
    """A co-simulation problem the user can act on (one clear line)."""


class Interrupted(MasterError):
    """The user interrupted a run (Ctrl-C); what was computed so far is kept."""

    exit_code = EXIT_INTERRUPTED


__all__ = ["Interrupted", "MasterError"]
