"""FMI conformance against FMPy: `fmulink run --plant X.fmu` records what `fmpy.simulate_fmu(X)` records.

The FMUs: one exported by another tool in this session (pythonfmu, FMI 2.0 co-simulation), the
project's own plants in every build (FMI 2.0 and 3.0, co-simulation and model exchange), and the C
probes in tests/fmus written for what exporters do not exercise (termination requests, every
variable type, arrays, time and state events, resources, fmi2Error from doStep), and a stiff one (the
Robertson problem). Each is run by the CLI as a user runs it and by FMPy with its defaults (model
exchange: CVode in both; ``me-euler``: fixed-step Euler in both), and the results are compared value
by value at fmulink's output times. The tolerance covers rounding only: FMPy's communication points
are float sums (start + n * interval, steps as their differences), fmulink's are exact integer
nanoseconds, so values agree to a few ulps, not bit for bit.
"""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap

import fmpy
import numpy as np
import pytest
from fmpy.util import read_csv

import fmus
from tests.conformance import differences, on_grid
from tests.conftest import assert_one_line_error

RTOL, ATOL = 1e-9, 1e-12


MODES = ["cs", "me", "me-euler"]  # co-simulation; model exchange with both tools' default (CVode), with Euler


def run_both(cli, tmp_path, fmu, mode="cs", tag="r"):
    """fmulink's run (summary, results) and FMPy's result for the same FMU with both tools' defaults
    (``mode`` "me-euler": model exchange with FMPy's fixed-step Euler in both); FMPy's rows at fmulink's
    output times when FMPy also recorded events."""
    interface, _, solver = mode.partition("-")
    args = ["--solver", solver] if solver else []
    proc = cli("run", "--plant", str(fmu), "--interface", interface, *args, "--out", str(tmp_path / tag), "--json",
               "--no-plot")  # the results are compared; a plot is drawn by the tests of runs
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout.strip().splitlines()[-1])
    assert summary["plot"] is None and not (tmp_path / tag / "plot.png").exists()
    ours = read_csv(summary["results"])
    if interface == "cs":
        return summary, ours, fmpy.simulate_fmu(str(fmu))
    if solver == "euler":
        return summary, ours, fmpy.simulate_fmu(str(fmu), fmi_type="ModelExchange", solver="Euler",
                                                record_events=False)
    ref = fmpy.simulate_fmu(str(fmu), fmi_type="ModelExchange")
    if summary["ended_by"]["by"] == "stop_time":  # both ran to the end
        assert np.isclose(ours["time"][-1], ref["time"][-1], rtol=1e-12)
    return summary, ours, on_grid(ref, ours["time"])


@pytest.mark.parametrize("interface", MODES)
def test_fmi2_probe_with_events_every_type_and_resources(cli, tmp_path, c_fmu, interface):
    fmu = c_fmu("probe2", resources={"config.txt": "0.25\n"})
    summary, ours, ref = run_both(cli, tmp_path, fmu, interface)
    assert differences(ours, ref, RTOL, ATOL) == []
    assert summary["ended_by"] == {"by": "stop_time", "time_s": 2.0}
    assert np.all(ours["offset"] == 0.25)  # read from resources/config.txt
    assert ours["bounces"][-1] >= 3  # state events handled
    assert ours["phase"][0] == 1 and ours["phase"][-1] == 2 and ours["late"][-1] == 1  # the time event at 0.5 s
    assert ours["late"][np.searchsorted(ours["time"], 0.5)] == 1 and ours["late"][np.searchsorted(ours["time"], 0.5) - 1] == 0


@pytest.mark.parametrize("interface", MODES)
def test_fmu_requested_termination_is_a_normal_end(cli, tmp_path, c_fmu, interface):
    """FMI 2.0: doStep returns fmi2Discard with fmi2Terminated; model exchange: terminateSimulation.
    The run ends ok at that step, recorded as FMPy records it, and the summary says who ended it."""
    fmu = c_fmu("probe2", resources={"config.txt": "0.25 1.01\n"})
    summary, ours, ref = run_both(cli, tmp_path, fmu, interface)
    assert differences(ours, ref, RTOL, ATOL) == []
    assert summary["status"] == "ok" and summary["complete"] is True
    assert summary["ended_by"]["by"] == "plant" and summary["ended_by"]["plant"] == "plant"
    if interface == "cs":  # the terminating step is recorded (at fmi2LastSuccessfulTime)
        assert summary["ended_by"]["time_s"] == pytest.approx(1.012) and ours["time"][-1] == pytest.approx(1.012)
    else:  # FMPy does not record the model-exchange step that asked to terminate
        assert summary["ended_by"]["time_s"] == pytest.approx(1.01) and ours["time"][-1] == pytest.approx(1.008)
    proc = cli("run", "--plant", str(fmu), "--interface", interface[:2], "--out", str(tmp_path / "text"))
    assert proc.returncode == 0 and "requested termination" in proc.stdout


def test_error_from_do_step_keeps_the_recording(cli, tmp_path, c_fmu):
    fmu = c_fmu("probe2", resources={"config.txt": "0.25 1e9 1.0\n"})
    proc = cli("run", "--plant", str(fmu), "--out", str(tmp_path / "r"))
    assert_one_line_error(proc, "fmi2DoStep returned fmi2Error at t = 1 s", "fail_at reached")
    summary = json.loads((tmp_path / "r" / "summary.json").read_text())
    assert summary["status"] == "incomplete" and summary["ended_by"]["by"] == "error"
    assert read_csv(str(tmp_path / "r" / "results.csv"))["time"][-1] == pytest.approx(1.0)


def test_fmu_without_its_resources_fails_to_instantiate_clearly(cli, tmp_path, c_fmu):
    proc = cli("run", "--plant", str(c_fmu("probe2")), "--out", str(tmp_path / "r"))
    assert_one_line_error(proc, "fmi2Instantiate failed", "cannot read resources/config.txt")


@pytest.mark.parametrize("interface", MODES)
@pytest.mark.parametrize("stop_at", ["1e9", "0.55"])
def test_fmi3_probe_every_type_arrays_events_termination(cli, tmp_path, c_fmu, interface, stop_at):
    fmu = c_fmu("probe3", resources={"config.txt": stop_at + "\n"}, fmi3=True)
    summary, ours, ref = run_both(cli, tmp_path, fmu, interface)
    assert differences(ours, ref, RTOL, ATOL) == []
    assert {"f32", "i8", "u8", "i16", "u16", "i32", "u32", "i64", "u64", "flag", "level", "arr[3]",
            "mat[2][1]"} <= set(ours.dtype.names)
    assert ours["u64"][-1] == ref["u64"][-1].astype(float) and ours["mat[2][2]"][-1] == ref["mat"][-1][1, 1]
    assert summary["ended_by"]["by"] == ("stop_time" if stop_at == "1e9" else "plant")


def _builds():
    for name in fmus.PLANTS:
        declared = fmus.build.load_interface(name).interfaces
        for version in ("2.0", "3.0"):
            for interface in [m for m in MODES if m[:2] in declared]:
                yield pytest.param(name, version, interface, id=f"{name}-fmi{version[0]}-{interface}")


@pytest.mark.parametrize("name,version,interface", list(_builds()))
def test_own_plants_in_every_build_agree_with_fmpy(cli, tmp_path, name, version, interface):
    fmu = fmus.path(name, (interface[:2],), version)
    summary, ours, ref = run_both(cli, tmp_path, fmu, interface)
    assert differences(ours, ref, RTOL, ATOL) == []
    assert summary["status"] == "ok" and len(ours) > 100


def test_a_stiff_fmu_is_integrated_as_fmpy_does_by_default(cli, tmp_path, c_fmu):
    """The Robertson problem (tests/fmus/roberts.c) over FMPy's 1e8 s: CVode by default, as FMPy, to the
    same values; the fixed-step Euler on that grid diverges, one clear error."""
    fmu = c_fmu("roberts", fmi3=True)
    summary, ours, ref = run_both(cli, tmp_path, fmu, "me")
    assert differences(ours, ref, RTOL, ATOL) == []
    assert summary["ended_by"] == {"by": "stop_time", "time_s": 1e8} and len(ours) == 1001
    y = ours[-1]
    assert y["y1"] + y["y2"] + y["y3"] == pytest.approx(1.0, abs=1e-6) and 0 < y["y1"] < 1e-4  # mass kept, nearly spent
    proc = cli("run", "--plant", str(fmu), "--interface", "me", "--solver", "euler", "--out", str(tmp_path / "euler"))
    assert_one_line_error(proc, "roberts.fmu", "the state became non-finite in the step from t = 500000 s")


def test_fmi3_model_exchange_is_the_fmi2_integration_bit_for_bit(cli, tmp_path):
    runs = {}
    for version in ("2.0", "3.0"):
        proc = cli("run", "--plant", str(fmus.path("uav", ("me",), version)), "--interface", "me", "--solver", "rk4",
                   "--out", str(tmp_path / version), "--json")
        assert proc.returncode == 0, proc.stderr
        runs[version] = (tmp_path / version / "results.csv").read_text()
    assert runs["2.0"] == runs["3.0"]


PYTHONFMU_SLAVE = textwrap.dedent('''
    from pythonfmu import Boolean, Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer, Real


    class Ramp(Fmi2Slave):
        author = "fmulink tests"
        description = "a ramp with a step counter and a threshold flag"

        def __init__(self, **kwargs):
            super().__init__(**kwargs)
            self.slope, self.y, self.count, self.high = 2.0, 0.0, 0, False
            self.register_variable(Real("slope", causality=Fmi2Causality.parameter,
                                        variability=Fmi2Variability.tunable))
            self.register_variable(Real("y", causality=Fmi2Causality.output))
            self.register_variable(Integer("count", causality=Fmi2Causality.output,
                                           variability=Fmi2Variability.discrete))
            self.register_variable(Boolean("high", causality=Fmi2Causality.output,
                                           variability=Fmi2Variability.discrete))

        def do_step(self, current_time, step_size):
            self.y += self.slope * step_size
            self.count += 1
            self.high = self.y > 1.001  # not at a grid point, where rounding decides
            return True
''')


@pytest.fixture(scope="module")
def pythonfmu_ramp(tmp_path_factory):
    """An FMI 2.0 co-simulation FMU exported in this session by pythonfmu (another exporter, from PyPI)."""
    pytest.importorskip("pythonfmu", reason="pythonfmu is in the test extra: pip install '.[test]'")
    d = tmp_path_factory.mktemp("pythonfmu")
    (d / "Ramp.py").write_text(PYTHONFMU_SLAVE)
    subprocess.run([sys.executable, "-m", "pythonfmu", "build", "-f", str(d / "Ramp.py"), "-d", str(d)], check=True,
                   capture_output=True, timeout=300)
    return d / "Ramp.fmu"


def test_fmu_exported_by_pythonfmu_agrees_with_fmpy(cli, tmp_path, pythonfmu_ramp):
    summary, ours, ref = run_both(cli, tmp_path, pythonfmu_ramp)
    assert differences(ours, ref, RTOL, ATOL) == []
    assert set(ours.dtype.names) == {"time", "y", "count", "high"}
    assert ours["count"][-1] == 500 and ours["high"][-1] == 1


def test_termination_in_a_system_ends_the_run_after_the_others_step(c_fmu):
    """Two plants; the one that asks to terminate ends the run for both at that step, recorded, ok."""
    from cosim.master import Master
    from cosim.observers import MemoryRecorder
    from cosim.plant import Plant

    early = Plant(c_fmu("probe2", resources={"config.txt": "0 0.3\n"}), name="early")
    late = Plant(c_fmu("probe2", resources={"config.txt": "0 5\n"}), name="late")
    rec = MemoryRecorder()
    try:
        result = Master({"early": early, "late": late}, start_ns=0, stop_ns=2_000_000_000, step_ns=100_000_000,
                        record=[("early", "h"), ("late", "h")]).run([rec])
    finally:
        early.close(), late.close()
    assert result.complete and result.ended_by == {"plant": "early", "fmu": "probe2.fmu", "time_s": pytest.approx(0.3)}
    r = rec.result()
    assert r["time"][-1] == pytest.approx(0.3) and len(r) == 4
    assert r["early.h"][-1] == r["late.h"][-1]  # the same FMU and inputs: both stepped to 0.3 s


def test_fmi3_event_mode_is_entered_where_the_fmu_asks(cli, tmp_path, c_fmu):
    """An FMI 3.0 co-simulation FMU with event mode (tests/fmus/ticker3.c: a time event every 0.1 s on
    the 0.01 s grid): run as FMPy runs it with use_event_mode=True (FMPy also records a row after each
    event), the same values at fmulink's output times; the run steps in Python, saying why."""
    fmu = c_fmu("ticker3", fmi3=True)
    proc = cli("run", "--plant", str(fmu), "--out", str(tmp_path / "r"), "--json")
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout.strip().splitlines()[-1])
    assert "event mode" in summary["stepping_reason"]
    ours = read_csv(summary["results"])
    ref = on_grid(fmpy.simulate_fmu(str(fmu), use_event_mode=True), ours["time"])
    assert differences(ours, ref, RTOL, ATOL) == []
    assert ours["n"][-1] == 10


def test_fmi3_event_mode_steps_end_at_the_fmus_time_events(c_fmu):
    """Ticks off the grid (every 0.125 s on a 0.01 s grid): the master ends a step at the FMU's next time
    event (FMI 3.0: nextEventTime), so each tick is handled at its own time, as the standard specifies
    (FMPy handles it at the next grid point), and the grid is recorded as before."""
    from cosim.master import Master
    from cosim.observers import MemoryRecorder
    from cosim.plant import Plant

    plant = Plant(c_fmu("ticker3", fmi3=True), name="t")
    rec = MemoryRecorder()
    try:
        Master(plants={"t": plant}, start_ns=0, stop_ns=10**9, step_ns=10**7, start_values={"t": {"period": 0.125}},
               record=[("t", "n"), ("t", "t_tick")]).run([rec])
    finally:
        plant.close()
    t = np.array(rec.times) / 1e9
    n, t_tick = rec.values[:, 0], rec.values[:, 1]
    assert np.array_equal(n, np.floor(t / 0.125 + 1e-9))  # each tick counted from its own time on
    ticked = n > 0
    assert np.allclose(t_tick[ticked], n[ticked] * 0.125, rtol=0, atol=1e-12)  # handled at 0.125, 0.25, ...


def test_fmi3_clocks_an_output_clock_activates_a_connected_input_clock(cli, tmp_path, c_fmu):
    """tests/fmus/clocks3.c twice: a's output clock ticks every 0.1 s (a periodic time event, its
    clocked `count` incremented in that event); connected to b's triggered input clock, each tick
    activates b in the same instant, after a's event, so b's clocked `held` samples a's new count;
    the time-based input clock p_tick (constant interval) is scheduled by the master from the FMU's
    interval and shift (FMI 3.0 co-simulation, clocks in event mode; FMPy does not simulate clocks).
    The ticks and activations are recorded in clocks.csv and counted in summary.json."""
    fmu = c_fmu("clocks3", fmi3=True)
    f = tmp_path / "clocks.toml"
    f.write_text(f'[simulation]\nstop_time = 1.0\nstep = 0.01\nplant = "a"\n[plants.a]\nfmu = "{fmu}"\n'
                 f'[plants.b]\nfmu = "{fmu}"\nstart_values = {{ period = 0.37 }}\n'
                 '[[connections]]\nfrom = "a.out_tick"\nto = "b.in_tick"\n'
                 '[[connections]]\nfrom = "a.count"\nto = "b.u"\n'
                 '[output]\nrecord = ["a.count", "b.held", "b.activations", "a.p_count", "a.p_time"]\n')
    proc = cli("run", str(f), "--out", str(tmp_path / "r"), "--json")
    assert proc.returncode == 0, proc.stderr
    summary = json.loads((tmp_path / "r" / "summary.json").read_text())
    rows = read_csv(summary["results"])
    assert np.array_equal(rows["b.held"], rows["a.count"])  # sampled at every tick, in the tick's instant
    assert np.array_equal(rows["b.activations"], rows["a.count"]) and rows["a.count"][-1] == 10
    assert np.array_equal(rows["a.count"], np.floor(rows["time"] * 10 + 1e-9))
    assert np.array_equal(rows["a.p_count"], np.floor(rows["time"] * 4 + 1e-9) + 1)  # at 0, 0.25, ... (each its own)
    assert np.allclose(rows["a.p_time"], (rows["a.p_count"] - 1) * 0.25, rtol=0, atol=1e-12)
    # b's own output clock: 0.37 and 0.74 s; the periodic input clock p_tick (constant interval 0.25 s, from the
    # FMU's fmi3GetIntervalDecimal) scheduled by the master in both: 0, 0.25, 0.5, 0.75, 1.0
    assert summary["clocks"] == {"a.p_tick": 5, "b.p_tick": 5, "a.out_tick": 10, "b.out_tick": 2}
    ticks = (tmp_path / "r" / "clocks.csv").read_text().splitlines()
    assert ticks[0] == '"time","clock"' and ticks[1] == "0.0,a.p_tick" and "0.1,a.out_tick" in ticks
    assert "0.37,b.out_tick" in ticks and "0.75,b.p_tick" in ticks


def test_a_clock_connection_must_join_clocks(tmp_path, c_fmu):
    from base.errors import ScenarioError
    from cosim.master import Connection, Master
    from cosim.plant import Plant

    fmu = c_fmu("clocks3", fmi3=True)
    plants = {"a": Plant(fmu, name="a"), "b": Plant(fmu, name="b")}
    with pytest.raises(ScenarioError, match=r"connection a\.out_tick -> b\.u: a clock connection joins an output "
                                            r"clock to an input clock; b\.u is not an input clock"):
        Master(plants=plants, start_ns=0, stop_ns=10**9, step_ns=10**7, connections=[Connection("a", "out_tick",
                                                                                                 "b", "u")])


def test_an_fmu_that_declares_event_mode_and_refuses_it_is_stepped_without(cli, tmp_path, c_fmu):
    """hasEventMode="true" but fmi3InstantiateCoSimulation fails with eventModeUsed (the Reference FMUs'
    Roberts does this): instantiated again without event mode, as fmpy.simulate_fmu steps it by default, the
    same values as FMPy's, and the summary says why."""
    fmu = c_fmu("ticker3", fmi3=True, resources={"refuse_event_mode": ""})
    proc = cli("run", "--plant", str(fmu), "--out", str(tmp_path / "r"), "--json")
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout.strip().splitlines()[-1])
    assert summary["event_mode_refused"] == {"plant": "[Error] Event Mode is not supported."}
    assert summary["stepping"] == "compiled"
    ours = read_csv(summary["results"])
    assert differences(ours, fmpy.simulate_fmu(str(fmu)), RTOL, ATOL) == []


def test_a_run_whose_span_is_no_whole_number_of_intervals_ends_at_its_stop_time_as_fmpy(cli, tmp_path, c_fmu):
    """The Robertson FMU from 1e-5 s (as the Reference FMUs' Roberts starts): FMPy's grid start + n * 1e5 s
    with a shorter last step to 1e8 s; fmulink's the same, to the same values."""
    fmu = c_fmu("roberts", fmi3=True)
    proc = cli("run", "--plant", str(fmu), "--interface", "me", "--start-time", "1e-5", "--out", str(tmp_path / "r"),
               "--json")
    assert proc.returncode == 0, proc.stderr
    ours = read_csv(json.loads(proc.stdout.strip().splitlines()[-1])["results"])
    ref = on_grid(fmpy.simulate_fmu(str(fmu), fmi_type="ModelExchange", start_time=1e-5), ours["time"])
    assert ours["time"][-1] == 1e8 and len(ours) == 1001
    assert differences(ours, ref, 1e-9, 1e-12) == []
