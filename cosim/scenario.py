"""Scenarios: TOML files read into frozen, validated dataclasses.

A scenario names its plants (a built-in plant name such as ``uav`` or an FMU path, relative to the
scenario file), their start values, the connections between them, timed events and what to record
and plot. Every key is checked: an unknown key, a wrong type or a bad value is a
:class:`ScenarioError` naming the file, the key and what was expected. Whether the variables a
scenario names exist in its FMUs is checked when the run is set up (:func:`cosim.run.check`).

Layout (every table but ``[plants.*]`` is optional)::

    name = "default"                  # default: the file's stem
    description = "..."

    [simulation]
    start_time = 0.0                  # s
    stop_time = 30.0                  # s
    step = 0.01                       # base communication step, s (an integer number of ns)
    seed = 1                          # plant i (in file order) gets seed + i in its `seed` parameter
    plant = "uav"                     # the plant `--plant FMU` replaces (default: the only plant)
    algorithm = "jacobi"              # step order: jacobi | gauss-seidel (cosim.ordering)
    loops = "iterate"                 # algebraic loops: refuse | iterate (cosim.loops); default: refused
                                      # under gauss-seidel, delayed under jacobi
    loop_tolerance = 1e-10            # iterate: the fixed point's relative residual
    loop_iterations = 100             # iterate: tries per step

    [plants.uav]
    fmu = "uav"                       # built-in plant, or path to an .fmu
    interface = "auto"                # auto | cs | me
    every = 1                         # steps every N base steps
    solver = "rk4"                    # model exchange: euler | rk4 | cvode (cosim.integrators)
    substeps = 1                      # euler, rk4: solver steps per communication step
    rtol = 1e-5                       # cvode: relative tolerance (default: the FMU's, else 1e-5)
    atol = 1e-8                       # cvode: absolute tolerance (default: the states' nominals * rtol)
    max_step = 0.1                    # cvode: largest internal step, s (default: (stop - start) / 50)
    start_values = { tau_v = 0.5 }    # parameters and inputs at the start

    [[connections]]
    from = "a.y"                      # output of plant a
    to = "b.u"                        # input of plant b (one step of delay, see cosim.master)

    [[events]]
    time = 5.0
    set = "uav.v_cmd"
    value = 1.0

    [[expect]]                        # the run's own verdict (cosim.verdicts.expect)
    value = "px"
    max = 10.0

    [output]
    record = ["uav.px"]               # default: every output of every plant
    plot = ["uav.px"]                 # default: the first 8 recorded columns
    track = ["x", "y", "z"]           # recorded north, east[, down]: a path (and altitude) panel beside them

    include = ["tuned.toml"]          # top-level key: files (relative to this one, or shipped names) whose tables are
                                      # read first; this file's own tables replace theirs

Sections. The tables of the layers above the co-simulation core are parsed by those layers, each
by a :class:`Section` handed to :func:`load` / :func:`parse`: ``[estimator]``
(:mod:`estimators.registry`), ``[vehicle]`` and ``[stack]`` (:mod:`bridge.vehicle.spec`,
:mod:`bridge.stack.spec`); :func:`bridge.scenario.load` reads a file with all of them. A scenario
keeps each parsed value (``scenario.section("vehicle")``) and the table as written, which
:meth:`Scenario.to_toml_dict` writes back.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Mapping, Protocol, Sequence

from base.clock import to_ns
from base.errors import ScenarioError
from base.tables import TableReader, split_ref, type_name

from cosim.verdicts import expect as expectations
from cosim import variation
from cosim.master import STEPPINGS, Connection, Event
from cosim.ordering import ALGORITHMS, LOOPS
from cosim.integrators import SOLVERS
from cosim.plant import INTERFACES

Value = float | int | bool
LINK_TRANSPORTS = ("inproc", "loopback", "udp", "tcp")  # the plant as a MAVLink vehicle (bridge.sitl)
TRANSPORTS = ("direct",) + LINK_TRANSPORTS  # direct: the master alone, no MAVLink


@dataclass(frozen=True)
class PlantSpec:
    name: str
    fmu: str  # as written: a built-in plant name or a path
    base_dir: Path  # where a relative path is resolved
    interface: str = "auto"
    every: int = 1
    solver: str = "rk4"
    substeps: int = 1
    start_values: Mapping[str, Value] = field(default_factory=dict)
    rtol: float | None = None  # cvode's settings (cosim.integrators.Settings)
    atol: float | None = None
    max_step: float | None = None


@dataclass(frozen=True)
class Simulation:
    start_ns: int = 0
    stop_ns: int = 1_000_000_000
    step_ns: int = 10_000_000
    seed: int | None = None  # None: every plant keeps its FMU's default seed
    plant: str | None = None
    transport: str = "direct"  # direct (no MAVLink) | inproc | loopback | udp | tcp
    isolate: bool = False  # each plant's FMU in a child process (cosim.isolated): a crash ends the run cleanly
    run_timeout_s: float | None = None  # wall seconds before an isolated run is stopped (a hung FMU)
    stepping: str = "auto"  # the master's loop: auto (compiled when the run allows it) | compiled | python
    algorithm: str = "jacobi"  # the step order (cosim.ordering): jacobi | gauss-seidel
    loops: str | None = None  # algebraic loops: refuse | iterate (None: refused under gauss-seidel, delayed under jacobi)
    loop_tolerance: float = 1e-10  # iterate: residual of the fixed point, relative to 1 + |value|
    loop_iterations: int = 100  # iterate: tries per step
    last_step: bool = False  # stop - start need not be whole steps: a shorter last step (cosim.master.Master)


class Section(Protocol):
    """A scenario table owned by a layer above the core: ``name`` is the table's key; ``parse`` turns
    it into that layer's value, given the scenario's core and the sections parsed before it."""

    name: str

    def parse(self, table: Mapping[str, Any], source: str, core: "Scenario", parsed: Mapping[str, Any]) -> Any: ...

    # optional: moments(value) -> (the event names moments may name, the mission's waypoint count or None)


@dataclass(frozen=True)
class Scenario:
    name: str
    source: str  # file path or "<embedded default>"
    description: str
    simulation: Simulation
    plants: tuple[PlantSpec, ...]
    connections: tuple[Connection, ...] = ()
    events: tuple[Event, ...] = ()
    record: tuple[tuple[str, str], ...] | None = None
    plot: tuple[str, ...] | None = None
    track: tuple[str, ...] | None = None  # plotted as a north-east path (and altitude): (north, east[, down])
    expect: tuple[expectations.Expectation, ...] = ()  # [[expect]]: the run's own checks (cosim.verdicts.expect)
    expect_tables: tuple[Mapping[str, Any], ...] = ()  # the [[expect]] entries as written
    sections: Mapping[str, Any] = field(default_factory=dict)  # name -> the value its Section parsed
    tables: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)  # name -> the table as written
    drawn: Mapping[str, Any] = field(default_factory=dict)  # key -> the value drawn for this seed (variation)
    origin: Any = None  # (raw, base_dir, sections, edits): how to draw again for another seed (variation only)
    tracks: tuple[tuple[str, ...], ...] | None = None  # several paths (a fleet's vehicles); None: ``track`` alone
    written: Any = None  # the scenario a run writes as its scenario.toml, when a driver expanded this one (a fleet)

    def section(self, name: str) -> Any:
        """The parsed ``[name]`` table (``vehicle``, ``stack``, ``estimator``), or None if absent."""
        return self.sections.get(name)

    def plant_named(self, name: str, key: str) -> PlantSpec:
        """The plant ``name``, which the scenario key ``key`` names (an error naming both if none)."""
        for p in self.plants:
            if p.name == name:
                return p
        raise ScenarioError(f"{self.source}: {key}: no plant {name!r} (plants: {', '.join(p.name for p in self.plants)})")

    def with_section(self, name: str, value: Any) -> "Scenario":
        return self._edited("with_section", name, value)._set_section(name, value)

    def _set_section(self, name: str, value: Any) -> "Scenario":
        return replace(self, sections={**self.sections, name: value})

    def _edited(self, method: str, *args, **kwargs) -> "Scenario":
        """Record an edit, to be replayed when a scenario with variation is drawn for another seed."""
        if self.origin is None:
            return self
        raw, base_dir, sections, edits = self.origin
        return replace(self, origin=(raw, base_dir, sections, edits + ((method, args, kwargs),)))

    @property
    def main_plant(self) -> PlantSpec:
        name = self.simulation.plant or self.plants[0].name
        return next(p for p in self.plants if p.name == name)

    def replace_plant(self, fmu: str, base_dir: Path) -> "Scenario":
        """The same scenario with the main plant's FMU swapped (``--plant``)."""
        return self._edited("replace_plant", fmu, base_dir)._replace_plant(fmu, base_dir)

    def _replace_plant(self, fmu: str, base_dir: Path) -> "Scenario":
        main = self.main_plant
        plants = tuple(replace(p, fmu=fmu, base_dir=base_dir) if p is main else p for p in self.plants)
        return replace(self, plants=plants)

    def with_simulation(self, **changes) -> "Scenario":
        """The scenario with ``[simulation]`` values changed; a new ``seed`` of a scenario with variation
        draws its values again for that seed (the edits made since it was read replayed)."""
        if "seed" in changes and self.origin is not None and changes["seed"] != self.simulation.seed:
            raw, base_dir, sections, edits = self.origin
            again = parse(raw, self.source, base_dir, self.name, sections, seed=changes["seed"])
            for method, args, kwargs in edits:
                again = getattr(again, method)(*args, **kwargs)
            return again.with_simulation(**{k: v for k, v in changes.items() if k != "seed"})
        kept = {k: v for k, v in changes.items() if k != "seed"}  # a seed is drawn for, never replayed as an edit
        return (self._edited("with_simulation", **kept) if kept else self)._with_simulation(**changes)

    def _with_simulation(self, **changes) -> "Scenario":
        return replace(self, simulation=replace(self.simulation, **changes))

    def to_toml_dict(self) -> dict[str, Any]:
        """The resolved scenario, as a TOML-writable dict (times in seconds)."""
        if self.written is not None:
            return self.written.to_toml_dict()
        s = self.simulation
        out: dict[str, Any] = {"name": self.name}
        if self.description:
            out["description"] = self.description
        out["simulation"] = {"start_time": s.start_ns / 1e9, "stop_time": s.stop_ns / 1e9, "step": s.step_ns / 1e9,
                             "plant": self.main_plant.name}
        if s.seed is not None:
            out["simulation"]["seed"] = s.seed
        out["plants"] = {}
        for p in self.plants:
            fmu = p.fmu if _is_builtin(p.fmu) else str((p.base_dir / p.fmu).resolve())
            d: dict[str, Any] = {"fmu": fmu, "interface": p.interface, "every": p.every, "solver": p.solver,
                                 "substeps": p.substeps}
            d.update({k: getattr(p, k) for k in ("rtol", "atol", "max_step") if getattr(p, k) is not None})
            if p.start_values:
                d["start_values"] = dict(p.start_values)
            out["plants"][p.name] = d
        if self.connections:
            out["connections"] = [{"from": f"{c.src}.{c.src_var}", "to": f"{c.dst}.{c.dst_var}"}
                                  | ({"factor": c.factor, "offset": c.offset} if c.converts else {})
                                  for c in self.connections]
        reached = [e for e in self.events if s.start_ns <= e.time_ns <= s.stop_ns]  # as run (--stop-time)
        if reached:
            out["events"] = [{"time": e.time_ns / 1e9, "set": f"{e.plant}.{e.variable}", "value": e.value}
                             for e in reached]
        if s.transport != "direct":
            out["simulation"]["transport"] = s.transport
        if s.isolate:
            out["simulation"]["isolate"] = True
        if s.run_timeout_s is not None:
            out["simulation"]["run_timeout"] = s.run_timeout_s
        if s.stepping != "auto":
            out["simulation"]["stepping"] = s.stepping
        defaults = Simulation()
        for key in ("algorithm", "loops", "loop_tolerance", "loop_iterations", "last_step"):
            if getattr(s, key) != getattr(defaults, key):
                out["simulation"][key] = getattr(s, key)
        for name, table in self.tables.items():
            out[name] = dict(table)
        if self.expect_tables:
            out["expect"] = [dict(t) for t in self.expect_tables]
        output = {}
        if self.record is not None:
            output["record"] = [f"{p}.{v}" for p, v in self.record]
        if self.plot is not None:
            output["plot"] = list(self.plot)
        if self.track is not None:
            output["track"] = list(self.track)
        if output:
            out["output"] = output
        return out


def _is_builtin(fmu: str) -> bool:
    import fmus

    return fmu in fmus.PLANTS


CORE_KEYS = {"name", "description", "simulation", "plants", "connections", "events", "output", "include", "expect"}


def parse(raw: Mapping[str, Any], source: str, base_dir: Path, name: str, sections: Sequence[Section] = (),
          seed: int | None = None) -> Scenario:
    """Build a :class:`Scenario` from parsed TOML ``raw``; ``source`` names it in errors. Tables other
    than the core's are parsed by ``sections`` (a table no section claims is an unknown key). Values
    written as distributions are drawn for ``seed`` (default: the file's ``simulation.seed``)."""
    original = raw
    raw, drawn = variation.draw(raw, source, seed)
    top = TableReader(source, raw, "", CORE_KEYS | {sec.name for sec in sections})
    name = top.get("name", (str,), "a string", name)
    description = top.get("description", (str,), "a string", "")
    sr = TableReader(source, top.get("simulation", (dict,), "a table", {}), "simulation",
                     {"start_time", "stop_time", "step", "seed", "plant", "transport", "isolate", "run_timeout",
                      "stepping", "algorithm", "loops", "loop_tolerance", "loop_iterations", "last_step"})
    simulation = _simulation(sr)
    plants = _plants(top, base_dir)
    names = [p.name for p in plants]
    main = simulation.plant
    if main is None and len(plants) > 1:
        raise sr.error("plant", f"required with several plants: which of {', '.join(names)} does --plant replace?")
    if main is not None and main not in names:
        raise sr.error("plant", f"no plant {main!r} (plants: {', '.join(names)})")

    def plant_of(key: str, plant: str) -> str:
        if plant not in names:
            raise ScenarioError(f"{source}: {key}: no plant {plant!r} (plants: {', '.join(names)})")
        return plant

    connections, events = _connections(top, plant_of), _events(top, plant_of)
    for i, e in enumerate(events):  # an event the run never reaches is a mistake, not a silent no-op
        if not simulation.start_ns <= e.time_ns <= simulation.stop_ns:
            raise ScenarioError(f"{source}: events[{i}].time: {e.time_ns / 1e9:g} s is outside the run "
                                f"[{simulation.start_ns / 1e9:g}, {simulation.stop_ns / 1e9:g}] s")
    record, plot, track = _output(top, plant_of)
    expect_raw = top.get("expect", (list,), "an array of tables ([[expect]])", [])
    expect = expectations.parse(expect_raw, source)
    core = Scenario(name, source, description, simulation, plants, connections, events, record, plot, track,
                    expect, tuple(expect_raw))
    parsed: dict[str, Any] = {}
    tables = {}
    for sec in sections:  # in the order given: a section sees those before it (and may refine them)
        table = top.get(sec.name, (dict,), "a table", None)
        if table is not None:
            parsed[sec.name] = sec.parse(table, source, core, parsed)
            tables[sec.name] = table
    _check_moments(core, sections, parsed, source)
    out = replace(core, sections=parsed, tables=tables, drawn=drawn)
    if drawn:
        out = replace(out, origin=(original, base_dir, tuple(sections), ()))
        if seed is not None:
            out = replace(out, simulation=replace(out.simulation, seed=seed))
    return out


def _check_moments(core: Scenario, sections, parsed: Mapping[str, Any], source: str) -> None:
    """Every expectation window timed by the flight names a flight event, or an event a section defines (its
    ``moments(value) -> (names, waypoints)``: the [stack]'s named events and its mission's length)."""
    from cosim.verdicts.moments import check_names

    named, waypoints = [], None
    for sec in sections:
        if sec.name in parsed and hasattr(sec, "moments"):
            names, n = sec.moments(parsed[sec.name])
            named += names
            waypoints = n if n is not None else waypoints
    check_names([(m, f"{source}: {e.key}.{k}") for e in core.expect for k, m in e.moments()], named, waypoints)


def _simulation(sr: TableReader) -> Simulation:
    """``[simulation]`` (the main plant's name is checked against the plants by the caller)."""
    start = sr.time("start_time", 0)
    stop = sr.time("stop_time", None, required=True)
    step = sr.time("step", None, required=True)
    if step <= 0:
        raise sr.error("step", f"must be positive, got {sr.table['step']!r}")
    if stop < start:
        raise sr.error("stop_time", f"{sr.table['stop_time']!r} is before start_time {start / 1e9!r}")
    seed = sr.get("seed", (int,), "an integer", None)
    main = sr.get("plant", (str,), "a plant name", None)
    transport = sr.get("transport", (str,), "a transport name", "direct")
    if transport not in TRANSPORTS:
        raise sr.error("transport", f"expected one of {', '.join(TRANSPORTS)}, got {transport!r}")
    isolate = sr.get("isolate", (bool,), "true or false", False)
    timeout = sr.get("run_timeout", (int, float), "a number of seconds", None)
    if timeout is not None and not timeout > 0:
        raise sr.error("run_timeout", f"must be positive, got {timeout!r}")
    stepping = sr.get("stepping", (str,), "a stepping name", "auto")
    if stepping not in STEPPINGS:
        raise sr.error("stepping", f"expected one of {', '.join(STEPPINGS)}, got {stepping!r}")
    algorithm = sr.get("algorithm", (str,), "jacobi or gauss-seidel", "jacobi")
    if algorithm not in ALGORITHMS:
        raise sr.error("algorithm", f"expected one of {', '.join(ALGORITHMS)}, got {algorithm!r}")
    loops = sr.get("loops", (str,), "refuse or iterate", None)
    if loops is not None and loops not in LOOPS:
        raise sr.error("loops", f"expected one of {', '.join(LOOPS)}, got {loops!r}")
    tolerance = sr.get("loop_tolerance", (int, float), "a positive number", 1e-10)
    if not (math.isfinite(tolerance) and tolerance > 0):
        raise sr.error("loop_tolerance", f"expected a positive number, got {tolerance!r}")
    iterations = sr.get("loop_iterations", (int,), "a positive integer", 100)
    if iterations < 1:
        raise sr.error("loop_iterations", f"expected a positive integer, got {iterations}")
    last_step = sr.get("last_step", (bool,), "true or false", False)
    return Simulation(start, stop, step, seed, main, transport, isolate or timeout is not None,
                      float(timeout) if timeout is not None else None, stepping, algorithm, loops, float(tolerance),
                      iterations, last_step)


def _plants(top: TableReader, base_dir: Path) -> tuple[PlantSpec, ...]:
    """``[plants.NAME]``, in file order."""
    plants_raw = top.get("plants", (dict,), "a table of plants", None, required=True)
    if not plants_raw:
        raise top.error("plants", "at least one plant is needed")
    plants = []
    for pname, praw in plants_raw.items():
        if not pname.isidentifier():
            raise top.error(f"plants.{pname}", "a plant name must be an identifier (letters, digits, _)")
        pr = TableReader(top.source, praw, f"plants.{pname}",
                         {"fmu", "interface", "every", "solver", "substeps", "start_values", "rtol", "atol", "max_step"})
        fmu = pr.get("fmu", (str,), "a built-in plant name or an FMU path", None, required=True)
        interface = pr.get("interface", (str,), "auto, cs or me", "auto")
        if interface not in INTERFACES:
            raise pr.error("interface", f"expected one of {', '.join(INTERFACES)}, got {interface!r}")
        every = pr.get("every", (int,), "a positive integer", 1)
        if every < 1:
            raise pr.error("every", f"expected a positive integer, got {every}")
        solver = pr.get("solver", (str,), ", ".join(SOLVERS), "rk4")
        if solver not in SOLVERS:
            raise pr.error("solver", f"expected one of {', '.join(SOLVERS)}, got {solver!r}")
        substeps = pr.get("substeps", (int,), "a positive integer", 1)
        if substeps < 1:
            raise pr.error("substeps", f"expected a positive integer, got {substeps}")
        tolerances = {}
        for key in ("rtol", "atol", "max_step"):
            value = pr.get(key, (int, float), "a positive number", None)
            if value is not None and not (math.isfinite(value) and value > 0):
                raise pr.error(key, f"expected a positive number, got {value!r}")
            if value is not None and solver != "cvode":
                raise pr.error(key, f"a setting of solver = \"cvode\", not of {solver!r}")
            tolerances[key] = None if value is None else float(value)
        if solver == "cvode" and "substeps" in praw:
            raise pr.error("substeps", "a setting of the fixed-step solvers (euler, rk4), not of cvode")
        sv = pr.get("start_values", (dict,), "a table of variable = value", {})
        for k, v in sv.items():
            if not isinstance(v, (int, float, bool)) or (isinstance(v, float) and not math.isfinite(v)):
                raise pr.error(f"start_values.{k}", f"expected a finite number or boolean, got {type_name(v)} {v!r}")
        plants.append(PlantSpec(pname, fmu, base_dir, interface, every, solver, substeps, dict(sv), **tolerances))
    return tuple(plants)


def _connections(top: TableReader, plant_of) -> tuple[Connection, ...]:
    """``[[connections]]``: ``from = "a.y"``, ``to = "b.u"``, optionally ``factor`` and ``offset`` (the input
    is ``factor * output + offset``: a unit conversion)."""
    connections = []
    for i, craw in enumerate(top.get("connections", (list,), "an array of tables", [])):
        cr = TableReader(top.source, craw, f"connections[{i}]", {"from", "to", "factor", "offset"})
        s, sv = cr.ref("from")
        d, dv = cr.ref("to")
        affine = []
        for key, default in (("factor", 1.0), ("offset", 0.0)):
            x = cr.get(key, (int, float), "a finite number", default)
            if not math.isfinite(x):
                raise cr.error(key, f"expected a finite number, got {x!r}")
            affine.append(float(x))
        connections.append(Connection(plant_of(cr.key("from"), s), sv, plant_of(cr.key("to"), d), dv, *affine))
    return tuple(connections)


def _events(top: TableReader, plant_of) -> tuple[Event, ...]:
    """``[[events]]``: ``time``, ``set = "plant.variable"``, ``value``."""
    events = []
    for i, eraw in enumerate(top.get("events", (list,), "an array of tables", [])):
        er = TableReader(top.source, eraw, f"events[{i}]", {"time", "set", "value"})
        t = er.time("time", required=True)
        p, v = er.ref("set")
        plant_of(er.key("set"), p)
        value = er.get("value", (int, float, bool), "a number or boolean", None, required=True)
        if isinstance(value, float) and not math.isfinite(value):
            raise er.error("value", f"must be finite, got {value!r}")
        events.append(Event(t, p, v, value))
    return tuple(events)


def _output(top: TableReader, plant_of):
    """``[output]``: (record, plot, track), each None when not given."""
    out_raw = top.get("output", (dict,), "a table", {})
    orr = TableReader(top.source, out_raw, "output", {"record", "plot", "track"})
    record = None
    if "record" in out_raw:
        rec = orr.get("record", (list,), 'an array of "plant.variable"')
        record = []
        for i, r in enumerate(rec):
            p, v = split_ref(r, top.source, f"output.record[{i}]")
            record.append((plant_of(f"output.record[{i}]", p), v))
        record = tuple(record)
    plot = None
    if "plot" in out_raw:
        pl = orr.get("plot", (list,), "an array of strings")
        if not all(isinstance(x, str) for x in pl):
            raise orr.error("plot", "expected an array of strings")
        plot = tuple(pl)
    track = None
    if "track" in out_raw:
        tr = orr.get("track", (list,), 'recorded columns ["north", "east"] or ["north", "east", "down"]')
        if len(tr) not in (2, 3) or not all(isinstance(x, str) for x in tr):
            raise orr.error("track", f'expected recorded columns ["north", "east"] (a plane) or ["north", "east", '
                            f'"down"], got {tr!r}')
        track = tuple(tr)
    return record, plot, track


def _read_toml(p: Path, what: str) -> dict:
    try:
        with p.open("rb") as f:
            return tomllib.load(f)
    except tomllib.TOMLDecodeError as e:
        raise ScenarioError(f"{p}: malformed TOML: {e}") from None
    except (OSError, UnicodeDecodeError) as e:
        raise ScenarioError(f"{p}: cannot read {what}: {e}") from None


def _with_includes(raw: dict, p: Path) -> dict:
    """``include = [...]``: each file's top-level tables first, then this file's (which win); a name without a
    suffix that is no file beside this one is a shipped scenario (``include = ["default"]``)."""
    inc = raw.get("include")
    if inc is None:
        return raw
    if not isinstance(inc, list) or not all(isinstance(x, str) for x in inc):
        raise ScenarioError(f"{p}: include: expected an array of file paths, got {type_name(inc)} {inc!r}")
    merged: dict = {}
    for rel in inc:
        q = (p.resolve().parent / rel)
        if not q.is_file() and Path(rel).suffix == "" and builtin_path(rel) is not None:
            q = builtin_path(rel)
        if not q.is_file():
            raise ScenarioError(f"{p}: include: no such file {rel!r} (looked for {q}, and no shipped scenario "
                                f"is named so)")
        part = _read_toml(q, "the included file")
        if "include" in part:
            raise ScenarioError(f"{q}: include: an included file cannot include others")
        merged.update(part)
    merged.update({k: v for k, v in raw.items() if k != "include"})
    return merged


def read(path: str | Path) -> tuple[dict, Path]:
    """A scenario file's tables as written, its includes merged, and the file; a name without a path
    (``default``) is looked up in the shipped scenarios."""
    p = Path(path)
    if not p.exists() and p.suffix == "" and not p.is_absolute():  # a shipped name: default, flight_tests/gps_loss
        shipped = builtin_path(str(path))
        if shipped is not None:
            p = shipped
    if not p.is_file():
        raise ScenarioError(f"{path}: no such scenario file")
    return _with_includes(_read_toml(p, "the scenario"), p), p


def load(path: str | Path, sections: Sequence[Section] = ()) -> Scenario:
    """Read a scenario file (:func:`read`). ``sections`` parse the tables of the layers above (see the module
    doc)."""
    raw, p = read(path)
    return parse(raw, str(p), p.resolve().parent, p.stem, sections)


def builtin_path(name: str) -> Path | None:
    """The shipped scenario ``name`` (``scenarios/NAME.toml`` in the installed package, ``NAME`` may name
    a subfolder: ``flight_tests/gps_loss``), if any."""
    import scenarios

    if ".." in Path(name).parts:
        return None
    p = Path(scenarios.__file__).parent / f"{name}.toml"
    return p if p.is_file() else None


def default(sections: Sequence[Section] = ()) -> Scenario:
    """The embedded default scenario (``scenarios/default.toml``)."""
    p = builtin_path("default")
    assert p is not None, "scenarios/default.toml is part of the package"
    return load(p, sections)


def single_fmu(plant: PlantSpec, experiment: tuple[float, float, float], name: str,
               variable_step: bool = False) -> Scenario:
    """One FMU alone over ``experiment`` (start, stop, step), every output recorded (``fmulink run --plant X.fmu``).
    As FMPy ends such a run: with a shorter last step to the stop time when the FMU can take one
    (``variable_step``: model exchange, or co-simulation with canHandleVariableCommunicationStepSize), else at
    the last whole step."""
    start_ns, stop_ns, step_ns = to_ns(experiment[0], "start_time"), to_ns(experiment[1], "stop_time"), to_ns(
        experiment[2], "step")
    if step_ns > 0 and stop_ns > start_ns and not variable_step:
        stop_ns = start_ns + (stop_ns - start_ns) // step_ns * step_ns
    sim = Simulation(start_ns, stop_ns, step_ns, None, "plant", last_step=variable_step)
    return Scenario(name, "<--plant without a scenario>", f"{plant.fmu} over its default experiment", sim, (plant,))


def toml_text(raw: dict[str, Any]) -> str:
    """A scenario's tables (``Scenario.to_toml_dict``, edited or not) as TOML text; keys whose value is None
    (not set) left out, at any depth."""
    import tomli_w

    def clean(d):
        if isinstance(d, dict):
            return {k: clean(v) for k, v in d.items() if v is not None}
        if isinstance(d, list):
            return [clean(v) for v in d]
        return d

    return tomli_w.dumps(clean(raw))
