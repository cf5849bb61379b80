"""Build the plant FMUs from their C sources, into a cache, with the machine's C compiler.

A plant is two files in ``fmus/plants/``: ``NAME.toml`` declares its interface (variables with
causality, variability, type, start value, unit, description, and for an output the inputs it depends
on in the same instant, ``dependencies``; ``feedthrough = false`` for a plant none of whose outputs
does unless it says so; continuous states; the default experiment) and ``NAME.c`` holds its equations
against the contract in ``fmus/glue/model.h``.
From the TOML this module generates ``NAME_vars.h`` (value references, start values, type and
causality tables) and ``modelDescription.xml``; it compiles one translation unit (the generated
header, the equations and the shared FMI 2.0 glue, or the FMI 3.0 glue for ``fmi_version="3.0"``)
into ``binaries/<platform>/NAME.so`` and zips everything, sources included, into ``NAME.fmu``.

Built FMUs are cached under ``$FMULINK_CACHE`` (default ``~/.cache/fmulink``) in a folder named by
a hash of every input to the build (sources, this file, compiler identity, platform), so a change
to any of them rebuilds and a stale binary is never used. The .fmu is written to a temporary file
and renamed into place, under an exclusive lock on its folder's ``.lock`` file: concurrent users (test
workers, campaign workers) wait for one build and then take its result, never a half-written file.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import os
import shutil
import subprocess
import tempfile
import tomllib
import uuid
import zipfile
from dataclasses import dataclass, replace
from pathlib import Path
from xml.sax.saxutils import quoteattr

from base.errors import BuildError

HERE = Path(__file__).resolve().parent
PLANTS_DIR = HERE / "plants"
GLUE_DIR = HERE / "glue"
GLUE_FILES = ("model.h", "fmi2_glue.c", "fmi3_glue.c")
FMI_VERSIONS = ("2.0", "3.0")

INTERFACES = ("cs", "me")
CAUSALITIES = ("parameter", "input", "output", "local")
TYPES = ("Real", "Integer", "Boolean")

# SI base-unit exponents of every unit a plant may declare (FMI 2.0 section 2.2.2).
UNITS: dict[str, dict[str, int]] = {
    "1": {},
    "s": {"s": 1},
    "m": {"m": 1},
    "m/s": {"m": 1, "s": -1},
    "m/s2": {"m": 1, "s": -2},
    "rad": {"rad": 1},
    "rad2": {"rad": 2},
    "rad/s": {"rad": 1, "s": -1},
    "kg": {"kg": 1},
    "kg.m2": {"kg": 1, "m": 2},
    "N.m": {"kg": 1, "m": 2, "s": -2},
    "N": {"kg": 1, "m": 1, "s": -2},
    "N.s/m": {"kg": 1, "s": -1},
    "N.s2/m2": {"kg": 1, "m": -1},
    "N.m.s/rad": {"kg": 1, "m": 2, "s": -1, "rad": -1},
    "N.s2/rad2": {"kg": 1, "m": 1, "rad": -2},
    "N.m.s2/rad2": {"kg": 1, "m": 2, "rad": -2},
    "Hz": {"s": -1},
    # with a factor or offset to the SI base units (FMI BaseUnit attributes)
    "deg": {"rad": 1, "factor": 0.017453292519943295},
    "hPa": {"kg": 1, "m": -1, "s": -2, "factor": 100.0},
    "gauss": {"kg": 1, "s": -2, "A": -1, "factor": 1e-4},
    "degC": {"K": 1, "offset": 273.15},
}

_VARIABLE_KEYS = {"name", "causality", "variability", "type", "start", "unit", "description", "dependencies"}
_TOP_KEYS = {"description", "interfaces", "states", "experiment", "variables", "feedthrough"}


@dataclass(frozen=True)
class Variable:
    name: str
    causality: str  # parameter | input | output | local (plus generated derivatives: local)
    variability: str
    type: str
    start: float | int | bool | None
    unit: str | None
    description: str
    derivative_of: int | None = None  # 1-based index of the state, for der(x) variables
    dependencies: tuple[str, ...] | None = None  # an output: the inputs it depends on directly (None: undeclared,
    # which FMI reads as every input and state; ModelStructure's dependencies attribute)


@dataclass(frozen=True)
class PlantInterface:
    name: str
    description: str
    interfaces: tuple[str, ...]
    states: tuple[str, ...]
    experiment: tuple[float, float, float]  # start, stop, step
    variables: tuple[Variable, ...]


def plant_names() -> tuple[str, ...]:
    """The plants whose sources ship with fmulink."""
    return tuple(sorted(p.stem for p in PLANTS_DIR.glob("*.toml")))


def load_interface(name: str, plants_dir: Path = PLANTS_DIR) -> PlantInterface:
    """Read and check ``fmus/plants/NAME.toml`` (or ``NAME.toml`` in ``plants_dir``)."""
    path = plants_dir / f"{name}.toml"
    if not path.is_file():
        raise BuildError(f"unknown plant {name!r}: no {path} (plants: {', '.join(plant_names())})")
    with path.open("rb") as f:
        raw = tomllib.load(f)

    def bad(msg: str) -> BuildError:
        return BuildError(f"{path}: {msg}")

    extra = set(raw) - _TOP_KEYS
    if extra:
        raise bad(f"unknown keys {sorted(extra)}")
    interfaces = tuple(raw.get("interfaces", ["cs"]))
    if not interfaces or any(i not in INTERFACES for i in interfaces):
        raise bad(f"interfaces must be a subset of {INTERFACES}, got {interfaces}")
    exp = raw.get("experiment", {})
    experiment = (float(exp.get("start", 0.0)), float(exp["stop"]), float(exp["step"]))
    variables = []
    for i, v in enumerate(raw.get("variables", [])):
        extra = set(v) - _VARIABLE_KEYS
        if extra:
            raise bad(f"variables[{i}]: unknown keys {sorted(extra)}")
        causality = v.get("causality")
        if causality not in CAUSALITIES:
            raise bad(f"variables[{i}] ({v.get('name')}): causality must be one of {CAUSALITIES}")
        typ = v.get("type", "Real")
        if typ not in TYPES:
            raise bad(f"variables[{i}] ({v['name']}): type must be one of {TYPES}")
        default_variability = {"parameter": "tunable", "input": "continuous"}.get(causality, "continuous")
        if typ != "Real" and causality != "parameter":
            default_variability = "discrete"
        unit = v.get("unit")
        if unit is not None and unit not in UNITS:
            raise bad(f"variables[{i}] ({v['name']}): unit {unit!r} not in {sorted(UNITS)}")
        start = v.get("start")
        if causality in ("parameter", "input") and start is None:
            raise bad(f"variables[{i}] ({v['name']}): a {causality} needs a start value")
        deps = v.get("dependencies")
        if deps is not None and (causality != "output" or not isinstance(deps, list)):
            raise bad(f"variables[{i}] ({v['name']}): dependencies is a list of inputs, on an output")
        variables.append(Variable(v["name"], causality, v.get("variability", default_variability), typ, start, unit,
                                  v.get("description", ""), dependencies=None if deps is None else tuple(deps)))
    feedthrough = raw.get("feedthrough", True)
    if not isinstance(feedthrough, bool):
        raise bad(f"feedthrough must be true or false, got {feedthrough!r}")
    if not feedthrough:  # no output depends on an input in the same instant, unless it says so itself
        variables = [replace(v, dependencies=()) if v.causality == "output" and v.dependencies is None else v
                     for v in variables]
    names = [v.name for v in variables]
    for v in variables:
        unknown = [d for d in v.dependencies or () if d not in names or variables[names.index(d)].causality != "input"]
        if unknown:
            raise bad(f"variable {v.name!r}: dependencies {unknown} are not inputs")
    dup = {n for n in names if names.count(n) > 1}
    if dup:
        raise bad(f"duplicate variable names {sorted(dup)}")
    states = tuple(raw.get("states", []))
    for s in states:
        if s not in names:
            raise bad(f"state {s!r} is not a declared variable")
    if "me" in interfaces and not states:
        raise bad("model exchange needs continuous states")
    return PlantInterface(name, raw.get("description", ""), interfaces, states, experiment, tuple(variables))


def with_derivatives(iface: PlantInterface, interfaces: tuple[str, ...]) -> tuple[Variable, ...]:
    """The variable list of a build: the declared variables, plus der(x) for model exchange."""
    variables = list(iface.variables)
    if "me" in interfaces:
        index = {v.name: i + 1 for i, v in enumerate(variables)}
        for s in iface.states:
            state = variables[index[s] - 1]
            unit = None
            if state.unit:
                unit = {"m": "m/s", "rad": "rad/s", "m/s": "m/s2", "rad/s": None}.get(state.unit)
            variables.append(Variable(f"der({s})", "local", "continuous", "Real", None, unit,
                                      f"time derivative of {s}", derivative_of=index[s]))
    return tuple(variables)


def _c_double(x) -> str:
    return "0.0" if x is None else repr(float(x))


_CAUSALITY_CODE = {("parameter", "fixed"): 0, ("parameter", "tunable"): 1, "input": 2, "output": 3, "local": 4}


def generate_header(iface: PlantInterface, interfaces: tuple[str, ...], guid: str) -> str:
    variables = with_derivatives(iface, interfaces)
    n = len(variables)
    lines = [
        f"/* generated by fmus/build.py from plants/{iface.name}.toml: do not edit */",
        f"#define MODEL_IDENTIFIER {iface.name}",
        f'#define MODEL_GUID "{guid}"',
        f"#define MODEL_HAS_CS {int('cs' in interfaces)}",
        f"#define MODEL_HAS_ME {int('me' in interfaces)}",
        f"#define N_VARIABLES {n}",
    ]
    for vr, v in enumerate(variables):
        if v.derivative_of is None:
            lines.append(f"#define VR_{v.name} {vr}")
    types = ", ".join(str(TYPES.index(v.type)) for v in variables)
    caus = ", ".join(str(_CAUSALITY_CODE.get((v.causality, v.variability), _CAUSALITY_CODE.get(v.causality)))
                     for v in variables)
    starts = ", ".join(_c_double(v.start) for v in variables)
    names = ", ".join(f'"{v.name}"' for v in variables)
    lines += [
        f"static const int VAR_TYPE[N_VARIABLES] = {{{types}}};",
        f"static const int VAR_CAUSALITY[N_VARIABLES] = {{{caus}}};",
        f"static const double VAR_START[N_VARIABLES] = {{{starts}}};",
        f"static const char *const VAR_NAME[N_VARIABLES] = {{{names}}};",
    ]
    if "me" in interfaces:
        index = {v.name: vr for vr, v in enumerate(variables)}
        lines += [
            "#define MODEL_HAS_STATES 1",
            f"#define N_STATES {len(iface.states)}",
            f"static const int STATE_VR[N_STATES] = {{{', '.join(str(index[s]) for s in iface.states)}}};",
            "static const int DERIVATIVE_VR[N_STATES] = {"
            + ", ".join(str(index[f'der({s})']) for s in iface.states) + "};",
        ]
    return "\n".join(lines) + "\n"


def _initial(v: Variable) -> str | None:
    if v.causality == "parameter":
        return "exact"
    if v.causality == "input":
        return None
    return "calculated"


def _start_attr(v: Variable) -> str:
    if v.start is None or _initial(v) == "calculated":
        return ""
    if v.type == "Boolean":
        return f' start="{"true" if v.start else "false"}"'
    if v.type == "Integer":
        return f' start="{int(v.start)}"'
    return f' start="{float(v.start)!r}"'


def _units_logs_experiment(iface: PlantInterface, variables) -> list[str]:
    """UnitDefinitions, LogCategories and DefaultExperiment: the same in FMI 2.0 and 3.0."""
    out = []
    units = sorted({v.unit for v in variables if v.unit})
    if units:
        out.append("  <UnitDefinitions>")
        for u in units:
            exps = " ".join(f'{k}="{e}"' for k, e in UNITS[u].items())
            out.append(f'    <Unit name="{u}"><BaseUnit {exps}/></Unit>' if exps else f'    <Unit name="{u}"/>')
        out.append("  </UnitDefinitions>")
    out.append('  <LogCategories><Category name="logStatusError"/><Category name="logAll"/></LogCategories>')
    start, stop, step = iface.experiment
    out.append(f'  <DefaultExperiment startTime="{start!r}" stopTime="{stop!r}" stepSize="{step!r}"/>')
    return out


def generate_model_description(iface: PlantInterface, interfaces: tuple[str, ...], guid: str) -> str:
    variables = with_derivatives(iface, interfaces)
    out = [
        '<?xml version="1.0" encoding="UTF-8"?>',
        f'<fmiModelDescription fmiVersion="2.0" modelName={quoteattr(iface.name)} guid="{guid}"'
        f" description={quoteattr(iface.description)} generationTool=\"fmulink\""
        ' variableNamingConvention="structured" numberOfEventIndicators="0">',
    ]
    caps = ('canGetAndSetFMUstate="true" canSerializeFMUstate="true" canNotUseMemoryManagementFunctions="true"'
            ' providesDirectionalDerivative="false"')
    sources = f"<SourceFiles><File name=\"{iface.name}_fmu.c\"/></SourceFiles>"
    if "me" in interfaces:
        out.append(f'  <ModelExchange modelIdentifier="{iface.name}" completedIntegratorStepNotNeeded="true" {caps}>'
                   f"{sources}</ModelExchange>")
    if "cs" in interfaces:
        out.append(f'  <CoSimulation modelIdentifier="{iface.name}" canHandleVariableCommunicationStepSize="true"'
                   f' canInterpolateInputs="false" maxOutputDerivativeOrder="0" {caps}>{sources}</CoSimulation>')
    out += _units_logs_experiment(iface, variables)
    out.append("  <ModelVariables>")
    for vr, v in enumerate(variables):
        initial = _initial(v)
        attrs = (f'name={quoteattr(v.name)} valueReference="{vr}" description={quoteattr(v.description)}'
                 f' causality="{v.causality}" variability="{v.variability}"')
        if initial and not (v.causality == "parameter"):
            attrs += f' initial="{initial}"'
        elem = f"<{v.type}"
        if v.unit and v.type == "Real":
            elem += f' unit="{v.unit}"'
        if v.derivative_of is not None:
            elem += f' derivative="{v.derivative_of}"'
        elem += _start_attr(v) + "/>"
        out.append(f"    <ScalarVariable {attrs}>{elem}</ScalarVariable>")
    out.append("  </ModelVariables>")
    out.append("  <ModelStructure>")
    outputs = [i + 1 for i, v in enumerate(variables) if v.causality == "output"]
    index = {v.name: i + 1 for i, v in enumerate(variables)}

    def deps2(i: int) -> str:
        d = variables[i - 1].dependencies
        return "" if d is None else f' dependencies="{" ".join(str(index[n]) for n in d)}"'
    out.append("    <Outputs>" + "".join(f'<Unknown index="{i}"{deps2(i)}/>' for i in outputs) + "</Outputs>")
    derivatives = [i + 1 for i, v in enumerate(variables) if v.derivative_of is not None]
    if derivatives:
        out.append("    <Derivatives>" + "".join(f'<Unknown index="{i}"/>' for i in derivatives) + "</Derivatives>")
    initial_unknowns = sorted(set(outputs) | set(derivatives))
    out.append("    <InitialUnknowns>" + "".join(f'<Unknown index="{i}"/>' for i in initial_unknowns)
               + "</InitialUnknowns>")
    out.append("  </ModelStructure>")
    out.append("</fmiModelDescription>")
    return "\n".join(out) + "\n"


_FMI3_TYPE = {"Real": "Float64", "Integer": "Int32", "Boolean": "Boolean"}


def generate_model_description_fmi3(iface: PlantInterface, guid: str, interfaces: tuple[str, ...] = ("cs",)) -> str:
    """FMI 3.0 modelDescription.xml (``time`` is the independent variable, VR = N; model exchange adds
    der(x) after the declared variables, as in FMI 2.0)."""
    variables = with_derivatives(iface, interfaces)
    out = [
        '<?xml version="1.0" encoding="UTF-8"?>',
        f'<fmiModelDescription fmiVersion="3.0" modelName={quoteattr(iface.name)} instantiationToken="{guid}"'
        f" description={quoteattr(iface.description)} generationTool=\"fmulink\" variableNamingConvention=\"structured\">",
    ]
    if "me" in interfaces:
        out.append(f'  <ModelExchange modelIdentifier="{iface.name}" needsCompletedIntegratorStep="false"'
                   ' canGetAndSetFMUState="true" canSerializeFMUState="true"/>')
    if "cs" in interfaces:
        out.append(f'  <CoSimulation modelIdentifier="{iface.name}" canHandleVariableCommunicationStepSize="true"'
                   ' canGetAndSetFMUState="true" canSerializeFMUState="true" providesIntermediateUpdate="false"'
                   ' canReturnEarlyAfterIntermediateUpdate="false" hasEventMode="false"'
                   ' providesEvaluateDiscreteStates="false"/>')
    out += _units_logs_experiment(iface, variables)
    out.append("  <ModelVariables>")
    out.append(f'    <Float64 name="time" valueReference="{len(variables)}" causality="independent"'
               ' variability="continuous" description="simulation time"/>')
    for vr, v in enumerate(variables):
        t = _FMI3_TYPE[v.type]
        attrs = (f'name={quoteattr(v.name)} valueReference="{vr}" description={quoteattr(v.description)}'
                 f' causality="{v.causality}" variability="{v.variability}"')
        initial = _initial(v)
        if initial and v.causality != "parameter":
            attrs += f' initial="{initial}"'
        if v.unit and v.type == "Real":
            attrs += f' unit="{v.unit}"'
        if v.derivative_of is not None:  # FMI 3.0 names the state by value reference (index - 1 here)
            attrs += f' derivative="{v.derivative_of - 1}"'
        out.append(f"    <{t} {attrs}{_start_attr(v)}/>")
    out.append("  </ModelVariables>")
    out.append("  <ModelStructure>")
    outputs = [vr for vr, v in enumerate(variables) if v.causality == "output"]
    derivatives = [vr for vr, v in enumerate(variables) if v.derivative_of is not None]
    vr_of = {v.name: vr for vr, v in enumerate(variables)}

    def deps3(vr: int) -> str:
        d = variables[vr].dependencies
        return "" if d is None else f' dependencies="{" ".join(str(vr_of[n]) for n in d)}"'
    out += [f'    <Output valueReference="{vr}"{deps3(vr)}/>' for vr in outputs]
    out += [f'    <ContinuousStateDerivative valueReference="{vr}"/>' for vr in derivatives]
    out += [f'    <InitialUnknown valueReference="{vr}"/>' for vr in sorted(set(outputs) | set(derivatives))]
    out.append("  </ModelStructure>")
    out.append("</fmiModelDescription>")
    return "\n".join(out) + "\n"


def _fmi_headers_dir() -> Path:
    import fmpy

    d = Path(fmpy.__file__).parent / "c-code"
    if not (d / "fmi2Functions.h").is_file():
        raise BuildError(f"the FMI 2.0 headers are missing from FMPy's installation ({d})")
    return d


def compiler() -> list[str]:
    """The C compiler command: $CC, else cc, else gcc."""
    cc = os.environ.get("CC")
    if cc:
        return cc.split()
    for name in ("cc", "gcc", "clang"):
        found = shutil.which(name)
        if found:
            return [found]
    raise BuildError("no C compiler found: install gcc (apt-get install gcc) or set CC")


def _compiler_identity(cc: list[str]) -> str:
    """The compiler's ``--version`` (part of every build key), asked once per process and compiler."""
    key = tuple(cc)
    if key not in _IDENTITIES:
        _IDENTITIES[key] = _ask_identity(cc)
    return _IDENTITIES[key]


_IDENTITIES: dict[tuple[str, ...], str] = {}


def _ask_identity(cc: list[str]) -> str:
    try:
        return subprocess.run(cc + ["--version"], capture_output=True, text=True, timeout=60).stdout
    except (OSError, subprocess.SubprocessError) as e:
        raise BuildError(f"C compiler {' '.join(cc)!r} does not run: {e}") from None


def cache_dir() -> Path:
    root = os.environ.get("FMULINK_CACHE")
    if root:
        return Path(root)
    xdg = os.environ.get("XDG_CACHE_HOME")
    return (Path(xdg) if xdg else Path.home() / ".cache") / "fmulink"


@contextlib.contextmanager
def _building(out: Path):
    """Hold the exclusive build lock of ``out`` (a ``.lock`` file beside it; the kernel drops it if the
    process dies); the caller checks again whether ``out`` exists once it holds it."""
    out.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(out.parent / f"{out.name}.lock", os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)


def compiling_once(name: str):
    """A context under which one process at a time compiles the numba kernels called ``name`` (or loads them
    from numba's cache): processes that start together on a cold cache (a campaign's workers, a test
    suite's) wait for the first instead of each compiling the same kernels, seconds of work each."""
    return _building(cache_dir() / "numba" / name)


def run_compiler(cmd: list[str], what: str) -> None:
    """Run one compiler command; a :class:`BuildError` ``"WHAT failed: <its first error line>"`` (or
    ``"WHAT: the compiler failed to run"``) if it does not succeed."""
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    except (OSError, subprocess.SubprocessError) as e:
        raise BuildError(f"{what}: the compiler failed to run: {e}") from None
    if proc.returncode != 0:
        first = (proc.stderr.strip().splitlines() or ["(no output)"])[0]
        raise BuildError(f"{what} failed: {first}")


def shared_library(src: Path, flags: tuple[str, ...] = ("-O2",), headers: tuple[Path, ...] = ()) -> Path:
    """The shared library compiled from the one C file ``src`` (``headers``: the headers it includes by
    name, their folders on the include path), cached like the FMUs (keyed by the source, the headers,
    the flags and the compiler) and built on first use; used for fmulink's own compiled code (the
    master's stepping loop, the estimators' kernels), which is never an FMU."""
    cc = compiler()
    text = src.read_bytes() + b"".join(h.read_bytes() for h in headers)
    key = hashlib.sha256(text + repr(flags).encode() + _compiler_identity(cc).encode()).hexdigest()[:16]
    flags = (*flags, *dict.fromkeys(f"-I{h.parent}" for h in headers))
    out = cache_dir() / "native" / f"{src.stem}-{key}.so"
    if out.is_file():
        return out
    with _building(out), tempfile.TemporaryDirectory(dir=out.parent) as tmp:
        if out.is_file():  # built by another process while this one waited
            return out
        tmp_so = Path(tmp) / out.name
        run_compiler(cc + [*flags, "-std=c99", "-Wall", "-shared", "-fPIC", "-o", str(tmp_so), str(src), "-lm"],
                     f"compiling {src}")
        os.replace(tmp_so, out)
    return out


def _sources(name: str, plants_dir: Path = PLANTS_DIR) -> dict[str, bytes]:
    files = {f"{name}.toml": (plants_dir / f"{name}.toml").read_bytes(),
             f"{name}.c": (plants_dir / f"{name}.c").read_bytes()}
    for g in GLUE_FILES:
        files[g] = (GLUE_DIR / g).read_bytes()
    return files


def build(name: str, interfaces: tuple[str, ...] | None = None, fmi_version: str = "2.0",
          plants_dir: Path = PLANTS_DIR) -> Path:
    """Return the path of plant NAME's .fmu, building it first if the cache has no current one.

    ``plants_dir`` holds NAME.toml and NAME.c (default ``fmus/plants``; the benchmarks keep their own
    small plants in ``bench/fmus``).

    ``interfaces`` selects the FMI interfaces of the build (default: those the plant declares);
    ``("me",)`` builds a model-exchange-only FMU, ``("cs",)`` a co-simulation-only one.
    ``fmi_version="3.0"`` builds an FMI 3.0 FMU from the same sources (co-simulation unless
    ``interfaces`` asks for model exchange too or instead).
    """
    import fmpy

    iface = load_interface(name, plants_dir)
    if fmi_version not in FMI_VERSIONS:
        raise BuildError(f"FMI version must be one of {FMI_VERSIONS}, got {fmi_version!r}")
    if fmi_version == "3.0":
        interfaces = interfaces or ("cs",)
    interfaces = tuple(i for i in INTERFACES if i in (interfaces or iface.interfaces))
    unsupported = set(interfaces) - set(iface.interfaces)
    if unsupported or not interfaces:
        raise BuildError(f"plant {name!r} supports interfaces {iface.interfaces}, not {tuple(sorted(unsupported))}")
    cc = compiler()
    headers = _fmi_headers_dir()
    sources = _sources(name, plants_dir)
    h = hashlib.sha256()
    for k in sorted(sources):
        h.update(k.encode() + b"\0" + sources[k] + b"\0")
    h.update(Path(__file__).read_bytes())
    for hdr in ("fmi2Functions.h", "fmi3Functions.h"):
        h.update((headers / hdr).read_bytes())
    h.update(_compiler_identity(cc).encode())
    platform = fmpy.platform if fmi_version == "2.0" else fmpy.platform_tuple
    h.update(f"{interfaces}{platform}{fmi_version}".encode())
    key = h.hexdigest()
    suffix = "" if interfaces == iface.interfaces else "_" + "_".join(interfaces)
    if fmi_version == "3.0":
        suffix = "_fmi3" + ("" if interfaces == ("cs",) else "_" + "_".join(interfaces))
    out_dir = cache_dir() / "fmus" / f"{name}{suffix}-{key[:16]}"
    fmu_path = out_dir / f"{name}{suffix}.fmu"
    if fmu_path.is_file():
        return fmu_path
    with _building(fmu_path):
        if not fmu_path.is_file():  # else built by another process while this one waited
            _compile_fmu(name, iface, interfaces, fmi_version, key, sources, cc, headers, platform, out_dir, fmu_path)
    return fmu_path


def _compile_fmu(name, iface, interfaces, fmi_version, key, sources, cc, headers, platform, out_dir, fmu_path):
    """Generate, compile and zip plant ``name``'s FMU into ``fmu_path`` (see :func:`build`)."""
    import fmpy

    guid = "{" + str(uuid.UUID(key[:32])) + "}"
    header = generate_header(iface, interfaces, guid)
    if fmi_version == "2.0":
        md = generate_model_description(iface, interfaces, guid)
    else:
        md = generate_model_description_fmi3(iface, guid, interfaces)
    glue = "fmi2_glue.c" if fmi_version == "2.0" else "fmi3_glue.c"
    unit = (f'/* generated by fmus/build.py: the {name} FMU (FMI {fmi_version}) as one translation unit */\n'
            f'#include "{name}_vars.h"\n#include "model.h"\n#include "{name}.c"\n#include "{glue}"\n')
    out_dir.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=out_dir) as tmp:
        src = Path(tmp) / "sources"
        src.mkdir()
        for k, data in sources.items():
            (src / k).write_bytes(data)
        (src / f"{name}_vars.h").write_text(header)
        (src / f"{name}_fmu.c").write_text(unit)
        binary = Path(tmp) / "binaries" / platform / f"{name}{fmpy.sharedLibraryExtension}"
        binary.parent.mkdir(parents=True)
        run_compiler(cc + ["-shared", "-fPIC", "-O2", "-std=c99", "-Wall", "-Wno-unused-function",
                           "-fvisibility=hidden", f"-I{src}", f"-I{headers}", "-o", str(binary),
                           str(src / f"{name}_fmu.c"), "-lm"], f"building the {name} FMU")
        tmp_fmu = Path(tmp) / "out.fmu"
        with zipfile.ZipFile(tmp_fmu, "w", zipfile.ZIP_DEFLATED) as z:
            z.writestr("modelDescription.xml", md)
            z.write(binary, f"binaries/{platform}/{binary.name}")
            for f in sorted(src.iterdir()):
                z.write(f, f"sources/{f.name}")
        os.replace(tmp_fmu, fmu_path)
