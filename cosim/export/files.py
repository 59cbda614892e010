"""Writing an exported file (FMU, SSP package, OSP file) whole or not at all, with ordinary modes.

``tempfile.mkstemp`` and ``mkdtemp`` create 0600 files and 0700 folders (private on purpose); a
finished export renamed from them would keep those modes, so a file others should read (an FMU
handed to a colleague, a package a tool in another account loads) ends up unreadable. Every
export is therefore given the mode a plain ``open(path, "w")`` or ``mkdir`` would give it: 0666
or 0777 minus the umask (0644 and 0755 with the usual umask 022).
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable
from pathlib import Path


def umask() -> int:
    """The process's umask, read without changing it (Linux: ``/proc/self/status``); else by
    the set-and-restore of ``os.umask``."""
    try:
        with open("/proc/self/status", encoding="ascii") as status:
            for line in status:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def file_mode() -> int:
    """The mode of a newly created ordinary file: 0666 minus the umask."""
    return 0o666 & ~umask()


def folder_mode() -> int:
    """The mode of a newly created folder: 0777 minus the umask."""
    return 0o777 & ~umask()


def write_atomically(path: Path | str, write: Callable[[Path], object]) -> None:
    """Write ``path`` through a temporary file in its folder (``write(temporary_path)``) and an
    atomic rename, so that no reader sees half a file; the result has :func:`file_mode`."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    handle, temporary = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".part", dir=path.parent)
    os.close(handle)
    part = Path(temporary)
    try:
        write(part)
        os.chmod(part, file_mode())   # after write: shutil.copy2 copies the source's mode
        os.replace(part, path)
    finally:
        part.unlink(missing_ok=True)


__all__ = ["file_mode", "folder_mode", "umask", "write_atomically"]
