"""Child processes fmulink owns (autopilot firmware, a flight's stack, an isolated FMU, the plugin's
physics): each in a process group of its own, so it is stopped as one, and killed by the kernel with
SIGKILL the moment the fmulink process that started it ends, however it ends (an error, Ctrl-C,
``kill -9``): a signal no firmware can ignore. ArduCopter SITL, for one, ignores SIGTERM while it waits for
its physics.

On Linux the kernel delivers the death signal (``PR_SET_PDEATHSIG``) when the *thread* that started the
child ends, so every owned child is started from one thread that lives as long as the process (the
main thread, or this module's launcher thread for a start from any other: a campaign's worker thread).
Elsewhere the child only gets its own process group.

    proc = start(["arducopter", ...], cwd=work, stdout=log)   # subprocess.Popen arguments
    stop(proc)                                                 # SIGTERM to its group, SIGKILL after 10 s
"""

from __future__ import annotations

import os
import queue
import signal
import subprocess
import sys
import threading

_LINUX = sys.platform.startswith("linux")
if _LINUX:
    import ctypes

    _prctl = ctypes.CDLL(None, use_errno=True).prctl  # looked up here: the child between fork and exec only calls it
_PR_SET_PDEATHSIG = 1


_STOPS = {signal.SIGINT, signal.SIGTERM}  # held off while a child is started (see _popen)


def _dies_with(parent: int, mask):  # pragma: no cover - runs in the child between fork and exec
    def arm() -> None:
        _prctl(_PR_SET_PDEATHSIG, signal.SIGKILL)
        if os.getppid() != parent:  # the parent ended before the death signal was armed: end now
            os._exit(137)
        signal.pthread_sigmask(signal.SIG_SETMASK, mask)  # the child takes its signals as its parent did

    return arm


def _popen(args, kwargs) -> subprocess.Popen:
    """Popen with Ctrl-C and SIGTERM held off until it has returned: a stop that came during the fork would
    otherwise be raised inside the interpreter's fork hooks, which swallow it (the stop lost), or leave a
    child its caller never got. A stop held off arrives once the child is started, and takes it down."""
    kwargs = dict(kwargs, start_new_session=True)
    main = threading.current_thread() is threading.main_thread()
    mask = signal.pthread_sigmask(signal.SIG_BLOCK, _STOPS) if _LINUX and main else None
    if _LINUX:
        kwargs["preexec_fn"] = _dies_with(os.getpid(), mask if mask is not None else
                                          signal.pthread_sigmask(signal.SIG_BLOCK, set()))
    try:
        proc = subprocess.Popen(args, **kwargs)
    except BaseException:
        if mask is not None:
            signal.pthread_sigmask(signal.SIG_SETMASK, mask)
        raise
    if mask is not None:
        try:
            signal.pthread_sigmask(signal.SIG_SETMASK, mask)  # a stop held off is taken here
        except BaseException:
            stop(proc, 5.0)
            raise
    return proc


class _Launcher:
    """The one thread that starts owned children when the caller is not the main thread: it lives as long
    as the process, so the children's death signal fires only when the process ends."""

    def __init__(self):
        self._jobs: queue.Queue = queue.Queue()
        self._thread = threading.Thread(target=self._serve, name="fmulink-owned-launcher", daemon=True)
        self._thread.start()

    def _serve(self) -> None:
        while True:
            args, kwargs, box, done = self._jobs.get()
            try:
                box.append(_popen(args, kwargs))
            except BaseException as e:  # handed to the caller
                box.append(e)
            done.set()

    def start(self, args, kwargs) -> subprocess.Popen:
        box: list = []
        done = threading.Event()
        self._jobs.put((args, kwargs, box, done))
        done.wait()
        if isinstance(box[0], BaseException):
            raise box[0]
        return box[0]


_launcher: _Launcher | None = None
_launcher_lock = threading.Lock()


def start(args, **kwargs) -> subprocess.Popen:
    """``subprocess.Popen(args, **kwargs)`` of a child this process owns (see the module docstring)."""
    global _launcher
    if not _LINUX or threading.current_thread() is threading.main_thread():
        return _popen(args, kwargs)
    with _launcher_lock:
        if _launcher is None:
            _launcher = _Launcher()
    return _launcher.start(args, kwargs)


def stop(proc: subprocess.Popen, timeout: float = 10.0) -> None:
    """SIGTERM to ``proc``'s process group, SIGKILL after ``timeout`` s (and to what the group left behind);
    reaped either way."""
    if proc.poll() is None:
        try:
            os.killpg(proc.pid, signal.SIGTERM)
        except ProcessLookupError:
            pass
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            pass
    try:  # what the group left behind (a firmware's own children) goes too
        os.killpg(proc.pid, signal.SIGKILL)
    except (ProcessLookupError, PermissionError):
        pass
    proc.wait()
