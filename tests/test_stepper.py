"""The master's compiled stepping path (cosim.stepper): chosen by itself when a run allows it, bit for
bit the Python loop's results (values, times, CSV bytes, errors, termination), and the Python loop
when it does not (with the reason in the summary)."""

from __future__ import annotations

import json
import math

import pytest

import fmus
from base.errors import ScenarioError, SimulationError
from cosim.master import Connection, Event, Master
from cosim.observers import MemoryRecorder
from cosim.plant import Plant
from tests.conftest import assert_one_line_error
from tests.test_ssp import mixed_scenario, pythonfmu_ramp  # noqa: F401  (fixtures)

S = 1_000_000_000


def both(make_plants, **master_kw):
    """Run the same system on the Python loop and on the compiled path: [(result, recorder, error)]."""
    out = []
    for stepping in ("python", "auto"):
        plants = make_plants()
        rec = MemoryRecorder()
        try:
            result, error = Master(plants=plants, stepping=stepping, **master_kw).run([rec]), None
        except SimulationError as e:
            result, error = e.result, str(e)
        finally:
            for p in plants.values():
                p.close()
        out.append((result, rec, error))
    return out


def assert_same(runs, compiled=True):
    (rp, mp, ep), (rc, mc, ec) = runs
    assert rp.stepping == "python" and rc.stepping == ("compiled" if compiled else "python"), rc.stepping_reason
    assert ep == ec
    assert (rp.steps, rp.end_ns, rp.complete, rp.ended_by) == (rc.steps, rc.end_ns, rc.complete, rc.ended_by)
    assert mp.times == mc.times and mp.columns == mc.columns
    assert mp.values.tobytes() == mc.values.tobytes()  # bit for bit, NaN payloads included


@pytest.mark.parametrize("name", ["stochastic", "two_link", "uav_open_loop", "ardupilot_quadrotor"])
def test_shipped_scenarios_step_compiled_bit_for_bit(cli, tmp_path, name):
    summaries = {}
    for stepping in ("python", "auto"):
        proc = cli("run", name, "--stepping", stepping, "--stop-time", "3", "--out", str(tmp_path / stepping), "--json",
                   "--no-plot")
        assert proc.returncode == 0, proc.stderr
        summaries[stepping] = json.loads(proc.stdout.strip().splitlines()[-1])
    assert summaries["python"]["stepping"] == "python"
    assert summaries["auto"]["stepping"] == "compiled" and summaries["auto"]["stepping_reason"] is None
    csv = [(tmp_path / s / "results.csv").read_bytes() for s in ("python", "auto")]
    assert csv[0] == csv[1] and csv[0].count(b"\n") > 3


def test_ssp_system_of_other_tools_fmus_steps_compiled_bit_for_bit(cli, tmp_path, mixed_scenario):  # noqa: F811
    """Four FMUs (pythonfmu's, a C probe with Integer/Enumeration/Boolean outputs, two plants), three
    connections, run from the exported .ssp on both paths."""
    assert cli("export-ssp", str(mixed_scenario), str(tmp_path / "m.ssp")).returncode == 0
    for stepping in ("python", "auto"):
        proc = cli("run", str(tmp_path / "m.ssp"), "--stepping", stepping, "--out", str(tmp_path / stepping), "--json")
        assert proc.returncode == 0, proc.stderr
        assert json.loads(proc.stdout.strip().splitlines()[-1])["stepping"] == ("python" if stepping == "python"
                                                                               else "compiled")
    assert (tmp_path / "python" / "results.csv").read_bytes() == (tmp_path / "auto" / "results.csv").read_bytes()


def test_multirate_events_fmi2_and_fmi3_in_one_system():
    def plants():
        return {"a": Plant(fmus.path("stochastic"), name="a"),
                "b": Plant(fmus.path("stochastic", fmi_version="3.0"), name="b"),
                "c": Plant(fmus.path("stochastic"), name="c")}

    runs = both(plants, start_ns=0, stop_ns=2100 * S, step_ns=S, every={"b": 3, "c": 5},
                connections=[Connection("a", "y", "b", "s"), Connection("b", "x", "c", "r")],
                events=[Event(25 * S + 1, "a", "r", 0.5), Event(600 * S, "b", "r", -1.0), Event(600 * S, "c", "Qw", 0.2),
                        Event(1999 * S, "a", "r", 2.0)],
                start_values={"a": {"seed": 1}, "b": {"seed": 2}, "c": {"seed": 3}})
    assert_same(runs)
    assert runs[1][0].complete and len(runs[1][1].times) == 2101


def test_every_fmi3_type_and_arrays_beside_a_plant(c_fmu):
    probe = c_fmu("probe3", resources={"config.txt": "1e9\n"}, fmi3=True)
    runs = both(lambda: {"p": Plant(probe, name="p"), "s": Plant(fmus.path("stochastic"), name="s")},
                start_ns=0, stop_ns=2 * S, step_ns=S // 100, connections=[Connection("p", "x", "s", "r")],
                start_values={"s": {"Ts": 0.01}})
    assert_same(runs)
    assert {"p.u64", "p.flag", "p.level", "p.arr[3]", "p.mat[2][1]", "p.f32"} <= set(runs[1][1].columns)


def test_an_fmu_error_mid_stretch_is_the_same_error_and_recording():
    """The second plant's doStep returns fmi2Error (its state overflows) a step after an event: the
    same message, the same samples kept."""
    def plants():
        return {"a": Plant(fmus.path("stochastic"), name="a"), "b": Plant(fmus.path("stochastic"), name="b")}

    runs = both(plants, start_ns=0, stop_ns=100 * S, step_ns=S, connections=[Connection("a", "y", "b", "s")],
                events=[Event(10 * S, "b", "a", 1e200)])
    assert_same(runs)
    (_, _, error), (result, rec, _) = runs
    assert "plant 'b'" in error and "fmi2DoStep returned fmi2Error at t = " in error and "non-finite" in error
    assert not result.complete and rec.complete is False and len(rec.times) == result.steps + 1


def test_fmi3_error_and_termination_requests(c_fmu):
    runs = both(lambda: {"s": Plant(fmus.path("stochastic", fmi_version="3.0"), name="s")}, start_ns=0,
                stop_ns=100 * S, step_ns=S, events=[Event(10 * S, "s", "a", 1e200)])
    assert_same(runs)
    assert "fmi3DoStep returned fmi3Error" in runs[1][2]
    probe = c_fmu("probe3", resources={"config.txt": "0.55\n"}, fmi3=True)
    runs = both(lambda: {"p": Plant(probe, name="p")}, start_ns=0, stop_ns=2 * S, step_ns=S // 100)
    assert_same(runs)
    assert runs[1][0].complete and runs[1][0].ended_by["plant"] == "p"


def test_termination_in_a_system_the_others_complete_the_step(c_fmu):
    early, late = (c_fmu("probe2", resources={"config.txt": cfg}) for cfg in ("0 0.3\n", "0 5\n"))
    for order in (("early", "late"), ("late", "early")):  # the terminating plant first, then last
        paths = {"early": early, "late": late}
        runs = both(lambda: {n: Plant(paths[n], name=n) for n in order}, start_ns=0, stop_ns=2 * S,
                    step_ns=S // 10, record=[("early", "h"), ("late", "h")])
        assert_same(runs)
        result, rec, _ = runs[1]
        assert result.complete and result.ended_by["plant"] == "early" and math.isclose(rec.times[-1], 0.3 * S)
        assert rec.values[-1][0] == rec.values[-1][1]


def driven(make_plants, kick_at=None, **master_kw):
    """Step a one-plant system one base step at a time as a lockstep vehicle does (its inputs written in
    ``plant.u``, Session.step), with stepping "python" and "auto"; at step ``kick_at`` every input is set to
    1e300 (the state overflows). [(recorder, error, whether each step was one C call)]."""
    out = []
    for stepping in ("python", "auto"):
        plants = make_plants()
        plant = next(iter(plants.values()))
        rec, error = MemoryRecorder(), None
        inputs = [v.name for v in plant.md.modelVariables if v.causality == "input"]
        try:
            session = Master(plants=plants, stepping=stepping, driven={plant.name: inputs}, **master_kw).start([rec])
            compiled = hasattr(session._fast, "keep")  # cosim.stepper.unit_step's step
            try:
                while not session.done:
                    if session.k == kick_at:
                        plant.u[:] = 1e300
                    session.step()
                session.finish(True)
            except SimulationError as e:
                session.finish(False, e)
                error = str(e)
        finally:
            for p in plants.values():
                p.close()
        out.append((rec, error, compiled))
    return out


def test_a_driven_one_plant_session_steps_in_one_c_call_bit_for_bit(c_fmu):
    """A session of one plant stepped a base step at a time (a lockstep vehicle's) takes each step in one
    call into stepper.c (cosim.stepper.unit_step), unless stepping = "python": the same values (outputs of
    every FMI 2.0 and 3.0 type), the same error mid-run (the FMU's own log line in it), the same termination
    request, the plant's time kept, as Plant.fast_step's three calls or Plant.step."""
    probes = {v: c_fmu(f"probe{v}", resources={"config.txt": cfg}, fmi3=v == 3) for v, cfg in ((2, "0 0.37\n"),
                                                                                               (3, "0.55\n"))}
    cases = [(fmus.path("two_link"), None, None, None),
             (fmus.path("two_link"), 500, "fmi2DoStep returned fmi2Discard at t = 0.501 s: [Error] state became", None),
             (fmus.path("two_link", fmi_version="3.0"), 500, "fmi3DoStep returned fmi3Discard at t = 0.501 s", None),
             (probes[2], None, None, 0.37), (probes[3], None, None, 0.55)]
    for path, kick_at, error, ends_at in cases:
        plants = []

        def make():
            plants.append(Plant(path, name="p"))
            return {"p": plants[-1]}

        (rp, ep, cp), (ra, ea, ca) = driven(make, kick_at, start_ns=0, stop_ns=S, step_ns=S // 1000)
        assert not cp and ca, path
        assert ep == ea and (error is None) == (ea is None) and (error is None or error in ea), (path, ea)
        assert rp.times == ra.times and rp.values.tobytes() == ra.values.tobytes() and len(ra.times) > 2
        assert rp.complete == ra.complete == (error is None)
        if ends_at is not None:  # the probe asked to end there, recorded as the Python step does
            assert ra.times[-1] == round(ends_at * S) and ra.times[-1] < S, (path, ra.times[-1])
        if error is None:  # the plant's time, as Plant.step keeps it (a parameter set's error names it)
            assert plants[0]._time == plants[1]._time == ra.times[-1] / S, path


def test_runs_it_cannot_take_fall_back_to_python_and_say_why(c_fmu, tmp_path):
    me = both(lambda: {"p": Plant(fmus.path("uav", ("me",)), name="p")}, start_ns=0, stop_ns=S, step_ns=S // 100)
    assert_same(me, compiled=False)
    assert "model exchange" in me[1][0].stepping_reason

    class PerSample:  # a Python observer: wants each sample as it happens
        def start(self, columns): self.n = 0
        def sample(self, t, v): self.n += 1
        def finish(self, complete): pass

    plant = Plant(fmus.path("stochastic"), name="p")
    try:
        result = Master(plants={"p": plant}, start_ns=0, stop_ns=10 * S, step_ns=S).run([PerSample()])
        assert result.stepping == "python" and "PerSample" in result.stepping_reason
        with pytest.raises(ScenarioError, match="compiled stepping path cannot run this: observer PerSample"):
            Master(plants={"p": plant}, start_ns=0, stop_ns=10 * S, step_ns=S, stepping="compiled").run([PerSample()])
    finally:
        plant.close()


def test_isolated_and_driven_runs_say_why_in_the_summary(cli, tmp_path):
    """--isolate and a MAVLink run step in Python: the summary says why; forcing compiled is one error."""
    proc = cli("run", "stochastic", "--isolate", "--stop-time", "5", "--out", str(tmp_path / "iso"), "--json")
    s = json.loads(proc.stdout.strip().splitlines()[-1])
    assert s["stepping"] == "python" and "child process" in s["stepping_reason"]
    proc = cli("run", "stochastic", "--isolate", "--stepping", "compiled", "--out", str(tmp_path / "no"))
    assert_one_line_error(proc, "compiled stepping path cannot run this", "child process")
    proc = cli("run", "two_link_mavlink", "--stepping", "compiled", "--stop-time", "0.1", "--out", str(tmp_path / "v"))
    assert_one_line_error(proc, "stepping = 'compiled'", "stepped one step at a time by its driver")
    proc = cli("run", "two_link_mavlink", "--stop-time", "0.1", "--out", str(tmp_path / "v2"), "--json")
    s = json.loads(proc.stdout.strip().splitlines()[-1])
    assert s["stepping"] == "python" and "driver" in s["stepping_reason"]


@pytest.mark.slow
def test_bench_system_every_host_does_the_same_work():
    """`python -m bench system` in small: the Python loop, the bare FMPy loop and the plain C host record
    what the compiled path records, bit for bit (libcosim, when installed, to rounding: its step sizes)."""
    from bench import system

    r = system.run(rounds=1, steps=300)
    for host in ("python", "fmpy", "c_host"):
        assert r["agree_with_compiled"][host]["bit_identical"], (host, r["agree_with_compiled"][host])
    if "libcosim" in r["agree_with_compiled"]:
        assert r["agree_with_compiled"]["libcosim"]["max_abs_diff"] < 1e-9
    assert r["fmus"] == 10 and r["columns"] == 23 and set(r["scaling_us_per_fmu_step"]) == {"1", "10", "100"}
    assert all(us > 0 for per in r["scaling_us_per_fmu_step"].values() for us in per.values())


def test_campaign_without_isolation_steps_compiled_and_records_the_same(cli, tmp_path):
    runs = {}
    for tag, flags in (("iso", []), ("native", ["--no-isolate"])):
        proc = cli("campaign", "stochastic", "--seeds", "2", "--out", str(tmp_path / tag), "--json",
                   *flags, timeout=300)
        assert proc.returncode == 0, proc.stderr
        runs[tag] = json.loads(proc.stdout.strip().splitlines()[-1])["results"]
    assert [r["stepping"] for r in runs["iso"]] == ["python"] * 2  # each FMU in a child process
    assert [r["stepping"] for r in runs["native"]] == ["compiled"] * 2
    for seed in (1, 2):
        assert ((tmp_path / "iso" / f"seed-{seed}" / "results.csv").read_bytes()
                == (tmp_path / "native" / f"seed-{seed}" / "results.csv").read_bytes())
    proc = cli("campaign", "stochastic", "--no-isolate", "--run-timeout", "5", "--out", str(tmp_path / "no"))
    assert_one_line_error(proc, "--run-timeout", "needs isolation")
