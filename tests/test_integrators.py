"""Model exchange integrated by the master (cosim.integrators): CVode's event location and its restarts where
held inputs jump, against closed forms and a converged fixed-step reference; settings refused clearly.
(Agreement with fmpy.simulate_fmu, CVode and Euler, is in test_conformance.)"""

from __future__ import annotations

import math

import numpy as np
import pytest

from base.errors import FmuError, ScenarioError
from cosim import scenario as sc
from cosim.master import Event, Master
from cosim.observers import MemoryRecorder
from cosim.plant import Plant

S = 1_000_000_000


def _bouncing_ball(t: np.ndarray, h0: float, g: float, e: float) -> np.ndarray:
    """Height of a ball dropped from h0 (restitution e) at times t: the closed form, bounce by bounce."""
    h = np.empty_like(t)
    t_hit, v_up = math.sqrt(2 * h0 / g), None
    h[t <= t_hit] = h0 - 0.5 * g * t[t <= t_hit] ** 2
    v_up = e * g * t_hit
    while t_hit < t[-1]:
        t_next = t_hit + 2 * v_up / g
        sel = (t > t_hit) & (t <= t_next)
        s = t[sel] - t_hit
        h[sel] = v_up * s - 0.5 * g * s * s
        t_hit, v_up = t_next, e * v_up
    return h


def _run(plant: Plant, stop_s: float, step_s: float, **kw) -> MemoryRecorder:
    rec = MemoryRecorder()
    try:
        Master(plants={plant.name: plant}, start_ns=0, stop_ns=round(stop_s * S), step_ns=round(step_s * S),
               **kw).run([rec])
    finally:
        plant.close()
    return rec


@pytest.mark.parametrize("solver, tol", [("cvode", 1e-4), ("euler", None)])
def test_cvode_locates_the_bounces_of_a_bouncing_ball(c_fmu, solver, tol):
    """probe2's ball (h0 = 1 m, g = 9.81, e = 0.7) on a 0.01 s grid: CVode finds each bounce as a root of
    the event indicator, so the height follows the closed form to its tolerance; fixed-step Euler, which
    handles a bounce at the end of the step it fell in, does not."""
    fmu = c_fmu("probe2", resources={"config.txt": "0\n"})
    rec = _run(Plant(fmu, name="ball", interface="me", solver=solver), 1.6, 0.01, record=[("ball", "h"),
                                                                                            ("ball", "bounces")])
    t = np.array(rec.times) / S
    h = rec.values[:, 0]
    err = np.abs(h - _bouncing_ball(t, 1.0, 9.81, 0.7)).max()
    if tol is None:
        assert err > 1e-2
    else:
        assert err < tol and rec.values[-1, 1] == 3  # bounces at 0.452, 1.084, 1.527 s


def test_cvode_restarts_where_a_held_input_jumps(fmu):
    """The uav (model exchange) with its commands changed by timed events mid-step-sequence: CVode at tight
    tolerances matches RK4 with many substeps (both converged to the same piecewise-smooth solution)."""
    sv = {"wind_min": 0.0, "wind_max": 0.0, "v_cmd": 1.0, "wz_cmd": 0.0}
    events = [Event(2 * S, "p", "v_cmd", 2.0), Event(3 * S, "p", "wz_cmd", 0.5), Event(6 * S, "p", "wz_cmd", -0.2)]
    record = [("p", v) for v in ("px", "py", "psi", "v", "wz")]
    kw = dict(start_values={"p": sv}, events=events, record=record)
    cvode = _run(Plant(fmu("uav", ("me",)), name="p", solver="cvode", rtol=1e-10, atol=1e-12), 10.0, 0.1, **kw)
    rk4 = _run(Plant(fmu("uav", ("me",)), name="p", solver="rk4", substeps=50), 10.0, 0.1, **kw)
    assert np.abs(cvode.values - rk4.values).max() < 1e-7
    loose = _run(Plant(fmu("uav", ("me",)), name="p", solver="cvode", rtol=1e-3), 10.0, 0.1, **kw)
    assert 1e-7 < np.abs(loose.values - rk4.values).max() < 0.1  # the tolerance is used


def test_cvode_follows_inputs_the_caller_drives_every_step(fmu):
    """A driven input (as the MAVLink vehicle writes it) changed at every communication point: each step
    integrates with the new value held, as the converged fixed-step solver does."""
    results = []
    for kw in (dict(solver="cvode", rtol=1e-10, atol=1e-12), dict(solver="rk4", substeps=50)):
        p = Plant(fmu("uav", ("me",)), name="p", **kw)
        m = Master(plants={"p": p}, start_ns=0, stop_ns=5 * S, step_ns=S // 10, driven={"p": ["wz_cmd"]},
                   start_values={"p": {"wind_min": 0.0, "wind_max": 0.0, "v_cmd": 1.0}}, record=[("p", "psi")])
        rec = MemoryRecorder()
        s = m.start([rec])
        try:
            while not s.done:
                p.u[0] = math.sin(s.k * 0.3)  # a new command every step
                s.step()
            s.finish(True)
        finally:
            p.close()
        results.append(rec.values[:, 0])
    assert np.abs(results[0] - results[1]).max() < 1e-7 and np.ptp(results[0]) > 0.1


@pytest.mark.parametrize("table, key, message", [
    ({"solver": "rk4", "rtol": 1e-6}, "rtol", 'a setting of solver = "cvode"'),
    ({"solver": "cvode", "substeps": 4}, "substeps", "a setting of the fixed-step solvers"),
    ({"solver": "cvode", "atol": -1.0}, "atol", "expected a positive number"),
    ({"solver": "cvode", "max_step": "big"}, "max_step", "expected a positive number"),
    ({"solver": "bdf"}, "solver", "expected one of euler, rk4, cvode"),
])
def test_solver_settings_are_checked_naming_the_key(tmp_path, table, key, message):
    lines = "\n".join(f"{k} = {v!r}".replace("'", '"') for k, v in table.items())
    f = tmp_path / "s.toml"
    f.write_text(f'[simulation]\nstop_time = 1.0\nstep = 0.1\n[plants.p]\nfmu = "uav"\ninterface = "me"\n{lines}\n')
    with pytest.raises(ScenarioError, match=rf"plants\.p\.{key}.*{message}"):
        sc.load(f)


def test_cvode_settings_round_trip_and_reach_the_plant(tmp_path, fmu):
    f = tmp_path / "s.toml"
    f.write_text('[simulation]\nstop_time = 1.0\nstep = 0.1\n[plants.p]\nfmu = "uav"\ninterface = "me"\n'
                 'solver = "cvode"\nrtol = 1e-8\nmax_step = 0.05\n')
    s = sc.load(f)
    assert (s.plants[0].solver, s.plants[0].rtol, s.plants[0].atol, s.plants[0].max_step) == ("cvode", 1e-8, None, 0.05)
    assert s.to_toml_dict()["plants"]["p"] | {"fmu": "uav"} == {"fmu": "uav", "interface": "me", "every": 1,
                                                                  "solver": "cvode", "substeps": 1, "rtol": 1e-8,
                                                                  "max_step": 0.05}
    with pytest.raises(FmuError, match="rtol, atol and max_step are settings of solver"):
        Plant(fmu("uav", ("me",)), solver="euler", rtol=1e-3)
