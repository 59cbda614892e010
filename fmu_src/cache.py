"""The one cache folder of compiled code, and the one-line notes that say a compile is under way.

Everything the project compiles on first use (the plant's step, the NMPC's solver, the native FMUs)
lives under :func:`cache_root`: ``$TENDON_FORCE_NMPC_CACHE``, else
``$XDG_CACHE_HOME/tendon-force-nmpc``, else ``~/.cache/tendon-force-nmpc``. Where that cannot be
written (a read-only home in some FMU hosts), a per-user folder in the temporary directory is used
instead, said once per process in one line; :class:`CacheError` if neither can be written.
"""

from __future__ import annotations

import getpass
import os
import sys
import tempfile
from pathlib import Path

ENVIRONMENT_VARIABLE = "TENDON_FORCE_NMPC_CACHE"


class CacheError(RuntimeError):
    """No writable folder for compiled code (the message says what to set)."""


def _writable(folder: Path) -> str | None:
    """None if ``folder`` exists (created if needed) and is writable, else why not."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        return exc.strerror or type(exc).__name__
    return None if os.access(folder, os.W_OK) else "not writable"


def fallback_cache_root() -> Path:
    """The per-user folder in the temporary directory that :func:`cache_root` falls back to."""
    try:
        user = getpass.getuser()
    except (KeyError, OSError):   # no user name (some containers): the numeric id where there is one
        user = str(os.getuid()) if hasattr(os, "getuid") else "user"
    return Path(tempfile.gettempdir()) / f"tendon-force-nmpc-{user}"


_FALLBACKS_SAID: set[str] = set()


def cache_root() -> Path:
    """The cache folder (created if missing; see the module docstring)."""
    env = os.environ.get(ENVIRONMENT_VARIABLE)
    if env:
        root = Path(env)
    else:
        base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
        root = Path(base) / "tendon-force-nmpc"
    why = _writable(root)
    if why is None:
        return root
    fallback = fallback_cache_root()
    why_not = _writable(fallback)
    if why_not is not None:
        raise CacheError(f"no writable folder for compiled code: {root} ({why}), {fallback} "
                         f"({why_not}); set {ENVIRONMENT_VARIABLE} to a writable folder")
    if str(root) not in _FALLBACKS_SAID:   # once per process: compiled code is loaded often
        _FALLBACKS_SAID.add(str(root))
        announce(f"the cache {root} cannot be used ({why}): using {fallback}")
    return fallback


def announce(message: str) -> None:
    """``note: message`` as one line on stderr: a compile takes seconds, and a terminal that stays
    blank meanwhile looks hung. Silent where there is no stderr (some embedding hosts)."""
    stream = sys.stderr
    if stream is None:
        return
    try:
        print(f"note: {message}", file=stream, flush=True)
    except (OSError, ValueError):   # a closed or broken stream: the compile goes on
        pass


__all__ = ["CacheError", "announce", "cache_root", "fallback_cache_root"]
