"""SSP systems (System Structure and Parameterization 1.0 and 2.0) as scenarios, both ways.

:func:`load` reads an ``.ssp`` archive into a :class:`cosim.scenario.Scenario` that the master runs
like any other (``fmulink run system.ssp``): its ``SystemStructure.ssd`` is checked against the SSP
schema that FMPy ships and parsed by FMPy's reader (``fmpy.ssp.ssd.read_ssd``); each FMU component
becomes a plant named after the component, each connection a master connection (with the master's
one communication step of delay, see :mod:`cosim.master`), each parameter binding (inline
``ssv:ParameterSet`` or a referenced ``.ssv``, on a component or on the system with hierarchical
names, ``prefix`` prepended) start values. The experiment: ``ssd:DefaultExperiment`` start and stop
(else 0 and the components' longest stop time, else start + 1 s), the communication step from the
system's ``ssd:SimulationInformation/ssd:FixedStepMaster stepSize``, else from the
``org.fmulink.master`` annotation of the DefaultExperiment that :func:`export` writes (FMPy's SSD
schema has no SimulationInformation), else the smallest stepSize of the components'
DefaultExperiments, else ``fmpy.util.auto_interval``. The component FMUs are
extracted once per archive content into the fmulink cache.

Nested systems are flattened: a component of system ``inner`` becomes the plant ``inner_comp`` (its
path joined with ``_``; a name taken twice is an error), and connections through the systems' own
connectors are joined into one connection from a component's output to a component's input (an input
reached from nothing, a top-level input connector, keeps its start value); parameter bindings of a
system name ``comp.var`` or ``sub.comp.var``. Each hop of a joined connection applies its
``ssc:LinearTransformation`` (factor, offset) and then its unit conversion (when both connectors' units
are known, from ``ssd:Units`` or the FMUs' UnitDefinitions, and differ; not with
``suppressUnitConversion``): the hops compose into the connection's ``factor`` and ``offset``
(:class:`cosim.master.Connection`). A ParameterBinding's ``ssd:ParameterMapping`` (inline or a
referenced ``.ssm``) renames bound parameters (``ssm:MappingEntry`` source -> target, a Real through
its LinearTransformation); names it does not map pass as they are.

What the master cannot run is refused with one error naming the element: signal dictionaries and
their references, the mapping transformations (Boolean, Integer, Enumeration), units of different base
dimensions on one connection, an input driven twice, components that are not FMUs, components whose
source is missing from the archive or points outside it, and connections naming a variable the
component's FMU does not have.
SSP 2.0 files keep the SSP1 namespaces; they are validated against the 1.0 schema FMPy ships, read
as version 1.0 (an element only 2.0 has fails that validation, with the schema's message).

:func:`export` writes a scenario's plants, connections, start values (and the seeds a run derives,
so the system reruns bit for bit) and experiment as an ``.ssp`` that FMPy's reader reads back. A
scenario feature SSP cannot hold (timed events, multi-rate plants, model-exchange solver settings,
the step order, MAVLink sections) is refused by name; a connection's factor and offset become its
``ssc:LinearTransformation``; what it records and plots is not part of an SSP (the system's
run records every output).
"""

from __future__ import annotations

import copy
import hashlib
import math
import shutil
import zipfile
from pathlib import Path, PurePosixPath
from xml.sax.saxutils import quoteattr

from base.clock import to_ns, to_s
from base.errors import FmuError, ScenarioError

from cosim.master import Connection
from cosim.scenario import PlantSpec, Scenario, Simulation

NS = {
    "ssc": "http://ssp-standard.org/SSP1/SystemStructureCommon",
    "ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
    "ssv": "http://ssp-standard.org/SSP1/SystemStructureParameterValues",
    "ssm": "http://ssp-standard.org/SSP1/SystemStructureParameterMapping",
    "ssb": "http://ssp-standard.org/SSP1/SystemStructureSignalDictionary",
}
MASTER_ANNOTATION = "org.fmulink.master"  # the communication step (FMPy's SSD 1.0 schema has no SimulationInformation)
FMULINK_NS = "urn:fmulink:ssp"
FMU_TYPES = (None, "application/x-fmu-sharedlibrary")
PARAMETER_SET_TYPES = (None, "application/x-ssp-parameter-set")
_TRANSFORMS = ("LinearTransformation", "BooleanMappingTransformation", "IntegerMappingTransformation",
               "EnumerationMappingTransformation")


def is_ssp(path: str | Path) -> bool:
    return str(path).lower().endswith(".ssp")


def _bad(path: Path, msg: str) -> ScenarioError:
    return ScenarioError(f"{path}: {msg}")


def _root(path: Path):
    """The parsed SystemStructure.ssd, validated against FMPy's SSP schema (SSP 2.0 read as 1.0)."""
    from lxml import etree
    from fmpy.ssp.ssd import validate_tree

    if not path.exists():
        raise _bad(path, "no such file")
    if not zipfile.is_zipfile(path):
        raise _bad(path, "not an SSP (not a zip archive)")
    try:
        with zipfile.ZipFile(path) as z:
            if "SystemStructure.ssd" not in z.namelist():
                raise _bad(path, "not an SSP (no SystemStructure.ssd in the archive)")
            xml = z.read("SystemStructure.ssd")
    except (zipfile.BadZipFile, OSError) as e:
        raise _bad(path, f"not an SSP (unreadable zip archive: {e})") from None
    try:
        root = etree.fromstring(xml)
    except etree.XMLSyntaxError as e:
        raise _bad(path, f"SystemStructure.ssd is not well-formed XML: {e}") from None
    checked = copy.deepcopy(root)
    version = root.get("version") or ""
    if version.startswith("2."):
        checked.set("version", "1.0")
    try:
        validate_tree(checked, "SystemStructureDescription.xsd")
    except Exception as e:
        lines = [line.strip() for line in str(e).splitlines() if line.strip()]
        raise _bad(path, "SystemStructure.ssd does not validate against the SSP schema: "
                         + (lines[1] if len(lines) > 1 else lines[0] if lines else type(e).__name__)) from None
    if not (version.startswith("1.") or version.startswith("2.")):
        raise _bad(path, f"SSP version {version!r} is not supported (1.x and 2.x are)")
    return root


def _extract(path: Path, sources: list[str]) -> Path:
    """The component files, extracted once per archive content into the cache."""
    from fmus.build import cache_dir

    digest = hashlib.sha256(path.read_bytes()).hexdigest()[:16]
    out = cache_dir() / "ssp" / f"{path.stem}-{digest}"
    done = out / ".complete"
    if done.exists():
        return out
    tmp = out.with_name(out.name + ".partial")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    with zipfile.ZipFile(path) as z:
        for s in sources:
            target = tmp / s
            target.parent.mkdir(parents=True, exist_ok=True)
            target.write_bytes(z.read(s))
    (tmp / ".complete").write_text("")
    shutil.rmtree(out, ignore_errors=True)
    tmp.rename(out)
    return out


def _value(param, where: str, path: Path):
    t, v = param.type, param.value
    try:
        if t == "Real":
            return float(v)
        if t in ("Integer", "Enumeration"):
            return int(v)
        if t == "Boolean":
            if str(v).lower() in ("true", "1"):
                return True
            if str(v).lower() in ("false", "0"):
                return False
            raise ValueError(v)
        if t == "String":
            return str(v)
    except (TypeError, ValueError):
        raise _bad(path, f"{where}: parameter {param.name!r}: {v!r} is not a {t}") from None
    raise _bad(path, f"{where}: parameter {param.name!r} of type {t} is not supported")


def _bindings(element, raw, where: str, path: Path, members: set) -> list[tuple[str, object]]:
    """(name with the binding's prefix, value) for every parameter bound to ``element`` (``raw``: its XML), each
    renamed (and a Real transformed) by the binding's ParameterMapping, inline or a referenced .ssm."""
    from lxml import etree

    out = []
    raws = raw.findall("ssd:ParameterBindings/ssd:ParameterBinding", NS) if raw is not None else []
    for b, b_raw in zip(element.parameterBindings, raws):
        if b.type not in PARAMETER_SET_TYPES:
            raise _bad(path, f"{where}: ParameterBinding of type {b.type!r} is not supported (SSV parameter sets are)")
        mapping = {}
        m_raw = b_raw.find("ssd:ParameterMapping", NS)
        if m_raw is not None:
            src = m_raw.get("source")
            if src is not None:
                if src not in members:
                    raise _bad(path, f"{where}: its ParameterMapping {src!r} is missing from the archive")
                with zipfile.ZipFile(path) as z:
                    try:
                        m_root = etree.fromstring(z.read(src))
                    except etree.XMLSyntaxError as e:
                        raise _bad(path, f"{where}: ParameterMapping {src!r} is not well-formed XML: {e}") from None
            else:
                m_root = m_raw.find("ssm:ParameterMapping", NS)
            for entry in m_root.findall("ssm:MappingEntry", NS) if m_root is not None else ():
                label = f"{where}: MappingEntry {entry.get('source')!r} -> {entry.get('target')!r}"
                mapping[entry.get("source")] = (entry.get("target"), _affine(entry, label, path))
        for ps in b.parameterValues:
            for p in ps.parameters:
                value = _value(p, where, path)
                name, (f, o) = mapping.get(p.name, (p.name, (1.0, 0.0)))
                if (f, o) != (1.0, 0.0):
                    if not isinstance(value, float):
                        raise _bad(path, f"{where}: parameter {p.name!r}: a LinearTransformation maps Reals only")
                    value = f * value + o
                out.append(((b.prefix or "") + name, value))
    return out


def _experiment(root, system_el, path: Path, mds: dict) -> tuple[float, float, float]:
    from fmpy.util import auto_interval

    de = root.find("ssd:DefaultExperiment", NS)
    start = float(de.get("startTime")) if de is not None and de.get("startTime") is not None else 0.0
    stops = [float(md.defaultExperiment.stopTime) for md in mds.values()
             if md.defaultExperiment is not None and md.defaultExperiment.stopTime is not None]
    if de is not None and de.get("stopTime") is not None:
        stop = float(de.get("stopTime"))
    else:
        stop = max(stops) if stops else start + 1.0
    fixed = system_el.find("ssd:SimulationInformation/ssd:FixedStepMaster", NS)
    if fixed is None and de is not None:
        for a in de.findall("ssd:Annotations/ssc:Annotation", NS):
            if a.get("type") == MASTER_ANNOTATION:
                fixed = a.find(f"{{{FMULINK_NS}}}FixedStepMaster")
    if fixed is not None and fixed.get("stepSize") is not None:
        step = float(fixed.get("stepSize"))
    else:
        steps = [float(md.defaultExperiment.stepSize) for md in mds.values()
                 if md.defaultExperiment is not None and md.defaultExperiment.stepSize is not None]
        step = min(steps) if steps else float(auto_interval(stop - start))
    if not (math.isfinite(start) and math.isfinite(stop) and math.isfinite(step) and step > 0):
        raise _bad(path, f"the experiment start {start}, stop {stop}, step {step} is not a valid one")
    return start, stop, step



def _units(root, mds: dict) -> dict:
    """Unit name -> (exponents, factor, offset): the SSD's ``ssd:Units``, then each FMU's UnitDefinitions."""
    dims = ("kg", "m", "s", "A", "K", "mol", "cd", "rad")
    out = {}
    for md in mds.values():
        for u in md.unitDefinitions or ():
            b = u.baseUnit
            if b is not None and u.name not in out:
                out[u.name] = (tuple(int(getattr(b, d, 0) or 0) for d in dims), float(b.factor), float(b.offset))
    for u in root.findall("ssd:Units/ssc:Unit", NS):
        b = u.find("ssc:BaseUnit", NS)
        if b is not None:
            out[u.get("name")] = (tuple(int(b.get(d, 0)) for d in dims), float(b.get("factor", 1.0)),
                                  float(b.get("offset", 0.0)))
    return out


def _affine(raw, label: str, path: Path) -> tuple[float, float]:
    """A connection's (or a mapping entry's) LinearTransformation as (factor, offset); (1, 0) without one; the
    mapping transformations refused by name."""
    for t in _TRANSFORMS[1:]:
        if raw.find(f"ssc:{t}", NS) is not None or raw.find(f"ssd:{t}", NS) is not None:
            raise _bad(path, f"{label}: {t} is not supported (LinearTransformation and unit conversions are)")
    t = raw.find("ssc:LinearTransformation", NS)
    if t is None:
        t = raw.find("ssd:LinearTransformation", NS)
    if t is None:
        return 1.0, 0.0
    try:
        f, o = float(t.get("factor", 1.0)), float(t.get("offset", 0.0))
    except ValueError:
        raise _bad(path, f"{label}: LinearTransformation factor/offset are not numbers") from None
    if not (math.isfinite(f) and math.isfinite(o)):
        raise _bad(path, f"{label}: LinearTransformation factor {f!r}, offset {o!r} are not finite")
    return f, o


class _Flat:
    """A system tree flattened: its FMU components (nested ones named by their path, joined with ``_``),
    its connections joined through the systems' own connectors, its parameter bindings resolved."""

    def __init__(self, path: Path, members: set):
        self.path, self.members = path, members
        self.components: list[tuple[str, object]] = []  # (plant name, fmpy Component)
        self.label: dict[str, str] = {}  # plant name -> its path in the SSD (a.b.comp)
        self.edges: list[tuple] = []  # (start node, end node, factor, offset, suppress units, label)
        self.connector_units: dict[tuple, str] = {}  # node -> unit declared on its SSD connector
        self.bindings: list[tuple[str, str, object]] = []  # (plant, variable, value)
        self.elements: dict[tuple, dict[str, str]] = {}  # system path -> its element names -> "component" | "system"

    def _plant(self, where: tuple, name: str) -> str:
        return "_".join((*where, name))

    def system(self, system, raw, where: tuple) -> None:
        from fmpy.ssp.ssd import Component, System

        label_sys = "System " + repr(".".join(where) if where else system.name)
        if system.signalDictionaries:
            raise _bad(self.path, f"{label_sys}: SignalDictionary {system.signalDictionaries[0].name!r} is not "
                                  "supported")
        self._connector_units(raw, ("s", where))
        elements = self.elements[where] = {}
        for el in system.elements:
            if isinstance(el, System):
                sub = next((e for e in raw.findall("ssd:Elements/ssd:System", NS) if e.get("name") == el.name), None)
                elements[el.name] = "system"
                self.system(el, sub, (*where, el.name))
                continue
            if not isinstance(el, Component):
                raise _bad(self.path, f"{label_sys}: {type(el).__name__} {el.name!r} is not supported")
            where_c = f"Component {'.'.join((*where, el.name))!r}"
            if el.type not in FMU_TYPES:
                raise _bad(self.path, f"{where_c}: type {el.type!r} is not an FMU (application/x-fmu-sharedlibrary)")
            src = el.source or ""
            norm = PurePosixPath(src)
            if not src or norm.is_absolute() or ".." in norm.parts or ":" in src:
                raise _bad(self.path, f"{where_c}: source {src!r} is not a path inside the archive")
            if src not in self.members:
                raise _bad(self.path, f"{where_c}: its FMU {src!r} is missing from the archive")
            name = self._plant(where, el.name)
            if name in self.label:
                raise _bad(self.path, f"{where_c}: its flattened name {name!r} is taken by "
                                      f"{self.label[name]!r}" if where else f"{label_sys}: two components share a name")
            self.components.append((name, el))
            self.label[name] = ".".join((*where, el.name))
            elements[el.name] = "component"
            c_raw = next((e for e in raw.findall("ssd:Elements/ssd:Component", NS) if e.get("name") == el.name), None)
            self._connector_units(c_raw, ("c", name))
            for var, value in _bindings(el, c_raw, where_c, self.path, self.members):
                self.bindings.append((name, var, value))
        for name, value in _bindings(system, raw, label_sys, self.path, self.members):
            self._bind(where, name, value, label_sys)
        raw_connections = raw.findall("ssd:Connections/ssd:Connection", NS)
        for c, c_raw in zip(system.connections, raw_connections):
            label = (f"Connection {'.'.join(where) + ': ' if where else ''}{c.startElement or '(system)'}."
                     f"{c.startConnector} -> {c.endElement or '(system)'}.{c.endConnector}")
            ends = []
            for el, con in ((c.startElement, c.startConnector), (c.endElement, c.endConnector)):
                if el is None:
                    ends.append(("s", where, con))
                elif elements.get(el) == "system":
                    ends.append(("s", (*where, el), con))
                elif elements.get(el) == "component":
                    ends.append(("c", self._plant(where, el), con))
                else:
                    raise _bad(self.path, f"{label}: no component {el!r}")
            f, o = _affine(c_raw, label, self.path)
            self.edges.append((ends[0], ends[1], f, o, c_raw.get("suppressUnitConversion") == "true", label))

    def _connector_units(self, raw, owner: tuple) -> None:
        for con in raw.findall("ssd:Connectors/ssd:Connector", NS) if raw is not None else ():
            real = con.find("ssc:Real", NS)
            if real is not None and real.get("unit"):
                self.connector_units[(*owner, con.get("name"))] = real.get("unit")

    def _bind(self, where: tuple, name: str, value, label: str) -> None:
        """A system's bound parameter ``elem.var`` (or ``sub.elem.var`` into a nested system)."""
        elements = self.elements[where]
        elem, dot, rest = name.partition(".")
        if dot and elements.get(elem) == "component":
            self.bindings.append((self._plant(where, elem), rest, value))
            return
        if dot and elements.get(elem) == "system":
            self._bind((*where, elem), rest, value, label)
            return
        raise _bad(self.path, f"{label}: bound parameter {name!r} names no component "
                              f"({', '.join(sorted(elements)) or 'none'})")

    def connections(self, mds: dict, units: dict) -> tuple[Connection, ...]:
        """Every component input driven from a component output, through any system connectors between them
        (each hop's LinearTransformation and unit conversion composed), in the order of the inputs' edges."""
        into: dict[tuple, tuple] = {}
        for e in self.edges:
            if e[1] in into:
                raise _bad(self.path, f"{e[5]}: {e[1][-1]!r} is already driven by {into[e[1]][5]}")
            into[e[1]] = e
        variables = {n: {v.name: v for v in md.modelVariables} for n, md in mds.items()}

        def unit_of(node: tuple) -> str | None:
            if node in self.connector_units:
                return self.connector_units[node]
            if node[0] == "c":
                v = variables[node[1]].get(node[2])
                return getattr(v, "unit", None) or getattr(getattr(v, "declaredType", None), "unit", None)
            return None

        for n, var in ((e[k][1], e[k][2]) for e in self.edges for k in (0, 1) if e[k][0] == "c"):
            if var not in variables[n]:
                label = next(e[5] for e in self.edges if ("c", n, var) in (e[0], e[1]))
                raise _bad(self.path, f"{label}: component {self.label[n]!r} "
                                      f"({PurePosixPath(dict(self.components)[n].source).name}) has no variable {var!r}")
        out = []
        for e in self.edges:
            if e[1][0] != "c":
                continue  # an edge into a system connector: followed from the component input it reaches
            f, o, node, hop, seen = 1.0, 0.0, e[1], e, set()
            while True:
                hf, ho = hop[2], hop[3]
                cu = self._conversion(unit_of(hop[0]), unit_of(hop[1]), units, hop[5]) if not hop[4] else (1.0, 0.0)
                hf, ho = cu[0] * hf, cu[0] * ho + cu[1]  # the hop: its transformation, then its unit conversion
                f, o = f * hf, f * ho + o
                node = hop[0]
                if node[0] == "c" or node not in into or node in seen:
                    break
                seen.add(node)
                hop = into[node]
            if node[0] != "c":
                continue  # driven by nothing (a top-level input connector): the input keeps its start value
            out.append(Connection(node[1], node[2], e[1][1], e[1][2], f, o))
        return tuple(out)

    def _conversion(self, a: str | None, b: str | None, units: dict, label: str) -> tuple[float, float]:
        """(factor, offset) from unit a to unit b; identity when either is unknown or they are the same."""
        if a is None or b is None or a == b:
            return 1.0, 0.0
        if a not in units or b not in units:
            return 1.0, 0.0  # undefined units: no conversion (SSP: only defined units convert)
        (ea, fa, oa), (eb, fb, ob) = units[a], units[b]
        if ea != eb:
            raise _bad(self.path, f"{label}: cannot convert {a!r} to {b!r} (different base units)")
        return fa / fb, (oa - ob) / fb

def load(path: str | Path) -> Scenario:
    """The SSP archive at ``path`` as a scenario (see the module doc), or one ScenarioError naming the element."""
    from fmpy import read_model_description
    from fmpy.ssp.ssd import read_ssd

    path = Path(path).resolve() if Path(path).exists() else Path(path)
    root = _root(path)
    try:
        ssd = read_ssd(str(path), validate=False)
    except KeyError as e:  # a referenced .ssv/.ssb that is not in the archive
        raise _bad(path, f"a referenced file is missing from the archive: {e.args[0] if e.args else e}") from None
    except Exception as e:
        raise _bad(path, f"cannot read SystemStructure.ssd: {str(e).splitlines()[0] if str(e) else type(e).__name__}") from None
    system = ssd.system
    sys_el = root.find("ssd:System", NS)
    with zipfile.ZipFile(path) as z:
        members = set(z.namelist())
    flat = _Flat(path, members)
    flat.system(system, sys_el, ())
    components = flat.components
    if not components:
        raise _bad(path, f"System {system.name!r} has no components")
    names = [n for n, _ in components]
    folder = _extract(path, sorted({c.source for _, c in components}))
    mds = {}
    for n, c in components:
        try:
            mds[n] = read_model_description(str(folder / c.source), validate=False)
        except Exception as e:
            raise _bad(path, f"Component {flat.label[n]!r}: {c.source} is not a readable FMU: "
                             f"{str(e).splitlines()[0] if str(e) else type(e).__name__}") from None
    units = _units(root, mds)
    connections = flat.connections(mds, units)
    start_values: dict[str, dict] = {n: {} for n in names}
    for n, var, value in flat.bindings:
        start_values[n][var] = value

    start, stop, step = _experiment(root, sys_el, path, mds)
    start_ns, stop_ns, step_ns = to_ns(start, "startTime"), to_ns(stop, "stopTime"), to_ns(step, "stepSize")
    if stop_ns > start_ns and step_ns > 0:  # no partial last step, as for a single FMU
        stop_ns = start_ns + (stop_ns - start_ns) // step_ns * step_ns
    plants = tuple(PlantSpec(n, str(folder / c.source), folder, start_values=start_values[n]) for n, c in components)
    sim = Simulation(start_ns, stop_ns, step_ns, None, names[0])
    return Scenario(ssd.name or path.stem, str(path), system.description or f"SSP system {system.name!r}", sim,
                    plants, tuple(connections))


# ---- export -----------------------------------------------------------------------------------

def _ssp_type(v) -> str:
    """The SSP type (a connector's ssc element, a parameter's ssv element) of an FMU variable: the
    same four names in both; every integer and enumeration type is Integer."""
    return {"Real": "Real", "Float64": "Real", "Float32": "Real", "Boolean": "Boolean", "String": "String"}.get(
        v.type, "Integer")


def _literal(value, kind: str) -> str:
    if kind == "Boolean":
        return "true" if value else "false"
    if kind == "Real":
        return repr(float(value))
    if kind == "Integer":
        return str(int(value))
    return str(value)


def export(scenario: Scenario, out: str | Path) -> Path:
    """Write ``scenario`` as an SSP archive at ``out`` (see the module doc); returns the path."""
    from cosim.run import resolve_fmu, seeded_start_values
    from cosim.plant import Plant

    out = Path(out)
    refused = []
    if scenario.events:
        refused.append("timed events ([[events]])")
    for p in scenario.plants:
        if p.every != 1:
            refused.append(f"plants.{p.name}.every = {p.every} (multi-rate)")
        if p.interface == "me" or p.substeps != 1 or p.solver != "rk4":
            refused.append(f"plants.{p.name}: model-exchange settings (interface, solver, substeps)")
    for name in scenario.sections:
        refused.append(f"the [{name}] table")
    if scenario.simulation.transport != "direct":
        refused.append(f"simulation.transport = {scenario.simulation.transport!r}")
    sim = scenario.simulation
    if sim.algorithm != "jacobi" or sim.loops is not None:
        refused.append("simulation.algorithm / loops (the master's step order: an SSP does not hold it)")
    if refused:
        raise ScenarioError(f"{scenario.source}: an SSP holds FMUs, connections and parameters only; cannot export "
                            + "; ".join(refused))
    plants = {}
    try:
        for spec in scenario.plants:
            try:
                plants[spec.name] = Plant(resolve_fmu(spec.fmu, spec.base_dir), name=spec.name)
            except FmuError as e:
                raise FmuError(f"{scenario.source}: plants.{spec.name}.fmu: {e}") from None
        start_values = seeded_start_values(scenario, plants)
        ssd = _ssd(scenario, plants, start_values)
        out.parent.mkdir(parents=True, exist_ok=True)
        tmp = out.with_name(out.name + ".partial")
        with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as z:
            z.writestr("SystemStructure.ssd", ssd)
            for name, plant in plants.items():
                z.write(plant.path, f"resources/{name}.fmu")
        tmp.replace(out)
    finally:
        for p in plants.values():
            p.close()
    return out


def _ssd(scenario: Scenario, plants: dict, start_values: dict) -> str:
    sim = scenario.simulation
    lines = [
        '<?xml version="1.0" encoding="UTF-8"?>',
        f'<ssd:SystemStructureDescription xmlns:ssc="{NS["ssc"]}" xmlns:ssd="{NS["ssd"]}" xmlns:ssv="{NS["ssv"]}"'
        f' version="1.0" name={quoteattr(scenario.name)} generationTool="fmulink">',
        f'  <ssd:System name={quoteattr(scenario.name)} description={quoteattr(scenario.description or scenario.name)}>',
        "    <ssd:Elements>",
    ]
    used: dict[str, dict[str, str]] = {n: {} for n in plants}  # component -> connector -> kind
    for c in scenario.connections:
        used[c.src][c.src_var] = "output"
        used[c.dst][c.dst_var] = "input"
    for name, sv in start_values.items():
        for var in sv:
            used[name].setdefault(var, plants[name].variables[var].causality)
    for name, plant in plants.items():
        lines.append(f'      <ssd:Component name={quoteattr(name)} type="application/x-fmu-sharedlibrary"'
                     f' source="resources/{name}.fmu">')
        if used[name]:
            lines.append("        <ssd:Connectors>")
            for var, kind in used[name].items():
                v = plant.variables[var]
                kind = kind if kind in ("input", "output", "parameter", "calculatedParameter") else "parameter"
                lines.append(f"          <ssd:Connector name={quoteattr(var)} kind=\"{kind}\"><ssc:{_ssp_type(v)}/>"
                             "</ssd:Connector>")
            lines.append("        </ssd:Connectors>")
        if start_values[name]:
            lines += ["        <ssd:ParameterBindings>", "          <ssd:ParameterBinding>",
                      "            <ssd:ParameterValues>",
                      f'              <ssv:ParameterSet version="1.0" name={quoteattr(name + " start values")}>',
                      "                <ssv:Parameters>"]
            for var, value in start_values[name].items():
                kind = _ssp_type(plant.variables[var])
                lines.append(f"                  <ssv:Parameter name={quoteattr(var)}><ssv:{kind}"
                             f" value={quoteattr(_literal(value, kind))}/></ssv:Parameter>")
            lines += ["                </ssv:Parameters>", "              </ssv:ParameterSet>",
                      "            </ssd:ParameterValues>", "          </ssd:ParameterBinding>",
                      "        </ssd:ParameterBindings>"]
        lines.append("      </ssd:Component>")
    lines.append("    </ssd:Elements>")
    if scenario.connections:
        lines.append("    <ssd:Connections>")
        for c in scenario.connections:
            head = (f"      <ssd:Connection startElement={quoteattr(c.src)} startConnector={quoteattr(c.src_var)}"
                    f" endElement={quoteattr(c.dst)} endConnector={quoteattr(c.dst_var)}")
            if c.converts:  # the scenario's factor / offset: SSP's LinearTransformation
                lines.append(f'{head}><ssc:LinearTransformation factor="{c.factor!r}" offset="{c.offset!r}"/>'
                             "</ssd:Connection>")
            else:
                lines.append(head + "/>")
        lines.append("    </ssd:Connections>")
    lines += ["  </ssd:System>",
              f'  <ssd:DefaultExperiment startTime="{to_s(sim.start_ns)!r}" stopTime="{to_s(sim.stop_ns)!r}">',
              "    <ssd:Annotations>",
              f'      <ssc:Annotation type="{MASTER_ANNOTATION}"><fmulink:FixedStepMaster xmlns:fmulink="{FMULINK_NS}"'
              f' stepSize="{to_s(sim.step_ns)!r}" description="one communication step of delay per connection"/>'
              "</ssc:Annotation>",
              "    </ssd:Annotations>",
              "  </ssd:DefaultExperiment>",
              "</ssd:SystemStructureDescription>"]
    return "\n".join(lines) + "\n"
