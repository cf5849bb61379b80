"""SSP systems: `fmulink run system.ssp`, `fmulink export-ssp`, FMPy's reader on what fmulink writes,
nested systems flattened through their connectors, unit conversions and LinearTransformations on
connections, parameter mappings, and one clear error for each kind of bad or unsupported archive."""

from __future__ import annotations

import json
import math
import zipfile
from pathlib import Path

import pytest
from fmpy.ssp.ssd import read_ssd
from fmpy.util import read_csv

import fmus
from cosim.ssp import load as ssp_load
from fmus.build import build
from tests.conftest import assert_one_line_error
from tests.test_conformance import pythonfmu_ramp  # noqa: F401  (the fixture: an FMU another exporter wrote)

SSD_HEAD = ('<?xml version="1.0" encoding="UTF-8"?>\n'
            '<ssd:SystemStructureDescription xmlns:ssc="http://ssp-standard.org/SSP1/SystemStructureCommon"'
            ' xmlns:ssd="http://ssp-standard.org/SSP1/SystemStructureDescription"'
            ' xmlns:ssv="http://ssp-standard.org/SSP1/SystemStructureParameterValues"'
            ' xmlns:ssm="http://ssp-standard.org/SSP1/SystemStructureParameterMapping"'
            ' version="{version}" name="sys">\n')


def write_ssp(path: Path, body: str, files: dict[str, Path | str] | None = None, version: str = "1.0") -> Path:
    """An .ssp archive: SystemStructure.ssd = head + body, plus `files` (archive name -> path or text)."""
    with zipfile.ZipFile(path, "w") as z:
        z.writestr("SystemStructure.ssd", SSD_HEAD.format(version=version) + body + "</ssd:SystemStructureDescription>\n")
        for name, src in (files or {}).items():
            if isinstance(src, Path):
                z.write(src, name)
            else:
                z.writestr(name, src)
    return path


def component(name: str, connectors: str = "", bindings: str = "") -> str:
    return (f'<ssd:Component name="{name}" type="application/x-fmu-sharedlibrary" source="resources/{name}.fmu">'
            f'{"<ssd:Connectors>" + connectors + "</ssd:Connectors>" if connectors else ""}{bindings}</ssd:Component>')


def system(elements: str, connections: str = "", extra: str = "", experiment: str = "") -> str:
    return (f'<ssd:System name="sys">{extra}<ssd:Elements>{elements}</ssd:Elements>'
            f'{"<ssd:Connections>" + connections + "</ssd:Connections>" if connections else ""}</ssd:System>'
            f"{experiment}")


def connection(a: str, b: str) -> str:
    (ea, ca), (eb, cb) = a.split("."), b.split(".")
    return f'<ssd:Connection startElement="{ea}" startConnector="{ca}" endElement="{eb}" endConnector="{cb}"/>'


STOCHASTIC = fmus.path("stochastic")
EXPERIMENT = '<ssd:DefaultExperiment startTime="0" stopTime="30"/>'


@pytest.fixture
def mixed_scenario(tmp_path, c_fmu, pythonfmu_ramp):  # noqa: F811
    """A scenario of the project's plants, an FMU exported by pythonfmu and a C FMU with resources."""
    probe = c_fmu("probe2", resources={"config.txt": "0.25\n"})
    path = tmp_path / "mixed.toml"
    path.write_text(f'''
[simulation]
stop_time = 30.0
step = 1.0
seed = 11
plant = "a"

[plants.ramp]
fmu = "{pythonfmu_ramp}"
start_values = {{ slope = 0.25 }}

[plants.a]
fmu = "stochastic"

[plants.b]
fmu = "stochastic"
start_values = {{ Qw = 0.5, x0 = 2.0 }}

[plants.probe]
fmu = "{probe}"
start_values = {{ e = 0.5 }}

[[connections]]
from = "ramp.y"
to = "a.r"

[[connections]]
from = "a.y"
to = "b.r"

[[connections]]
from = "b.y"
to = "probe.a"
''')
    return path


@pytest.mark.slow
def test_export_then_run_is_the_scenario_bit_for_bit(cli, tmp_path, mixed_scenario):
    direct = cli("run", str(mixed_scenario), "--out", str(tmp_path / "direct"), "--json")
    assert direct.returncode == 0, direct.stderr
    exported = cli("export-ssp", str(mixed_scenario), str(tmp_path / "mixed.ssp"))
    assert exported.returncode == 0, exported.stderr
    ssd = read_ssd(str(tmp_path / "mixed.ssp"), validate=True)  # FMPy's reader, with its schema
    assert [c.name for c in ssd.system.elements] == ["ramp", "a", "b", "probe"]
    assert [(c.startElement, c.startConnector, c.endElement, c.endConnector) for c in ssd.system.connections] == [
        ("ramp", "y", "a", "r"), ("a", "y", "b", "r"), ("b", "y", "probe", "a")]
    b = ssd.system.elements[2]
    params = {p.name: p.value for p in b.parameterBindings[0].parameterValues[0].parameters}
    assert params == {"Qw": "0.5", "x0": "2.0", "seed": "13"}  # the derived seed is written, so the rerun is exact
    via_ssp = cli("run", str(tmp_path / "mixed.ssp"), "--out", str(tmp_path / "ssp"), "--json")
    assert via_ssp.returncode == 0, via_ssp.stderr
    assert (tmp_path / "direct" / "results.csv").read_bytes() == (tmp_path / "ssp" / "results.csv").read_bytes()
    rows = read_csv(str(tmp_path / "ssp" / "results.csv"))
    assert len(rows) == 31 and rows["ramp.y"][-1] == pytest.approx(7.5)  # slope 0.25 over 30 s: bound and run


def test_a_hand_written_ssp_with_parameter_sets_and_prefixes(cli, tmp_path):
    ssv = ('<?xml version="1.0" encoding="UTF-8"?>\n<ssv:ParameterSet xmlns:ssv="http://ssp-standard.org/SSP1/'
           'SystemStructureParameterValues" version="1.0" name="noise"><ssv:Parameters>'
           '<ssv:Parameter name="Qw"><ssv:Real value="0"/></ssv:Parameter>'
           '<ssv:Parameter name="Rv"><ssv:Real value="0"/></ssv:Parameter></ssv:Parameters></ssv:ParameterSet>')
    system_binding = ('<ssd:ParameterBindings><ssd:ParameterBinding source="params/noise.ssv" prefix="b."/>'
                      '</ssd:ParameterBindings>')
    inline = ('<ssd:ParameterBindings><ssd:ParameterBinding><ssd:ParameterValues><ssv:ParameterSet version="1.0"'
              ' name="a"><ssv:Parameters><ssv:Parameter name="x0"><ssv:Real value="3"/></ssv:Parameter>'
              '</ssv:Parameters></ssv:ParameterSet></ssd:ParameterValues></ssd:ParameterBinding></ssd:ParameterBindings>')
    body = system(component("a", bindings=inline) + component("b"), connection("a.y", "b.r"), extra=system_binding,
                  experiment=EXPERIMENT)
    ssp = write_ssp(tmp_path / "hand.ssp", body, {"resources/a.fmu": STOCHASTIC, "resources/b.fmu": STOCHASTIC,
                                                   "params/noise.ssv": ssv}, version="2.0")
    proc = cli("run", str(ssp), "--out", str(tmp_path / "r"), "--json")
    assert proc.returncode == 0, proc.stderr
    s = json.loads(proc.stdout.strip().splitlines()[-1])
    assert s["steps"] == 30  # the components' own step (1 s) on the DefaultExperiment's 30 s
    rows = read_csv(s["results"])
    assert rows["a.x"][0] == 3.0  # the inline binding on the component
    # Rv = 0 through the system-level .ssv with prefix "b.": y = x^2 / 20 without noise
    assert rows["b.y"] == pytest.approx(rows["b.x"] ** 2 / 20, rel=1e-12, abs=1e-15)
    assert rows["a.y"] != pytest.approx(rows["a.x"] ** 2 / 20, rel=1e-6)  # a keeps its noise


BAD = {
    "not a zip": (lambda d: (d / "x.ssp").write_text("PK? no"), "not an SSP (not a zip archive)"),
    "schema": (lambda d: write_ssp(d / "x.ssp", '<ssd:System name="sys"><ssd:Elements><ssd:Component '
                                   'source="resources/a.fmu"/></ssd:Elements></ssd:System>',
                                   {"resources/a.fmu": STOCHASTIC}),
               "does not validate against the SSP schema"),
    "no variable": (lambda d: write_ssp(d / "x.ssp", system(component("a") + component("b"), connection("a.y", "b.nope")),
                                        {"resources/a.fmu": STOCHASTIC, "resources/b.fmu": STOCHASTIC}),
                    "Connection a.y -> b.nope: component 'b' (b.fmu) has no variable 'nope'"),
    "missing fmu": (lambda d: write_ssp(d / "x.ssp", system(component("a") + component("b")),
                                        {"resources/a.fmu": STOCHASTIC}),
                    "Component 'b': its FMU 'resources/b.fmu' is missing from the archive"),
    "mapping transformation": (lambda d: write_ssp(d / "x.ssp", system(
        component("a") + component("b"),
        '<ssd:Connection startElement="a" startConnector="y" endElement="b" endConnector="r">'
        '<ssc:BooleanMappingTransformation><ssc:MapEntry source="true" target="false"/>'
        '</ssc:BooleanMappingTransformation></ssd:Connection>'),
        {"resources/a.fmu": STOCHASTIC, "resources/b.fmu": STOCHASTIC}),
        "Connection a.y -> b.r: BooleanMappingTransformation is not supported"),
    "incompatible units": (lambda d: write_ssp(d / "x.ssp", system(
        component("a", '<ssd:Connector name="y" kind="output"><ssc:Real unit="m"/></ssd:Connector>')
        + component("b", '<ssd:Connector name="r" kind="input"><ssc:Real unit="s"/></ssd:Connector>'),
        connection("a.y", "b.r")).replace('<ssd:System name="sys">', '<ssd:System name="sys">', 1)
        + '<ssd:Units><ssc:Unit name="m"><ssc:BaseUnit m="1"/></ssc:Unit><ssc:Unit name="s"><ssc:BaseUnit s="1"/>'
        '</ssc:Unit></ssd:Units>', {"resources/a.fmu": STOCHASTIC, "resources/b.fmu": STOCHASTIC}),
        "Connection a.y -> b.r: cannot convert 'm' to 's' (different base units)"),
    "outside": (lambda d: write_ssp(d / "x.ssp", system(
        '<ssd:Component name="a" type="application/x-fmu-sharedlibrary" source="../a.fmu"/>')),
        "Component 'a': source '../a.fmu' is not a path inside the archive"),
}


@pytest.mark.parametrize("case", list(BAD))
def test_bad_ssp_gives_one_clear_error(cli, tmp_path, case):
    make, needle = BAD[case]
    make(tmp_path)
    proc = cli("run", str(tmp_path / "x.ssp"), "--out", str(tmp_path / "r"))
    assert_one_line_error(proc, "x.ssp", needle)
    assert not (tmp_path / "r").exists()  # refused before anything ran


def test_export_refuses_what_ssp_cannot_hold(cli, tmp_path):
    proc = cli("export-ssp", "uav_guidance", str(tmp_path / "x.ssp"))
    assert_one_line_error(proc, "cannot export")
    assert not (tmp_path / "x.ssp").exists()


GAIN = build("gain", plants_dir=Path(__file__).resolve().parent.parent / "bench" / "fmus")  # y = k u + g w + b


def gain(name: str, k: float = 1.0, b: float = 0.0, connectors: str = "", mapping: str = "") -> str:
    values = (f'<ssd:ParameterBindings><ssd:ParameterBinding><ssd:ParameterValues><ssv:ParameterSet version="1.0"'
              f' name="{name}"><ssv:Parameters><ssv:Parameter name="k"><ssv:Real value="{k}"/></ssv:Parameter>'
              f'<ssv:Parameter name="b"><ssv:Real value="{b}"/></ssv:Parameter></ssv:Parameters></ssv:ParameterSet>'
              f'</ssd:ParameterValues>{mapping}</ssd:ParameterBinding></ssd:ParameterBindings>')
    return (f'<ssd:Component name="{name}" type="application/x-fmu-sharedlibrary" source="resources/gain.fmu">'
            f'{"<ssd:Connectors>" + connectors + "</ssd:Connectors>" if connectors else ""}{values}</ssd:Component>')


def test_a_nested_system_is_flattened_with_its_connectors_joined(cli, tmp_path):
    """src -> (inner: connector in -> amp.u, amp.y -> connector out) -> sink, a LinearTransformation on each
    side of the connector (composed into one), and a binding on the outer system into the inner one: the
    same run as the flat system src -> amp -> sink with the composed transformation, bit for bit."""
    inner = ('<ssd:System name="inner"><ssd:Connectors><ssd:Connector name="in" kind="input"/>'
             '<ssd:Connector name="out" kind="output"/></ssd:Connectors><ssd:Elements>' + gain("amp", k=3.0)
             + '</ssd:Elements><ssd:Connections>'
             '<ssd:Connection startConnector="in" endElement="amp" endConnector="u">'
             '<ssc:LinearTransformation factor="0.5"/></ssd:Connection>'
             '<ssd:Connection startElement="amp" startConnector="y" endConnector="out"/></ssd:Connections></ssd:System>')
    outer_binding = ('<ssd:ParameterBindings><ssd:ParameterBinding><ssd:ParameterValues><ssv:ParameterSet '
                     'version="1.0" name="o"><ssv:Parameters><ssv:Parameter name="inner.amp.b"><ssv:Real value="0.5"/>'
                     '</ssv:Parameter></ssv:Parameters></ssv:ParameterSet></ssd:ParameterValues></ssd:ParameterBinding>'
                     '</ssd:ParameterBindings>')
    files = {"resources/gain.fmu": GAIN}
    experiment = '<ssd:DefaultExperiment startTime="0" stopTime="0.05"/>'
    nested = write_ssp(tmp_path / "nested.ssp", system(
        gain("src", k=0.0, b=2.0) + inner + gain("sink", k=-1.0),
        '<ssd:Connection startElement="src" startConnector="y" endElement="inner" endConnector="in">'
        '<ssc:LinearTransformation factor="4" offset="1"/></ssd:Connection>' + connection("inner.out", "sink.u"),
        extra=outer_binding,
        experiment=experiment), files)
    flat = write_ssp(tmp_path / "flat.ssp", system(
        gain("src", k=0.0, b=2.0) + gain("inner_amp", k=3.0, b=0.5) + gain("sink", k=-1.0),
        '<ssd:Connection startElement="src" startConnector="y" endElement="inner_amp" endConnector="u">'
        '<ssc:LinearTransformation factor="2" offset="0.5"/></ssd:Connection>'  # 0.5 (4 x + 1)
        + connection("inner_amp.y", "sink.u"), experiment=experiment), files)
    out = {}
    for tag, path in (("nested", nested), ("flat", flat)):
        proc = cli("run", str(path), "--out", str(tmp_path / tag), "--json", "--algorithm", "gauss-seidel")
        assert proc.returncode == 0, proc.stderr
        out[tag] = read_csv(str(tmp_path / tag / "results.csv"))
        summary = json.loads((tmp_path / tag / "summary.json").read_text())
        assert summary["coupling"]["order"] == ["src", "inner_amp", "sink"]
    assert set(out["nested"].dtype.names) == set(out["flat"].dtype.names)
    for name in out["flat"].dtype.names:  # bit for bit (the nested system's plant comes after the outer ones)
        assert out["nested"][name].tobytes() == out["flat"][name].tobytes(), name
    rows = read_csv(str(tmp_path / "nested" / "results.csv"))
    assert rows["sink.y"][-1] == -(3.0 * (0.5 * (4 * 2.0 + 1)) + 0.5)


def test_unit_conversions_and_linear_transformations_on_connections(cli, tmp_path):
    """deg -> rad by the connectors' units (ssd:Units), a LinearTransformation (2 x + 1) on another
    connection, and both on one connection through a system connector: the inputs receive the converted
    values; and the scenario's own factor/offset export to an .ssp that reads back the same."""
    units = ('<ssd:Units><ssc:Unit name="deg"><ssc:BaseUnit rad="1" factor="0.017453292519943295"/></ssc:Unit>'
             '<ssc:Unit name="rad"><ssc:BaseUnit rad="1"/></ssc:Unit></ssd:Units>')
    deg_out = '<ssd:Connector name="y" kind="output"><ssc:Real unit="deg"/></ssd:Connector>'
    rad_in = '<ssd:Connector name="u" kind="input"><ssc:Real unit="rad"/></ssd:Connector>'
    linear = ('<ssd:Connection startElement="src" startConnector="y" endElement="lin" endConnector="u">'
              '<ssc:LinearTransformation factor="2" offset="1"/></ssd:Connection>')
    body = system(gain("src", k=0.0, b=30.0, connectors=deg_out) + gain("conv", connectors=rad_in) + gain("lin"),
                  connection("src.y", "conv.u") + linear,
                  experiment=units + '<ssd:DefaultExperiment startTime="0" stopTime="0.03"/>')
    path = write_ssp(tmp_path / "units.ssp", body, {"resources/gain.fmu": GAIN})
    proc = cli("run", str(path), "--out", str(tmp_path / "r"), "--json")
    assert proc.returncode == 0, proc.stderr
    rows = read_csv(str(tmp_path / "r" / "results.csv"))
    assert rows["conv.y"][-1] == pytest.approx(math.radians(30.0), rel=1e-15)
    assert rows["lin.y"][-1] == 2 * 30.0 + 1
    summary = json.loads((tmp_path / "r" / "summary.json").read_text())
    assert summary["stepping"] == "python" and "converts" in summary["stepping_reason"]
    # the scenario's factor / offset, exported as a LinearTransformation and read back
    from cosim import scenario as sc
    from cosim import ssp

    toml = tmp_path / "s.toml"
    toml.write_text(f'[simulation]\nstop_time = 0.03\nstep = 0.01\nplant = "a"\n[plants.a]\nfmu = "{GAIN}"\n'
                    f'start_values = {{ k = 0.0, b = 4.0 }}\n[plants.b]\nfmu = "{GAIN}"\n'
                    '[[connections]]\nfrom = "a.y"\nto = "b.u"\nfactor = -0.5\noffset = 3.0\n')
    back = ssp.load(ssp.export(sc.load(toml), tmp_path / "s.ssp"))
    assert [(c.factor, c.offset) for c in back.connections] == [(-0.5, 3.0)]


@pytest.mark.parametrize("referenced", [False, True])
def test_a_parameter_mapping_renames_and_transforms_bound_values(cli, tmp_path, referenced):
    """A parameter set naming 'gain_dB'-style parameters of another tool, mapped onto the FMU's names by an
    .ssm (inline or referenced): 'gain' -> k (times 2), 'bias' -> b; an unmapped name passes as it is."""
    entries = ('<ssm:MappingEntry source="gain" target="k"><ssc:LinearTransformation factor="2"/></ssm:MappingEntry>'
               '<ssm:MappingEntry source="bias" target="b"/>')
    ssm = ('<?xml version="1.0" encoding="UTF-8"?>\n<ssm:ParameterMapping xmlns:ssm="http://ssp-standard.org/SSP1/'
           'SystemStructureParameterMapping" xmlns:ssc="http://ssp-standard.org/SSP1/SystemStructureCommon" '
           f'version="1.0">{entries}</ssm:ParameterMapping>')
    mapping = ('<ssd:ParameterMapping source="params/map.ssm"/>' if referenced else
               f'<ssd:ParameterMapping><ssm:ParameterMapping version="1.0">{entries}</ssm:ParameterMapping>'
               '</ssd:ParameterMapping>')
    binding = ('<ssd:ParameterBindings><ssd:ParameterBinding><ssd:ParameterValues><ssv:ParameterSet version="1.0"'
               ' name="p"><ssv:Parameters><ssv:Parameter name="gain"><ssv:Real value="1.5"/></ssv:Parameter>'
               '<ssv:Parameter name="bias"><ssv:Real value="0.25"/></ssv:Parameter><ssv:Parameter name="g">'
               '<ssv:Real value="7"/></ssv:Parameter></ssv:Parameters></ssv:ParameterSet></ssd:ParameterValues>'
               f'{mapping}</ssd:ParameterBinding></ssd:ParameterBindings>')
    comp = ('<ssd:Component name="a" type="application/x-fmu-sharedlibrary" source="resources/gain.fmu">'
            f'{binding}</ssd:Component>')
    files = {"resources/gain.fmu": GAIN} | ({"params/map.ssm": ssm} if referenced else {})
    path = write_ssp(tmp_path / "map.ssp", system(comp, experiment='<ssd:DefaultExperiment startTime="0" '
                                                                   'stopTime="0.02"/>'), files)
    scenario = ssp_load(path)
    assert dict(scenario.plants[0].start_values) == {"k": 3.0, "b": 0.25, "g": 7.0}
    proc = cli("run", str(path), "--out", str(tmp_path / "r"), "--json")
    assert proc.returncode == 0, proc.stderr


def test_a_linear_transformation_gives_libcosims_values(cli, tmp_path):
    """The same .ssp in libcosim (the Open Simulation Platform's master, which reads SSP and applies
    ssc:LinearTransformation; it does not convert by connector units, so only the transformation is
    compared): the transformed input and the output it drives, at the end of the run."""
    pytest.importorskip("libcosimpy", reason="libcosimpy is in the test extra: pip install '.[test]'")
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver

    io = ('<ssd:Connector name="u" kind="input"><ssc:Real/></ssd:Connector>'
          '<ssd:Connector name="y" kind="output"><ssc:Real/></ssd:Connector>')  # libcosim needs them declared
    linear = ('<ssd:Connection startElement="src" startConnector="y" endElement="lin" endConnector="u">'
              '<ssc:LinearTransformation factor="-1.5" offset="0.25"/></ssd:Connection>')
    body = system(gain("src", k=0.0, b=3.0, connectors=io) + gain("lin", k=2.0, connectors=io), linear,
                  experiment='<ssd:DefaultExperiment startTime="0" stopTime="0.05"/>')
    path = write_ssp(tmp_path / "lin.ssp", body, {"resources/gain.fmu": GAIN})
    proc = cli("run", str(path), "--out", str(tmp_path / "r"), "--json")
    assert proc.returncode == 0, proc.stderr
    ours = read_csv(str(tmp_path / "r" / "results.csv"))
    log_output_level(CosimLogLevel.ERROR)
    ex = CosimExecution.from_ssp_file(str(path), step_size=10_000_000)
    obs = CosimObserver.create_last_value()
    ex.add_observer(obs)
    assert ex.simulate_until(50_000_000)
    index = {i.name.decode(): i.index for i in ex.slave_infos()}
    variables = {v.name: v.valueReference for v in fmus_md(GAIN).modelVariables}
    u, y = obs.last_real_values(index["lin"], [variables["u"], variables["y"]])
    assert (u, y) == (-1.5 * 3.0 + 0.25, 2.0 * (-1.5 * 3.0 + 0.25)) and ours["lin.y"][-1] == y


def fmus_md(path):
    import fmpy

    return fmpy.read_model_description(str(path), validate=False)
