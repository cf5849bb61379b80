"""A process's exit without the interpreter's last garbage collections over what it imported.

At exit CPython collects garbage over every object still alive: all of numpy, numba, matplotlib and
fmulink's own modules, only to free memory the operating system takes back as the process ends. That
took half a second of every fmulink process (a command, a campaign's Dask worker, an isolated FMU's
server). ``lean_exit()`` moves what is alive at exit out of those collections (``gc.freeze``, as the
last atexit handler); the exit is otherwise the usual one: atexit handlers, threads joined, buffers
flushed, objects freed as their last references go.
"""

from __future__ import annotations

import atexit
import gc

_armed = False


def lean_exit() -> None:
    """Make this process's exit skip the final garbage collections (once per process; idempotent)."""
    global _armed
    if not _armed:
        atexit.register(gc.freeze)  # atexit runs last-registered first: this, registered early, runs last
        _armed = True
