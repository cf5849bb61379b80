"""`fmulink ARGS` in a process of its own, forked from one that has already imported fmulink.

Each command the tests run is a real process (its own pid, stdio, cwd, environment, exit status and
signals), as `python -m fmulink ARGS` is; only the interpreter's start and the imports (about a second
of CPU per command, most of the suite's cost) are paid once per test worker, by a server process
started on first use. The server imports, sets numba's compiler up (a command's first compiled call
does that, half a second) and forks, nothing more: it never runs a command itself, so every child starts
from the state a fresh `python -m fmulink` has just after its imports and its first compiled call.

    run(["run", "two_link"], cwd=..., env=..., timeout=...) -> subprocess.CompletedProcess

Protocol (a pipe each way, pickled tuples): the client sends (args, cwd, env, out, err); the server
forks a child, answers its pid, waits for it and answers its exit status (a signal as -N, as
subprocess does). A command past its timeout is killed with SIGKILL, as subprocess.run does.
"""

from __future__ import annotations

import os
import pickle
import struct
import subprocess
import sys
import tempfile
import threading
from pathlib import Path

_PRELOAD = ("fmulink.cli", "bridge.scenario", "bridge.sitl", "cosim.run", "cosim.campaigns.runner", "matplotlib.pyplot",
            "fmpy", "pymavlink.mavutil")


def _send(fd: int, obj) -> None:
    data = pickle.dumps(obj)
    os.write(fd, struct.pack("<I", len(data)) + data)


def _read(fd: int, n: int) -> bytes:
    out = b""
    while len(out) < n:
        chunk = os.read(fd, n - len(out))
        if not chunk:
            raise EOFError
        out += chunk
    return out


def _recv(fd: int):
    (n,) = struct.unpack("<I", _read(fd, 4))
    return pickle.loads(_read(fd, n))


def serve(requests: int, answers: int) -> None:  # pragma: no cover - runs in the server process
    """The server's loop: fork a child per request, answer its pid and then its exit status."""
    import importlib

    import matplotlib

    matplotlib.use("Agg")
    for name in _PRELOAD:
        importlib.import_module(name)
    from bridge.vehicle.position_loop import _wrap

    _wrap(0.0)  # numba's compiler set up (half a second a process), as after a command's first compiled call
    while True:
        try:
            args, cwd, env, out, err = _recv(requests)
        except EOFError:
            os._exit(0)
        pid = os.fork()
        if pid == 0:
            os.close(requests)
            os.close(answers)
            _child(args, cwd, env, out, err)  # never returns
        _send(answers, pid)
        _, status = os.waitpid(pid, 0)
        _send(answers, os.waitstatus_to_exitcode(status))


def _child(args, cwd, env, out, err) -> None:  # pragma: no cover - runs in the forked child
    """Become `python -m fmulink ARGS`: stdio, cwd, environment and argv as given, then the command; the
    interpreter then ends as a fresh one would (threads joined, atexit handlers run, buffers flushed)."""
    import runpy

    fd_in = os.open(os.devnull, os.O_RDONLY)
    os.dup2(fd_in, 0)
    for target, path in ((1, out), (2, err)):
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        os.dup2(fd, target)
        os.close(fd)
    os.chdir(cwd)
    os.environ.clear()
    os.environ.update(env)
    sys.argv = [str(Path(sys.modules["fmulink"].__file__).parent / "__main__.py"), *args]
    code = 0
    try:
        runpy.run_module("fmulink", run_name="__main__", alter_sys=True)
    except SystemExit as e:
        code = e.code
    except BaseException:
        import traceback

        traceback.print_exc()
        code = 1
    if code is None:
        code = 0
    elif not isinstance(code, int):
        print(code, file=sys.stderr)
        code = 1
    threading._shutdown()  # noqa: SLF001 - what the interpreter does at exit: wait for non-daemon threads
    sys.exit(code)


class Server:
    """One server process per test worker, started on first use."""

    def __init__(self, pythonpath: str):
        req_r, self._req = os.pipe()
        self._ans, ans_w = os.pipe()
        env = dict(os.environ, PYTHONPATH=pythonpath)
        code = (f"import sys; sys.path.insert(0, {pythonpath!r}); from tests.forked_cli import serve; "
                f"serve({req_r}, {ans_w})")
        self.proc = subprocess.Popen([sys.executable, "-c", code], env=env, pass_fds=(req_r, ans_w),
                                     stdin=subprocess.DEVNULL)
        os.close(req_r)
        os.close(ans_w)
        self.lock = threading.Lock()

    def run(self, args, cwd: Path, env: dict, timeout: float) -> subprocess.CompletedProcess:
        with self.lock, tempfile.TemporaryDirectory() as tmp:
            out, err = Path(tmp) / "out", Path(tmp) / "err"
            _send(self._req, (list(args), str(cwd), dict(env), str(out), str(err)))
            pid = _recv(self._ans)
            expired = threading.Event()
            timer = threading.Timer(timeout, lambda: (expired.set(), _kill(pid)))
            timer.start()
            try:
                code = _recv(self._ans)
            finally:
                timer.cancel()
            stdout, stderr = out.read_text(errors="replace"), err.read_text(errors="replace")
            if expired.is_set():
                raise subprocess.TimeoutExpired(["fmulink", *args], timeout, stdout, stderr)
            return subprocess.CompletedProcess(["fmulink", *args], code, stdout, stderr)

    def close(self) -> None:
        os.close(self._req)
        self.proc.wait(timeout=30)
        os.close(self._ans)


def _kill(pid: int) -> None:
    import signal

    try:
        os.kill(pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
