"""Scenarios: TOML files read into frozen, validated dataclasses.

A scenario names its plants (a built-in plant name such as ``uav`` or an FMU path, relative to the
scenario file), their start values, the connections between them, timed events and what to record
and plot. Every key is checked: an unknown key, a wrong type or a bad value is a
:class:`ScenarioError` naming the file, the key and what was expected. Whether the variables a
scenario names exist in its FMUs is checked when the run is set up (:func:`bridge.run.setup`).

Layout (every table but ``[plants.*]`` is optional)::

    name = "default"                  # default: the file's stem
    description = "..."

    [simulation]
    start_time = 0.0                  # s
    stop_time = 30.0                  # s
    step = 0.01                       # base communication step, s (an integer number of ns)
    seed = 1                          # plant i (in file order) gets seed + i in its `seed` parameter
    plant = "uav"                     # the plant `--plant FMU` replaces (default: the only plant)

    [plants.uav]
    fmu = "uav"                       # built-in plant, or path to an .fmu
    interface = "auto"                # auto | cs | me
    every = 1                         # steps every N base steps
    solver = "rk4"                    # model exchange: euler | rk4
    substeps = 1                      # model exchange: solver steps per communication step
    start_values = { tau_v = 0.5 }    # parameters and inputs at the start

    [[connections]]
    from = "a.y"                      # output of plant a
    to = "b.u"                        # input of plant b (one step of delay, see bridge.master)

    [[events]]
    time = 5.0
    set = "uav.v_cmd"
    value = 1.0

    [output]
    record = ["uav.px"]               # default: every output of every plant
    plot = ["uav.px"]                 # default: the first 8 recorded columns

    [estimator]                       # the stack's filter (see bridge.stack); `fmulink tune` writes one
    filter = "ekf"                    # ekf | ukf | ckf | srckf | ackf
    model = "two_link"                # estimators.registry (default: the main plant's built-in name)
    q = [1e-8, 1e-3, 1e-8, 1e-3]      # diagonal of Q, one entry per filter state
    r = [1e-5, 1e-5]                  # diagonal of R, one entry per measurement

    include = ["tuned.toml"]          # top-level key: files (relative to this one) whose tables are
                                      # read first; this file's own tables replace theirs

``[vehicle]`` and ``[stack]`` are described in :mod:`bridge.vehicle` and :mod:`bridge.stack`.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Mapping

from .clock import to_ns
from .errors import EstimatorError, ScenarioError

Value = float | int | bool
INTERFACES = ("auto", "cs", "me")
TRANSPORTS = ("direct", "inproc", "loopback", "udp", "tcp")
SOLVERS = ("euler", "rk4")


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


@dataclass(frozen=True)
class ConnectionSpec:
    src: str
    src_var: str
    dst: str
    dst_var: str


@dataclass(frozen=True)
class EventSpec:
    time_ns: int
    plant: str
    variable: str
    value: Value


@dataclass(frozen=True)
class Simulation:
    start_ns: int = 0
    stop_ns: int = 1_000_000_000
    step_ns: int = 10_000_000
    seed: int | None = None  # None: every plant keeps its FMU's default seed
    plant: str | None = None
    transport: str = "direct"  # direct (no MAVLink) | inproc | loopback | udp | tcp


@dataclass(frozen=True)
class EstimatorSpec:
    """The ``[estimator]`` table: which filter the stack runs and the diagonals of its Q and R."""

    filter: str = "ekf"
    q: tuple[float, ...] = ()
    r: tuple[float, ...] = ()
    model: str = ""  # a model of estimators.registry; default: the main plant's built-in name


@dataclass(frozen=True)
class Scenario:
    name: str
    source: str  # file path or "<embedded default>"
    description: str
    simulation: Simulation
    plants: tuple[PlantSpec, ...]
    connections: tuple[ConnectionSpec, ...] = ()
    events: tuple[EventSpec, ...] = ()
    record: tuple[tuple[str, str], ...] | None = None
    plot: tuple[str, ...] | None = None
    vehicle: Any = None  # bridge.vehicle.VehicleSpec: the plant as a MAVLink vehicle
    stack: Any = None  # bridge.stack.StackSpec: the controller stack on the other side of MAVLink
    vehicle_raw: Mapping[str, Any] | None = None
    stack_raw: Mapping[str, Any] | None = None
    estimator: EstimatorSpec | None = None

    @property
    def main_plant(self) -> PlantSpec:
        name = self.simulation.plant or self.plants[0].name
        return next(p for p in self.plants if p.name == name)

    def replace_plant(self, fmu: str, base_dir: Path) -> "Scenario":
        """The same scenario with the main plant's FMU swapped (``--plant``)."""
        main = self.main_plant
        plants = tuple(replace(p, fmu=fmu, base_dir=base_dir) if p is main else p for p in self.plants)
        return replace(self, plants=plants)

    def with_simulation(self, **changes) -> "Scenario":
        return replace(self, simulation=replace(self.simulation, **changes))

    def to_toml_dict(self) -> dict[str, Any]:
        """The resolved scenario, as a TOML-writable dict (times in seconds)."""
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
            if p.start_values:
                d["start_values"] = dict(p.start_values)
            out["plants"][p.name] = d
        if self.connections:
            out["connections"] = [{"from": f"{c.src}.{c.src_var}", "to": f"{c.dst}.{c.dst_var}"}
                                  for c in self.connections]
        if self.events:
            out["events"] = [{"time": e.time_ns / 1e9, "set": f"{e.plant}.{e.variable}", "value": e.value}
                             for e in self.events]
        if s.transport != "direct":
            out["simulation"]["transport"] = s.transport
        if self.vehicle_raw is not None:
            out["vehicle"] = dict(self.vehicle_raw)
        if self.stack_raw is not None:
            out["stack"] = dict(self.stack_raw)
        if self.estimator is not None:
            out["estimator"] = {"filter": self.estimator.filter, "q": list(self.estimator.q),
                                "r": list(self.estimator.r)}
            if self.estimator.model:
                out["estimator"]["model"] = self.estimator.model
        output = {}
        if self.record is not None:
            output["record"] = [f"{p}.{v}" for p, v in self.record]
        if self.plot is not None:
            output["plot"] = list(self.plot)
        if output:
            out["output"] = output
        return out


def _is_builtin(fmu: str) -> bool:
    import fmus

    return fmu in fmus.PLANTS


class _Reader:
    """Typed access to one TOML table, with errors that name the file and the key."""

    def __init__(self, source: str, table: Mapping[str, Any], prefix: str, allowed: set[str]):
        self.source, self.table, self.prefix = source, table, prefix
        if not isinstance(table, Mapping):
            raise self.error("", f"expected a table, got {_tname(table)}")
        unknown = sorted(set(table) - allowed)
        if unknown:
            raise self.error(unknown[0], f"unknown key (expected one of: {', '.join(sorted(allowed))})")

    def key(self, k: str) -> str:
        return f"{self.prefix}.{k}" if self.prefix and k else (self.prefix or k)

    def error(self, k: str, msg: str) -> ScenarioError:
        return ScenarioError(f"{self.source}: {self.key(k)}: {msg}")

    def get(self, k: str, types: tuple[type, ...], what: str, default=None, required=False):
        if k not in self.table:
            if required:
                raise self.error(k, f"missing (expected {what})")
            return default
        v = self.table[k]
        if isinstance(v, bool) and bool not in types:
            raise self.error(k, f"expected {what}, got a boolean")
        if not isinstance(v, types):
            raise self.error(k, f"expected {what}, got {_tname(v)} {v!r}")
        return v

    def time(self, k: str, default: int | None = None, required=False) -> int | None:
        v = self.get(k, (int, float), "a time in seconds", None, required)
        if v is None:
            return default
        if not math.isfinite(v):
            raise self.error(k, f"must be finite, got {v!r}")
        return to_ns(v, self.key(k))

    def ref(self, k: str, required=True) -> tuple[str, str]:
        return _split_ref(self.get(k, (str,), '"plant.variable"', None, required), self.source, self.key(k))


def _split_ref(v, source: str, key: str) -> tuple[str, str]:
    if not isinstance(v, str):
        raise ScenarioError(f'{source}: {key}: expected "plant.variable", got {_tname(v)} {v!r}')
    plant, dot, var = v.partition(".")
    if not dot or not plant or not var:
        raise ScenarioError(f'{source}: {key}: expected "plant.variable", got {v!r}')
    return plant, var


def _tname(v) -> str:
    return {str: "a string", int: "an integer", float: "a number", bool: "a boolean", list: "an array",
            dict: "a table"}.get(type(v), type(v).__name__)


def parse(raw: Mapping[str, Any], source: str, base_dir: Path, name: str) -> Scenario:
    """Build a :class:`Scenario` from parsed TOML ``raw``; ``source`` names it in errors."""
    top = _Reader(source, raw, "", {"name", "description", "simulation", "plants", "connections", "events", "output",
                                    "vehicle", "stack", "estimator", "include"})
    name = top.get("name", (str,), "a string", name)
    description = top.get("description", (str,), "a string", "")

    sim_raw = top.get("simulation", (dict,), "a table", {})
    sr = _Reader(source, sim_raw, "simulation", {"start_time", "stop_time", "step", "seed", "plant", "transport"})
    start = sr.time("start_time", 0)
    stop = sr.time("stop_time", None, required=True)
    step = sr.time("step", None, required=True)
    if step <= 0:
        raise sr.error("step", f"must be positive, got {sim_raw['step']!r}")
    if stop < start:
        raise sr.error("stop_time", f"{sim_raw['stop_time']!r} is before start_time {start / 1e9!r}")
    seed = sr.get("seed", (int,), "an integer", None)
    main = sr.get("plant", (str,), "a plant name", None)
    transport = sr.get("transport", (str,), "a transport name", "direct")
    if transport not in TRANSPORTS:
        raise sr.error("transport", f"expected one of {', '.join(TRANSPORTS)}, got {transport!r}")

    plants_raw = top.get("plants", (dict,), "a table of plants", None, required=True)
    if not plants_raw:
        raise top.error("plants", "at least one plant is needed")
    plants = []
    for pname, praw in plants_raw.items():
        if not pname.isidentifier():
            raise top.error(f"plants.{pname}", "a plant name must be an identifier (letters, digits, _)")
        pr = _Reader(source, praw, f"plants.{pname}",
                     {"fmu", "interface", "every", "solver", "substeps", "start_values"})
        fmu = pr.get("fmu", (str,), "a built-in plant name or an FMU path", None, required=True)
        interface = pr.get("interface", (str,), "auto, cs or me", "auto")
        if interface not in INTERFACES:
            raise pr.error("interface", f"expected one of {', '.join(INTERFACES)}, got {interface!r}")
        every = pr.get("every", (int,), "a positive integer", 1)
        if every < 1:
            raise pr.error("every", f"expected a positive integer, got {every}")
        solver = pr.get("solver", (str,), "euler or rk4", "rk4")
        if solver not in SOLVERS:
            raise pr.error("solver", f"expected one of {', '.join(SOLVERS)}, got {solver!r}")
        substeps = pr.get("substeps", (int,), "a positive integer", 1)
        if substeps < 1:
            raise pr.error("substeps", f"expected a positive integer, got {substeps}")
        sv = pr.get("start_values", (dict,), "a table of variable = value", {})
        for k, v in sv.items():
            if not isinstance(v, (int, float, bool)) or (isinstance(v, float) and not math.isfinite(v)):
                raise pr.error(f"start_values.{k}", f"expected a finite number or boolean, got {_tname(v)} {v!r}")
        plants.append(PlantSpec(pname, fmu, base_dir, interface, every, solver, substeps, dict(sv)))
    names = [p.name for p in plants]
    if main is None and len(plants) > 1:
        raise sr.error("plant", f"required with several plants: which of {', '.join(names)} does --plant replace?")
    if main is not None and main not in names:
        raise sr.error("plant", f"no plant {main!r} (plants: {', '.join(names)})")

    def check_plant(key: str, plant: str) -> None:
        if plant not in names:
            raise ScenarioError(f"{source}: {key}: no plant {plant!r} (plants: {', '.join(names)})")

    connections = []
    for i, craw in enumerate(top.get("connections", (list,), "an array of tables", [])):
        cr = _Reader(source, craw, f"connections[{i}]", {"from", "to"})
        s, sv_ = cr.ref("from")
        d, dv = cr.ref("to")
        check_plant(cr.key("from"), s)
        check_plant(cr.key("to"), d)
        connections.append(ConnectionSpec(s, sv_, d, dv))

    events = []
    for i, eraw in enumerate(top.get("events", (list,), "an array of tables", [])):
        er = _Reader(source, eraw, f"events[{i}]", {"time", "set", "value"})
        t = er.time("time", required=True)
        p, v = er.ref("set")
        check_plant(er.key("set"), p)
        value = er.get("value", (int, float, bool), "a number or boolean", None, required=True)
        if isinstance(value, float) and not math.isfinite(value):
            raise er.error("value", f"must be finite, got {value!r}")
        events.append(EventSpec(t, p, v, value))

    out_raw = top.get("output", (dict,), "a table", {})
    orr = _Reader(source, out_raw, "output", {"record", "plot"})
    record = None
    if "record" in out_raw:
        rec = orr.get("record", (list,), 'an array of "plant.variable"')
        record = []
        for i, r in enumerate(rec):
            p, v = _split_ref(r, source, f"output.record[{i}]")
            check_plant(f"output.record[{i}]", p)
            record.append((p, v))
        record = tuple(record)
    plot = None
    if "plot" in out_raw:
        pl = orr.get("plot", (list,), "an array of strings")
        if not all(isinstance(x, str) for x in pl):
            raise orr.error("plot", "expected an array of strings")
        plot = tuple(pl)

    vehicle = stack = None
    vehicle_raw = top.get("vehicle", (dict,), "a table", None)
    stack_raw = top.get("stack", (dict,), "a table", None)
    if vehicle_raw is not None:
        from .vehicle import parse_vehicle

        vehicle = parse_vehicle(vehicle_raw, source)
        if vehicle.plant is not None and vehicle.plant not in names:
            raise ScenarioError(f"{source}: vehicle.plant: no plant {vehicle.plant!r} (plants: {', '.join(names)})")
    if stack_raw is not None:
        from .stack import parse_stack

        if vehicle is None:
            raise ScenarioError(f"{source}: stack: a stack needs a [vehicle] to talk to")
        stack = parse_stack(stack_raw, source)
    if transport != "direct" and stack is None:
        raise sr.error("transport", f"{transport!r} needs a [vehicle] and a [stack] table")
    estimator = None
    est_raw = top.get("estimator", (dict,), "a table", None)
    if est_raw is not None:
        from estimators.filters import FILTERS
        from estimators.registry import MODELS, entry

        er = _Reader(source, est_raw, "estimator", {"filter", "q", "r", "model"})
        filt = er.get("filter", (str,), "a filter name", "ekf")
        if filt not in FILTERS:
            raise er.error("filter", f"expected one of {', '.join(FILTERS)}, got {filt!r}")
        diag = {}
        for k in ("q", "r"):
            v = er.get(k, (list,), "an array of positive numbers", [])
            if not all(isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) and x > 0
                       for x in v):
                raise er.error(k, f"expected an array of finite positive numbers, got {v!r}")
            diag[k] = tuple(float(x) for x in v)
        model = er.get("model", (str,), "a model name", "")
        estimator = EstimatorSpec(filt, diag["q"], diag["r"], model)
        if stack is not None:
            main_fmu = plants[names.index(vehicle.plant or main or names[0])].fmu
            model = model or (main_fmu if main_fmu in MODELS else "")
            if not model:
                raise er.error("model", f"the stack's filter needs a model: one of {', '.join(MODELS)}")
            try:
                entry(model, estimator.q, estimator.r)
            except EstimatorError as e:
                raise ScenarioError(f"{source}: {e}") from None
            estimator = replace(estimator, model=model)
            stack = replace(stack, estimator=estimator)
    return Scenario(name, source, description, Simulation(start, stop, step, seed, main, transport), tuple(plants),
                    tuple(connections), tuple(events), record, plot, vehicle, stack, vehicle_raw, stack_raw, estimator)


def _read_toml(p: Path, what: str) -> dict:
    try:
        with p.open("rb") as f:
            return tomllib.load(f)
    except tomllib.TOMLDecodeError as e:
        raise ScenarioError(f"{p}: malformed TOML: {e}") from None
    except (OSError, UnicodeDecodeError) as e:
        raise ScenarioError(f"{p}: cannot read {what}: {e}") from None


def _with_includes(raw: dict, p: Path) -> dict:
    """``include = [...]``: each file's top-level tables first, then this file's (which win)."""
    inc = raw.get("include")
    if inc is None:
        return raw
    if not isinstance(inc, list) or not all(isinstance(x, str) for x in inc):
        raise ScenarioError(f"{p}: include: expected an array of file paths, got {_tname(inc)} {inc!r}")
    merged: dict = {}
    for rel in inc:
        q = (p.resolve().parent / rel)
        if not q.is_file():
            raise ScenarioError(f"{p}: include: no such file {rel!r} (looked for {q})")
        part = _read_toml(q, "the included file")
        if "include" in part:
            raise ScenarioError(f"{q}: include: an included file cannot include others")
        merged.update(part)
    merged.update({k: v for k, v in raw.items() if k != "include"})
    return merged


def load(path: str | Path) -> Scenario:
    """Read a scenario file; a name without a path (``default``) is looked up in the shipped scenarios."""
    p = Path(path)
    if not p.exists() and p.suffix == "" and p.parent == Path("."):
        shipped = builtin_path(str(path))
        if shipped is not None:
            p = shipped
    if not p.is_file():
        raise ScenarioError(f"{path}: no such scenario file")
    raw = _with_includes(_read_toml(p, "the scenario"), p)
    return parse(raw, str(p), p.resolve().parent, p.stem)


def builtin_path(name: str) -> Path | None:
    """The shipped scenario ``name`` (``scenarios/NAME.toml`` in the installed package), if any."""
    import scenarios

    p = Path(scenarios.__file__).parent / f"{name}.toml"
    return p if p.is_file() else None


def default() -> Scenario:
    """The embedded default scenario (``scenarios/default.toml``)."""
    p = builtin_path("default")
    assert p is not None, "scenarios/default.toml is part of the package"
    return load(p)


def single_fmu(fmu: str, base_dir: Path, experiment: tuple[float, float, float], name: str) -> Scenario:
    """One FMU alone over its default experiment, every output recorded (``fmulink run --plant X.fmu``)."""
    start, stop, step = experiment
    sim = Simulation(to_ns(start, "start_time"), to_ns(stop, "stop_time"), to_ns(step, "step"), None, "plant")
    return Scenario(name, "<--plant without a scenario>", f"{fmu} over its default experiment", sim,
                    (PlantSpec("plant", fmu, base_dir),))
