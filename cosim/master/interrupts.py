"""Ctrl-C that never lands inside an FMU's code, and that no library can swallow.

PythonFMU runs an FMU's Python code in the host's interpreter, in the thread that calls the FMI
function. A ``KeyboardInterrupt`` raised there escapes the slave, PythonFMU turns it into
``fmi2Fatal`` and the instance is corrupted (or the process crashes). Inside :func:`deferred`,
SIGINT only sets a flag: the master polls :func:`requested` between steps, stops, keeps what it
computed and raises :class:`cosim.master.errors.Interrupted`; a request that nobody polled is
raised as ``KeyboardInterrupt`` when the outermost :func:`deferred` block ends, outside FMU code.

Outside FMU code a ``KeyboardInterrupt`` is still not certain to stop a command: CasADi's SWIG
wrappers clear any exception raised while they convert an argument (trying the next overload),
``KeyboardInterrupt`` included, so a Ctrl-C that arrives while CasADi expressions are built in
Python can vanish. Inside :func:`raising` (every command runs in it, :func:`cosim.cli.guarded`)
SIGINT raises ``KeyboardInterrupt`` at once, as Python's default handler does, *and* sets the
flag; long studies call :func:`check` between units of work, which raises it again if it was
swallowed.

Only the main thread can install signal handlers; elsewhere (Dask worker threads) the blocks are
no-ops and SIGINT handling is the host's business.

:func:`ignored_by_new_processes` keeps SIGINT away from the processes started inside it (a Dask
cluster's workers, the validation's OpenSim jobs): the command that owns them receives the
Ctrl-C alone, in its main thread, and stops them itself.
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


def _raising_handler(_signum, _frame) -> None:
    global _requested
    _requested = True
    raise KeyboardInterrupt


def requested() -> bool:
    """True if SIGINT arrived and nobody acted on it yet."""
    return _requested


def clear() -> None:
    """Forget a request (the caller handled it)."""
    global _requested
    _requested = False


def check() -> None:
    """Raise ``KeyboardInterrupt`` if a Ctrl-C is pending (e.g. one that a library swallowed):
    call it between units of work of a long computation."""
    global _requested
    if _requested:
        _requested = False
        raise KeyboardInterrupt


def _main_thread() -> bool:
    return threading.current_thread() is threading.main_thread()


@contextmanager
def raising() -> Iterator[None]:
    """SIGINT raises ``KeyboardInterrupt`` at once and is remembered for :func:`check` (see the
    module docstring); the request is forgotten when the block ends."""
    global _requested
    if not _main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, _raising_handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous if previous is not None else signal.SIG_DFL)
        _requested = False


@contextmanager
def deferred() -> Iterator[None]:
    """Defer SIGINT to the end of the block (nestable). A request made before the block (one a
    library swallowed) is kept: the master's loop stops at once, and the block's end raises it."""
    global _depth, _previous, _requested
    if not _main_thread():
        yield
        return
    if _depth == 0:
        _previous = signal.signal(signal.SIGINT, _handler)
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


@contextmanager
def ignored_by_new_processes() -> Iterator[None]:
    """Processes started inside the block ignore SIGINT for their whole life (an ignored signal
    stays ignored across fork and exec, and Python then installs no handler of its own): a Dask
    cluster's worker processes, which a Ctrl-C at the terminal reaches too (one process group),
    are stopped by the command that owns them, not by the signal.

    Meanwhile this thread blocks SIGINT, and so do the threads started inside (they inherit the
    mask): a Ctrl-C that arrives is kept pending and delivered to the previous handler (e.g. the
    flag of :func:`deferred`) when the block ends. Enter it before other threads exist: a thread
    started earlier that does not block SIGINT could take the signal and drop it.
    """
    if not _main_thread():
        yield
        return
    mask = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    handler = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, handler if handler is not None else signal.SIG_DFL)
        signal.pthread_sigmask(signal.SIG_SETMASK, mask)


__all__ = ["check", "clear", "deferred", "ignored_by_new_processes", "raising", "requested"]
