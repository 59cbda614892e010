"""Ctrl-C that never lands inside an FMU's code.

PythonFMU runs an FMU's Python code in the host's interpreter, in the thread that calls the FMI
function. A ``KeyboardInterrupt`` raised there escapes the slave, PythonFMU turns it into
``fmi2Fatal`` and the instance is corrupted (or the process crashes). Inside :func:`deferred`,
SIGINT only sets a flag: the master polls :func:`requested` between steps, stops, keeps what it
computed and raises :class:`cosim.master.errors.Interrupted`; a request that nobody polled is
raised as ``KeyboardInterrupt`` when the outermost :func:`deferred` block ends, outside FMU code.

Only the main thread can install signal handlers; elsewhere (Dask worker threads) the block is a
no-op and SIGINT handling is the host's business.
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager

_depth = 0
_requested = False
_previous = None


def _handler(_signum, _frame) -> None:
    global _requested
    _requested = True


def requested() -> bool:
    """True if SIGINT arrived inside the current :func:`deferred` block."""
    return _requested


def clear() -> None:
    """Forget a request (the caller handled it)."""
    global _requested
    _requested = False


@contextmanager
def deferred() -> Iterator[None]:
    """Defer SIGINT to the end of the block (nestable)."""
    global _depth, _previous, _requested
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    if _depth == 0:
        _previous = signal.signal(signal.SIGINT, _handler)
        _requested = False
    _depth += 1
    failed = False
    try:
        yield
    except BaseException:
        failed = True
        raise
    finally:
        _depth -= 1
        if _depth == 0:
            signal.signal(signal.SIGINT, _previous if _previous is not None else signal.SIG_DFL)
            pending, _requested = _requested, False
            if pending and not failed:
                raise KeyboardInterrupt


__all__ = ["clear", "deferred", "requested"]
