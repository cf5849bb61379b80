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

What the master cannot run is refused with one error naming the element: nested systems, signal
dictionaries and their references, connections to the system's own connectors, unit conversions on
connections (``LinearTransformation`` and the mapping transformations), parameter mappings
(``.ssm``), components that are not FMUs, components whose source is missing from the archive or
points outside it, and connections naming a variable the component's FMU does not have.
SSP 2.0 files keep the SSP1 namespaces; they are validated against the 1.0 schema FMPy ships, read
as version 1.0 (an element only 2.0 has fails that validation, with the schema's message).

:func:`export` writes a scenario's plants, connections, start values (and the seeds a run derives,
so the system reruns bit for bit) and experiment as an ``.ssp`` that FMPy's reader reads back. A
scenario feature SSP cannot hold (timed events, multi-rate plants, model-exchange solver settings,
MAVLink sections) is refused by name; what it records and plots is not part of an SSP (the system's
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

from .master import Connection
from .scenario import PlantSpec, Scenario, Simulation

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


def _bindings(element, where: str, path: Path) -> list[tuple[str, object]]:
    """(name with the binding's prefix, value) for every parameter bound to ``element``."""
    out = []
    for b in element.parameterBindings:
        if b.type not in PARAMETER_SET_TYPES:
            raise _bad(path, f"{where}: ParameterBinding of type {b.type!r} is not supported (SSV parameter sets are)")
        if b.parameterMapping:
            raise _bad(path, f"{where}: ParameterBinding with a ParameterMapping (.ssm) is not supported")
        for ps in b.parameterValues:
            for p in ps.parameters:
                out.append(((b.prefix or "") + p.name, _value(p, where, path)))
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


def load(path: str | Path) -> Scenario:
    """The SSP archive at ``path`` as a scenario (see the module doc), or one ScenarioError naming the element."""
    from fmpy import read_model_description
    from fmpy.ssp.ssd import Component, System, read_ssd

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
    where_sys = f"System {system.name!r}"
    if system.signalDictionaries:
        raise _bad(path, f"{where_sys}: SignalDictionary {system.signalDictionaries[0].name!r} is not supported")
    with zipfile.ZipFile(path) as z:
        members = set(z.namelist())
    components = []
    for el in system.elements:
        if isinstance(el, System):
            raise _bad(path, f"{where_sys}: nested System {el.name!r} is not supported (flat systems of FMUs are)")
        if not isinstance(el, Component):
            raise _bad(path, f"{where_sys}: {type(el).__name__} {el.name!r} is not supported")
        where = f"Component {el.name!r}"
        if el.type not in FMU_TYPES:
            raise _bad(path, f"{where}: type {el.type!r} is not an FMU (application/x-fmu-sharedlibrary)")
        src = el.source or ""
        norm = PurePosixPath(src)
        if not src or norm.is_absolute() or ".." in norm.parts or ":" in src:
            raise _bad(path, f"{where}: source {src!r} is not a path inside the archive")
        if src not in members:
            raise _bad(path, f"{where}: its FMU {src!r} is missing from the archive")
        components.append(el)
    if not components:
        raise _bad(path, f"{where_sys} has no components")
    names = [c.name for c in components]
    if len(set(names)) != len(names):
        raise _bad(path, f"{where_sys}: two components share a name")
    folder = _extract(path, [c.source for c in components])
    mds = {}
    for c in components:
        try:
            mds[c.name] = read_model_description(str(folder / c.source), validate=False)
        except Exception as e:
            raise _bad(path, f"Component {c.name!r}: {c.source} is not a readable FMU: "
                             f"{str(e).splitlines()[0] if str(e) else type(e).__name__}") from None
    variables = {n: {v.name: v for v in md.modelVariables} for n, md in mds.items()}
    sources = {c.name: c.source for c in components}

    raw_connections = sys_el.findall("ssd:Connections/ssd:Connection", NS)
    connections = []
    for i, (c, raw) in enumerate(zip(system.connections, raw_connections)):
        label = (f"Connection {c.startElement or '(system)'}.{c.startConnector} -> "
                 f"{c.endElement or '(system)'}.{c.endConnector}")
        if c.startElement is None or c.endElement is None:
            raise _bad(path, f"{label}: connections to the system's own connectors are not supported")
        for t in _TRANSFORMS:
            if raw.find(f"ssc:{t}", NS) is not None or raw.find(f"ssd:{t}", NS) is not None:
                raise _bad(path, f"{label}: unit conversion ({t}) is not supported")
        for comp, var in ((c.startElement, c.startConnector), (c.endElement, c.endConnector)):
            if comp not in variables:
                raise _bad(path, f"{label}: no component {comp!r}")
            if var not in variables[comp]:
                raise _bad(path, f"{label}: component {comp!r} ({PurePosixPath(sources[comp]).name}) has no variable "
                                 f"{var!r}")
        connections.append(Connection(c.startElement, c.startConnector, c.endElement, c.endConnector))

    start_values: dict[str, dict] = {n: {} for n in names}
    for name, value in _bindings(system, where_sys, path):
        comp, dot, var = name.partition(".")
        if not dot or comp not in start_values:
            raise _bad(path, f"{where_sys}: bound parameter {name!r} names no component ({', '.join(names)})")
        start_values[comp][var] = value
    for c in components:
        for name, value in _bindings(c, f"Component {c.name!r}", path):
            start_values[c.name][name] = value

    start, stop, step = _experiment(root, sys_el, path, mds)
    start_ns, stop_ns, step_ns = to_ns(start, "startTime"), to_ns(stop, "stopTime"), to_ns(step, "stepSize")
    if stop_ns > start_ns and step_ns > 0:  # no partial last step, as for a single FMU
        stop_ns = start_ns + (stop_ns - start_ns) // step_ns * step_ns
    plants = tuple(PlantSpec(c.name, str(folder / c.source), folder, start_values=start_values[c.name])
                   for c in components)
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
    from .run import resolve_fmu, seeded_start_values
    from .plant import Plant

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
            lines.append(f"      <ssd:Connection startElement={quoteattr(c.src)} startConnector={quoteattr(c.src_var)}"
                         f" endElement={quoteattr(c.dst)} endConnector={quoteattr(c.dst_var)}/>")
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
