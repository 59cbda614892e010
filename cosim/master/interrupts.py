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

:func:`kept_from_new_processes` keeps SIGINT away from the processes started inside it (a Dask
cluster's workers, the validation's OpenSim jobs): the command that owns them receives the
Ctrl-C alone and stops them itself.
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


def _start_resource_tracker() -> None:
    """Start multiprocessing's resource tracker now, if it is not running: starting it (as the
    first multiprocessing child does) unblocks SIGINT in the calling thread again, and a
    process started from that thread afterwards would receive the Ctrl-C."""
    try:
        from multiprocessing import resource_tracker
    except ImportError:     # no POSIX resource tracker on this platform
        return
    resource_tracker.ensure_running()


@contextmanager
def kept_from_new_processes() -> Iterator[None]:
    """Processes started inside the block never receive SIGINT: a Dask cluster's worker
    processes and the validation's OpenSim jobs are in the terminal's process group, so a Ctrl-C
    would reach them too; the command that owns them stops them instead.

    The block blocks SIGINT in this thread; threads started inside inherit the blocked signal,
    and so do the processes started from any of them (a blocked signal stays blocked across fork
    and exec, and Python leaves it so). SIGINT is blocked, not ignored: a Ctrl-C that arrives
    meanwhile is handled (by a thread that does not block it, such as a native thread of a
    numerical library, or by this one when the block ends) and reaches the current handler,
    e.g. the flag of :func:`deferred`. An ignored SIGINT would be inherited too, but a process
    has threads it does not know of, and one of them could take the signal and drop it.
    """
    if not _main_thread():
        yield
        return
    _start_resource_tracker()
    mask = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, mask)


__all__ = ["check", "clear", "deferred", "kept_from_new_processes", "raising", "requested"]
