"""The co-simulation master: steps plants on an integer-nanosecond clock and tells observers.

Time: communication point k is ``start + k * step`` nanoseconds, computed in integers. A plant with
``every = N`` steps from the points where ``k % N == 0`` with a step of ``N * step``; between its
points its outputs hold their last value (zero-order hold), so every plant is sampled at every base
point.

One base step from t_k to t_k+1 (``algorithm = "jacobi"``, the default: all plants stepped on the same data):
  1. connections copy each source output at t_k into its destination input;
  2. events due at t_k (``time <= t_k``, in time order, then in declaration order) are applied;
  3. every plant due at t_k steps from t_k, inputs held over its step;
  4. outputs at t_k+1 are read and the observers sample them.
So a connection carries a value with one communication step of delay: an input over [t_k, t_k+1]
is its source's output at t_k, never the output at t_k+1. A chain A -> B -> C therefore adds one
step of delay per link. At the start time, connections copy the sources' initial outputs (after
every plant has initialised) before the first step.

``algorithm = "gauss-seidel"``: events first, then the plants step in the order of
:mod:`cosim.ordering` (from the connection graph and the FMUs' ModelStructure), each plant's
connections copied just before it steps, so a plant takes its source's output at t_k+1 when the
source stepped before it; the connections that still carry a delay are the plan's ``delayed``.
An algebraic loop (a cycle of direct feedthrough) is refused under Gauss-Seidel, or, with ``loops =
"iterate"`` (under either algorithm), solved at each step by :mod:`cosim.loops` (fixed-point
iteration, the plants rolled back between tries).

``driven`` inputs are bound like connection targets but written by the caller (``plant.u``, by
position in ``plant.inputs``), e.g. a controller or the MAVLink vehicle endpoint; the value in
``u`` when a plant steps is held over that step. ``read`` outputs are bound (in ``plant.y``, by
position in ``plant.outputs``) for a caller that reads them without recording them. ``signals`` are
values of the caller's own beside a plant's (the MAVLink vehicle's altitude, which it keeps itself):
recorded as that plant's columns when ``record`` names them, written by the caller into
``Session.signals`` (at :meth:`Session.signal`) before each sample.

Events at or before the start time are start values (applied during initialisation); later ones
change an input or a tunable parameter at the first communication point at or after their time.

Observers (the :class:`Observer` protocol) receive ``start(columns)``, then ``sample(t_ns, values)``
at the start time and after every base step, then ``finish(complete)``; ``complete`` is False when
the run stopped early on an error, after which the error is raised to the caller. An observer that
also has ``samples(times_ns, values)`` (many rows at once: the recorders) lets :meth:`Master.run`
step on the compiled path (:mod:`cosim.stepper`): the same steps in C, bit for bit, handing the
observers blocks of samples; ``RunResult.stepping`` says which loop ran (``Master.stepping`` chooses:
``auto``, ``compiled``, ``python``).

A plant that asks to end the simulation (:class:`cosim.plant.Terminated`) ends the run normally at
that step, as FMPy ends it: the other plants due in that step still step, the outputs are sampled at
the time the terminating plant reached (not for a model-exchange plant, whose asking step FMPy does
not record), and the result's ``ended_by`` names the plant and the time. ``values`` is
only valid during the call: copy what you keep.
"""

from __future__ import annotations

import math
import time as _time
from dataclasses import dataclass, field
from typing import Mapping, NamedTuple, Protocol, Sequence

import numpy as np

from base.clock import to_s
from base.errors import FmulinkError, Interrupted, ScenarioError, SimulationError

from cosim import ordering, stepper
from cosim.loops import IteratedLoop
from cosim.plant import Plant, Terminated


STEPPINGS = ("auto", "compiled", "python")


@dataclass(frozen=True)
class Connection:
    """Output ``src.src_var`` drives input ``dst.dst_var`` (one step of delay, see module doc), as
    ``factor * output + offset`` when those are not 1 and 0 (a unit conversion, SSP's LinearTransformation)."""

    src: str
    src_var: str
    dst: str
    dst_var: str
    factor: float = 1.0
    offset: float = 0.0

    @property
    def converts(self) -> bool:
        return self.factor != 1.0 or self.offset != 0.0


@dataclass(frozen=True)
class Event:
    """At ``time_ns``, set ``plant.variable`` to ``value``."""

    time_ns: int
    plant: str
    variable: str
    value: float | int | bool


class Observer(Protocol):
    """Told about every recorded sample of a run."""

    def start(self, columns: Sequence[str]) -> None: ...

    def sample(self, time_ns: int, values: np.ndarray) -> None: ...

    def finish(self, complete: bool) -> None: ...


@dataclass
class RunResult:
    steps: int  # base steps completed
    end_ns: int  # simulation time reached
    complete: bool
    wall_s: float
    error: FmulinkError | None = None
    ended_by: dict | None = None  # {"plant", "fmu", "time_s"} when a plant asked to end the run (module doc)
    stepping: str = "python"  # the loop that ran: "compiled" (cosim.stepper) or "python"
    stepping_reason: str | None = None  # why not compiled
    loops: list | None = None  # the iterated algebraic loops' iteration counts (cosim.loops.IteratedLoop.summary)


@dataclass
class Master:
    """Steps ``plants`` from ``start_ns`` to ``stop_ns`` in base steps of ``step_ns``."""

    plants: Mapping[str, Plant]
    start_ns: int
    stop_ns: int
    step_ns: int
    every: Mapping[str, int] = field(default_factory=dict)
    start_values: Mapping[str, Mapping[str, float | int | bool]] = field(default_factory=dict)
    connections: Sequence[Connection] = ()
    events: Sequence[Event] = ()
    record: Sequence[tuple[str, str]] | None = None  # (plant, variable); default: every output
    driven: Mapping[str, Sequence[str]] = field(default_factory=dict)  # inputs the caller writes in plant.u
    read: Mapping[str, Sequence[str]] = field(default_factory=dict)  # outputs the caller reads in plant.y
    signals: Mapping[str, Sequence[str]] = field(default_factory=dict)  # the caller's own values, by plant
    stepping: str = "auto"  # Master.run's loop: "auto" (compiled when it can, cosim.stepper), "compiled", "python"
    algorithm: str = "jacobi"  # the step order (cosim.ordering): "jacobi" | "gauss-seidel"
    loops: str | None = None  # algebraic loops: "refuse" | "iterate" (None: refused under gauss-seidel,
    # delayed under jacobi)
    loop_tolerance: float = 1e-10  # iterate: the fixed point's residual, relative to 1 + |value|
    loop_iterations: int = 100  # iterate: tries per step before the run ends with an error
    last_step: bool = False  # stop - start need not be whole steps: the last step is shorter, to the stop time
    # (as fmpy.simulate_fmu ends a run whose FMU can take a variable step; every plant steps every base step)

    def __post_init__(self):
        if self.step_ns <= 0:
            raise ScenarioError(f"step must be positive, got {to_s(self.step_ns)} s")
        if self.stop_ns < self.start_ns:
            raise ScenarioError(f"stop time {to_s(self.stop_ns)} s is before start time {to_s(self.start_ns)} s")
        span = self.stop_ns - self.start_ns
        if span % self.step_ns and not self.last_step:
            raise ScenarioError(f"stop - start = {to_s(span)} s is not a whole number of steps of {to_s(self.step_ns)} s")
        self.n_steps = -(-span // self.step_ns)
        self.last_step_ns = span - (self.n_steps - 1) * self.step_ns if self.n_steps else self.step_ns  # the last h
        self.whole_steps = self.n_steps - (self.last_step_ns != self.step_ns)  # the steps of the full length
        if self.last_step_ns != self.step_ns and any(n != 1 for n in self.every.values()):
            raise ScenarioError("a shorter last step needs every plant to step every base step (every = 1)")
        if self.stepping not in STEPPINGS:
            raise ScenarioError(f"stepping must be one of {', '.join(STEPPINGS)}, got {self.stepping!r}")
        for name, n in self.every.items():
            if name not in self.plants:
                raise ScenarioError(f"every: no plant {name!r}")
            if not isinstance(n, int) or n < 1:
                raise ScenarioError(f"plant {name!r}: every must be a positive integer, got {n!r}")
            if self.n_steps % n:
                raise ScenarioError(f"plant {name!r}: {self.n_steps} steps are not a whole number of its "
                                    f"steps of every = {n}")
        if self.record is None:
            self.record = [(p, v) for p, plant in self.plants.items() for v in plant.recordable()]
        problems = []
        driven = {}
        # a connection between FMI 3.0 clocks (output clock -> input clock): a tick activates its destination
        self.clock_connections = [c for c in self.connections if _is_clock(self.plants, c.src, c.src_var)
                                  or _is_clock(self.plants, c.dst, c.dst_var)]
        for c in self.clock_connections:
            label = f"connection {c.src}.{c.src_var} -> {c.dst}.{c.dst_var}"
            for plant, var, causality in ((c.src, c.src_var, "output"), (c.dst, c.dst_var, "input")):
                v = self.plants[plant].variables.get(var) if plant in self.plants else None
                if v is None or v.type != "Clock" or v.causality != causality:
                    problems.append(f"{label}: a clock connection joins an output clock to an input clock; "
                                    f"{plant}.{var} is not an {causality} clock")
                elif not self.plants[plant].event_mode:
                    problems.append(f"{label}: plant {plant!r} has clocks but no event mode (hasEventMode)")
        self.connections = [c for c in self.connections if c not in self.clock_connections]
        for c in self.connections:
            for plant, var, role in ((c.src, c.src_var, "source"), (c.dst, c.dst_var, "input")):
                if plant not in self.plants:
                    problems.append(f"connection {c.src}.{c.src_var} -> {c.dst}.{c.dst_var}: no plant {plant!r}")
                elif p := self.plants[plant].problem(var, role):
                    problems.append(f"connection {c.src}.{c.src_var} -> {c.dst}.{c.dst_var}: {plant}: {p}")
            if (c.dst, c.dst_var) in driven:
                problems.append(f"input {c.dst}.{c.dst_var} is driven by two connections")
            driven[(c.dst, c.dst_var)] = c
        for plant, vars_ in self.driven.items():
            for var in vars_:
                if plant not in self.plants:
                    problems.append(f"driven input {plant}.{var}: no plant {plant!r}")
                elif p := self.plants[plant].problem(var, "input"):
                    problems.append(f"driven input {plant}.{var}: {p}")
                elif (plant, var) in driven:
                    problems.append(f"driven input {plant}.{var} is also driven by a connection")
        for e in self.events:
            if e.plant not in self.plants:
                problems.append(f"event at {to_s(e.time_ns)} s: no plant {e.plant!r}")
                continue
            role = "start" if e.time_ns <= self.start_ns else "event"
            if p := self.plants[e.plant].problem(e.variable, role):
                problems.append(f"event at {to_s(e.time_ns)} s: {e.plant}: {p}")
            elif (e.plant, e.variable) in driven:
                problems.append(f"event at {to_s(e.time_ns)} s sets {e.plant}.{e.variable}, which a connection drives")
            elif e.variable in self.driven.get(e.plant, ()):
                problems.append(f"event at {to_s(e.time_ns)} s sets {e.plant}.{e.variable}, which the caller drives")
        self.signal_slots: dict[tuple[str, str], int] = {}  # (plant, signal) -> its place in Session.signals
        for plant, names in self.signals.items():
            for name in names:
                if plant not in self.plants:
                    problems.append(f"signal {plant}.{name}: no plant {plant!r}")
                elif name in self.plants[plant].variables:
                    problems.append(f"signal {plant}.{name}: the FMU has a variable of that name")
                self.signal_slots.setdefault((plant, name), len(self.signal_slots))
        for plant, var in self.record:
            if plant not in self.plants:
                problems.append(f"record {plant}.{var}: no plant {plant!r}")
            elif (plant, var) in self.signal_slots:
                continue
            elif p := self.plants[plant].problem(var, "output"):
                problems.append(f"record {plant}.{var}: {p}")
        for plant, vars_ in self.read.items():
            for var in vars_:
                if plant not in self.plants:
                    problems.append(f"read output {plant}.{var}: no plant {plant!r}")
                elif p := self.plants[plant].problem(var, "output"):
                    problems.append(f"read output {plant}.{var}: {p}")
        for plant, values in self.start_values.items():
            for var in values:
                if p := self.plants[plant].problem(var, "start"):
                    problems.append(f"start value {plant}.{var}: {p}")
        if problems:
            raise ScenarioError("; ".join(problems))
        if self.algorithm not in ordering.ALGORITHMS:
            raise ScenarioError(f"algorithm must be one of {', '.join(ordering.ALGORITHMS)}, got {self.algorithm!r}")
        if self.loops is not None and self.loops not in ordering.LOOPS:
            raise ScenarioError(f"loops must be one of {', '.join(ordering.LOOPS)}, got {self.loops!r}")
        self.plan = ordering.plan(self.plants, list(self.connections), self.algorithm)
        policy = self.loops or ("refuse" if self.algorithm == "gauss-seidel" else None)
        if policy == "refuse" and self.plan.loops:
            raise ScenarioError("; ".join(f"algebraic loop {loop.name}: a cycle of direct feedthrough (ModelStructure) "
                                          f"has no delay-free order; set loops = \"iterate\" to solve it at each "
                                          f"step" for loop in self.plan.loops))
        self.iterate = policy == "iterate" and bool(self.plan.loops)
        if self.iterate:
            why = []
            for loop in self.plan.loops:
                for n in loop.plants:
                    if (reason := self.plants[n].state_refusal()) or (reason := (
                            f"plant {n!r} steps every {self.every[n]} base steps" if self.every.get(n, 1) != 1
                            else None)):
                        why.append(f"algebraic loop {loop.name}: cannot be iterated: {reason}")
            if why:
                raise ScenarioError("; ".join(why))
        # the recorded slots: an array variable records one column per element (Plant.columns_of)
        self.record_columns = [(p, c) for p, v in self.record
                               for c in ([v] if (p, v) in self.signal_slots else self.plants[p].columns_of(v))]

    def coupling(self) -> dict:
        """The step order for summary.json (:meth:`cosim.ordering.Plan.summary`); with iterated loops, the
        connections inside an iterated group are solved, not delayed, and ``iterated`` names the groups."""
        out = self.plan.summary()
        if self.iterate:
            groups = [set(g) for g in self.plan.groups if any(set(lp.plants) <= set(g) for lp in self.plan.loops)]
            out["delayed"] = [f"{c.src}.{c.src_var} -> {c.dst}.{c.dst_var}" for c in self.plan.delayed
                              if not any(c.src in g and c.dst in g for g in groups)]
            out["iterated"] = [[n for n in self.plan.order if n in g] for g in groups]
        return out

    @property
    def columns(self) -> list[str]:
        single = len(self.plants) == 1
        return [v if single else f"{p}.{v}" for p, v in self.record_columns]

    def units(self) -> dict[str, str]:
        """The unit of each recorded column whose plant declares one (a driver's own signals have none here)."""
        single = len(self.plants) == 1
        out = {}
        for p, c in self.record_columns:
            u = None if (p, c) in self.signal_slots else self.plants[p].unit(c.partition("[")[0])
            if u:
                out[c if single else f"{p}.{c}"] = u
        return out

    def run(self, observers: Sequence[Observer] = ()) -> RunResult:
        """Initialise every plant, step to the stop time, tell the observers. Raises on failure
        (after the observers were told ``finish(False)``)."""
        session = self.start(observers)
        try:
            session.run_to_end()
        except FmulinkError as e:
            e.result = session.finish(False, e)
            raise
        except KeyboardInterrupt:  # Ctrl-C (or the CLI's SIGTERM): what was stepped recorded, marked incomplete
            e = interrupted(session)
            e.result = session.finish(False, e)
            raise e from None
        return session.finish(True)

    def start(self, observers: Sequence[Observer] = ()) -> "Session":
        """Initialise every plant and the observers; the returned session steps one base step at a time."""
        return Session(self, list(observers))


def interrupted(session: "Session | None") -> Interrupted:
    """The error of a run its user stopped (Ctrl-C, SIGTERM) at the session's time (0 before it started)."""
    return Interrupted(f"interrupted at t = {session.t_ns / 1e9 if session is not None else 0:g} s")


def _is_clock(plants, plant: str, var: str) -> bool:
    v = plants[plant].variables.get(var) if plant in plants else None
    return v is not None and v.type == "Clock"


def copy_links(links) -> None:
    """Each link's source outputs into its destination inputs: (u, ui, y, yi) copies, (u, ui, y, yi, factor,
    offset) converts (``factor * y + offset``)."""
    for link in links:
        if len(link) == 4:
            u, ui, y, yi = link
            u[ui] = y[yi]
        else:
            u, ui, y, yi, f, o = link
            u[ui] = y[yi] * f + o


class Table(NamedTuple):
    """Plants bound alike (one FMU's instances, the same inputs and outputs: a fleet's), their ``u`` and
    ``y`` rows of one array each: what reads or writes all of them does it in one numpy operation."""

    plants: list  # in the master's order; plant i's u is u[i], its y is y[i]
    u: np.ndarray
    y: np.ndarray


def _tables(plants) -> list[Table]:
    """The :class:`Table` of every group of two or more in-process plants bound alike (Plant.share)."""
    groups: dict[tuple, list] = {}
    for p in plants:
        if type(p) is Plant and len(p.u) and len(p.y):
            groups.setdefault((str(p.path), p.inputs, p.outputs), []).append(p)
    out = []
    for group in groups.values():
        if len(group) > 1:
            t = Table(group, np.zeros((len(group), len(group[0].u))), np.zeros((len(group), len(group[0].y))))
            for i, p in enumerate(group):
                p.share(t.u[i], t.y[i])
            out.append(t)
    return out


class Session:
    """One run of a :class:`Master`, stepped by its owner: ``step()`` until ``done``, then ``finish``.

    The MAVLink vehicle endpoint drives a session this way (one step per command in lockstep);
    :meth:`Master.run` drives it to the end. Raises from ``__init__``/``step`` as ``Master.run`` does,
    except that the caller must call ``finish(False, error)`` itself.
    """

    def __init__(self, master: Master, observers: list[Observer]):
        self.master = m = master
        self.wall0 = _time.perf_counter()
        self.observers = observers
        self.started: list[Observer] = []
        self.k = 0
        self.t_ns = m.start_ns
        self.ended_by: dict | None = None
        self.stepping = "python"
        self.stepping_reason = "stepped one step at a time by its driver (the MAVLink vehicle, a controller)"
        names = list(m.plants)
        ins: dict[str, list[str]] = {n: [] for n in names}
        outs: dict[str, list[str]] = {n: [] for n in names}
        for n, vars_ in m.driven.items():
            ins[n].extend(vars_)
        for c in m.connections:
            ins[c.dst].append(c.dst_var)
            if c.src_var not in outs[c.src]:
                outs[c.src].append(c.src_var)
        for p, v in [*m.record, *((p, v) for p, vs in m.read.items() for v in vs)]:
            if v not in outs[p] and (p, v) not in m.signal_slots:
                outs[p].append(v)
        for n in names:
            m.plants[n].bind(ins[n], outs[n])
        self.tables = _tables([m.plants[n] for n in names])  # plants bound alike: rows of one table (table_of)

        # connections grouped by (source, destination) pair as index arrays
        # (a link: (u, ui, y, yi), or with a unit conversion (u, ui, y, yi, factor, offset); see copy_links)
        self.links = []
        pairs: dict[tuple[str, str, bool], list[Connection]] = {}
        for c in m.connections:
            pairs.setdefault((c.src, c.dst, c.converts), []).append(c)
        link_of = {}
        for (s, d, conv), cs in pairs.items():
            src, dst = m.plants[s], m.plants[d]
            link = (dst.u, np.array([dst.inputs.index(c.dst_var) for c in cs]), src.y,
                    np.array([src.outputs.index(c.src_var) for c in cs]))
            if conv:
                link += (np.array([c.factor for c in cs]), np.array([c.offset for c in cs]))
            link_of[(s, d, conv)] = link
            self.links.append(link)
        self.into = {n: [link_of[sd] for sd in pairs if sd[1] == n] for n in names}  # each plant's links

        # the recorded vector: a view of one plant's y when possible, else gathered per step
        self.signals = np.zeros(len(m.signal_slots))  # what the caller writes before each sample (Master.signals)
        self.gathers = []
        record = m.record_columns
        signalled = [i for i, pv in enumerate(record) if pv in m.signal_slots]
        rec_plants = {p for p, _ in record}
        direct = False
        if len(rec_plants) == 1 and not signalled:
            (p,) = rec_plants
            idx = [m.plants[p].outputs.index(v) for _, v in record]
            direct = idx == list(range(len(m.plants[p].outputs)))
        if direct:
            self.rec = m.plants[p].y
        else:
            self.rec = np.zeros(len(record))
            by_plant: dict[str, tuple[list[int], list[int]]] = {}  # plant -> (columns, their places in its y),
            for i, (pn, v) in enumerate(record):  # one pass over the record (a fleet's: many plants, many columns)
                if (pn, v) not in m.signal_slots:
                    cols, idx = by_plant.setdefault(pn, ([], []))
                    cols.append(i)
                    idx.append(m.plants[pn].outputs.index(v))
            for n in names:
                if n in by_plant:
                    cols, idx = by_plant[n]
                    self.gathers.append((self.rec, np.array(cols), m.plants[n].y, np.array(idx)))
            if signalled:
                self.gathers.append((self.rec, np.array(signalled), self.signals,
                                     np.array([m.signal_slots[record[i]] for i in signalled])))

        events = sorted(m.events, key=lambda e: e.time_ns)  # stable: declaration order within a time
        initial = [e for e in events if e.time_ns <= m.start_ns]
        self.later = [e for e in events if e.time_ns > m.start_ns]
        self.ev_i = 0
        # the schedule: (plant, every, links copied just before it steps), in the plan's order; Jacobi copies
        # every link before the first plant, Gauss-Seidel each plant's own; an iterated loop's plants are one entry
        order, self.loops = m.plan.order, []
        if m.algorithm == "jacobi":
            into = {n: self.links if i == 0 else [] for i, n in enumerate(order)}
        else:
            into = self.into
        self.converting = any(len(link) > 4 for link in self.links)
        self.schedule = []
        grouped = {}
        if m.iterate:
            for loop in m.plan.loops:
                group = next(g for g in m.plan.groups if set(loop.plants) <= set(g))
                for n in group:
                    grouped[n] = group
        for n in order:
            if n not in grouped:
                self.schedule.append((m.plants[n], m.every.get(n, 1), into[n]))
            elif n == grouped[n][0]:
                group = grouped[n]
                loops = [lp.name for lp in m.plan.loops if set(lp.plants) <= set(group)]
                it = IteratedLoop("; ".join(loops), [(m.plants[g], self.into[g]) for g in group], m.loop_tolerance,
                                  m.loop_iterations)
                self.loops.append(it)
                self.schedule.append((it, 1, []))  # it copies its plants' links itself, at every try

        start_s, stop_s = to_s(m.start_ns), to_s(m.stop_ns)
        for n in names:
            sv = dict(m.start_values.get(n, {}))
            sv.update({e.variable: e.value for e in initial if e.plant == n})
            m.plants[n].reset(start_s, sv, stop_s)
        for o in observers:
            o.start(m.columns)
            self.started.append(o)
        copy_links(self.links)
        for r, ri, y, yi in self.gathers:
            r[ri] = y[yi]
        for o in observers:
            o.sample(self.t_ns, self.rec)
        self.clock_into: dict[str, list[tuple[str, str, str]]] = {}  # destination -> (source, its clock, input clock)
        for c in m.clock_connections:
            self.clock_into.setdefault(c.dst, []).append((c.src, c.src_var, c.dst_var))
        self._due = False  # a step advanced but not yet sampled
        # the fast path: one plant stepping every base step, nothing to exchange
        simple = len(self.schedule) == 1 and self.schedule[0][1] == 1 and not self.links \
            and not self.loops and not m.clock_connections  # (what is recorded is gathered by sample())
        self._fast = self._fast_step(self.schedule[0][0]) if simple else None

    def _fast_step(self, plant):
        """The fast path's step of its one plant: one C call (:func:`cosim.stepper.unit_step`) when compiled
        code can step it and ``stepping = "python"`` was not asked for, else :meth:`Plant.fast_step`'s."""
        one_call = stepper.unit_step(plant) if self.master.stepping != "python" else None
        return one_call or plant.fast_step()

    @property
    def done(self) -> bool:
        return self.k >= self.master.n_steps or self.ended_by is not None

    def h_ns(self, k: int) -> int:
        """The length of base step k: the step, or the shorter last one (Master.last_step)."""
        m = self.master
        return m.last_step_ns if k == m.n_steps - 1 else m.step_ns

    def _terminated(self, e: Terminated, t_ns: int) -> int:
        """Record the end a plant asked for in the step from ``t_ns``; the time to sample at."""
        self.ended_by = {"plant": e.plant, "fmu": e.fmu, "time_s": e.time_s}
        m = self.master
        grid = t_ns + self.h_ns((t_ns - m.start_ns) // m.step_ns)
        return grid if math.isclose(e.time_s, grid / 1e9, rel_tol=1e-12, abs_tol=1e-15) else round(e.time_s * 1e9)

    def step(self) -> None:
        """One base step from t_k to t_k+1 (connections, events, plants, observers; see module doc)."""
        self.advance()
        self.sample()

    def advance(self) -> None:
        """:meth:`step` up to the observers: a driver that answers its peer with the new outputs first
        then calls :meth:`sample` (the observers get each step once, before the next ``advance``)."""
        m, k = self.master, self.k
        h_ns = self.h_ns(k)
        t_ns = m.start_ns + k * m.step_ns
        later = self.later
        if self._fast is not None:  # one plant, nothing to exchange
            if self.ev_i < len(later) and later[self.ev_i].time_ns <= t_ns:
                self._apply_events(t_ns)
            try:
                self._fast(t_ns / 1e9, h_ns / 1e9)
                self.t_ns = t_ns + h_ns
            except Terminated as e:
                self.t_ns = self._terminated(e, t_ns)
                if not e.recorded:
                    self.k = k + 1
                    return
            self.k = k + 1
            self._due = True
            return
        if self.master.algorithm == "jacobi":  # every link at t_k, before the events (as it always was)
            copy_links(self.links)
        if self.ev_i < len(later) and later[self.ev_i].time_ns <= t_ns:
            self._apply_events(t_ns)
        self._close_step(k, t_ns, self._step_plants(k, t_ns, self.schedule))

    def _step_plants(self, k: int, t_ns: int, schedule) -> Terminated | None:
        """Step each (plant, every, links) of ``schedule`` due in step k, its links copied first under
        Gauss-Seidel; the first termination request, if any (the others still complete the step)."""
        h_ns = self.h_ns(k)
        ended = None
        gs = self.master.algorithm != "jacobi"
        for plant, every, links in schedule:
            if gs and links:
                copy_links(links)
            try:
                if every == 1:
                    plant.step(t_ns / 1e9, h_ns / 1e9)
                else:
                    if k % every == 0:
                        plant.advance(t_ns / 1e9, every * h_ns / 1e9)
                    if (k + 1) % every == 0:  # outputs become visible at the plant's own point
                        plant.read((t_ns + h_ns) / 1e9)
            except Terminated as e:
                ended = ended or e
        return ended

    def _propagate_clocks(self, t: float) -> None:
        """The output clocks that ticked in this step activate the input clocks connected to them, at the
        step's end t: each destination, in the plan's order, takes its inputs (the clocked ones from its
        sources' outputs after their events) and handles the event, its own ticks going on down the chain
        (passes until nothing new ticks; a plant activated twice in one instant is a loop of clocks)."""
        plants, order = self.master.plants, self.master.plan.order
        fired: dict[str, set[str]] = {}
        progress = True
        while progress:
            progress = False
            for n in order:
                fire = {dst_clock for src, src_clock, dst_clock in self.clock_into.get(n, ())
                        if src_clock in plants[src].ticked} - fired.get(n, set())
                if not fire:
                    continue
                if n in fired:
                    raise SimulationError(f"plant {n!r}: its input clocks {sorted(fire)} were activated again at "
                                          f"t = {t:.9g} s after its event there (a loop of clock connections)",
                                          time_s=t)
                copy_links(self.into[n])
                plants[n].clock_event(t, sorted(fire))
                fired[n] = fire
                progress = True
        for p in plants.values():
            p.ticked.clear()

    def _close_step(self, k: int, t_ns: int, ended: Terminated | None) -> None:
        """Step k is done (``ended``: a plant asked to end the run in it): advance the clock, sample."""
        t_end = t_ns + self.h_ns(k)
        if self.clock_into and ended is None:
            self._propagate_clocks(t_end / 1e9)
        self.t_ns = t_end if ended is None else self._terminated(ended, t_ns)
        self.k = k + 1
        self._due = ended is None or ended.recorded

    def sample(self) -> None:
        """Hand the last step's values to the observers, if it has not been yet (and it is recorded)."""
        if self._due:
            self._due = False
            for r, ri, y, yi in self.gathers:
                r[ri] = y[yi]
            for o in self.observers:
                o.sample(self.t_ns, self.rec)

    def _apply_events(self, t_ns: int) -> None:
        """Apply the events due at t_k (``time <= t_k``), in time order."""
        later, plants = self.later, self.master.plants
        while self.ev_i < len(later) and later[self.ev_i].time_ns <= t_ns:
            e = later[self.ev_i]
            plants[e.plant].set(e.variable, e.value, t_ns / 1e9)
            self.ev_i += 1

    def run_to_end(self) -> None:
        """Step to the end on the compiled path when the run allows it (:mod:`cosim.stepper`), else in
        Python; ``stepping`` and ``stepping_reason`` say which ran and why."""
        mode = self.master.stepping
        why = "stepping = 'python' was asked for" if mode == "python" else stepper.refusal(self)
        if why is not None and mode == "compiled":
            raise ScenarioError(f"the compiled stepping path cannot run this: {why}")
        self.stepping, self.stepping_reason = ("python", why) if why else ("compiled", None)
        if why is None:
            stepper.CompiledLoop(self).run()
        elif not self.tight_loop():
            while not self.done:
                self.step()

    def table_of(self, plants) -> Table | None:
        """The table (:attr:`tables`) whose rows are ``plants``, in that order; None if there is none."""
        for t in self.tables:
            if len(t.plants) == len(plants) and all(a is b for a, b in zip(t.plants, plants)):
                return t
        return None

    def signal(self, plant: str, name: str) -> int | None:
        """Where the caller writes its signal ``name`` of ``plant`` (:attr:`signals`), None if not declared
        (Master.signals)."""
        return self.master.signal_slots.get((plant, name))

    def stepper(self):
        """What a driver calls for each base step (as :meth:`step`): on the compiled path, one C call over
        every plant, when the run allows it and has more than one plant (one plant: :meth:`step`'s own
        fast path is one C call too, :func:`cosim.stepper.unit_step`); else :meth:`step`. ``stepping`` and
        ``stepping_reason`` say which."""
        loop = self._driven_loop()
        return self.step if loop is None else loop.step

    def split_stepper(self):
        """:meth:`stepper` in its two parts, (advance, sample), as :meth:`advance` and :meth:`sample` split
        :meth:`step`: for a driver that updates its own state (and its :attr:`signals`) from a step's outputs
        before the observers record the step (a fleet's vehicles)."""
        loop = self._driven_loop()
        return (self.advance, self.sample) if loop is None else (loop.advance, loop.sample)

    def _driven_loop(self):
        """:meth:`stepper`'s compiled loop, or None (then :meth:`step`), with ``stepping`` set to say which."""
        mode = self.master.stepping
        why = "stepping = 'python' was asked for" if mode == "python" else stepper.refusal(self)
        if why is None and len(self.master.plants) < 2 and mode != "compiled":
            why = "one plant: the Python step's own fast path"
        if why is not None and mode == "compiled":
            raise ScenarioError(f"the compiled stepping path cannot run this: {why}")
        self.stepping, self.stepping_reason = ("python", why) if why else ("compiled", None)
        return None if why else stepper.CompiledLoop(self)

    def tight_loop(self) -> bool:
        """Run to the end in a loop specialised for the fast path (one plant with nothing to exchange);
        False if the session does not qualify (then step() it). Same semantics as step()."""
        if self._fast is None or self.gathers:  # it hands the observers the plant's outputs as they are
            return False
        m = self.master
        step, h_ns = self._fast, m.step_ns
        h_s = h_ns / 1e9
        later, observers, rec = self.later, self.observers, self.rec
        n_ev = len(later)
        next_ev = later[self.ev_i].time_ns if self.ev_i < n_ev else None
        k0 = m.start_ns
        try:
            for k in range(self.k, m.whole_steps):  # a shorter last step goes by step() below
                t_ns = k0 + k * h_ns
                if next_ev is not None and next_ev <= t_ns:
                    self._apply_events(t_ns)
                    next_ev = later[self.ev_i].time_ns if self.ev_i < n_ev else None
                self.t_ns = t_ns
                step(t_ns / 1e9, h_s)
                self.k = k + 1
                for o in observers:
                    o.sample(t_ns + h_ns, rec)
        except Terminated as e:
            self.k = k + 1
            self.t_ns = self._terminated(e, t_ns)
            if e.recorded:
                for o in observers:
                    o.sample(self.t_ns, rec)
            return True
        self.t_ns = k0 + self.k * h_ns
        if not self.done:
            self.step()
        return True

    def finish(self, complete: bool, error: FmulinkError | None = None) -> RunResult:
        """Tell the observers the run ended (``complete`` or not) and return its result."""
        for o in self.started:
            o.finish(complete)
        self.started = []
        for loop in self.loops:
            loop.close()
        return RunResult(self.k, self.t_ns, complete, _time.perf_counter() - self.wall0, error, self.ended_by,
                         self.stepping, self.stepping_reason, [loop.summary() for loop in self.loops] or None)
