"""SSP systems: `fmulink run system.ssp`, `fmulink export-ssp`, FMPy's reader on what fmulink writes,
and one clear error for each kind of bad or unsupported archive."""

from __future__ import annotations

import json
import zipfile
from pathlib import Path

import pytest
from fmpy.ssp.ssd import read_ssd
from fmpy.util import read_csv

import fmus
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
    "nested": (lambda d: write_ssp(d / "x.ssp", system(component("a") + '<ssd:System name="inner"/>'),
                                   {"resources/a.fmu": STOCHASTIC}),
               "nested System 'inner' is not supported"),
    "unit conversion": (lambda d: write_ssp(d / "x.ssp", system(
        component("a") + component("b"),
        '<ssd:Connection startElement="a" startConnector="y" endElement="b" endConnector="r">'
        '<ssc:LinearTransformation factor="2"/></ssd:Connection>'),
        {"resources/a.fmu": STOCHASTIC, "resources/b.fmu": STOCHASTIC}),
        "Connection a.y -> b.r: unit conversion (LinearTransformation) is not supported"),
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
