"""A plant whose FMU runs in a child process: native code that crashes or hangs ends one run, cleanly.

:class:`IsolatedPlant` has the :class:`cosim.plant.Plant` contract (bind, reset, step, set, get,
close; ``u`` and ``y`` in this process) and forwards every FMI call to a child process
(``python -m cosim.isolated``) that holds the real :class:`Plant`. When the FMU kills its process
(a segfault, ``abort()``, ``exit()``) the call raises a :class:`SimulationError` naming the plant, the
signal or exit status, the call and the simulation time; when a call does not return before the
run's deadline (``deadline``, a ``time.monotonic()`` value: ``fmulink run --run-timeout``), the child
is killed and the error says so. Either way the master records up to the last completed step, as for
any failing plant. FMU errors and termination requests come back as the same exceptions the plant
raises in process, with the same messages, so an isolated run records what an in-process run records.

Protocol (parent <-> child, two pipes, length-prefixed pickles, one request then one reply): the
child is given the plant's constructor arguments; each request is ``(method, args)`` and each reply
``("ok", result, y)``, ``("terminated", (plant, fmu, time, recorded), y)`` or ``("error", class name,
message, time)``. A step costs two pipe round trips (tens of microseconds): isolation is for FMUs one
does not trust, not for speed.
"""

from __future__ import annotations

import os
import pickle
import select
import shutil
import signal
import struct
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from base import errors, owned
from base.errors import SimulationError

from cosim.plant import Plant, Terminated

_LEN = struct.Struct("<Q")


def _send(fd: int, obj) -> None:
    data = pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL)
    data = _LEN.pack(len(data)) + data
    while data:
        data = data[os.write(fd, data):]


def _read_exact(fd: int, n: int, deadline: float | None) -> bytes | None:
    """n bytes from fd, or None at EOF; TimeoutError past the deadline."""
    out = b""
    while len(out) < n:
        if deadline is not None:
            left = deadline - time.monotonic()
            if left <= 0 or not select.select([fd], [], [], left)[0]:
                raise TimeoutError
        chunk = os.read(fd, n - len(out))
        if not chunk:
            return None
        out += chunk
    return out


def _recv(fd: int, deadline: float | None = None):
    head = _read_exact(fd, _LEN.size, deadline)
    if head is None:
        return None
    body = _read_exact(fd, _LEN.unpack(head)[0], deadline)
    return None if body is None else pickle.loads(body)


class IsolatedPlant(Plant):
    """A :class:`Plant` whose FMU lives in a child process (see the module doc)."""

    def __init__(self, path, *, name: str = "plant", interface: str = "auto", deadline: float | None = None,
                 limit_s: float | None = None, **solver):
        super().__init__(path, name=name, interface=interface, **solver)  # solver: Plant's model-exchange settings
        self.deadline, self.limit_s = deadline, limit_s
        self._args = (str(self.path), name, interface, solver)
        self._child: subprocess.Popen | None = None
        self._bound: tuple | None = None

    # ---- the child --------------------------------------------------------------------------

    def _start(self) -> None:
        up_r, up_w = os.pipe()  # child -> parent
        down_r, down_w = os.pipe()  # parent -> child
        root = str(Path(__file__).resolve().parent.parent)
        # the child unpacks the FMU under a folder of ours (TMPDIR), removed when the child is reaped: a
        # child that dies of its FMU cannot clean up after itself
        self._tmp = tempfile.mkdtemp(prefix="fmulink-isolated-")
        env = dict(os.environ, PYTHONPATH=root + os.pathsep + os.environ.get("PYTHONPATH", ""), TMPDIR=self._tmp)
        self._child = owned.start([sys.executable, "-m", "cosim.isolated", str(down_r), str(up_w)],
                                  pass_fds=(down_r, up_w), env=env, stdin=subprocess.DEVNULL)
        os.close(down_r), os.close(up_w)
        self._to, self._from = down_w, up_r
        _send(self._to, self._args)
        if self._bound is not None:
            self._call("bind", self._bound, 0.0)

    def _died(self, call: str, t: float) -> SimulationError:
        try:
            rc = self._child.wait(timeout=5)
        except subprocess.TimeoutExpired:
            self._child.kill()
            rc = self._child.wait()
        how = f"died of {signal.Signals(-rc).name} (signal {-rc})" if rc < 0 else f"exited with status {rc}"
        self._reap()
        return SimulationError(f"plant {self.name!r} ({self.path.name}): the FMU's isolated process {how} in {call} "
                               f"at t = {t:.9g} s", time_s=t)

    def _reap(self) -> None:
        for fd in (getattr(self, "_to", None), getattr(self, "_from", None)):
            if fd is not None:
                try:
                    os.close(fd)
                except OSError:
                    pass
        self._to = self._from = None
        self._child = None
        if getattr(self, "_tmp", None):
            shutil.rmtree(self._tmp, ignore_errors=True)
            self._tmp = None

    def _call(self, method: str, args: tuple, t: float):
        if self._child is None:
            self._start()
        call = {"step": "fmi2DoStep", "advance": "fmi2DoStep", "reset": "initialisation"}.get(method, method)
        try:
            _send(self._to, (method, args))
            reply = _recv(self._from, self.deadline)
        except TimeoutError:
            self._child.kill()
            self._child.wait()
            self._reap()
            limit = f" of {self.limit_s:g} s" if self.limit_s is not None else ""
            raise SimulationError(f"plant {self.name!r} ({self.path.name}): {call} did not return within the run's "
                                  f"time limit{limit} (at t = {t:.9g} s); its isolated process was killed",
                                  time_s=t) from None
        except (BrokenPipeError, OSError):
            reply = None
        if reply is None:
            raise self._died(call, t)
        kind = reply[0]
        if kind == "ok":
            _, result, y = reply
            if y is not None:
                self.y[:] = y
            return result
        if kind == "terminated":
            _, (plant, fmu, time_s, recorded), y = reply
            if y is not None:
                self.y[:] = y
            raise Terminated(plant, fmu, time_s, recorded)
        _, cls, message, time_s = reply
        error = getattr(errors, cls, errors.SimulationError)
        raise error(message) if error is not errors.SimulationError else error(message, time_s=time_s)

    # ---- the plant contract -------------------------------------------------------------------

    def bind(self, inputs, outputs) -> None:
        super().bind(inputs, outputs)  # u, y and the checks, here
        self._bound = (tuple(inputs), tuple(outputs))
        if self._child is not None:
            self._call("bind", self._bound, self._time)

    def reset(self, start_time, start_values=None, stop_time=None) -> None:
        self._call("reset", (start_time, dict(start_values or {}), stop_time, self.u.copy()), start_time)
        self._time = start_time
        self._initialized = True

    def step(self, t: float, h: float) -> None:
        self._call("step", (t, h, self.u.copy()), t)
        self._time = t + h

    def native_refusal(self) -> str | None:
        return f"plant {self.name!r} runs in a child process (isolated)"

    def state_refusal(self) -> str | None:
        return f"plant {self.name!r} runs in a child process (isolated): its FMU state is not rolled back"

    def fast_step(self):
        return self.step

    def advance(self, t: float, h: float) -> None:
        self._call("advance", (t, h, self.u.copy()), t)
        self._time = t + h

    def read(self, t: float) -> None:
        self._call("read", (t,), t)

    def set(self, name, value, t=None) -> None:
        self._call("set", (name, value, t), self._time if t is None else t)
        if name in self.inputs:
            self.u[self.inputs.index(name)] = float(value)

    def get(self, name):
        return self._call("get", (name,), self._time)

    def close(self) -> None:
        if self._child is not None:
            try:
                _send(self._to, ("close", ()))
                _recv(self._from, time.monotonic() + 5)
                self._child.wait(timeout=5)
            except (OSError, TimeoutError, subprocess.TimeoutExpired):
                self._child.kill()
                self._child.wait()
            self._reap()
        self._initialized = False


def serve(down: int, up: int) -> None:
    """The child: one real Plant, driven by the parent's requests until ``close`` or EOF."""
    path, name, interface, solver = _recv(down)
    plant = Plant(path, name=name, interface=interface, **solver)
    while True:
        request = _recv(down)
        if request is None:
            break
        method, args = request
        try:
            y = None
            if method == "close":
                plant.close()
                _send(up, ("ok", None, None))
                break
            if method == "bind":
                result = plant.bind(*args)
            elif method == "reset":
                start, values, stop, u = args
                plant.u[:] = u
                result = plant.reset(start, values, stop)
                y = plant.y
            elif method in ("step", "advance"):
                t, h, u = args
                plant.u[:] = u
                result = getattr(plant, method)(t, h)
                y = plant.y
            elif method == "read":
                result = plant.read(*args)
                y = plant.y
            elif method == "set":
                result = plant.set(*args)
            elif method == "get":
                result = plant.get(*args)
            else:
                raise SimulationError(f"isolated plant: unknown request {method!r}")
            _send(up, ("ok", result, None if y is None else np.array(y)))
        except Terminated as e:
            _send(up, ("terminated", (e.plant, e.fmu, e.time_s, e.recorded), np.array(plant.y)))
        except errors.FmulinkError as e:
            _send(up, ("error", type(e).__name__, str(e), getattr(e, "time_s", None)))


if __name__ == "__main__":
    from base.exits import lean_exit

    lean_exit()
    serve(int(sys.argv[1]), int(sys.argv[2]))
