"""One FMU instance behind the plant contract: ``reset``, write ``u``, ``step``, read ``y``, ``close``.

Call order: ``Plant(path)`` opens and checks the file; ``bind(inputs, outputs)`` resolves the value
references of the variables the master exchanges every step (once, never per step); ``reset``
instantiates (or ``fmi2Reset``s) the FMU, applies start values and initialises it at the start time;
then, per communication step, the caller writes ``plant.u`` in place, calls ``step(t, h)`` and reads
``plant.y``; ``close`` frees the instance and its unpacked files. The instances of one FMU in a process
share its unpacked files and so its loaded library (:class:`Unpacked`), unless the FMU can be
instantiated only once per process.

Interfaces: FMI 2.0 and FMI 3.0 co-simulation (``cs``) step the FMU's own solver through FMPy's
loaded library; FMI 2.0 and 3.0 model exchange (``me``) is integrated by :mod:`cosim.integrators`
(fixed-step ``euler`` or ``rk4``, or variable-step ``cvode``, with the FMU's time, state and step
events), inputs held over each communication step.

Ending: an FMU that asks to end the simulation (FMI 2.0: fmi2DoStep returns fmi2Discard and
fmi2GetBooleanStatus(fmi2Terminated) is true; FMI 3.0: fmi3DoStep sets terminateSimulation; model
exchange: terminateSimulation from the event update or fmi2CompletedIntegratorStep) ends the run
normally, as FMPy ends it: :class:`Terminated` is raised with the time the FMU reached (FMI 2.0:
fmi2LastSuccessfulTime), and in co-simulation ``y`` holds the outputs of the terminating step, which
is recorded; in model exchange FMPy records no sample for the step that asked, and neither does the
master. It is not an error.

Failures: any FMI call returning fmi2Error/fmi2Fatal (or fmi2Discard from doStep without a
termination request, which a fixed-step master cannot recover from) raises :class:`SimulationError`
naming the plant, the call, the simulation time and the FMU's last log message. After that the
instance is unusable.
"""

from __future__ import annotations

import functools
import math
import os
import shutil
import threading
import zipfile
from collections import deque
from dataclasses import dataclass
from ctypes import POINTER, byref, c_double, c_int, c_uint
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from base.errors import FmuError, SimulationError

from cosim import integrators

STATUS = ("OK", "Warning", "Discard", "Error", "Fatal", "Pending")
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


class Terminated(Exception):
    """The FMU asked to end the simulation at ``time_s`` (a normal end, see the module doc); ``y`` holds
    the outputs there."""

    def __init__(self, plant: str, fmu: str, time_s: float, recorded: bool = True):
        super().__init__(f"plant {plant!r} ({fmu}) requested termination at t = {time_s:.9g} s")
        self.plant, self.fmu, self.time_s = plant, fmu, time_s
        self.recorded = recorded  # False: the step that asked is not sampled (model exchange, as in FMPy)


def read_description(path: str | Path):
    """Open an FMU file and return FMPy's model description, or raise a one-line :class:`FmuError`. The
    instances of one unchanged file (its size and time the same) share one description, read once: it is
    read-only here (a fleet's 1000 plants of one FMU parsed its XML 1000 times, 2 ms each)."""
    path = Path(path)
    try:
        st = path.stat()
    except OSError:
        st = None
    if st is None or path.is_dir():
        return _read_description(path)
    return _described(str(path.resolve()), st.st_size, st.st_mtime_ns)


@functools.lru_cache(maxsize=64)
def _described(path: str, size: int, mtime_ns: int):
    """:func:`_read_description` of the file ``path`` as it is at ``size`` and ``mtime_ns`` (an error is not
    kept: a file that is mended is read again)."""
    return _read_description(Path(path))


def _read_description(path: Path):
    import fmpy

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
                 solver: str = "rk4", substeps: int = 1, rtol: float | None = None, atol: float | None = None,
                 max_step: float | None = None):
        self.path = Path(path)
        self.name = name
        self.md = read_description(self.path)
        self.interface = choose_interface(self.md, self.path, interface)
        self.settings = integrators.Settings(solver, substeps, rtol, atol, max_step)  # model exchange's
        if why := self.settings.problem():
            raise FmuError(f"{self.path}: {why}")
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
        self._fmi3_end: float | None = None
        self._me: integrators.Integrator | None = None  # model exchange: the plant's integrator
        cs = self.md.coSimulation
        # FMI 3.0 co-simulation with event mode: the master enters event mode where the FMU asks (see step)
        self.event_mode = bool(self.fmi3 and self.interface == "cs" and getattr(cs, "hasEventMode", False))
        self.event_mode_refused: str | None = None  # why an FMU that declares event mode was stepped without it
        # it can end a communication step early (a time event, a shorter last step), as FMPy asks of it
        self.variable_step = self.interface == "me" or bool(getattr(cs, "canHandleVariableCommunicationStepSize",
                                                                    False))
        self._state = None  # rollback (cosim.loops): the FMU state save_state keeps
        self._state_time = 0.0
        self._next_event: float | None = None  # event mode: the FMU's next time event
        clocks = [v for v in self.md.modelVariables if v.type == "Clock"]
        self.output_clocks = [v.name for v in clocks if v.causality == "output"]  # FMI 3.0 clocks (event mode)
        self.input_clocks = [v.name for v in clocks if v.causality == "input"]
        # time-based input clocks the importer schedules: periodic with a constant or fixed interval
        self.timed_clocks = [v.name for v in clocks if v.causality == "input"
                             and v.intervalVariability in ("constant", "fixed")]
        self._clock_next: dict[str, list[float]] = {}  # timed clock -> [interval, next activation]
        self.ticks: list[tuple[float, str]] = []  # (time, output clock) of every tick, in order
        self.ticked: set[str] = set()  # the output clocks that ticked since the master last looked

    # ---- describing -------------------------------------------------------------------------

    @property
    def default_experiment(self) -> tuple[float, float, float, int]:
        """(start, stop, communication step, substeps) as ``fmpy.simulate_fmu`` picks them by default
        (:meth:`experiment` with the FMU's own start and stop)."""
        return self.experiment()

    def experiment(self, start: float | None = None, stop: float | None = None) -> tuple[float, float, float, int]:
        """(start, stop, communication step, substeps) as ``fmpy.simulate_fmu(start_time=start,
        stop_time=stop)`` picks them: the grid is derived from the span asked for.

        Start and stop from the DefaultExperiment (else 0 and start + 1 s). Co-simulation: the step is
        fixedInternalStepSize, else the DefaultExperiment's stepSize, doubled while the run has more than
        1000 steps, else ``fmpy.util.auto_interval``. Model exchange: FMPy's step
        10^(round(log10(stop - start)) - 3) doubled while the run has more than 1000 steps (FMPy ignores
        stepSize there, and its fixed-step Euler takes one step per output interval). One substep.
        """
        from fmpy.util import auto_interval

        de = self.md.defaultExperiment
        if start is None:
            start = float(de.startTime) if de is not None and de.startTime is not None else 0.0
        if stop is None:
            stop = float(de.stopTime) if de is not None and de.stopTime is not None else start + 1.0
        span = stop - start
        if self.interface == "me":
            interval = float(10 ** (np.round(np.log10(span)) - 3)) if span > 0 else 1e-3
            while span / interval > 1000:
                interval *= 2
            return start, stop, interval, 1
        cs = self.md.coSimulation
        fixed = getattr(cs, "fixedInternalStepSize", None) if cs is not None else None
        step = fixed if fixed is not None else (de.stepSize if de is not None else None)
        if step is None:
            return start, stop, float(auto_interval(span)), 1
        step = float(step)
        while span / step > 1000:
            step *= 2
        return start, stop, step, 1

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
            if role != "output" and getattr(v, "shape", None):
                return f"{var!r} is an array of shape {tuple(v.shape)}; only scalars are exchanged"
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

    def columns_of(self, name: str) -> list[str]:
        """The recorded columns of variable ``name``: itself, or for an FMI 3.0 array one per element in
        row-major order, ``name[i]`` / ``name[i][j]`` (1-based; not FMI's ``name[i,j]``, whose comma
        the CSV layout that ``fmpy.util.read_csv`` reads cannot hold)."""
        shape = getattr(self.variables[name], "shape", None) if name in self.variables else None
        if not shape:
            return [name]
        return [name + "".join(f"[{k + 1}]" for k in idx) for idx in np.ndindex(*shape)]

    def unit(self, name: str) -> str | None:
        """The unit the model description declares for variable ``name`` (its own, else its type's), or None."""
        v = self.variables.get(name)
        if v is None:
            return None
        return getattr(v, "unit", None) or getattr(getattr(v, "declaredType", None), "unit", None) or None

    def recordable(self) -> list[str]:
        """The variables ``fmpy.simulate_fmu`` records by default: the outputs (of the types it records,
        not String, Binary or Clock), else up to five continuous states, else the locals."""
        def ok(v):
            return v.type in _NUMERIC
        outs = [v.name for v in self.md.modelVariables if v.causality == "output" and ok(v)]
        if outs or any(v.causality == "output" for v in self.md.modelVariables):
            return outs
        states = [d.variable.derivative.name for d in (self.md.derivatives or []) if d.variable.derivative is not None]
        if states:
            return states[:5]
        return [v.name for v in self.md.modelVariables if v.variability == "local" and ok(v)]

    def bind(self, inputs: Sequence[str], outputs: Sequence[str]) -> None:
        """Fix the variables exchanged every step: ``u`` holds ``inputs``, ``y`` holds ``outputs`` (an
        array output takes one slot per element, named as in :meth:`columns_of`; ``self.outputs`` lists
        the slots, so ``self.outputs.index(name)`` is a variable's or an element's place in ``y``)."""
        problems = [f"{n}: {p}" for n in inputs if (p := self.problem(n, "input"))]
        problems += [f"{n}: {p}" for n in outputs if (p := self.problem(n, "output"))]
        if problems:
            raise FmuError(f"{self.path}: " + "; ".join(problems))
        self.inputs = tuple(inputs)
        self.outputs = tuple(c for n in outputs for c in self.columns_of(n))
        self.u = np.array([_start_float(self.variables[n]) for n in inputs], dtype=np.float64)
        self.y = np.zeros(len(self.outputs), dtype=np.float64)
        self._u_vr = (c_uint * len(inputs))(*[self.variables[n].valueReference for n in inputs])
        self._u_ptr = self.u.ctypes.data_as(POINTER(c_double))
        # scalar reals in one fmi2GetReal/fmi3GetFloat64 call; every other type (and arrays) per type
        real, groups, at = [], {}, 0
        for n in outputs:
            v, size = self.variables[n], len(self.columns_of(n))
            if v.type in _REAL and size == 1 and not getattr(v, "shape", None):
                real.append((at, v.valueReference))
            else:
                kind = v.type if self.fmi3 else ("Boolean" if v.type == "Boolean" else
                                                 "Real" if v.type in _REAL else "Integer")
                if kind == "Enumeration":
                    kind = "Int64"
                g = groups.setdefault(kind, ([], [], 0))
                g[0].append(v.valueReference)
                g[1].extend(range(at, at + size))
                groups[kind] = (g[0], g[1], g[2] + size)
            at += size
        self._y_all_real = not groups
        self._y_real_idx = np.array([i for i, _ in real], dtype=np.intp)
        self._y_other = [(f"get{kind}", vrs, np.array(idx, dtype=np.intp), n,
                          f"{'fmi3' if self.fmi3 else 'fmi2'}Get{kind}") for kind, (vrs, idx, n) in groups.items()]
        self._y_real = np.zeros(len(real)) if groups else self.y
        self._y_vr = (c_uint * len(real))(*[vr for _, vr in real])
        self._y_ptr = self._y_real.ctypes.data_as(POINTER(c_double))
        self._ny_real = len(real)

    def share(self, u: np.ndarray, y: np.ndarray) -> None:
        """Hold ``u`` and ``y`` in the arrays given (rows of a table of plants bound alike:
        :attr:`cosim.master.Session.tables`), their values copied in; right after :meth:`bind`, before anything
        takes them."""
        u[:] = self.u
        y[:] = self.y
        real = self._y_real is self.y
        self.u, self.y = u, y
        self._u_ptr = u.ctypes.data_as(POINTER(c_double))
        if real:
            self._y_real = y
            self._y_ptr = y.ctypes.data_as(POINTER(c_double))

    def _logger3(self, env, status, category, message):
        self._logger(env, None, status, category, message)

    def _logger(self, env, instance, status, category, message):
        text = message.decode("utf-8", "replace") if message else ""
        self._log.append(f"[{STATUS[status] if 0 <= status < len(STATUS) else status}] {text}")

    def _fail(self, call: str, status: int, t: float) -> SimulationError:
        prefix = "fmi3" if self.fmi3 else "fmi2"
        if self.fmi3:
            call = {"fmi2SetReal": "fmi3SetFloat64", "fmi2GetReal": "fmi3GetFloat64",
                    "fmi2GetDerivatives": "fmi3GetContinuousStateDerivatives"}.get(call, call.replace("fmi2", "fmi3", 1))
        msg = (f"plant {self.name!r} ({self.path.name}): {call} returned {prefix}"
               f"{STATUS[status] if 0 <= status < 6 else status} at t = {t:.9g} s")
        if self._log:
            msg += f": {self._log[-1]}"
        return SimulationError(msg, time_s=t)

    def _step_failed(self, st: int, t: float, h: float) -> Exception:
        """What doStep's status ``st`` (worse than Warning) means: :class:`Terminated` (outputs read) when
        the FMU asked to end the simulation, else the :class:`SimulationError`."""
        end = self._termination_time(t, h) if st == 2 else None
        if end is None:
            return self._fail("fmi2DoStep", st, t)
        self._time = end
        self._pull_outputs(end)
        return Terminated(self.name, self.path.name, end)

    def _termination_time(self, t: float, h: float) -> float | None:
        """After a discarded step: the time the FMU reached if it asked to terminate, else None."""
        if self.fmi3:
            end, self._fmi3_end = self._fmi3_end, None
            return end
        dll, flag, last = self._fmu.dll, c_int(), c_double()
        if dll.fmi2GetBooleanStatus(self._c, 3, byref(flag)) > 1 or not flag.value:  # 3: fmi2Terminated
            return None
        if dll.fmi2GetRealStatus(self._c, 2, byref(last)) > 1:  # 2: fmi2LastSuccessfulTime
            return t + h
        return last.value

    def _load(self) -> None:
        from fmpy import calloc, free
        from fmpy.fmi2 import (FMU2Model, FMU2Slave, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                               fmi2CallbackFunctions, fmi2CallbackLoggerTYPE, fmi2StepFinishedTYPE)

        kind = self.md.coSimulation if self.interface == "cs" else self.md.modelExchange
        self._unzipdir = Unpacked.open(self.path, shared=not kind.canBeInstantiatedOnlyOncePerProcess)
        if self.fmi3:
            from fmpy.fmi3 import FMU3Model, FMU3Slave

            cls = FMU3Slave if self.interface == "cs" else FMU3Model
        else:
            cls = FMU2Slave if self.interface == "cs" else FMU2Model
        cls = _once_signed(cls)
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
            self._me = integrators.integrator(integrators.ModelExchangeCalls(self), self.settings)

    def _load_fmi3(self) -> None:
        from ctypes import c_bool

        kind = "CoSimulation" if self.interface == "cs" else "ModelExchange"
        try:
            if self.interface == "cs":
                self._fmu.instantiate(logMessage=self._logger3, eventModeUsed=self.event_mode)
            else:
                self._fmu.instantiate(logMessage=self._logger3)
        except Exception:
            self._fmu.component = None
        if not self._fmu.component and self.event_mode and not (self.output_clocks or self.input_clocks):
            # it declares hasEventMode but refuses it (the Reference FMUs' Roberts does): stepped without, as
            # fmpy.simulate_fmu steps every FMU by default; an FMU with clocks needs event mode
            self.event_mode = False
            self.event_mode_refused = self._log[-1] if self._log else "fmi3InstantiateCoSimulation failed"
            try:
                self._fmu.instantiate(logMessage=self._logger3)
            except Exception:
                self._fmu.component = None
        if not self._fmu.component:
            raise FmuError(f"{self.path}: fmi3Instantiate{kind} failed"
                           + (f": {self._log[-1]}" if self._log else "")) from None
        dll = self._fmu.dll
        self._c = self._fmu.component
        get64, set64 = dll.fmi3GetFloat64, dll.fmi3SetFloat64
        # the FMI 2.0 call shapes, so step()/read() stay one code path
        self._set_real = lambda c, vr, n, ptr: set64(c, vr, n, ptr, n)
        self._get_real = lambda c, vr, n, ptr: get64(c, vr, n, ptr, n)
        if self.interface == "me":
            self._me = integrators.integrator(integrators.ModelExchangeCalls(self), self.settings)
            return
        do3 = dll.fmi3DoStep
        flags = [c_bool(), c_bool(), c_bool()]
        last = c_double()
        refs = [byref(f) for f in flags] + [byref(last)]
        terminate, early = flags[1], flags[2]
        # for fast_step: fmi3DoStep with its out-pointers passed as plain addresses (FMPy's pointer
        # argtypes cost ~0.7 us per call to check)
        from ctypes import CFUNCTYPE, addressof, c_void_p, cast

        proto = CFUNCTYPE(c_int, c_void_p, c_double, c_double, c_bool, c_void_p, c_void_p, c_void_p, c_void_p)
        do3_raw = proto(cast(do3, c_void_p).value)
        addrs = tuple(addressof(x) for x in (*flags, last))
        self._fmi3_raw = (set64, do3_raw, get64, addrs, terminate, early, last, (flags, last))

        def do_step(c, t, h, no_set):
            st = do3(c, t, h, no_set, *refs)
            if st <= 1 and terminate.value:  # reported as fmi2Discard, then read by _termination_time
                self._fmi3_end = last.value if early.value else t + h
                return 2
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
        self._initialized = False
        self.ticks, self.ticked, self._clock_next = [], set(), {}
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
        if self.event_mode and self.timed_clocks:
            self._schedule_clocks(start_time)
        self._call(fmu.exitInitializationMode, f"{p}ExitInitializationMode", start_time)
        if self.event_mode:  # the initial event update (with the timed clocks due at the start), then step mode
            self._initialized = True  # (a termination request now is the FMU's own, at the start)
            self._event_update(start_time, self._clocks_due(start_time))
        self._time = start_time
        if self.interface == "me":
            self._me.start(start_time, stop_time)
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
        if self._me is not None and self._initialized:
            self._me.changed()  # a variable-step solver restarts from here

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
        if self.interface != "cs" or not self._y_all_real or self.event_mode:
            return self.step
        set_real, do_step, get_real, fail = self._set_real, self._do_step, self._get_real, self._fail
        step_failed = self._step_failed
        c, u_vr, nu, u_ptr = self._c, self._u_vr, len(self.inputs), self._u_ptr
        y_vr, ny, y_ptr = self._y_vr, self._ny_real, self._y_ptr
        if self.fmi3:  # the FMI 3.0 calls directly, without the FMI 2.0-shaped wrappers
            set64, do3, get64, refs, terminate, early, last, _keep = self._fmi3_raw
            r1, r2, r3, r4 = refs

            def step3(t: float, h: float) -> None:
                if nu and (st := set64(c, u_vr, nu, u_ptr, nu)) > 1:
                    raise fail("fmi3SetFloat64", st, t)
                st = do3(c, t, h, False, r1, r2, r3, r4)
                if st <= 1 and terminate.value:
                    self._fmi3_end = last.value if early.value else t + h
                    st = 2
                if st > 1:
                    raise step_failed(st, t, h)
                self._time = t + h
                if ny and (st := get64(c, y_vr, ny, y_ptr, ny)) > 1:
                    raise fail("fmi3GetFloat64", st, t + h)

            return step3

        def step(t: float, h: float) -> None:
            if nu and (st := set_real(c, u_vr, nu, u_ptr)) > 1:
                raise fail("fmi2SetReal", st, t)
            if (st := do_step(c, t, h, 0)) > 1:
                raise step_failed(st, t, h)
            self._time = t + h
            if ny and (st := get_real(c, y_vr, ny, y_ptr)) > 1:
                raise fail("fmi2GetReal", st, t + h)

        return step

    # ---- FMI 3.0 co-simulation in event mode ------------------------------------------------------

    def _clocks_ticked(self, t: float) -> set[str]:
        """The output clocks active now (fmi3GetClock; an FMU reports a tick in the event it happened)."""
        if not self.output_clocks:
            return set()
        vrs = [self.variables[n].valueReference for n in self.output_clocks]
        active = self._call(lambda: self._fmu.getClock(vrs), "fmi3GetClock", t)
        return {n for n, a in zip(self.output_clocks, active) if a}

    def _schedule_clocks(self, t0: float) -> None:
        """The timed input clocks' intervals and shifts (fmi3GetIntervalDecimal / fmi3GetShiftDecimal, in
        initialisation mode): clock k is due at t0 + shift + n * interval."""
        from ctypes import c_int

        n = len(self.timed_clocks)
        vrs = (c_uint * n)(*[self.variables[c].valueReference for c in self.timed_clocks])
        intervals, shifts, qualifiers = (c_double * n)(), (c_double * n)(), (c_int * n)()
        dll = self._fmu.dll
        for call, args in (("fmi3GetIntervalDecimal", (intervals, qualifiers)), ("fmi3GetShiftDecimal", (shifts,))):
            if (st := getattr(dll, call)(self._c, vrs, n, *args)) > 1:
                raise self._fail(call, st, t0)
        for c, interval, shift in zip(self.timed_clocks, intervals, shifts):
            if not (interval > 0 and math.isfinite(interval)):
                raise self._fail("fmi3GetIntervalDecimal", 3, t0)
            self._clock_next[c] = [interval, t0 + shift]

    def _clocks_due(self, t: float) -> list[str]:
        """The timed input clocks due at t (their next activation moved on by their interval)."""
        due = []
        for c, plan in self._clock_next.items():
            if plan[1] <= t or math.isclose(plan[1], t, rel_tol=1e-12, abs_tol=1e-15):
                due.append(c)
                plan[1] += plan[0]
        return due

    def clock_event(self, t: float, clocks: Sequence[str]) -> None:
        """Event mode at communication point t for input clocks the master activates (a connected output
        clock ticked): the inputs (``u``, the clocked ones included) set, the clocks set, the event update,
        the outputs read; then step mode again."""
        self._call(self._fmu.enterEventMode, "fmi3EnterEventMode", t)
        self._push_inputs(t)
        self._event_update(t, list(clocks) + self._clocks_due(t))
        self._pull_outputs(t)

    def _event_update(self, t: float, activate: Sequence[str] = ()) -> None:
        """Event mode at t: the input clocks ``activate`` set (fmi3SetClock), fmi3UpdateDiscreteStates until no
        new discrete states are needed (a termination request ends the run there), the output clocks' ticks
        noted (asked on entering and after the update), the next time event noted, then fmi3EnterStepMode."""
        fmu = self._fmu
        ticked = self._clocks_ticked(t)
        if activate:
            vrs = [self.variables[n].valueReference for n in activate]
            self._call(lambda: fmu.setClock(vrs, [True] * len(vrs)), "fmi3SetClock", t)
            self.ticks.extend((t, n) for n in activate if n in self._clock_next)  # the timed clocks' activations
        more, self._next_event = True, None
        while more:
            try:
                more, terminate, _, _, defined, next_time = fmu.updateDiscreteStates()
            except Exception as e:
                raise self._fail("fmi3UpdateDiscreteStates", getattr(e, "status", 3), t) from None
            if terminate:
                self._time = t
                self._pull_outputs(t)
                raise Terminated(self.name, self.path.name, t)
            self._next_event = float(next_time) if defined else None
        ticked |= self._clocks_ticked(t)
        self.ticks.extend((t, n) for n in self.output_clocks if n in ticked)
        self.ticked |= ticked
        self._call(fmu.enterStepMode, "fmi3EnterStepMode", t)

    def _event_step(self, t: float, h: float) -> None:
        """One communication step of an event-mode FMU (FMI 3.0 co-simulation): doStep to the step's end, or to
        the FMU's next time event inside the step when it can take a variable step (FMI 3.0: the importer
        ends a step at nextEventTime), then event mode wherever doStep reports eventHandlingNeeded or a time
        event is reached; the step goes on from there to its end."""
        t_end = t + h
        variable = self.variable_step
        while t < t_end and not math.isclose(t, t_end, rel_tol=1e-12, abs_tol=1e-15):
            te = self._next_event
            if self._clock_next:  # a timed input clock's activation is a time event of the importer's
                tc = min(plan[1] for plan in self._clock_next.values())
                te = tc if te is None else min(te, tc)
            t_next = t_end
            if variable and te is not None and t < te < t_end and not math.isclose(te, t_end, rel_tol=1e-12):
                t_next = te
            event, terminate, early, last = self._call(
                lambda: self._fmu.doStep(currentCommunicationPoint=t, communicationStepSize=t_next - t),
                "fmi3DoStep", t)
            if terminate:
                end = last if early else t_next
                self._time = end
                self._pull_outputs(end)
                raise Terminated(self.name, self.path.name, end)
            t = last if early and last < t_next else t_next
            if event or (te is not None and (t >= te or math.isclose(t, te, rel_tol=1e-12))):
                self._call(self._fmu.enterEventMode, "fmi3EnterEventMode", t)
                self._event_update(t, self._clocks_due(t))

    # ---- rollback (cosim.loops) ----------------------------------------------------------------

    def state_refusal(self) -> str | None:
        """Why this plant cannot be rolled back (get and set its FMU state); None if it can."""
        if self.interface != "cs":
            return f"plant {self.name!r} is model exchange (its integrator is not rolled back)"
        if not self.md.coSimulation.canGetAndSetFMUstate:  # (FMPy's name for FMI 3.0's canGetAndSetFMUState too)
            return f"plant {self.name!r} ({self.path.name}) cannot get and set its FMU state (canGetAndSetFMUstate)"
        return None

    def save_state(self) -> None:
        """Keep the FMU's state (fmi2GetFMUstate / fmi3GetFMUState, into one state reused) and its time."""
        from ctypes import c_void_p

        if self._state is None:
            self._state = c_void_p()
        dll = self._fmu.dll
        call = "fmi3GetFMUState" if self.fmi3 else "fmi2GetFMUstate"
        if (st := getattr(dll, call)(self._c, byref(self._state))) > 1:
            raise self._fail(call, st, self._time)
        self._state_time = self._time

    def restore_state(self) -> None:
        """Back to the state :meth:`save_state` kept (fmi2SetFMUstate / fmi3SetFMUState)."""
        call = "fmi3SetFMUState" if self.fmi3 else "fmi2SetFMUstate"
        if (st := getattr(self._fmu.dll, call)(self._c, self._state)) > 1:
            raise self._fail(call, st, self._time)
        self._time = self._state_time

    def free_state(self) -> None:
        state, self._state = self._state, None
        if state is not None and state.value and self._fmu is not None:
            getattr(self._fmu.dll, "fmi3FreeFMUState" if self.fmi3 else "fmi2FreeFMUstate")(self._c, byref(state))

    def terminated_at(self, t: float):
        """A model-exchange FMU asked to end the run at t (:mod:`cosim.integrators`): raise :class:`Terminated`,
        not recorded (FMPy records no sample for the step that asked)."""
        self._time = t
        raise Terminated(self.name, self.path.name, t, recorded=False)

    # ---- the compiled stepping path (cosim.stepper) ----------------------------------------

    def native_refusal(self) -> str | None:
        """Why compiled code cannot step this plant through its C functions (None: it can)."""
        if self.event_mode:
            return f"plant {self.name!r} uses FMI 3.0 event mode (stepped in Python)"
        if self.interface != "cs":
            return f"plant {self.name!r} is model exchange (integrated in Python)"
        if self._fmu is None:
            return f"plant {self.name!r} is not instantiated"
        return None

    def native(self) -> "NativeCalls":
        """The instance and the C functions :meth:`step` calls, for compiled code; valid until the next
        :meth:`bind`, :meth:`reset` or :meth:`close` (see :meth:`native_refusal` first)."""
        from ctypes import c_void_p, cast

        dll = self._fmu.dll
        names = ("fmi3SetFloat64", "fmi3DoStep", "fmi3GetFloat64") if self.fmi3 else ("fmi2SetReal", "fmi2DoStep",
                                                                                      "fmi2GetReal")
        set_, step, get = (cast(getattr(dll, n), c_void_p).value for n in names)
        groups = []
        for _getter, vrs, idx, n, call in self._y_other:  # the outputs Plant.step reads per type
            kind = call[7:]
            code = NATIVE_TYPES.index("Int32" if kind in ("Integer", "Boolean") and not self.fmi3 else kind)
            groups.append(NativeGroup(code, cast(getattr(dll, call), c_void_p).value, (c_uint * len(vrs))(*vrs), n,
                                      np.ascontiguousarray(idx, dtype=np.int64)))
        real_idx = None if self._y_all_real else np.ascontiguousarray(self._y_real_idx, dtype=np.int64)
        return NativeCalls(self.fmi3, self._c, set_, step, get, self._u_vr, self.u, self._y_vr, self._y_real, self.y,
                           real_idx, tuple(groups))

    def native_failed(self, call: str, status: int, t: float, h: float, terminate_at: float | None = None,
                      group: int = -1) -> Exception:
        """The exception :meth:`step` raises when ``call`` ("set", "step" or "get", the latter at t + h;
        ``group``: which of :meth:`native`'s typed getters, -1 the Reals) returned ``status`` in compiled
        code; ``terminate_at``: an FMI 3.0 termination request's time."""
        if call == "set":
            return self._fail("fmi2SetReal", status, t)
        if call == "get":
            return self._fail("fmi2GetReal" if group < 0 else self._y_other[group][4], status, t + h)
        self._fmi3_end = terminate_at
        return self._step_failed(status, t, h)

    def stepped_to(self, t: float) -> None:
        """Compiled code advanced the plant to ``t`` (what :meth:`step` keeps for messages and ``get``)."""
        self._time = t

    def step(self, t: float, h: float) -> None:
        """Advance from ``t`` to ``t + h`` with the inputs in ``u``; afterwards ``y`` holds the outputs at t + h."""
        c = self._c
        n = len(self.inputs)
        if n:
            st = self._set_real(c, self._u_vr, n, self._u_ptr)
            if st > 1:
                raise self._fail("fmi2SetReal", st, t)
        if self.event_mode:
            self._event_step(t, h)
        elif self.interface == "cs":
            st = self._do_step(c, t, h, 0)
            if st > 1:
                raise self._step_failed(st, t, h)
        else:
            self._me.step(t, h)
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
        if self.event_mode:
            self._event_step(t, h)
        elif self.interface == "cs":
            st = self._do_step(self._c, t, h, 0)
            if st > 1:
                raise self._step_failed(st, t, h)
        else:
            self._me.step(t, h)
        self._time = t + h

    def read(self, t: float) -> None:
        """The second half of :meth:`step`: read the outputs into ``y`` (at the time of the last step's end)."""
        self._pull_outputs(t)

    def _pull_outputs_other(self, t: float) -> None:
        fmu, y = self._fmu, self.y
        for getter, vrs, idx, n, call in self._y_other:
            try:
                values = getattr(fmu, getter)(vrs, n) if self.fmi3 else getattr(fmu, getter)(vrs)
            except Exception as e:
                raise self._fail(call, getattr(e, "status", 3), t) from None
            y[idx] = values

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
            Unpacked.close(self._unzipdir)
            self._unzipdir = None
        self._initialized = False

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


_SIGNED: dict[type, type] = {}


def _once_signed(cls: type) -> type:
    """FMPy's FMU class ``cls`` (FMU2Slave, FMU3Model, ...) loading its FMI functions as FMPy does, each C
    function of the instance's library given the argument and result types of the class's method of that
    name, those types read from the methods' signatures once per class, not once per instance (FMPy's
    ``_loadFunctions`` calls ``inspect.signature`` for each of some 40 functions of every instance: about
    4 ms a plant, seconds for a fleet)."""
    signed = _SIGNED.get(cls)
    if signed is None:
        signed = _SIGNED[cls] = type(cls.__name__, (_OnceSigned, cls), {"__module__": __name__, "_types": None})
    return signed


class _OnceSigned:
    """The mixin of :func:`_once_signed`."""

    _types: list | None

    def _loadFunctions(self) -> None:
        kind = type(self)
        if kind._types is None:
            super()._loadFunctions()  # FMPy's own, the first time: what it set is what the others get
            kind._types = [(name, f.__name__, f.argnames, f.argtypes, f.restype) for name, f in self._functions.items()]
            return
        for name, symbol, argnames, argtypes, restype in kind._types:
            f = getattr(self.dll, symbol)
            f.argnames, f.argtypes, f.restype = argnames, argtypes, restype
            self._functions[name] = f


class Unpacked:
    """FMU files unpacked once per process for all the instances that may share them: a fleet's plants of
    one FMU load its library once, so one copy of its code serves (and stays in the CPU's caches for) every
    instance; a step of 1000 uav plants took some 40 % less than with a copy each, and the fleet started
    sooner. An FMU that can be instantiated only once per process (``canBeInstantiatedOnlyOncePerProcess``)
    gets a directory, and so a loaded copy, of its own per instance, as before. A file rewritten in place
    (its size or time changed) is unpacked again, and so is one in a forked process (whose parent removes
    its own directories when its instances close)."""

    _dirs: dict[tuple, list] = {}  # (path, size, mtime, process) -> [directory, instances using it]
    _lock = threading.Lock()

    @classmethod
    def open(cls, path: Path, shared: bool) -> str:
        """A directory holding ``path`` unpacked, for one more instance (give it back with :meth:`close`)."""
        import fmpy

        if not shared:
            return fmpy.extract(str(path))
        st = Path(path).stat()
        key = (str(Path(path).resolve()), st.st_size, st.st_mtime_ns, os.getpid())
        with cls._lock:
            entry = cls._dirs.get(key)
            if entry is None or not os.path.isdir(entry[0]):
                entry = cls._dirs[key] = [fmpy.extract(str(path)), 0]
            entry[1] += 1
            return entry[0]

    @classmethod
    def close(cls, directory: str) -> None:
        """One instance is done with ``directory``: removed once none uses it."""
        with cls._lock:
            for key, entry in cls._dirs.items():
                if entry[0] == directory:
                    if key[3] != os.getpid():  # a forked process's copy of its parent's: the parent's to remove
                        return
                    entry[1] -= 1
                    if entry[1] > 0:
                        return
                    del cls._dirs[key]
                    break
        shutil.rmtree(directory, ignore_errors=True)


NATIVE_TYPES = ("Float64", "Float32", "Int8", "UInt8", "Int16", "UInt16", "Int32", "UInt32", "Int64", "UInt64",
                "Boolean")  # the type codes of cosim/native/stepper.c (FMI 2.0 Integer and fmi2Boolean: Int32)


@dataclass(frozen=True)
class NativeGroup:
    """Outputs of one type read with their own getter (``n`` values, into ``y[idx]``)."""

    type: int  # index in NATIVE_TYPES
    get: int
    vr: object  # ctypes c_uint array
    n: int
    idx: np.ndarray


@dataclass(frozen=True)
class NativeCalls:
    """One co-simulation instance as compiled code calls it (:meth:`Plant.native`): the FMI 2.0 or 3.0
    ``SetReal``/``SetFloat64``, ``DoStep`` and ``GetReal``/``GetFloat64`` addresses, the value
    references of ``u`` and of the Real outputs, and the buffers they are read from and written to."""

    fmi3: bool
    instance: int
    set: int
    step: int
    get: int
    u_vr: object  # ctypes c_uint array
    u: np.ndarray
    y_vr: object  # the scalar Real outputs ...
    y: np.ndarray  # ... read into this buffer
    y_all: np.ndarray  # every output slot (Plant.y; ``y`` itself when every output is a scalar Real)
    real_idx: np.ndarray | None  # where each scalar Real goes in y_all (None: y is y_all)
    groups: tuple[NativeGroup, ...]  # the other outputs, by type


def _start_float(v) -> float:
    if v.start is None:
        return 0.0
    try:
        x = float(v.start)
    except (TypeError, ValueError):
        return 0.0
    return x if math.isfinite(x) else 0.0
