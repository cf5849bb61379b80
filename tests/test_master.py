"""The co-simulation master: integer time, connections and their delay, events, multi-rate,
agreement with fmpy.simulate_fmu, model exchange, recording to CSV."""

from __future__ import annotations

import math
import os
import zipfile

import fmpy
import numpy as np
import pytest
from fmpy.util import read_csv

from base.errors import ScenarioError, SimulationError
from cosim.master import Connection, Event, Master
from cosim.observers import CsvRecorder, MemoryRecorder
from cosim.plant import Plant

S = 1_000_000_000
QUIET_SYS = {"Qw": 0.0, "Rv": 0.0}


def run(plants, observers=(), **kw):
    m = Master(plants=plants, **kw)
    try:
        return m, m.run(list(observers))
    finally:
        for p in plants.values():
            p.close()


@pytest.mark.parametrize("start_ns, step_ns, n", [(0, 1_000_000, 2000), (300_000_000, 100_000_000, 700),
                                                  (0, 1_953_125, 512)])
def test_recorded_times_are_exactly_spaced(fmu, tmp_path, start_ns, step_ns, n):
    csv = tmp_path / "r.csv"
    mem = MemoryRecorder()
    run({"uav": Plant(fmu("uav"), name="uav")}, [CsvRecorder(csv, chunk=97), mem], start_ns=start_ns,
        stop_ns=start_ns + n * step_ns, step_ns=step_ns)
    assert mem.times == [start_ns + k * step_ns for k in range(n + 1)]  # integer time, exact
    traj = read_csv(str(csv))  # FMPy reads the recorder's CSV
    assert len(traj) == n + 1
    assert [round(t * S) for t in traj["time"]] == mem.times
    for i, c in enumerate(mem.columns):
        assert np.array_equal(traj[c], mem.values[:, i]), c  # values round-trip exactly


@pytest.mark.parametrize("name, step, n, sv", [("stochastic", 1.0, 650, {"seed": 11}),
                                               ("two_link", 2.0**-9, 2048, {"seed": 3, "tau1": 5.0}),
                                               ("uav", 0.25, 1600, {"seed": 2, "v_cmd": 1.0, "wz_cmd": 0.2})])
def test_master_equals_fmpy_simulate_fmu(fmu, name, step, n, sv):
    """Bit-identical to FMPy's own co-simulation loop (steps that are exact binary fractions, where
    FMPy's float communication points are exact too)."""
    path = fmu(name)
    mem = MemoryRecorder()
    step_ns = round(step * S)
    run({"p": Plant(path, name="p")}, [mem], start_ns=0, stop_ns=n * step_ns, step_ns=step_ns,
        start_values={"p": sv})
    ref = fmpy.simulate_fmu(str(path), stop_time=n * step, output_interval=step, start_values=sv)
    ours = mem.result()
    assert ours.dtype.names == ref.dtype.names
    for c in ref.dtype.names:
        assert np.array_equal(ours[c], ref[c]), c


def test_connection_carries_source_output_at_step_start(fmu):
    """a.x drives b.s: over [t_k, t_k+1] b sees a.x(t_k). A chain a -> b -> c adds one step per link."""
    plants = {n: Plant(fmu("stochastic"), name=n) for n in "abc"}
    mem = MemoryRecorder()
    run(plants, [mem], start_ns=0, stop_ns=50 * S, step_ns=S,
        start_values={n: QUIET_SYS for n in "abc"},
        connections=[Connection("a", "x", "b", "s"), Connection("b", "x", "c", "s")],
        record=[("a", "x"), ("b", "s"), ("b", "x"), ("c", "s"), ("c", "x")])
    r = mem.result()
    # row k+1 shows the input held over step k: the source's output at row k
    assert np.array_equal(r["b.s"][1:], r["a.x"][:-1])
    assert np.array_equal(r["c.s"][1:], r["b.x"][:-1])
    # b's state follows the SPEC equation with s[k] = a.x[k]
    x = r["b.x"]
    k = np.arange(50)
    f = 0.3 * x[:-1] + x[:-1] / (1 + x[:-1] ** 2) + 0.8 * np.cos(1.2 * k) + 2.0 + r["a.x"][:-1]
    np.testing.assert_allclose(x[1:], f, rtol=1e-13)


def test_events_apply_at_first_point_at_or_after_their_time(fmu):
    mem = MemoryRecorder()
    run({"sys": Plant(fmu("stochastic"), name="sys")}, [mem], start_ns=0, stop_ns=20 * S, step_ns=S,
        start_values={"sys": QUIET_SYS},
        events=[Event(5 * S, "sys", "s", 1.0), Event(int(8.5 * S), "sys", "s", 0.0),
                Event(0, "sys", "r", 0.0), Event(12 * S, "sys", "b", 0.0)],
        record=[("sys", "s"), ("sys", "r"), ("sys", "b"), ("sys", "x")])
    r = mem.result()
    s = r["sys.s"] if "sys.s" in r.dtype.names else r["s"]
    # recorded input at row k+1 is what was held over step k
    held = s[1:]
    assert list(np.flatnonzero(held)) == [5, 6, 7, 8]  # set at t=5, cleared at t=9 (first point >= 8.5)
    assert np.all(r["r"] == 0.0)  # an event at the start time is a start value
    assert np.all(r["b"][:13] == 1.0) and np.all(r["b"][13:] == 0.0)  # tunable parameter changed at t=12


def test_multirate_plant_steps_every_n_and_holds(fmu):
    fast, slow = Plant(fmu("stochastic"), name="fast"), Plant(fmu("stochastic"), name="slow")
    mem = MemoryRecorder()
    run({"fast": fast, "slow": slow}, [mem], start_ns=0, stop_ns=60 * S, step_ns=S, every={"slow": 5},
        start_values={"fast": {**QUIET_SYS}, "slow": {**QUIET_SYS, "Ts": 5.0}},
        record=[("fast", "k"), ("slow", "k"), ("slow", "x")])
    r = mem.result()
    assert np.array_equal(r["fast.k"], np.arange(61))
    assert np.array_equal(r["slow.k"], np.arange(61) // 5)  # visible only at its own points, held between
    alone = MemoryRecorder()
    run({"slow": Plant(fmu("stochastic"), name="slow")}, [alone], start_ns=0, stop_ns=60 * S, step_ns=5 * S,
        start_values={"slow": {**QUIET_SYS, "Ts": 5.0}}, record=[("slow", "x")])
    assert np.array_equal(r["slow.x"][::5], alone.result()["x"])


def test_model_exchange_through_fixed_step_solver_equals_cs(fmu):
    sv = {"wind_min": 0.0, "wind_max": 0.0, "v_cmd": 1.2, "wz_cmd": 0.3, "lambda_x": 0.04}
    me, cs = MemoryRecorder(), MemoryRecorder()
    kw = dict(start_ns=0, stop_ns=100 * S, step_ns=S // 10, record=[("p", v) for v in ("px", "py", "psi", "v", "wz")])
    run({"p": Plant(fmu("uav", ("me",)), name="p", solver="rk4", substeps=4)}, [me], start_values={"p": sv}, **kw)
    run({"p": Plant(fmu("uav"), name="p")}, [cs], start_values={"p": {**sv, "substeps": 4}}, **kw)
    np.testing.assert_allclose(me.values, cs.values, rtol=1e-12, atol=1e-12)
    eul = MemoryRecorder()
    run({"p": Plant(fmu("uav", ("me",)), name="p", solver="euler", substeps=4)}, [eul], start_values={"p": sv}, **kw)
    err = np.abs(eul.values - cs.values).max()
    assert 1e-6 < err < 0.5  # Euler is a different (first-order) solver: close, not equal


def test_plant_interface_choice(fmu):
    assert Plant(fmu("uav")).interface == "cs"
    assert Plant(fmu("uav"), interface="me").interface == "me"
    assert Plant(fmu("uav", ("me",))).interface == "me"


@pytest.mark.parametrize("build", [("cs", "2.0"), ("me", "2.0"), ("cs", "3.0"), ("me", "3.0")])
def test_instances_of_one_fmu_read_its_description_and_its_functions_types_once(build, tmp_path):
    """The plants of one unchanged FMU file share one model description; a rewritten file is read again.
    Each plant's FMI functions are its own library's, with the argument and result types FMPy's own loader
    gives them (read once per FMPy class, not per instance: cosim.plant._once_signed)."""
    import shutil
    import time

    import fmus

    interface, version = build
    path = fmus.path("uav", (interface,), version)
    a, b = Plant(path, name="a"), Plant(path, name="b")
    assert a.md is b.md
    copy = tmp_path / "uav.fmu"
    shutil.copy(path, copy)
    c = Plant(copy, name="c")
    assert c.md is not a.md
    time.sleep(0.01)
    copy.write_bytes(path.read_bytes())  # rewritten: another time stamp
    assert Plant(copy, name="d").md is not c.md
    outputs = ["px_meas", "py", "psi_meas"]
    for p in (a, b):
        p.bind(["v_cmd", "wz_cmd"], outputs)
        p.reset(0.0, {"seed": 1})
    try:
        own = type(a._fmu).__mro__[2](guid=a.md.guid, unzipDirectory=a._unzipdir, modelIdentifier=a.model_identifier,
                                      instanceName="fmpy")  # FMPy's own class, its own loader
        assert type(own).__module__.startswith("fmpy.")
        theirs = own._functions
        for p in (a, b):
            mine = p._fmu._functions
            assert mine.keys() == theirs.keys() and len(mine) > 20
            for name, f in mine.items():
                g = theirs[name]
                assert (f.__name__, f.argnames, f.argtypes, f.restype) == (g.__name__, g.argnames, g.argtypes,
                                                                           g.restype), name
        assert all(a._fmu._functions[n] is not b._fmu._functions[n] for n in theirs)  # each instance its own
        for k in range(5):
            for p in (a, b):
                p.u[:] = (1.0, 0.3)
                p.step(k * 0.05, 0.05)
        assert np.array_equal(a.y, b.y) and np.isfinite(a.y).all()
        own.freeLibrary()
    finally:
        for p in (a, b):
            p.close()


def test_instances_of_one_fmu_share_its_unpacked_files_unless_it_forbids(fmu, tmp_path):
    """Plants of one FMU load it from one unpacked directory (one loaded library), kept until the last of them
    closes, and they step as each alone steps (its own state and seed); an FMU that can be instantiated only
    once per process gets a directory of its own per instance."""
    from tests.conftest import rezip

    def plant(path, seed):
        p = Plant(path)
        p.bind(["v_cmd", "wz_cmd"], ["px_meas", "py", "psi_meas"])
        p.reset(0.0, {"seed": seed})
        return p

    def stepped(p, n=20):
        out = []
        for k in range(n):
            p.u[:] = (1.0, 0.3)
            p.step(k * 0.05, 0.05)
            out.append(p.y.copy())
        return out

    first = [plant(fmu("uav"), seed) for seed in (1, 2)]
    alone = [stepped(p) for p in first]
    a, b = plant(fmu("uav"), 1), plant(fmu("uav"), 2)
    assert a._unzipdir == b._unzipdir == first[0]._unzipdir
    together = ([], [])
    for k in range(20):  # interleaved
        for p, out in zip((a, b), together):
            p.u[:] = (1.0, 0.3)
            p.step(k * 0.05, 0.05)
            out.append(p.y.copy())
    assert np.array_equal(together[0], alone[0]) and np.array_equal(together[1], alone[1])
    assert not np.array_equal(alone[0], alone[1])  # the seeds differ
    shared = a._unzipdir
    for p in first + [a]:
        p.close()
    assert os.path.isdir(shared)  # b still uses it
    b.close()
    assert not os.path.exists(shared)

    xml = zipfile.ZipFile(fmu("uav")).read("modelDescription.xml").replace(
        b'<CoSimulation modelIdentifier="uav"', b'<CoSimulation modelIdentifier="uav" canBeInstantiatedOnlyOncePerProcess="true"')
    once = rezip(fmu("uav"), tmp_path / "once.fmu", replace={"modelDescription.xml": xml})
    c, d = plant(once, 1), plant(once, 1)
    assert c._unzipdir != d._unzipdir
    assert np.array_equal(stepped(c), stepped(d))
    dirs = [c._unzipdir, d._unzipdir]
    c.close()
    assert not os.path.exists(dirs[0]) and os.path.isdir(dirs[1])
    d.close()
    assert not os.path.exists(dirs[1])


def test_master_rejects_bad_timing(fmu):
    p = {"p": Plant(fmu("stochastic"), name="p")}
    with pytest.raises(ScenarioError, match="positive"):
        Master(plants=p, start_ns=0, stop_ns=S, step_ns=0)
    with pytest.raises(ScenarioError, match="before start"):
        Master(plants=p, start_ns=2 * S, stop_ns=S, step_ns=S)
    with pytest.raises(ScenarioError, match="whole number of steps"):
        Master(plants=p, start_ns=0, stop_ns=S, step_ns=3 * S // 10)
    with pytest.raises(ScenarioError, match="driven by two connections"):
        q = {"a": Plant(fmu("stochastic"), name="a"), "b": Plant(fmu("stochastic"), name="b")}
        Master(plants=q, start_ns=0, stop_ns=S, step_ns=S,
               connections=[Connection("a", "x", "b", "s"), Connection("a", "y", "b", "s")])


def test_failing_step_raises_with_time_and_keeps_samples(fmu):
    mem = MemoryRecorder()
    with pytest.raises(SimulationError, match=r"fmi2DoStep returned fmi2Error at t = 1\d s.*non-finite") as ei:
        run({"sys": Plant(fmu("stochastic"), name="sys")}, [mem], start_ns=0, stop_ns=100 * S, step_ns=S,
            events=[Event(10 * S, "sys", "a", 1e200)])
    assert mem.complete is False
    assert ei.value.result.steps == len(mem.times) - 1 >= 10
    assert math.isfinite(mem.values[-1][0])


@pytest.mark.parametrize("name, step, n, sv", [("stochastic", 1.0, 650, {"seed": 4}),
                                               ("two_link", 2.0**-9, 2048, {"seed": 3, "tau1": 5.0})])
def test_fmi3_cosimulation_equals_fmi2_and_fmpy(name, step, n, sv):
    import fmus

    step_ns = round(step * S)
    runs = {}
    for version in ("2.0", "3.0"):
        mem = MemoryRecorder()
        plant = Plant(fmus.path(name, fmi_version=version), name="p")
        assert plant.fmi3 == (version == "3.0")
        run({"p": plant}, [mem], start_ns=0, stop_ns=n * step_ns, step_ns=step_ns, start_values={"p": sv},
            events=[Event(10 * step_ns, "p", plant.names("input")[0], 0.5)])
        runs[version] = mem.result()
    for c in runs["2.0"].dtype.names:
        assert np.array_equal(runs["2.0"][c], runs["3.0"][c]), c
    path3 = fmus.path(name, fmi_version="3.0")
    assert fmpy.read_model_description(str(path3)).fmiVersion == "3.0"
    from fmpy.validation import validate_fmu

    assert validate_fmu(str(path3)) == []
    mem = MemoryRecorder()
    run({"p": Plant(path3, name="p")}, [mem], start_ns=0, stop_ns=n * step_ns, step_ns=step_ns, start_values={"p": sv})
    ref = fmpy.simulate_fmu(str(path3), stop_time=n * step, output_interval=step, start_values=sv)
    for c in ref.dtype.names:
        assert np.array_equal(mem.result()[c], ref[c]), c


def test_fmi3_failure_is_reported(fmu):
    import fmus

    with pytest.raises(SimulationError, match=r"fmi3DoStep returned fmi3Error at t = 1\d s.*non-finite"):
        run({"sys": Plant(fmus.path("stochastic", fmi_version="3.0"), name="sys")}, [], start_ns=0,
            stop_ns=100 * S, step_ns=S, events=[Event(10 * S, "sys", "a", 1e200)])


@pytest.mark.parametrize("stepping", ["python", "compiled"])
def test_a_shorter_last_step_ends_the_run_at_its_stop_time(fmu, stepping):
    """last_step: stop - start = 2.95 s on a 0.1 s grid ends with a 0.05 s step at 2.95 s exactly (as FMPy ends a
    run of an FMU that can take a variable step), the same on both stepping paths and against FMPy."""
    path = fmu("uav")
    sv = {"wind_min": 0.0, "wind_max": 0.0, "v_cmd": 1.0, "wz_cmd": 0.2}
    mem = MemoryRecorder()
    m, r = run({"a": Plant(path, name="a"), "b": Plant(path, name="b")}, [mem], start_ns=0, stop_ns=2_950_000_000,
               step_ns=S // 10, last_step=True, start_values={"a": sv, "b": sv}, stepping=stepping)
    assert mem.times[-2:] == [2_900_000_000, 2_950_000_000] and len(mem.times) == 31 and r.steps == 30
    assert r.stepping == stepping
    ref = fmpy.simulate_fmu(str(path), stop_time=2.95, output_interval=0.1, start_values=sv)
    np.testing.assert_allclose(mem.result()["a.px"], ref["px"], rtol=1e-12, atol=1e-12)
    with pytest.raises(ScenarioError, match="a shorter last step needs every plant to step every base step"):
        Master(plants={"a": Plant(path, name="a")}, start_ns=0, stop_ns=2_950_000_000, step_ns=S // 10,
               last_step=True, every={"a": 2})
    with pytest.raises(ScenarioError, match="not a whole number of steps"):
        Master(plants={"a": Plant(path, name="a")}, start_ns=0, stop_ns=2_950_000_000, step_ns=S // 10)


@pytest.mark.parametrize("stepping", ["python", "compiled"])
def test_plants_bound_alike_hold_their_inputs_and_outputs_as_rows_of_one_table(fmu, stepping, monkeypatch):
    """A session's plants of one FMU bound alike (a fleet's) share a table (cosim.master.Table): each plant's u
    and y are its rows, written and read in place by both stepping paths; a plant bound otherwise keeps its
    own. The run is the one the plants give with arrays of their own, bit for bit."""
    import cosim.master as cm

    def flown(tables: bool):
        if not tables:
            monkeypatch.setattr(cm, "_tables", lambda plants: [])
        plants = {n: Plant(fmu("uav"), name=n) for n in ("a", "b", "c")}
        driven = {"a": ["v_cmd", "wz_cmd"], "b": ["v_cmd", "wz_cmd"], "c": ["v_cmd"]}
        m = Master(plants=plants, start_ns=0, stop_ns=S, step_ns=S // 20, driven=driven, stepping=stepping,
                   start_values={"a": {"seed": 1}, "b": {"seed": 2}, "c": {"seed": 3}},
                   record=[("a", "px_meas"), ("b", "px_meas"), ("c", "px_meas")])
        rec = MemoryRecorder()
        try:
            s = m.start([rec])
            step = s.stepper()
            if tables:
                (t,) = s.tables
                assert t.plants == [plants["a"], plants["b"]] and t.u.shape == (2, 2)
                assert np.shares_memory(plants["a"].u, t.u) and np.shares_memory(plants["b"].y, t.y)
                assert not any(np.shares_memory(plants["c"].y, t.y) for t in s.tables)
            while not s.done:
                for i, p in enumerate(plants.values()):
                    p.u[:] = (0.5 + 0.1 * i, 0.2)[: len(p.u)]
                step()
            s.finish(True, None)
            r = rec.result()
            return np.stack([r[c] for c in r.dtype.names[1:]], axis=1)
        finally:
            for p in plants.values():
                p.close()

    together, apart = flown(True), flown(False)
    assert np.array_equal(together, apart) and not np.array_equal(together[:, 0], together[:, 1])


@pytest.mark.parametrize("stepping", ["python", "compiled"])
def test_a_callers_signals_are_recorded_beside_its_plants_as_it_wrote_them_after_each_step(fmu, stepping):
    """Master.signals: values the caller keeps itself (a MAVLink vehicle's altitude) are recorded as columns of
    their plant where ``record`` names them; each sample holds what the caller wrote into Session.signals after
    the step's outputs and before the observers got them (Session.split_stepper), on either stepping path. A
    signal named like an FMU variable is refused, and so is a recorded name that is neither."""
    plants = {n: Plant(fmu("uav"), name=n) for n in ("a", "b")}
    try:
        m = Master(plants=plants, start_ns=0, stop_ns=S, step_ns=S // 20, driven={"a": ["v_cmd"], "b": ["v_cmd"]},
                   stepping=stepping, signals={"a": ["alt"], "b": ["alt"]},
                   record=[("a", "px"), ("a", "alt"), ("b", "alt"), ("b", "px")])
        rec = MemoryRecorder()
        s = m.start([rec])
        advance, sample = s.split_stepper()
        assert s.stepping == stepping and m.columns == ["a.px", "a.alt", "b.alt", "b.px"]
        a, b = s.signal("a", "alt"), s.signal("b", "alt")
        assert {a, b} == {0, 1} and s.signal("a", "px") is None
        px = plants["a"].outputs.index("px")
        k = 0
        while not s.done:
            plants["a"].u[0], plants["b"].u[0] = 1.0, 0.5
            advance()
            k += 1
            s.signals[a], s.signals[b] = -k, 2.0 * plants["a"].y[px]  # from the step's own outputs
            sample()
        s.finish(True, None)
        r = rec.result()
        assert k == 20 and list(r.dtype.names) == ["time", "a.px", "a.alt", "b.alt", "b.px"]
        assert r["a.alt"].tolist() == [0.0] + [-float(i) for i in range(1, 21)]
        assert r["b.alt"].tolist() == (2.0 * r["a.px"]).tolist() and r["a.px"][-1] > 0.3
        with pytest.raises(ScenarioError, match="signal a.px: the FMU has a variable of that name"):
            Master(plants=plants, start_ns=0, stop_ns=S, step_ns=S // 20, signals={"a": ["px"]})
        with pytest.raises(ScenarioError, match="record a.alt: "):
            Master(plants=plants, start_ns=0, stop_ns=S, step_ns=S // 20, record=[("a", "alt")])
    finally:
        for p in plants.values():
            p.close()
