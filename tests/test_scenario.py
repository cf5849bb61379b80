"""Scenario files: typed, validated, errors that name the file and the key; the resolved form round-trips."""

from __future__ import annotations

import tomllib
from pathlib import Path

import pytest
import tomli_w

from bridge import scenario as sc
from base.errors import ScenarioError
from estimators.registry import EstimatorSpec

BASE = '[simulation]\nstop_time = 2.0\nstep = 0.5\n[plants.p]\nfmu = "stochastic"\n'


def parse(text: str):
    return sc.parse(tomllib.loads(text), "x.toml", Path("."), "x")


def test_minimal_scenario_and_defaults():
    s = parse(BASE)
    assert s.name == "x" and s.simulation.start_ns == 0 and s.simulation.stop_ns == 2_000_000_000
    assert s.simulation.step_ns == 500_000_000 and s.simulation.seed is None
    p = s.main_plant
    assert (p.name, p.fmu, p.interface, p.every, p.solver, p.substeps) == ("p", "stochastic", "auto", 1, "rk4", 1)


def test_decimal_seconds_are_exact_nanoseconds():
    s = parse('[simulation]\nstop_time = 0.3\nstep = 0.1\n[plants.p]\nfmu = "uav"\n')
    assert s.simulation.step_ns == 100_000_000 and s.simulation.stop_ns == 300_000_000


@pytest.mark.parametrize("text, needle", [
    (BASE + "colour = 1\n", "plants.p.colour: unknown key"),
    (BASE.replace("[simulation]", "[simulation]\nstart = 1.0"), "simulation.start: unknown key"),
    ("[simulation]\nstep = 1.0\n[plants.p]\nfmu = 'stochastic'\n", "simulation.stop_time: missing"),
    ("[simulation]\nstop_time = 1.0\nstep = 1.0\n", "plants: missing"),
    (BASE + "every = 'often'\n", "plants.p.every: expected a positive integer, got a string"),
    (BASE + "interface = 'fmi'\n", "plants.p.interface: expected one of auto, cs, me"),
    (BASE + "start_values = { a = 'big' }\n", "plants.p.start_values.a: expected a finite number"),
    (BASE + "[[events]]\ntime = 1.0\nset = 'p'\nvalue = 1.0\n", 'events[0].set: expected "plant.variable"'),
    (BASE + "[[events]]\ntime = 1.0\nset = 'q.r'\nvalue = 1.0\n", "events[0].set: no plant 'q'"),
    (BASE + "[[events]]\ntime = 1.0\nset = 'p.r'\n", "events[0].value: missing"),
    (BASE + "[[connections]]\nfrom = 'p.x'\n", "connections[0].to: missing"),
    (BASE + "[output]\nrecord = ['x']\n", 'output.record[0]: expected "plant.variable"'),
    (BASE + "[plants.q]\nfmu = 'uav'\n", "simulation.plant: required with several plants"),
    (BASE.replace("[simulation]", "[simulation]\nplant = 'z'"), "simulation.plant: no plant 'z'"),
    (BASE.replace("step = 0.5", "step = true"), "simulation.step: expected a time in seconds, got a boolean"),
    (BASE + "[output]\ntrack = ['x']\n", 'output.track: expected recorded columns ["north", "east"] (a plane)'),
])
def test_errors_name_file_and_key(text, needle):
    with pytest.raises(ScenarioError) as e:
        parse(text)
    assert str(e.value).startswith("x.toml: ") and needle in str(e.value), str(e.value)


def test_every_shipped_scenario_that_moves_plots_its_path():
    """A plant that moves in the plane or in space (the uav's px/py, the quadrotor's x/y/z) plots its path:
    the first picture a new user sees is where the vehicle went; a uav fleet its vehicles' altitudes too (each
    vehicle's own ``pz``, recorded beside its plant)."""
    root = sc.builtin_path("default").parent
    moving = 0
    for p in sorted(root.rglob("*.toml")):
        if p.parent.name == "maps":
            continue
        s = sc.load(p)
        fmus = {plant.fmu for plant in s.plants}
        if fmus & {"uav", "quadrotor"}:
            moving += 1
            if "quadrotor" in fmus:
                assert s.track is not None and len(s.track) == 3, p
            else:
                fleet = s.section("fleet") is not None
                assert s.track is not None and tuple(s.track) == (("px", "py", "pz") if fleet else ("px", "py")), p
    assert moving >= 14


def test_shipped_scenarios_load():
    for name in ("default", "stochastic", "two_link"):
        s = sc.load(name)
        assert s.plants and s.simulation.seed is not None  # shipped runs are seeded: reproducible


def test_resolved_scenario_round_trips(tmp_path):
    s = sc.default().with_simulation(seed=42)
    text = tomli_w.dumps(s.to_toml_dict())
    again = sc.parse(tomllib.loads(text), "r.toml", tmp_path, "r")
    assert again.simulation == s.simulation.__class__(**{**s.simulation.__dict__, "plant": "uav"})
    assert again.events == s.events and again.plot == s.plot
    assert [(p.name, p.fmu, p.start_values) for p in again.plants] == [(p.name, p.fmu, p.start_values) for p in s.plants]


def test_replace_plant_keeps_everything_else():
    s = sc.default()
    swapped = s.replace_plant("other.fmu", Path("/x"))
    assert swapped.main_plant.fmu == "other.fmu" and swapped.main_plant.base_dir == Path("/x")
    assert swapped.events == s.events and swapped.simulation == s.simulation


def test_estimator_table_and_includes(tmp_path):
    (tmp_path / "tuned.toml").write_text('[estimator]\nfilter = "ckf"\nq = [1e-3, 2e-3]\nr = [0.5]\n')
    (tmp_path / "a.toml").write_text('include = ["tuned.toml"]\n' + BASE)
    s = sc.load(tmp_path / "a.toml")
    assert s.section("estimator") == EstimatorSpec("ckf", (1e-3, 2e-3), (0.5,))
    assert sc.parse(s.to_toml_dict(), "y", tmp_path, "y").section("estimator") == s.section("estimator")  # round-trips
    # the including file's own tables win over the included ones
    (tmp_path / "b.toml").write_text('include = ["tuned.toml"]\n' + BASE + '[estimator]\nfilter = "ekf"\n')
    assert sc.load(tmp_path / "b.toml").section("estimator") == EstimatorSpec("ekf")


@pytest.mark.parametrize("text, needle", [
    ('include = ["nope.toml"]\n', "include: no such file 'nope.toml'"),
    ('include = "tuned.toml"\n', "include: expected an array of file paths"),
    ('include = ["bad.toml"]\n', "bad.toml: malformed TOML"),
    ('include = ["nested.toml"]\n', "an included file cannot include others"),
])
def test_include_errors(tmp_path, text, needle):
    (tmp_path / "bad.toml").write_text("[estimator\n")
    (tmp_path / "nested.toml").write_text('include = ["bad.toml"]\n')
    (tmp_path / "a.toml").write_text(text + BASE)
    with pytest.raises(ScenarioError, match=needle):
        sc.load(tmp_path / "a.toml")


@pytest.mark.parametrize("table, needle", [
    ('filter = "kalman"', "estimator.filter: expected one of ekf, ukf"),
    ("q = [1.0, -1.0]", "estimator.q: expected an array of finite positive numbers"),
    ('r = "big"', "estimator.r: expected an array of positive numbers"),
    ("p0 = 1", "estimator.p0: unknown key"),
])
def test_estimator_table_errors(table, needle):
    with pytest.raises(ScenarioError, match=needle):
        parse(BASE + "[estimator]\n" + table + "\n")


def test_times_from_any_real_number():
    """Numbers read from a model description or computed by FMPy are numpy scalars: each is a time."""
    import numpy as np

    from base.clock import to_ns

    assert to_ns(np.float64(0.004), "step") == 4_000_000 and to_ns(np.float32(0.5), "step") == 500_000_000
    assert to_ns(np.int64(2), "stop") == 2_000_000_000 and to_ns(0.1, "step") == 100_000_000
    for bad in (True, "1", np.float64("nan")):
        with pytest.raises(ScenarioError):
            to_ns(bad, "step")
