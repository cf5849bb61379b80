"""One FMU instance behind the plant contract: ``reset``, write ``u``, ``step``, read ``y``, ``close``.

Call order: ``Plant(path)`` opens and checks the file; ``bind(inputs, outputs)`` resolves the value
references of the variables the master exchanges every step (once, never per step); ``reset``
instantiates (or ``fmi2Reset``s) the FMU, applies start values and initialises it at the start time;
then, per communication step, the caller writes ``plant.u`` in place, calls ``step(t, h)`` and reads
``plant.y``; ``close`` frees the instance and its unpacked files.

Interfaces: FMI 2.0 and FMI 3.0 co-simulation (``cs``) step the FMU's own solver through FMPy's
loaded library; FMI 2.0 model exchange (``me``) is integrated here with a fixed-step explicit solver (``euler`` or
``rk4``, ``substeps`` per communication step, inputs held over the step). For model exchange, time
and state events are detected at the end of each substep and handled there (no event location):
fine for FMUs without events, an approximation for FMUs with them.

Failures: any FMI call returning fmi2Error/fmi2Fatal (or fmi2Discard from doStep, which a
fixed-step master cannot recover from) raises :class:`SimulationError` naming the plant, the call,
the simulation time and the FMU's last log message. After that the instance is unusable.
"""

from __future__ import annotations

import math
import os
import shutil
import zipfile
from collections import deque
from ctypes import POINTER, byref, c_double, c_int, c_uint
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from base.errors import FmuError, SimulationError

STATUS = ("OK", "Warning", "Discard", "Error", "Fatal", "Pending")
SOLVERS = ("euler", "rk4")  # model exchange: the master's fixed-step integrators
INTERFACES = ("auto", "cs", "me")
_SETTABLE_START = ("parameter", "input", "structuralParameter")
_NUMERIC = ("Real", "Integer", "Enumeration", "Boolean", "Float64", "Float32", "Int8", "UInt8", "Int16", "UInt16",
            "Int32", "UInt32", "Int64", "UInt64")
_REAL = ("Real", "Float64")
# role -> (causalities allowed, what the error expects, types allowed, their name)
_EXCHANGED = {
    "input": (("input",), "input", _REAL, "Real"),
    "source": (("output",), "output", _REAL, "Real"),
    "output": (("output", "local", "input", "parameter", "calculatedParameter"), "output", _NUMERIC,
               "a number or a Boolean"),
}


def read_description(path: str | Path):
    """Open an FMU file and return FMPy's model description, or raise a one-line :class:`FmuError`."""
    import fmpy

    path = Path(path)
    if not path.exists():
        raise FmuError(f"{path}: no such file")
    if path.is_dir():
        raise FmuError(f"{path}: is a directory, not an FMU file")
    if not zipfile.is_zipfile(path):
        raise FmuError(f"{path}: not an FMU (not a zip archive)")
    try:
        with zipfile.ZipFile(path) as z:
            names = set(z.namelist())
    except (zipfile.BadZipFile, OSError) as e:
        raise FmuError(f"{path}: not an FMU (unreadable zip archive: {e})") from None
    if "modelDescription.xml" not in names:
        raise FmuError(f"{path}: not an FMU (no modelDescription.xml in the archive)")
    try:
        md = fmpy.read_model_description(str(path), validate=False)
    except Exception as e:  # FMPy raises plain Exceptions for malformed XML
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise FmuError(f"{path}: invalid modelDescription.xml: {first}") from None
    if md.fmiVersion != "2.0" and not md.fmiVersion.startswith("3."):
        raise FmuError(f"{path}: FMI {md.fmiVersion} is not supported (fmulink steps FMI 2.0 and 3.0 FMUs)")
    return md


def choose_interface(md, path: Path, requested: str = "auto") -> str:
    """The interface to use: ``cs`` or ``me``; ``auto`` prefers co-simulation."""
    has = {"cs": md.coSimulation is not None, "me": md.modelExchange is not None}
    label = {"cs": "co-simulation", "me": "model exchange"}
    if requested == "auto":
        if has["cs"]:
            return "cs"
        if has["me"]:
            return choose_interface(md, path, "me")
        raise FmuError(f"{path}: declares neither co-simulation nor model exchange")
    if requested not in has:
        raise FmuError(f"{path}: interface must be auto, cs or me, got {requested!r}")
    if requested == "me" and has["me"] and md.fmiVersion.startswith("3."):
        raise FmuError(f"{path}: FMI 3.0 model exchange is not supported yet (FMI 2.0 model exchange and FMI 3.0 "
                       "co-simulation are)")
    if not has[requested]:
        other = "me" if requested == "cs" else "cs"
        only = f"a {label[other]}-only FMU" if has[other] else "an FMU without either interface"
        raise FmuError(f"{path}: {label[requested]} is required (interface = \"{requested}\") but this is {only}; "
                       f"use interface = \"{other}\" or \"auto\"")
    return requested


def _binary_member(md, interface: str) -> tuple[str, str]:
    import fmpy

    mid = (md.coSimulation if interface == "cs" else md.modelExchange).modelIdentifier
    platform = fmpy.platform if md.fmiVersion == "2.0" else fmpy.platform_tuple
    return mid, f"binaries/{platform}/{mid}{fmpy.sharedLibraryExtension}"


class Plant:
    """One FMU instance; see the module docstring for the call order."""

    def __init__(self, path: str | Path, *, name: str = "plant", interface: str = "auto",
                 solver: str = "rk4", substeps: int = 1):
        self.path = Path(path)
        self.name = name
        self.md = read_description(self.path)
        self.interface = choose_interface(self.md, self.path, interface)
        if solver not in SOLVERS:
            raise FmuError(f"{self.path}: solver must be one of {SOLVERS}, got {solver!r}")
        if not isinstance(substeps, int) or substeps < 1:
            raise FmuError(f"{self.path}: substeps must be a positive integer, got {substeps!r}")
        self.solver, self.substeps = solver, substeps
        self.model_identifier, member = _binary_member(self.md, self.interface)
        with zipfile.ZipFile(self.path) as z:
            names = z.namelist()
        if member not in names:
            have = sorted({n.split("/")[1] for n in names if n.startswith("binaries/") and n.count("/") >= 2})
            hint = f"; it has binaries for: {', '.join(have)}" if have else "; it has no binaries at all"
            if any(n.startswith("sources/") for n in names):
                hint += " (it ships sources: `fmpy compile` can build one)"
            raise FmuError(f"{self.path}: no binary for this platform ({member}){hint}")
        self.variables = {v.name: v for v in self.md.modelVariables}
        self.fmi3 = self.md.fmiVersion.startswith("3.")
        self.inputs: tuple[str, ...] = ()
        self.outputs: tuple[str, ...] = ()
        self.u = np.zeros(0)
        self.y = np.zeros(0)
        self._fmu = None
        self._unzipdir: str | None = None
        self._log: deque[str] = deque(maxlen=8)
        self._time = 0.0
        self._initialized = False

    # ---- describing -------------------------------------------------------------------------

    @property
    def default_experiment(self) -> tuple[float, float, float | None]:
        """(start, stop, step) from the modelDescription's DefaultExperiment, FMPy's defaults otherwise."""
        de = self.md.defaultExperiment
        start = float(de.startTime) if de is not None and de.startTime is not None else 0.0
        stop = float(de.stopTime) if de is not None and de.stopTime is not None else start + 1.0
        step = float(de.stepSize) if de is not None and de.stepSize is not None else None
        return start, stop, step

    def names(self, causality: str) -> list[str]:
        return [v.name for v in self.md.modelVariables if v.causality == causality]

    def problem(self, var: str, role: str) -> str | None:
        """Why ``var`` cannot play ``role`` here (None if it can).

        Roles: ``input`` (a Real input, written every step), ``output`` (a Real/Integer/Boolean
        variable read every step: an output, or for recording also an input, local or parameter),
        ``source`` (a Real output that drives a connection), ``start`` (a parameter or input given a start value),
        ``event`` (an input or tunable parameter changed during the run).
        """
        v = self.variables.get(var)
        if v is None:
            if role in ("input", "event"):
                pool = self.names("input")
                kind = "inputs"
            elif role in ("output", "source"):
                pool = self.names("output")
                kind = "outputs"
            else:
                pool = self.names("parameter") + self.names("input")
                kind = "parameters and inputs"
            return f"no variable {var!r} ({kind}: {', '.join(pool) or 'none'})"
        if role in _EXCHANGED:
            causalities, expected, types, type_name = _EXCHANGED[role]
            if v.causality not in causalities:
                return f"{var!r} is a {v.causality}, expected an {expected}"
            if v.type not in types:
                return f"{var!r} is of type {v.type}, expected {type_name}"
        elif role == "start":
            if v.causality not in _SETTABLE_START:
                return f"{var!r} is a {v.causality}; only parameters and inputs take start values"
        elif role == "event":
            if v.causality == "input":
                return None
            if v.causality == "parameter" and v.variability == "tunable":
                return None
            return f"{var!r} is a {v.variability} {v.causality}; only inputs and tunable parameters change during a run"
        return None

    # ---- binding and running ----------------------------------------------------------------

    def bind(self, inputs: Sequence[str], outputs: Sequence[str]) -> None:
        """Fix the variables exchanged every step: ``u`` holds ``inputs``, ``y`` holds ``outputs``."""
        problems = [f"{n}: {p}" for n in inputs if (p := self.problem(n, "input"))]
        problems += [f"{n}: {p}" for n in outputs if (p := self.problem(n, "output"))]
        if problems:
            raise FmuError(f"{self.path}: " + "; ".join(problems))
        self.inputs, self.outputs = tuple(inputs), tuple(outputs)
        self.u = np.array([_start_float(self.variables[n]) for n in inputs], dtype=np.float64)
        self.y = np.zeros(len(outputs), dtype=np.float64)
        self._u_vr = (c_uint * len(inputs))(*[self.variables[n].valueReference for n in inputs])
        self._u_ptr = self.u.ctypes.data_as(POINTER(c_double))
        real = [i for i, n in enumerate(outputs) if self.variables[n].type in ("Real", "Float64")]
        other = [i for i, n in enumerate(outputs) if i not in set(real)]
        self._y_all_real = not other
        self._y_real_idx = np.array(real, dtype=np.intp)
        self._y_other = [(i, self.variables[outputs[i]]) for i in other]
        self._y_real = np.zeros(len(real)) if other else self.y
        self._y_vr = (c_uint * len(real))(*[self.variables[outputs[i]].valueReference for i in real])
        self._y_ptr = self._y_real.ctypes.data_as(POINTER(c_double))
        self._ny_real = len(real)

    def _logger3(self, env, status, category, message):
        self._logger(env, None, status, category, message)

    def _logger(self, env, instance, status, category, message):
        text = message.decode("utf-8", "replace") if message else ""
        self._log.append(f"[{STATUS[status] if 0 <= status < len(STATUS) else status}] {text}")

    def _fail(self, call: str, status: int, t: float) -> SimulationError:
        prefix = "fmi3" if self.fmi3 else "fmi2"
        if self.fmi3:
            call = {"fmi2DoStep": "fmi3DoStep", "fmi2SetReal": "fmi3SetFloat64",
                    "fmi2GetReal": "fmi3GetFloat64"}.get(call, call)
        msg = (f"plant {self.name!r} ({self.path.name}): {call} returned {prefix}"
               f"{STATUS[status] if 0 <= status < 6 else status} at t = {t:.9g} s")
        if self._log:
            msg += f": {self._log[-1]}"
        return SimulationError(msg, time_s=t)

    def _load(self) -> None:
        import fmpy
        from fmpy import calloc, free
        from fmpy.fmi2 import (FMU2Model, FMU2Slave, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                               fmi2CallbackFunctions, fmi2CallbackLoggerTYPE, fmi2StepFinishedTYPE)

        self._unzipdir = fmpy.extract(str(self.path))
        if self.fmi3:
            from fmpy.fmi3 import FMU3Slave as cls
        else:
            cls = FMU2Slave if self.interface == "cs" else FMU2Model
        cwd = os.getcwd()
        try:
            self._fmu = cls(guid=self.md.guid, unzipDirectory=self._unzipdir, modelIdentifier=self.model_identifier,
                            instanceName=self.name)
        except Exception as e:  # FMPy raises a bare Exception when the shared library does not load
            reason = str(e).rsplit(": ", 1)[-1] if ": " in str(e) else str(e)
            raise FmuError(f"{self.path}: cannot load its binary {self.model_identifier}: {reason}") from None
        finally:
            os.chdir(cwd)  # FMPy chdirs into binaries/ to load and does not come back when loading fails
        if self.fmi3:
            self._load_fmi3()
            return
        cb = fmi2CallbackFunctions()
        cb.logger = fmi2CallbackLoggerTYPE(self._logger)
        cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        cb.stepFinished = fmi2StepFinishedTYPE()
        cb.componentEnvironment = None
        self._callbacks = cb
        try:
            self._fmu.instantiate(callbacks=cb)
        except Exception:
            raise FmuError(f"{self.path}: fmi2Instantiate failed" + (f": {self._log[-1]}" if self._log else "")) from None
        dll = self._fmu.dll
        self._c = self._fmu.component
        self._set_real = dll.fmi2SetReal
        self._get_real = dll.fmi2GetReal
        if self.interface == "cs":
            self._do_step = dll.fmi2DoStep
        else:
            self._me_setup()

    def _load_fmi3(self) -> None:
        from ctypes import c_bool

        try:
            self._fmu.instantiate(logMessage=self._logger3)
        except Exception:
            raise FmuError(f"{self.path}: fmi3InstantiateCoSimulation failed"
                           + (f": {self._log[-1]}" if self._log else "")) from None
        dll = self._fmu.dll
        self._c = self._fmu.component
        get64, set64, do3 = dll.fmi3GetFloat64, dll.fmi3SetFloat64, dll.fmi3DoStep
        flags = [c_bool(), c_bool(), c_bool()]
        last = c_double()
        refs = [byref(f) for f in flags] + [byref(last)]
        terminate = flags[1]
        # the FMI 2.0 call shapes, so step()/read() stay one code path
        self._set_real = lambda c, vr, n, ptr: set64(c, vr, n, ptr, n)
        self._get_real = lambda c, vr, n, ptr: get64(c, vr, n, ptr, n)

        def do_step(c, t, h, no_set):
            st = do3(c, t, h, no_set, *refs)
            if st <= 1 and terminate.value:
                raise SimulationError(f"plant {self.name!r} ({self.path.name}) asked to terminate at t = {t:.9g} s",
                                      time_s=t)
            return st

        self._do_step = do_step

    def reset(self, start_time: float, start_values: Mapping[str, float | int | bool] | None = None,
              stop_time: float | None = None) -> None:
        """(Re)initialise at ``start_time`` with ``start_values`` (parameters and inputs by name)."""
        start_values = dict(start_values or {})
        problems = [f"{n}: {p}" for n in start_values if (p := self.problem(n, "start"))]
        if problems:
            raise FmuError(f"{self.path}: " + "; ".join(problems))
        p = "fmi3" if self.fmi3 else "fmi2"
        if self._fmu is None:
            self._load()
        else:
            self._call(lambda: self._fmu.reset(), f"{p}Reset", start_time)
        fmu = self._fmu
        if not self.fmi3:
            self._call(lambda: fmu.setupExperiment(startTime=start_time, stopTime=stop_time), "fmi2SetupExperiment",
                       start_time)
        for n, value in start_values.items():
            self.set(n, value, start_time)
        if self.fmi3:
            self._call(lambda: fmu.enterInitializationMode(startTime=start_time, stopTime=stop_time),
                       "fmi3EnterInitializationMode", start_time)
        else:
            self._call(fmu.enterInitializationMode, "fmi2EnterInitializationMode", start_time)
        self._push_inputs(start_time)
        self._call(fmu.exitInitializationMode, f"{p}ExitInitializationMode", start_time)
        self._time = start_time
        if self.interface == "me":
            self._me_after_init(start_time)
        self._pull_outputs(start_time)
        self._initialized = True

    def _call(self, fn, name: str, t: float):
        try:
            return fn()
        except SimulationError:
            raise
        except Exception as e:
            status = getattr(e, "status", 3)
            raise self._fail(name, status, t) from None

    def set(self, name: str, value, t: float | None = None) -> None:
        """Set one variable by name, with the FMI setter of its type (start values and timed events)."""
        v = self.variables[name]
        vr = [v.valueReference]
        t = self._time if t is None else t
        if self.fmi3:
            setter = {"Float64": "setFloat64", "Float32": "setFloat32", "Boolean": "setBoolean",
                      "String": "setString", "Enumeration": "setInt64"}.get(v.type, f"set{v.type}")
            if not hasattr(self._fmu, setter):
                raise FmuError(f"{self.path}: variable {name!r} has unsupported type {v.type}")
            conv = {"Float64": float, "Float32": float, "Boolean": bool, "String": str}.get(v.type, int)
            self._call(lambda: getattr(self._fmu, setter)(vr, [conv(value)]), f"fmi3{setter[0].upper()}{setter[1:]}({name})", t)
            if name in self.inputs:
                self.u[self.inputs.index(name)] = float(value)
        elif v.type in ("Real", "Float64"):
            self._call(lambda: self._fmu.setReal(vr, [float(value)]), f"fmi2SetReal({name})", t)
            if name in self.inputs:
                self.u[self.inputs.index(name)] = float(value)
        elif v.type in ("Integer", "Enumeration"):
            self._call(lambda: self._fmu.setInteger(vr, [int(value)]), f"fmi2SetInteger({name})", t)
        elif v.type == "Boolean":
            self._call(lambda: self._fmu.setBoolean(vr, [bool(value)]), f"fmi2SetBoolean({name})", t)
        elif v.type == "String":
            self._call(lambda: self._fmu.setString(vr, [str(value)]), f"fmi2SetString({name})", t)
        else:
            raise FmuError(f"{self.path}: variable {name!r} has unsupported type {v.type}")

    def get(self, name: str) -> float | int | bool:
        """Read one variable by name, with the FMI getter of its type."""
        v = self.variables[name]
        vr = [v.valueReference]
        fmu = self._fmu
        if self.fmi3:
            getter = {"Enumeration": "getInt64"}.get(v.type, f"get{v.type}")
            return self._call(lambda: getattr(fmu, getter)(vr)[0], f"fmi3{getter[0].upper()}{getter[1:]}", self._time)
        if v.type == "Real":
            return self._call(lambda: fmu.getReal(vr)[0], "fmi2GetReal", self._time)
        if v.type == "Boolean":
            return self._call(lambda: fmu.getBoolean(vr)[0], "fmi2GetBoolean", self._time)
        if v.type == "String":
            return self._call(lambda: fmu.getString(vr)[0], "fmi2GetString", self._time)
        return self._call(lambda: fmu.getInteger(vr)[0], "fmi2GetInteger", self._time)

    def _push_inputs(self, t: float) -> None:
        n = len(self.inputs)
        if n:
            st = self._set_real(self._c, self._u_vr, n, self._u_ptr)
            if st > 1:
                raise self._fail("fmi2SetReal", st, t)

    def _pull_outputs(self, t: float) -> None:
        if self._ny_real:
            st = self._get_real(self._c, self._y_vr, self._ny_real, self._y_ptr)
            if st > 1:
                raise self._fail("fmi2GetReal", st, t)
            if not self._y_all_real:
                self.y[self._y_real_idx] = self._y_real
        if self._y_other:
            self._pull_outputs_other(t)

    def fast_step(self):
        """``step`` as a closure with every handle bound, for a master's inner loop.

        Same contract as :meth:`step` (push ``u``, step, read ``y``), minus per-call attribute lookups;
        valid until the next :meth:`bind`, :meth:`reset` or :meth:`close`.
        """
        if self.interface != "cs" or not self._y_all_real:
            return self.step
        set_real, do_step, get_real, fail = self._set_real, self._do_step, self._get_real, self._fail
        c, u_vr, nu, u_ptr = self._c, self._u_vr, len(self.inputs), self._u_ptr
        y_vr, ny, y_ptr = self._y_vr, self._ny_real, self._y_ptr

        def step(t: float, h: float) -> None:
            if nu and (st := set_real(c, u_vr, nu, u_ptr)) > 1:
                raise fail("fmi2SetReal", st, t)
            if (st := do_step(c, t, h, 0)) > 1:
                raise fail("fmi2DoStep", st, t)
            if ny and (st := get_real(c, y_vr, ny, y_ptr)) > 1:
                raise fail("fmi2GetReal", st, t + h)

        return step

    def step(self, t: float, h: float) -> None:
        """Advance from ``t`` to ``t + h`` with the inputs in ``u``; afterwards ``y`` holds the outputs at t + h."""
        c = self._c
        n = len(self.inputs)
        if n:
            st = self._set_real(c, self._u_vr, n, self._u_ptr)
            if st > 1:
                raise self._fail("fmi2SetReal", st, t)
        if self.interface == "cs":
            st = self._do_step(c, t, h, 0)
            if st > 1:
                raise self._fail("fmi2DoStep", st, t)
        else:
            self._me_step(t, h)
        self._time = t + h
        if self._ny_real:
            st = self._get_real(c, self._y_vr, self._ny_real, self._y_ptr)
            if st > 1:
                raise self._fail("fmi2GetReal", st, t + h)
            if not self._y_all_real:
                self.y[self._y_real_idx] = self._y_real
        if self._y_other:
            self._pull_outputs_other(t + h)

    def advance(self, t: float, h: float) -> None:
        """The first half of :meth:`step`: push ``u`` and step, leaving ``y`` unread (multi-rate plants)."""
        self._push_inputs(t)
        if self.interface == "cs":
            st = self._do_step(self._c, t, h, 0)
            if st > 1:
                raise self._fail("fmi2DoStep", st, t)
        else:
            self._me_step(t, h)
        self._time = t + h

    def read(self, t: float) -> None:
        """The second half of :meth:`step`: read the outputs into ``y`` (at the time of the last step's end)."""
        self._pull_outputs(t)

    def _pull_outputs_other(self, t: float) -> None:
        if self.fmi3:
            for i, v in self._y_other:
                getter = {"Enumeration": "getInt64"}.get(v.type, f"get{v.type}")
                vr = [v.valueReference]
                self.y[i] = float(self._call(lambda: getattr(self._fmu, getter)(vr)[0], f"fmi3{getter[0].upper()}{getter[1:]}", t))
            return
        for i, v in self._y_other:
            vr = [v.valueReference]
            if v.type == "Boolean":
                self.y[i] = float(self._call(lambda: self._fmu.getBoolean(vr)[0], "fmi2GetBoolean", t))
            else:
                self.y[i] = float(self._call(lambda: self._fmu.getInteger(vr)[0], "fmi2GetInteger", t))

    def close(self) -> None:
        """Terminate and free the instance; remove its unpacked files. Safe to call twice."""
        fmu, self._fmu = self._fmu, None
        if fmu is not None:
            try:
                if self._initialized:
                    fmu.terminate()
            except Exception:
                pass  # a broken instance may refuse to terminate; it is freed all the same
            try:
                fmu.freeInstance()
            except Exception:
                pass
        if self._unzipdir:
            shutil.rmtree(self._unzipdir, ignore_errors=True)
            self._unzipdir = None
        self._initialized = False

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # ---- model exchange: fixed-step integration ---------------------------------------------

    def _me_setup(self) -> None:
        from fmpy.fmi2 import fmi2EventInfo

        dll = self._fmu.dll
        self._nx = self.md.numberOfContinuousStates
        self._nz = self.md.numberOfEventIndicators
        self._x = np.zeros(self._nx)
        self._dx = np.zeros(self._nx)
        self._xt = np.zeros(self._nx)
        self._z = np.zeros(self._nz)
        self._z_prev = np.zeros(self._nz)
        self._x_ptr = self._x.ctypes.data_as(POINTER(c_double))
        self._xt_ptr = self._xt.ctypes.data_as(POINTER(c_double))
        self._dx_ptr = self._dx.ctypes.data_as(POINTER(c_double))
        self._z_ptr = self._z.ctypes.data_as(POINTER(c_double))
        self._set_time = dll.fmi2SetTime
        self._set_states = dll.fmi2SetContinuousStates
        self._get_states = dll.fmi2GetContinuousStates
        self._get_der = dll.fmi2GetDerivatives
        self._get_z = dll.fmi2GetEventIndicators
        self._completed = dll.fmi2CompletedIntegratorStep
        self._event_info = fmi2EventInfo()
        self._enter_event = c_int()
        self._terminate = c_int()
        self._next_event: float | None = None

    def _me_event_iteration(self, t: float) -> None:
        fmu = self._fmu
        info = self._event_info
        info.newDiscreteStatesNeeded = 1
        while info.newDiscreteStatesNeeded:
            st = fmu.dll.fmi2NewDiscreteStates(self._c, byref(info))
            if st > 1:
                raise self._fail("fmi2NewDiscreteStates", st, t)
            if info.terminateSimulation:
                raise SimulationError(f"plant {self.name!r} ({self.path.name}) asked to terminate at t = {t:.9g} s",
                                      time_s=t)
        self._next_event = info.nextEventTime if info.nextEventTimeDefined else None
        self._call(fmu.enterContinuousTimeMode, "fmi2EnterContinuousTimeMode", t)
        self._me_read_states(t)

    def _me_read_states(self, t: float) -> None:
        if self._nx:
            st = self._get_states(self._c, self._x_ptr, self._nx)
            if st > 1:
                raise self._fail("fmi2GetContinuousStates", st, t)
        if self._nz:
            st = self._get_z(self._c, self._z_ptr, self._nz)
            if st > 1:
                raise self._fail("fmi2GetEventIndicators", st, t)

    def _me_after_init(self, t: float) -> None:
        self._me_event_iteration(t)

    def _me_derivatives(self, t: float, x_ptr, out: np.ndarray) -> None:
        c = self._c
        st = self._set_time(c, t)
        if st <= 1 and self._nx:
            st = self._set_states(c, x_ptr, self._nx)
        if st <= 1 and self._nx:
            st = self._get_der(c, self._dx_ptr, self._nx)
        if st > 1:
            raise self._fail("fmi2GetDerivatives", st, t)
        out[:] = self._dx

    def _me_step(self, t: float, h: float) -> None:
        n = self.substeps
        dt = h / n
        x, xt = self._x, self._xt
        k1, k2, k3, k4 = (np.empty(self._nx) for _ in range(4))
        for i in range(n):
            ti = t + i * dt
            if self.solver == "euler":
                self._me_derivatives(ti, self._x_ptr, k1)
                x += dt * k1
            else:
                self._me_derivatives(ti, self._x_ptr, k1)
                np.add(x, 0.5 * dt * k1, out=xt)
                self._me_derivatives(ti + 0.5 * dt, self._xt_ptr, k2)
                np.add(x, 0.5 * dt * k2, out=xt)
                self._me_derivatives(ti + 0.5 * dt, self._xt_ptr, k3)
                np.add(x, dt * k3, out=xt)
                self._me_derivatives(ti + dt, self._xt_ptr, k4)
                x += dt / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
            t_end = t + (i + 1) * dt
            if not np.all(np.isfinite(x)):
                raise SimulationError(f"plant {self.name!r} ({self.path.name}): the state became non-finite in the "
                                      f"step from t = {ti:.9g} s", time_s=ti)
            c = self._c
            st = self._set_time(c, t_end)
            if st <= 1 and self._nx:
                st = self._set_states(c, self._x_ptr, self._nx)
            if st > 1:
                raise self._fail("fmi2SetContinuousStates", st, t_end)
            st = self._completed(c, 1, byref(self._enter_event), byref(self._terminate))
            if st > 1:
                raise self._fail("fmi2CompletedIntegratorStep", st, t_end)
            if self._terminate.value:
                raise SimulationError(f"plant {self.name!r} ({self.path.name}) asked to terminate at t = {t_end:.9g} s",
                                      time_s=t_end)
            state_event = False
            if self._nz:
                self._z_prev[:] = self._z
                st = self._get_z(c, self._z_ptr, self._nz)
                if st > 1:
                    raise self._fail("fmi2GetEventIndicators", st, t_end)
                state_event = bool(np.any(np.signbit(self._z_prev) != np.signbit(self._z)))
            time_event = self._next_event is not None and t_end >= self._next_event
            if self._enter_event.value or state_event or time_event:
                self._call(self._fmu.enterEventMode, "fmi2EnterEventMode", t_end)
                self._me_event_iteration(t_end)


def _start_float(v) -> float:
    if v.start is None:
        return 0.0
    try:
        x = float(v.start)
    except (TypeError, ValueError):
        return 0.0
    return x if math.isfinite(x) else 0.0
