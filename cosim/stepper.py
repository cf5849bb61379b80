"""The master's compiled stepping path: stretches of base steps run in C, bit for bit as the Python loop.

``cosim/native/stepper.c`` (built on first use into fmulink's cache, like the plants) does what
:meth:`cosim.master.Session.step` does for every step of a stretch: connections as pointer arrays,
multi-rate decimation, each FMU's ``SetReal``/``DoStep``/``GetReal`` (FMI 2.0) or
``SetFloat64``/``DoStep``/``GetFloat64`` (FMI 3.0) called through the pointers :meth:`Plant.native`
resolved once, and the recorded values appended to a preallocated block. Python runs only between
stretches: it hands each block to the observers' ``samples`` (at most ``chunk`` rows or one second of
simulated time, the recorder's no-data-loss rule), applies timed events by running that one step
with :meth:`Session.step`, and turns a failed call into the exception the Python loop raises
(:meth:`Plant.native_failed`): the same one-line error, or a termination request that ends the run
normally after the other plants complete the step.

:func:`refusal` says why a session cannot take this path (``None`` if it can): a plant that is model
exchange, exchanges non-Real outputs or runs isolated; an observer without ``samples`` (a Python
observer that wants every sample as it happens); no C compiler. :meth:`Master.run` then runs the
Python loop, and the run's ``stepping`` says which one ran.

:func:`unit_step` serves the Python loop's own fast path (one plant, nothing exchanged: a lockstep
vehicle's session, stepped one base step at a time by its driver): the plant's set, step and get in one
call into ``fmulink_unit_step``, where three calls through ctypes cost three times as much.
"""

from __future__ import annotations

import ctypes
from ctypes import POINTER, byref, c_double, c_int64, c_void_p
from pathlib import Path

import numpy as np

from base.errors import BuildError, FmulinkError

from cosim.observers import MAX_LOST_NS, MAX_LOST_ROWS
from cosim.plant import Terminated

SOURCE = Path(__file__).parent / "native" / "stepper.c"
_CALLS = ("set", "step", "get")
_LIB: list = []


class _Group(ctypes.Structure):  # stepper.c's Group
    _fields_ = [("type", c_int64), ("get", c_void_p), ("nvr", c_int64), ("vr", c_void_p), ("n", c_int64),
                ("idx", c_void_p), ("scratch", c_void_p)]


class _Unit(ctypes.Structure):  # stepper.c's Unit
    _fields_ = [("fmi3", c_int64), ("every", c_int64), ("instance", c_void_p), ("set", c_void_p), ("step", c_void_p),
                ("get", c_void_p), ("nu", c_int64), ("ny", c_int64), ("u_vr", c_void_p), ("u", c_void_p),
                ("y_vr", c_void_p), ("y", c_void_p), ("y_all", c_void_p), ("real_idx", c_void_p),
                ("n_groups", c_int64), ("groups", c_void_p), ("links_before", c_int64)]


class OneStep(ctypes.Structure):  # native/one_step.h's Stepping: fmulink_run's arguments for one base step
    _fields_ = [("run", c_void_p), ("units", c_void_p), ("n_units", c_int64), ("link_dst", c_void_p),
                ("link_src", c_void_p), ("n_links", c_int64), ("rec_src", c_void_p), ("n_rec", c_int64),
                ("start_ns", c_int64), ("step_ns", c_int64), ("k", c_int64), ("k_end", c_int64), ("fail", c_void_p),
                ("times", c_void_p), ("rows", c_void_p), ("max_rows", c_int64), ("max_span_ns", c_int64),
                ("n_rows", c_int64)]


ONE_STEP_H = Path(__file__).parent / "native" / "one_step.h"  # for compiled loops that include it


class _Failure(ctypes.Structure):  # stepper.c's Failure
    _fields_ = [("unit", c_int64), ("call", c_int64), ("status", c_int64), ("group", c_int64),
                ("terminate", c_int64), ("early", c_int64), ("last", c_double)]


def library():
    """stepper.c's ``fmulink_run``, compiled on first use; loaded with the GIL kept (FMU log callbacks are
    Python)."""
    return _functions()[0]


def _functions() -> list:
    """stepper.c's ``fmulink_run`` and ``fmulink_unit_step`` (see :func:`library`)."""
    if not _LIB:
        from fmus.build import shared_library

        lib = ctypes.PyDLL(str(shared_library(SOURCE, ("-O2",))))
        f = lib.fmulink_run
        f.restype = ctypes.c_int
        f.argtypes = [POINTER(_Unit), c_int64, c_void_p, c_void_p, c_int64, c_void_p, c_int64, c_int64, c_int64,
                      c_int64, c_int64, c_void_p, c_void_p, c_int64, c_int64, POINTER(c_int64), POINTER(c_int64),
                      POINTER(_Failure)]
        one = lib.fmulink_unit_step
        one.restype = ctypes.c_int
        one.argtypes = [c_void_p, c_double, c_double, c_void_p]
        _LIB.extend((f, one))
    return _LIB


def unit_step(plant):
    """:meth:`Plant.step` (push ``u``, step, read ``y``, outputs of every type; the same errors and
    terminations; the plant's time kept) as one call into stepper.c (``fmulink_unit_step``), where three
    through ctypes cost three times as much: the fast path of a session of one plant with nothing to
    exchange. None when compiled code cannot step the plant (:meth:`Plant.native_refusal`) or cannot be
    built. Valid as long as ``plant.fast_step()``'s."""
    if plant.native_refusal() is not None:
        return None
    try:
        one = _functions()[1]
    except BuildError:
        return None
    calls = plant.native()
    unit, keep = _unit(calls, 1)
    fail = _Failure()
    at, fail_at = ctypes.addressof(unit), ctypes.addressof(fail)
    stepped_to = plant.stepped_to

    def step(t: float, h: float) -> None:
        if one(at, t, h, fail_at):
            raise _unit_failure(plant, fail, t, h)
        stepped_to(t + h)

    step.keep = (calls, unit, keep, fail)  # what the C side reads, alive as long as the step
    return step


def _unit_failure(plant, f: _Failure, t: float, h: float) -> Exception:
    """The exception :func:`unit_step`'s failed call ``f`` makes (as :meth:`CompiledLoop._failed` does)."""
    terminate_at = (f.last if f.early else t + h) if f.terminate else None
    return plant.native_failed(_CALLS[f.call], f.status, t, h, terminate_at, f.group)


def _unit(c, every: int) -> tuple[_Unit, list]:
    """stepper.c's Unit of one plant's :meth:`Plant.native` calls, and what it points into (to keep alive)."""
    u, keep = _Unit(), []
    u.fmi3, u.every, u.instance, u.set, u.step, u.get = int(c.fmi3), every, c.instance, c.set, c.step, c.get
    u.nu, u.ny = len(c.u), len(c.y)
    u.u_vr, u.u = ctypes.addressof(c.u_vr), c.u.ctypes.data
    u.y_vr, u.y, u.y_all = ctypes.addressof(c.y_vr), c.y.ctypes.data, c.y_all.ctypes.data
    u.real_idx = None if c.real_idx is None else c.real_idx.ctypes.data
    groups = (_Group * max(1, len(c.groups)))()
    for g, ng in zip(groups, c.groups):
        scratch = np.zeros(ng.n, dtype=np.float64)  # 8 bytes a value: room for every type
        keep.append(scratch)
        g.type, g.get, g.nvr, g.vr, g.n = ng.type, ng.get, len(ng.vr), ctypes.addressof(ng.vr), ng.n
        g.idx, g.scratch = ng.idx.ctypes.data, scratch.ctypes.data
    u.n_groups, u.groups = len(c.groups), ctypes.addressof(groups)
    keep.append(groups)
    return u, keep


def refusal(session) -> str | None:
    """Why ``session`` (a :class:`cosim.master.Session`) cannot run on the compiled path; None if it can."""
    if session.loops:
        return "an algebraic loop is iterated (cosim.loops), in Python"
    if session.converting:
        return "a connection converts its value (factor, offset: a unit conversion), in Python"
    for plant in session.master.plants.values():
        if why := plant.native_refusal():
            return why
    for o in session.observers:
        if not hasattr(o, "samples"):
            return f"observer {type(o).__name__} takes samples one at a time (no samples())"
    try:
        library()
    except BuildError as e:
        return f"the compiled loop could not be built: {e}"
    return None


def addresses(pairs) -> ctypes.Array:
    """Element addresses ``array.ctypes.data + 8 * index`` of (float64 array, index) pairs."""
    return (c_void_p * max(1, len(pairs)))(*[a.ctypes.data + 8 * int(i) for a, i in pairs])


# PyEval_SaveThread, PyEval_RestoreThread: for compiled loops that let the GIL go while they wait
GIL_RELEASE = tuple(ctypes.cast(getattr(ctypes.pythonapi, f), c_void_p).value for f in ("PyEval_SaveThread",
                                                                                         "PyEval_RestoreThread"))


class CompiledLoop:
    """Runs a :class:`cosim.master.Session` to its end on the compiled path (see the module doc)."""

    def __init__(self, session):
        self.s = s = session
        m = s.master
        self.run_c = library()
        self.plants = [p for p, _, _ in s.schedule]
        self.every = [e for _, e, _ in s.schedule]
        self._every_one = all(e == 1 for e in self.every)
        self.calls = [p.native() for p in self.plants]  # keeps the buffers and vr arrays alive
        self.keep: list = []  # and the typed getters' tables and scratch buffers
        units = (_Unit * max(1, len(self.calls)))()
        for i, (c, every) in enumerate(zip(self.calls, self.every)):
            units[i], keep = _unit(c, every)
            self.keep += keep
        self.units = units
        plants = m.plants
        # the links, each unit's copied just before it steps (Gauss-Seidel), or all before the first (Jacobi)
        if m.algorithm == "jacobi":
            connections = list(m.connections)
            for u in units[:len(self.plants)]:
                u.links_before = len(connections)
        else:
            connections = []
            for u, name in zip(units, m.plan.order):
                connections += [c for c in m.connections if c.dst == name]
                u.links_before = len(connections)
        links = [((plants[c.dst].u, plants[c.dst].inputs.index(c.dst_var)),
                  (plants[c.src].y, plants[c.src].outputs.index(c.src_var))) for c in connections]
        self.link_dst = addresses([d for d, _ in links])
        self.link_src = addresses([src for _, src in links])
        self.n_links = len(links)
        signalled = m.signal_slots  # the caller's values are read from Session.signals (set again by sample())
        rec = [(s.signals, signalled[(p, v)]) if (p, v) in signalled else (plants[p].y, plants[p].outputs.index(v))
               for p, v in m.record_columns]
        self.signal_cols = np.array([i for i, pv in enumerate(m.record_columns) if pv in signalled], dtype=np.intp)
        self.signal_idx = np.array([signalled[pv] for pv in m.record_columns if pv in signalled], dtype=np.intp)
        self._held: int | None = None  # advance(): the rows of the step, waiting for sample()
        self.rec_src = addresses(rec)
        self.n_rec = len(rec)
        self.rows_max = min([MAX_LOST_ROWS, 512] + [o.chunk for o in s.observers if hasattr(o, "chunk")])
        self.times = np.zeros(self.rows_max, dtype=np.int64)
        self.rows = np.zeros((self.rows_max, self.n_rec))
        self.k_out, self.n_out, self.fail = c_int64(), c_int64(), _Failure()

    def one_step(self, st: OneStep) -> None:
        """Fill ``st`` (the Stepping of a compiled loop that includes native/one_step.h) from this loop,
        from the session's current step; valid while this loop lives."""
        m = self.s.master
        st.run = ctypes.cast(self.run_c, c_void_p).value
        st.units, st.n_units = ctypes.addressof(self.units), len(self.plants)
        st.link_dst, st.link_src, st.n_links = ctypes.addressof(self.link_dst), ctypes.addressof(self.link_src), \
            self.n_links
        st.rec_src, st.n_rec = ctypes.addressof(self.rec_src), self.n_rec
        st.start_ns, st.step_ns, st.k, st.k_end = m.start_ns, m.step_ns, self.s.k, m.n_steps
        st.fail = ctypes.addressof(self.fail)
        st.times, st.rows, st.max_rows = self.times.ctypes.data, self.rows.ctypes.data, self.rows_max
        st.max_span_ns, st.n_rows = MAX_LOST_NS, 0

    def run(self) -> None:
        """Step to the stop time (or the end a plant asks for); raises as :meth:`Session.step` does."""
        s, m = self.s, self.s.master
        while not s.done:
            k_stop = m.whole_steps  # a shorter last step runs in Python (Session.step)
            if s.ev_i < len(s.later):  # the next event's step runs in Python (Session.step applies it)
                k_stop = min(k_stop, max(s.k, -((m.start_ns - s.later[s.ev_i].time_ns) // m.step_ns)))
            if s.k < k_stop:
                self._stretch(k_stop)
            elif not s.done:
                s.step()

    def step(self) -> None:
        """One base step (:meth:`cosim.master.Session.step`'s contract): in C, or in Python when a timed
        event falls in it (the session applies it)."""
        self.advance()
        self.sample()

    def advance(self) -> None:
        """:meth:`step` up to the observers (:meth:`cosim.master.Session.advance`'s contract): the step's row
        waits for :meth:`sample`."""
        s, m = self.s, self.s.master
        k_stop = min(s.k + 1, m.whole_steps)
        if s.ev_i < len(s.later):
            k_stop = min(k_stop, max(s.k, -((m.start_ns - s.later[s.ev_i].time_ns) // m.step_ns)))
        if s.k < k_stop:
            self._held = 0
            try:
                self._stretch(k_stop)
            except BaseException:
                self._held = None
                raise
        elif not s.done:
            s.advance()

    def sample(self) -> None:
        """The observers get the step :meth:`advance` made (the caller's signals as they are now)."""
        n, self._held = self._held, None
        if n is None:
            self.s.sample()
            return
        if n:
            rows = self.rows[:n]
            if len(self.signal_cols):
                rows[:, self.signal_cols] = self.s.signals[self.signal_idx]
            for o in self.s.observers:
                o.samples(self.times[:n], rows)

    def _stretch(self, k_stop: int) -> None:
        s, m = self.s, self.s.master
        while s.k < k_stop and s.ended_by is None:
            rc = self.run_c(self.units, len(self.plants), self.link_dst, self.link_src, self.n_links, self.rec_src,
                            self.n_rec, m.start_ns, m.step_ns, s.k, k_stop, self.times.ctypes.data,
                            self.rows.ctypes.data, self.rows_max, MAX_LOST_NS, byref(self.k_out), byref(self.n_out),
                            byref(self.fail))
            self.returned(self.k_out.value, self.n_out.value, failed=rc == 2)

    def returned(self, k: int, n: int, failed: bool) -> None:
        """C code stepped the session to step ``k`` with ``n`` rows in the block (``failed``: a call failed
        in step k): the observers get the rows, the session and its plants their times, and a failure
        becomes what the Python loop makes of it (raised, or a termination that ends the run)."""
        s, m = self.s, self.s.master
        if n and self._held is not None:  # advance(): sample() hands them out
            self._held = n
        elif n:
            times, rows = self.times[:n], self.rows[:n]
            for o in s.observers:
                o.samples(times, rows)
        s.k, s.t_ns = k, m.start_ns + k * m.step_ns
        self._stepped_to(k, failed)
        if failed:
            self._failed(k)

    def returned_from(self, st: OneStep, failed: bool, quiet: bool = False) -> None:
        """:meth:`returned` for a Stepping filled by :meth:`one_step` (its ``k`` and ``n_rows``, which it
        empties); ``quiet``: while another error ends the run, a recorder's own failure is not raised over it."""
        try:
            self.returned(st.k, st.n_rows, failed)
        except FmulinkError:
            if not quiet:
                raise
        finally:
            st.n_rows = 0

    def _stepped_to(self, k: int, failed: bool) -> None:
        """Tell each plant the time it reached (as Plant.step keeps it): through step k - 1, and through
        step k for the plants before the one that failed in step k."""
        m, h_ns = self.s.master, self.s.master.step_ns
        if not failed and k > 0 and self._every_one:  # the usual case (a fleet's step): one time for all
            t = (m.start_ns + (k - 1) * h_ns) / 1e9 + h_ns / 1e9
            for plant in self.plants:
                plant.stepped_to(t)
            return
        for j, (plant, every) in enumerate(zip(self.plants, self.every)):
            kc = k if failed and j < self.fail.unit else k - 1
            if kc >= 0:
                last = kc - kc % every
                plant.stepped_to((m.start_ns + last * h_ns) / 1e9 + every * h_ns / 1e9)

    def _failed(self, k: int) -> None:
        s, m, f = self.s, self.s.master, self.fail
        j, call = f.unit, _CALLS[f.call]
        plant, every = self.plants[j], self.every[j]
        t_ns = m.start_ns + k * m.step_ns
        t, h = t_ns / 1e9, every * m.step_ns / 1e9
        if call == "get" and every > 1:  # a multi-rate plant's outputs are read at its own point
            t, h = (t_ns + m.step_ns) / 1e9, 0.0
        terminate_at = (f.last if f.early else t + h) if f.terminate else None
        e = plant.native_failed(call, f.status, t, h, terminate_at, f.group)
        if not isinstance(e, Terminated):
            raise e
        # a termination request: the other plants still complete this step, as in Session.step
        more = s._step_plants(k, t_ns, s.schedule[j + 1:])
        s._close_step(k, t_ns, e or more)
        s.sample()
