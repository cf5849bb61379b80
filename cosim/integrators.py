"""Model exchange: a model-exchange FMU integrated over each communication step, with its events.

A model-exchange plant (:class:`cosim.plant.Plant` with ``interface = "me"``) holds one
:class:`Integrator`, made by :func:`integrator` from the plant's :class:`Settings`:

- ``euler`` and ``rk4``: fixed-step explicit solvers, ``substeps`` solver steps per communication
  step, inputs held over the step. State events are detected at the end of each substep and handled
  there (a sign change of an event indicator, no event location: FMPy's fixed-step Euler does the
  same); a time event inside a substep splits it, so it is handled at its time, as FMPy steps to it.
- ``cvode``: SUNDIALS CVode (BDF with a dense Newton solver and a difference-quotient Jacobian),
  called through FMPy's own binding (``fmpy.sundials``, the CVode build FMPy ships) with the settings
  ``fmpy.simulate_fmu`` uses by default for model exchange: relative tolerance the DefaultExperiment's
  ``tolerance`` else 1e-5, absolute tolerance the states' nominal values times it, maximum step
  (stop - start) / 50, at most 500 internal steps per call. Over a communication step it integrates to
  the step's end, stopping at the FMU's time events and at state events, which CVode locates as roots
  of the event indicators (to its tolerance); after every event, and when the inputs or a parameter
  changed at a communication point (a held input jumps there), the solver restarts from the FMU's
  states (``CVodeReInit``). ``rtol``, ``atol`` (one value for every state) and ``max_step`` replace
  the defaults.

Events, in every solver as FMPy handles them: after each solver step the FMU is told the time and
states (``fmi2CompletedIntegratorStep``, for CVode only when the FMU needs it, as FMPy calls it); a
step event, a state event or a time event enters event mode, iterates the discrete states to a fixed
point (``fmi2NewDiscreteStates`` / ``fmi3UpdateDiscreteStates``) and returns to continuous time. A
termination request there ends the run normally (:class:`cosim.plant.Terminated`, not recorded, as
FMPy records no sample for the step that asked).
"""

from __future__ import annotations

import math
from ctypes import POINTER, byref, c_double, c_int
from dataclasses import dataclass

import numpy as np

from base.errors import SimulationError

SOLVERS = ("euler", "rk4", "cvode")
CVODE_MAX_STEPS = 500  # internal steps per call, FMPy's default


@dataclass(frozen=True)
class Settings:
    """How a model-exchange plant is integrated (see the module doc)."""

    solver: str = "rk4"
    substeps: int = 1  # euler, rk4: solver steps per communication step
    rtol: float | None = None  # cvode: default the DefaultExperiment's tolerance, else 1e-5
    atol: float | None = None  # cvode: default the states' nominals times rtol
    max_step: float | None = None  # cvode: default (stop - start) / 50

    def problem(self) -> str | None:
        """What is wrong with these settings (None: nothing)."""
        if self.solver not in SOLVERS:
            return f"solver must be one of {', '.join(SOLVERS)}, got {self.solver!r}"
        if not isinstance(self.substeps, int) or self.substeps < 1:
            return f"substeps must be a positive integer, got {self.substeps!r}"
        for key in ("rtol", "atol", "max_step"):
            value = getattr(self, key)
            if value is not None and not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                return f"{key} must be a positive number, got {value!r}"
        if self.solver != "cvode" and (self.rtol, self.atol, self.max_step) != (None, None, None):
            return f"rtol, atol and max_step are settings of solver = \"cvode\", not of {self.solver!r}"
        if self.solver == "cvode" and self.substeps != 1:
            return "substeps is a setting of the fixed-step solvers (euler, rk4), not of cvode"
        return None


class ModelExchangeCalls:
    """The FMU's model-exchange functions for one instantiated plant, each status checked: a call that
    returns Error or Fatal raises the plant's one-line :class:`SimulationError` naming it."""

    def __init__(self, plant):
        from ctypes import c_bool

        from fmpy.fmi2 import fmi2EventInfo

        self.plant = plant
        fmu, md = plant._fmu, plant.md
        dll, self.c, self.fmi3 = fmu.dll, plant._c, plant.fmi3
        self.nx, self.nz = md.numberOfContinuousStates, md.numberOfEventIndicators
        self.needs_completed = bool(getattr(md.modelExchange, "needsCompletedIntegratorStep", True))
        self.x = np.zeros(self.nx)  # the states, as the FMU last had them
        self.dx = np.zeros(self.nx)
        self.z = np.zeros(self.nz)
        self.x_ptr = self.x.ctypes.data_as(POINTER(c_double))
        self.dx_ptr = self.dx.ctypes.data_as(POINTER(c_double))
        self.z_ptr = self.z.ctypes.data_as(POINTER(c_double))
        p = "fmi3" if self.fmi3 else "fmi2"  # the same call shapes in both versions
        self.set_time_ = getattr(dll, f"{p}SetTime")
        self.set_states_ = getattr(dll, f"{p}SetContinuousStates")
        self.get_states_ = getattr(dll, f"{p}GetContinuousStates")
        self.get_der_ = getattr(dll, "fmi3GetContinuousStateDerivatives" if self.fmi3 else "fmi2GetDerivatives")
        self.get_z_ = getattr(dll, f"{p}GetEventIndicators")
        self.get_nominals_ = getattr(dll, f"{p}GetNominalsOfContinuousStates")
        self.completed_ = getattr(dll, f"{p}CompletedIntegratorStep")
        self.info = fmi2EventInfo()
        flag = c_bool if self.fmi3 else c_int
        self.enter_event, self.terminate = flag(), flag()
        self.next_event: float | None = None  # the FMU's next time event

    def fail(self, call: str, status: int, t: float) -> SimulationError:
        return self.plant._fail(call, status, t)

    def set_time(self, t: float) -> None:
        if (st := self.set_time_(self.c, t)) > 1:
            raise self.fail("fmi2SetTime", st, t)

    def set_states(self, x_ptr, t: float) -> None:
        if self.nx and (st := self.set_states_(self.c, x_ptr, self.nx)) > 1:
            raise self.fail("fmi2SetContinuousStates", st, t)

    def get_states(self, x_ptr, t: float) -> None:
        if self.nx and (st := self.get_states_(self.c, x_ptr, self.nx)) > 1:
            raise self.fail("fmi2GetContinuousStates", st, t)

    def derivatives(self, t: float, x_ptr, dx_ptr) -> None:
        """dx/dt at (t, x) into dx_ptr."""
        c = self.c
        st = self.set_time_(c, t)
        if st <= 1 and self.nx:
            st = self.set_states_(c, x_ptr, self.nx)
        if st <= 1 and self.nx:
            st = self.get_der_(c, dx_ptr, self.nx)
        if st > 1:
            raise self.fail("fmi2GetDerivatives", st, t)

    def indicators(self, z_ptr, t: float) -> None:
        if self.nz and (st := self.get_z_(self.c, z_ptr, self.nz)) > 1:
            raise self.fail("fmi2GetEventIndicators", st, t)

    def nominals(self, ptr, t: float) -> None:
        if self.nx and (st := self.get_nominals_(self.c, ptr, self.nx)) > 1:
            raise self.fail("fmi2GetNominalsOfContinuousStates", st, t)

    def completed(self, t: float) -> bool:
        """fmi2CompletedIntegratorStep at t (the FMU has the step's time and states): True when the FMU
        asks for event mode; a termination request ends the run (:meth:`terminated`)."""
        st = self.completed_(self.c, 1, byref(self.enter_event), byref(self.terminate))
        if st > 1:
            raise self.fail("fmi2CompletedIntegratorStep", st, t)
        if self.terminate.value:
            self.terminated(t)
        return bool(self.enter_event.value)

    def terminated(self, t: float):
        """The FMU asked to end the run at t: the plant raises its Terminated (not recorded, as in FMPy)."""
        self.plant.terminated_at(t)

    def event(self, t: float) -> None:
        """Enter event mode at t, then :meth:`event_iteration`."""
        fmu = self.plant._fmu
        self.plant._call(fmu.enterEventMode, "fmi3EnterEventMode" if self.fmi3 else "fmi2EnterEventMode", t)
        self.event_iteration(t)

    def event_iteration(self, t: float) -> None:
        """Iterate the discrete states to a fixed point, note the next time event, enter continuous-time
        mode and read the states and event indicators."""
        plant, fmu, info = self.plant, self.plant._fmu, self.info
        info.newDiscreteStatesNeeded = 1
        while info.newDiscreteStatesNeeded:
            if self.fmi3:
                try:
                    (info.newDiscreteStatesNeeded, info.terminateSimulation, _, _, info.nextEventTimeDefined,
                     info.nextEventTime) = fmu.updateDiscreteStates()
                except Exception as e:
                    raise self.fail("fmi3UpdateDiscreteStates", getattr(e, "status", 3), t) from None
            elif (st := fmu.dll.fmi2NewDiscreteStates(self.c, byref(info))) > 1:
                raise self.fail("fmi2NewDiscreteStates", st, t)
            if info.terminateSimulation:
                if not plant._initialized:  # as FMPy: an error during the initial event update
                    raise SimulationError(f"plant {plant.name!r} ({plant.path.name}) requested termination during "
                                          f"its initial event update at t = {t:.9g} s", time_s=t)
                self.terminated(t)
        self.next_event = info.nextEventTime if info.nextEventTimeDefined else None
        plant._call(fmu.enterContinuousTimeMode, "fmi3EnterContinuousTimeMode" if self.fmi3 else
                    "fmi2EnterContinuousTimeMode", t)
        self.get_states(self.x_ptr, t)
        self.indicators(self.z_ptr, t)


class Integrator:
    """Integrates one model-exchange plant: ``start`` once the FMU is initialised, then ``step`` per
    communication step (inputs already set); ``changed`` when a parameter or input was set from outside."""

    def __init__(self, calls: ModelExchangeCalls, settings: Settings):
        self.me, self.settings = calls, settings

    def start(self, t: float, stop: float | None) -> None:
        """The FMU left initialisation mode at t: its initial event iteration (``stop``: the run's end)."""
        self.me.event_iteration(t)

    def step(self, t: float, h: float) -> None:
        raise NotImplementedError

    def changed(self) -> None:
        """A parameter or input was set between steps (fixed-step solvers need nothing)."""


class FixedStep(Integrator):
    """Forward Euler or classical RK4, ``substeps`` steps per communication step (see the module doc)."""

    def __init__(self, calls: ModelExchangeCalls, settings: Settings):
        super().__init__(calls, settings)
        nx, nz = calls.nx, calls.nz
        self.xt = np.zeros(nx)
        self.xt_ptr = self.xt.ctypes.data_as(POINTER(c_double))
        self.k = [np.empty(nx) for _ in range(4)]
        self.z_prev = np.zeros(nz)
        self.rk4 = settings.solver == "rk4"

    def step(self, t: float, h: float) -> None:
        """``substeps`` solver steps over [t, t + h]; a substep that a time event falls inside is split there
        (as FMPy's fixed-step loop steps to the event), so the event is handled at its time."""
        n = self.settings.substeps
        dt = h / n
        for i in range(n):
            ti, t_end = t + i * dt, t + (i + 1) * dt
            te = self.me.next_event
            if te is not None and ti < te < t_end and not math.isclose(te, t_end):
                self._integrate(ti, te, te - ti)
                self._integrate(te, t_end, t_end - te)
            else:
                self._integrate(ti, t_end, dt)

    def _derivatives(self, t: float, x_ptr, out: np.ndarray) -> None:
        me = self.me
        me.derivatives(t, x_ptr, me.dx_ptr)
        out[:] = me.dx

    def _integrate(self, t0: float, t1: float, dt: float) -> None:
        """One solver step from t0 to t1, then the end-of-step checks: completed integrator step
        (termination, step event), state events (a sign change of an event indicator, FMPy's rule) and
        time events (due at or within rounding of t1)."""
        me = self.me
        x, xt = me.x, self.xt
        k1 = self.k[0]
        if not self.rk4:
            self._derivatives(t0, me.x_ptr, k1)
            x += dt * k1
        else:
            k2, k3, k4 = self.k[1:]
            self._derivatives(t0, me.x_ptr, k1)
            np.add(x, 0.5 * dt * k1, out=xt)
            self._derivatives(t0 + 0.5 * dt, self.xt_ptr, k2)
            np.add(x, 0.5 * dt * k2, out=xt)
            self._derivatives(t0 + 0.5 * dt, self.xt_ptr, k3)
            np.add(x, dt * k3, out=xt)
            self._derivatives(t1, self.xt_ptr, k4)
            x += dt / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        if not np.all(np.isfinite(x)):
            plant = me.plant
            raise SimulationError(f"plant {plant.name!r} ({plant.path.name}): the state became non-finite in the "
                                  f"step from t = {t0:.9g} s", time_s=t0)
        st = me.set_time_(me.c, t1)
        if st <= 1 and me.nx:
            st = me.set_states_(me.c, me.x_ptr, me.nx)
        if st > 1:
            raise me.fail("fmi2SetContinuousStates", st, t1)
        step_event = me.completed(t1)
        state_event = False
        if me.nz:
            self.z_prev[:] = me.z
            me.indicators(me.z_ptr, t1)
            zp, z = self.z_prev, me.z
            state_event = bool(np.any(((zp < 0) & (z >= 0)) | ((zp > 0) & (z <= 0))))
        te = me.next_event
        time_event = te is not None and (t1 >= te or math.isclose(t1, te))
        if step_event or state_event or time_event:
            me.event(t1)


class CVode(Integrator):
    """SUNDIALS CVode (BDF) through ``fmpy.sundials``, as ``fmpy.simulate_fmu`` integrates model exchange
    by default (see the module doc for the settings and the events)."""

    def __init__(self, calls: ModelExchangeCalls, settings: Settings):
        super().__init__(calls, settings)
        self.mem = None
        self.failure: Exception | None = None  # an FMU call that failed inside a CVode callback
        self.error_info: tuple | None = None  # what CVode's error handler was last told
        self.restart = False
        self.u_last: np.ndarray | None = None

    def start(self, t: float, stop: float | None) -> None:
        from fmpy import sundials as sd

        super().start(t, stop)
        me, s = self.me, self.settings
        md = me.plant.md
        de = md.defaultExperiment
        rtol = s.rtol if s.rtol is not None else (
            float(de.tolerance) if de is not None and de.tolerance is not None else 1e-5)
        if s.max_step is not None:
            max_step = s.max_step
        elif stop is not None and stop > t:
            max_step = (stop - t) / 50.0
        else:
            max_step = math.inf
        self.free()
        self.discrete = me.nx == 0  # FMPy's dummy state x = 1, dx/dt = 0 for an FMU without states
        n = 1 if self.discrete else me.nx
        self.n = n
        self.ctx = sd.SUNContext()
        self._check(sd.SUNContext_Create(sd.SUN_COMM_NULL, byref(self.ctx)), "SUNContext_Create")
        self.x = sd.N_VNew_Serial(n, self.ctx)
        self.abstol = sd.N_VNew_Serial(n, self.ctx)
        self.px = sd.NV_DATA_S(self.x)
        tol = np.ctypeslib.as_array(sd.NV_DATA_S(self.abstol), (n,))
        if self.discrete:
            np.ctypeslib.as_array(self.px, (n,))[:] = 1.0
            tol[:] = 1.0 * rtol if s.atol is None else s.atol
        else:
            me.get_states(self.px, t)
            if s.atol is None:
                me.nominals(sd.NV_DATA_S(self.abstol), t)
                tol *= rtol
            else:
                tol[:] = s.atol
        self.f_ = sd.CVRhsFn(self._f)
        self.g_ = sd.CVRootFn(self._g)
        self.eh_ = sd.SUNErrHandlerFn(self._error_handler)
        self.mem = sd.CVodeCreate(sd.CV_BDF, self.ctx)
        self._check(sd.CVodeInit(self.mem, self.f_, t, self.x), "CVodeInit")
        self._check(sd.CVodeSVtolerances(self.mem, rtol, self.abstol), "CVodeSVtolerances")
        self._check(sd.CVodeRootInit(self.mem, me.nz, self.g_), "CVodeRootInit")
        self.A = sd.SUNDenseMatrix(n, n, self.ctx)
        self.LS = sd.SUNLinSol_Dense(self.x, self.A, self.ctx)
        self._check(sd.CVodeSetLinearSolver(self.mem, self.LS, self.A), "CVodeSetLinearSolver")
        self._check(sd.CVodeSetMaxStep(self.mem, max_step), "CVodeSetMaxStep")
        self._check(sd.CVodeSetMaxNumSteps(self.mem, CVODE_MAX_STEPS), "CVodeSetMaxNumSteps")
        self._check(sd.CVodeSetNoInactiveRootWarn(self.mem), "CVodeSetNoInactiveRootWarn")
        self._check(sd.SUNContext_PushErrHandler(self.ctx, self.eh_, None), "SUNContext_PushErrHandler")
        self.tret = sd.realtype(0.0)
        self.u_last = me.plant.u.copy()
        self.restart = False

    def _check(self, flag: int, call: str) -> None:
        if flag != 0:
            plant = self.me.plant
            raise SimulationError(f"plant {plant.name!r} ({plant.path.name}): {call} failed (CVode flag {flag})")

    # the callbacks: an FMU call that fails is kept and reported once CVode returns (CVode is told -1,
    # an unrecoverable failure; raising through a ctypes callback would only print a traceback)
    def _f(self, t, y, ydot, user_data):
        from fmpy import sundials as sd

        try:
            if self.discrete:
                np.ctypeslib.as_array(sd.NV_DATA_S(ydot), (1,))[:] = 0.0
                self.me.set_time(t)
            else:
                self.me.derivatives(t, sd.NV_DATA_S(y), sd.NV_DATA_S(ydot))
            return 0
        except Exception as e:
            self.failure = self.failure or e
            return -1

    def _g(self, t, y, gout, user_data):
        from fmpy import sundials as sd

        me = self.me
        try:
            me.set_time(t)
            if not self.discrete:
                me.set_states(sd.NV_DATA_S(y), t)
            me.indicators(gout, t)
            return 0
        except Exception as e:
            self.failure = self.failure or e
            return -1

    def _error_handler(self, line, func, file, msg, err_code, user_data, ctx):
        self.error_info = (err_code, func.decode("utf-8", "replace") if func else "?",
                           msg.decode("utf-8", "replace") if msg else "")

    def changed(self) -> None:
        self.restart = True

    def _reinit(self, t: float) -> None:
        from fmpy import sundials as sd

        if not self.discrete:
            self.me.get_states(self.px, t)
        self._check(sd.CVodeReInit(self.mem, t, self.x), "CVodeReInit")
        self.restart = False

    def step(self, t: float, h: float) -> None:
        """Integrate over [t, t + h]: to the step's end, stopping at time events and located state events,
        each handled there (module doc)."""
        from fmpy import sundials as sd

        me, plant = self.me, self.me.plant
        if self.restart or not np.array_equal(plant.u, self.u_last):  # a held input jumped at t
            self.u_last[:] = plant.u
            self._reinit(t)
        t_end = t + h
        while t < t_end and not math.isclose(t, t_end):
            t_next = t_end
            te = me.next_event
            if te is not None and te < t_next and not math.isclose(te, t_next):
                t_next = te
            time_event = te is not None and math.isclose(t_next, te)
            if not self.discrete:
                me.get_states(self.px, t)
            flag = sd.CVode(self.mem, t_next, self.x, byref(self.tret), sd.CV_NORMAL)
            if self.failure is not None:
                failure, self.failure = self.failure, None
                raise failure
            if flag < 0:
                code, func, msg = self.error_info or (flag, "CVode", "")
                raise SimulationError(f"plant {plant.name!r} ({plant.path.name}): CVode failed in the step from "
                                      f"t = {t:.9g} s (flag {flag}, {func}): {msg}", time_s=t)
            t = self.tret.value
            if not self.discrete:
                me.set_states(self.px, t)
            me.set_time(t)
            state_event = flag == sd.CV_ROOT_RETURN
            step_event = me.completed(t) if me.needs_completed else False
            if time_event or state_event or step_event:
                me.event(t)
                self._reinit(t)

    def free(self) -> None:
        from fmpy import sundials as sd

        if self.mem is not None:
            mem, self.mem = self.mem, None
            sd.CVodeFree(byref(sd.c_void_p(mem)))

    def __del__(self):
        try:
            self.free()
        except Exception:
            pass


def integrator(calls: ModelExchangeCalls, settings: Settings) -> Integrator:
    """The integrator ``settings`` name, for the plant behind ``calls``."""
    return CVode(calls, settings) if settings.solver == "cvode" else FixedStep(calls, settings)
