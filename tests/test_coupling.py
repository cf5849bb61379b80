"""The master's step order (cosim.ordering) and algebraic loops (cosim.loops): a chain of direct-feedthrough
gains answers in the step under Gauss-Seidel, on both stepping paths; the order follows the connections and
ModelStructure, not the declaration; a loop is named and refused, or iterated to its closed-form fixed point
with the plants rolled back exactly; Jacobi stays what it was."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from base.errors import ScenarioError, SimulationError
from cosim.master import Connection, Event, Master
from cosim.observers import MemoryRecorder
from cosim.plant import Plant
from fmus.build import build

S = 1_000_000_000
BENCH_FMUS = Path(__file__).resolve().parent.parent / "bench" / "fmus"


@pytest.fixture(scope="module")
def gain():
    return build("gain", plants_dir=BENCH_FMUS)  # y = k u + g w + b, feedthrough declared


@pytest.fixture(scope="module")
def lag():
    return build("lag", plants_dir=BENCH_FMUS)  # a state: y has no direct dependency on u


def run(plants, **kw):
    rec = MemoryRecorder()
    try:
        result = Master(plants=plants, **kw).run([rec])
    finally:
        for p in plants.values():
            p.close()
    return result, rec


def chain(gain, algorithm, stepping="auto", reverse=False):
    names = [f"g{i}" for i in range(10)]
    ks = [0.9 + 0.02 * i for i in range(10)]
    declared = names[::-1] if reverse else names
    plants = {n: Plant(gain, name=n) for n in declared}
    conns = [Connection(names[i], "y", names[i + 1], "u") for i in range(9)]
    result, rec = run(plants, start_ns=0, stop_ns=S, step_ns=S // 100, connections=conns,
                      start_values={n: {"k": k} for n, k in zip(names, ks)}, events=[Event(S // 10, "g0", "u", 1.0)],
                      record=[("g9", "y")], algorithm=algorithm, stepping=stepping)
    exact = 1.0
    for k in ks:  # the monolithic answer, multiplied in the chain's own order
        exact = k * exact
    t = np.array(rec.times)
    return result, rec.values[:, 0], np.where(t > S // 10, exact, 0.0)


@pytest.mark.parametrize("stepping", ["python", "compiled"])
def test_gauss_seidel_chain_answers_in_the_same_step(gain, stepping):
    result, y, exact = chain(gain, "gauss-seidel", stepping)
    assert result.stepping == stepping and np.abs(y - exact).max() <= 1e-12
    _, y_jacobi, _ = chain(gain, "jacobi", stepping)
    assert np.abs(y_jacobi - exact).max() > 0.5  # ten steps late
    first = int(np.argmax(y_jacobi != 0))
    assert first - int(np.argmax(exact != 0)) == 9  # one step of delay per link after the first


def test_the_order_follows_the_connections_not_the_declaration(gain):
    result, y, exact = chain(gain, "gauss-seidel", reverse=True)
    assert np.abs(y - exact).max() <= 1e-12


def test_the_plan_and_its_delays_are_in_summary_json(cli, tmp_path, lag):
    """A plant and its controller in a loop (lag -> gain -> lag): the lag's input has no feedthrough, so the
    delay goes there and the gain takes the lag's new output; the summary says so."""
    f = tmp_path / "s.toml"
    f.write_text(f'''
[simulation]
stop_time = 0.1
step = 0.01
plant = "ctl"
algorithm = "gauss-seidel"
[plants.ctl]
fmu = "{build("gain", plants_dir=BENCH_FMUS)}"
start_values = {{ k = -2.0, b = 1.0 }}
[plants.lag]
fmu = "{lag}"
[[connections]]
from = "ctl.y"
to = "lag.u"
[[connections]]
from = "lag.y"
to = "ctl.u"
''')
    proc = cli("run", str(f), "--out", str(tmp_path / "r"), "--json")
    assert proc.returncode == 0, proc.stderr
    summary = json.loads((tmp_path / "r" / "summary.json").read_text())
    assert summary["coupling"] == {"algorithm": "gauss-seidel", "order": ["lag", "ctl"],
                                   "delayed": ["ctl.y -> lag.u"], "loops": []}
    assert summary["stepping"] == "compiled"


def loop_plants(gain, lag=None):
    plants = {"a": Plant(gain, name="a"), "b": Plant(gain, name="b")}
    conns = [Connection("a", "y", "b", "u"), Connection("b", "y", "a", "u")]
    sv = {"a": {"k": 0.5, "b": 1.0}, "b": {"k": 0.8, "b": 0.3}}
    if lag is not None:  # a state in the loop's group: a.y -> lag -> b.w
        plants["lag"] = Plant(lag, name="lag")
        conns += [Connection("a", "y", "lag", "u"), Connection("lag", "y", "b", "w")]
        sv["b"]["g"] = 0.25
        sv["lag"] = {"tau": 0.05}
    return plants, conns, sv


def test_an_algebraic_loop_is_named_and_refused_under_gauss_seidel(gain):
    plants, conns, sv = loop_plants(gain)
    with pytest.raises(ScenarioError, match=r'algebraic loop a\.y -> b\.u, b\.y -> a\.u: .*loops = "iterate"'):
        Master(plants=plants, start_ns=0, stop_ns=S, step_ns=S // 10, connections=conns, algorithm="gauss-seidel")
    for p in plants.values():
        p.close()


@pytest.mark.parametrize("algorithm", ["jacobi", "gauss-seidel"])
def test_an_iterated_loop_reaches_its_closed_form_fixed_point(gain, algorithm):
    plants, conns, sv = loop_plants(gain)
    result, rec = run(plants, start_ns=0, stop_ns=S // 10, step_ns=S // 100, connections=conns, start_values=sv,
                      record=[("a", "u"), ("b", "u")], algorithm=algorithm, loops="iterate", loop_tolerance=1e-12)
    u_a = (0.8 * 1.0 + 0.3) / (1 - 0.8 * 0.5)  # u_a = 0.8 (0.5 u_a + 1) + 0.3
    assert np.abs(rec.values[1:, 0] - u_a).max() < 1e-11
    assert np.abs(rec.values[1:, 1] - (0.5 * u_a + 1.0)).max() < 1e-11
    assert result.stepping == "python" and "iterated" in result.stepping_reason
    assert result.loops[0]["loop"] == "a.y -> b.u, b.y -> a.u" and result.loops[0]["iterations_max"] > 2
    _, delayed = run(*loop_plants(gain)[:1], start_ns=0, stop_ns=S // 10, step_ns=S // 100, connections=conns,
                     start_values=sv, record=[("a", "u")])
    assert abs(delayed.values[-1, 0] - u_a) > 1e-3  # Jacobi without iteration: the delayed loop, as before


def test_rollback_leaves_every_plant_where_it_was(gain, lag):
    """The loop's group holds a state (the lag): a run whose rejected tries are taken away (each step's accepted
    inputs driven into the same plants, stepped once) is bit for bit the iterated run."""
    plants, conns, sv = loop_plants(gain, lag)
    inputs = [("a", "u"), ("b", "u"), ("b", "w"), ("lag", "u")]
    outputs = [("a", "y"), ("b", "y"), ("lag", "y")]
    result, it = run(plants, start_ns=0, stop_ns=S // 2, step_ns=S // 100, connections=conns, start_values=sv,
                     record=inputs + outputs, algorithm="gauss-seidel", loops="iterate")
    assert result.loops[0]["iterations_mean"] > 2  # tries were rejected and rolled back
    fresh, conns, _ = loop_plants(gain, lag)
    coupling = Master(plants=fresh, start_ns=0, stop_ns=S, step_ns=S // 100, connections=conns,
                      algorithm="gauss-seidel", loops="iterate").coupling()  # the summary's: solved, not delayed
    assert coupling["delayed"] == [] and coupling["iterated"] == [["lag", "a", "b"]]
    plants, _, _ = loop_plants(gain, lag)
    driven = {"a": ["u"], "b": ["u", "w"], "lag": ["u"]}
    m = Master(plants=plants, start_ns=0, stop_ns=S // 2, step_ns=S // 100, start_values=sv, driven=driven,
               record=outputs, algorithm="gauss-seidel")
    rec = MemoryRecorder()
    s = m.start([rec])
    try:
        while not s.done:
            row = it.values[s.k + 1]  # the inputs the accepted try of this step used
            for (p, v), x in zip(inputs, row[:4]):
                plants[p].u[plants[p].inputs.index(v)] = x
            s.step()
        s.finish(True)
    finally:
        for p in plants.values():
            p.close()
    assert np.array_equal(rec.values[1:], it.values[1:, 4:])


def test_a_loop_that_does_not_converge_ends_the_run_naming_it(gain):
    plants, conns, sv = loop_plants(gain)
    sv["a"]["k"] = 2.0  # |0.8 * 2| > 1: the iteration diverges
    with pytest.raises(SimulationError, match=r"algebraic loop a\.y -> b\.u, b\.y -> a\.u: no fixed point to 1e-10 "
                                              r"in 20 iterations in the step from t = 0 s \(residual"):
        run(plants, start_ns=0, stop_ns=S // 10, step_ns=S // 100, connections=conns, start_values=sv,
            algorithm="gauss-seidel", loops="iterate", loop_iterations=20)


def test_a_plant_that_cannot_roll_back_cannot_sit_in_an_iterated_loop(gain, c_fmu):
    plants = {"a": Plant(gain, name="a"), "p": Plant(c_fmu("probe2", resources={"config.txt": "0\n"}), name="p")}
    conns = [Connection("a", "y", "p", "a"), Connection("p", "h", "a", "u")]
    with pytest.raises(ScenarioError, match=r"cannot be iterated: plant 'p' \(probe2.fmu\) cannot get and set its "
                                            r"FMU state"):
        Master(plants=plants, start_ns=0, stop_ns=S, step_ns=S // 10, connections=conns, loops="iterate")
    for p in plants.values():
        p.close()


@pytest.mark.parametrize("key, value, message", [("algorithm", '"seidel"', "expected one of jacobi, gauss-seidel"),
                                                 ("loops", '"ignore"', "expected one of refuse, iterate"),
                                                 ("loop_tolerance", "0", "expected a positive number"),
                                                 ("loop_iterations", "0", "expected a positive integer")])
def test_coupling_keys_are_checked(tmp_path, key, value, message):
    from cosim import scenario as sc

    f = tmp_path / "s.toml"
    f.write_text(f'[simulation]\nstop_time = 1.0\nstep = 0.1\n{key} = {value}\n[plants.p]\nfmu = "uav"\n')
    with pytest.raises(ScenarioError, match=rf"simulation\.{key}.*{message}"):
        sc.load(f)


def test_an_ssp_system_runs_in_gauss_seidel_order(cli, tmp_path, gain):
    """An .ssp of the chain (declared last to first), run with --algorithm gauss-seidel: the order follows its
    connections and the end of the chain answers in the step."""
    from fmpy.util import read_csv

    from cosim import scenario as sc
    from cosim import ssp

    names = [f"g{i}" for i in range(4)][::-1]
    text = '[simulation]\nstop_time = 0.05\nstep = 0.01\nplant = "g0"\n' + "".join(
        f'[plants.{n}]\nfmu = "{gain}"\nstart_values = {{ k = 2.0, b = {1.0 if n == "g0" else 0.0} }}\n' for n in names)
    text += "".join(f'[[connections]]\nfrom = "g{i}.y"\nto = "g{i + 1}.u"\n' for i in range(3))
    (tmp_path / "chain.toml").write_text(text)
    path = ssp.export(sc.load(tmp_path / "chain.toml"), tmp_path / "chain.ssp")
    proc = cli("run", str(path), "--algorithm", "gauss-seidel", "--out", str(tmp_path / "r"), "--json")
    assert proc.returncode == 0, proc.stderr
    summary = json.loads((tmp_path / "r" / "summary.json").read_text())
    assert summary["coupling"]["order"] == ["g0", "g1", "g2", "g3"] and summary["coupling"]["delayed"] == []
    assert np.all(read_csv(summary["results"])["g3.y"][1:] == 8.0)  # 2 * 2 * 2 * 1, from the first step
    (tmp_path / "gs.toml").write_text(text.replace('plant = "g0"', 'plant = "g0"\nalgorithm = "gauss-seidel"'))
    refused = cli("export-ssp", str(tmp_path / "gs.toml"), str(tmp_path / "gs.ssp"))
    assert refused.returncode != 0 and "simulation.algorithm / loops" in refused.stderr


def test_an_isolated_plant_cannot_sit_in_an_iterated_loop(gain):
    from cosim.isolated import IsolatedPlant

    plants = {"a": Plant(gain, name="a"), "b": IsolatedPlant(gain, name="b")}
    conns = [Connection("a", "y", "b", "u"), Connection("b", "y", "a", "u")]
    with pytest.raises(ScenarioError, match=r"cannot be iterated: plant 'b' runs in a child process"):
        Master(plants=plants, start_ns=0, stop_ns=S, step_ns=S // 10, connections=conns, loops="iterate")
    for p in plants.values():
        p.close()


def test_gauss_seidel_with_multi_rate_plants_and_events_is_the_same_on_both_paths(gain, lag):
    """A chain gain -> lag (every 2) -> gain with a timed event: the compiled path steps it bit for bit as the
    Python loop, under Gauss-Seidel as under Jacobi."""
    runs = {}
    for algorithm in ("jacobi", "gauss-seidel"):
        for stepping in ("python", "compiled"):
            plants = {"a": Plant(gain, name="a"), "l": Plant(lag, name="l"), "c": Plant(gain, name="c")}
            result, rec = run(plants, start_ns=0, stop_ns=S // 2, step_ns=S // 100, every={"l": 2},
                              connections=[Connection("a", "y", "l", "u"), Connection("l", "y", "c", "u")],
                              start_values={"a": {"k": 2.0}, "c": {"k": -1.0, "b": 0.5}},
                              events=[Event(S // 10, "a", "u", 1.0), Event(S // 4, "a", "u", -0.5)],
                              record=[("a", "y"), ("l", "y"), ("c", "y")], algorithm=algorithm, stepping=stepping)
            assert result.stepping == stepping
            runs[algorithm, stepping] = rec.values
    for algorithm in ("jacobi", "gauss-seidel"):
        assert runs[algorithm, "python"].tobytes() == runs[algorithm, "compiled"].tobytes()
    assert not np.array_equal(runs["jacobi", "python"], runs["gauss-seidel", "python"])


def test_a_shipped_plant_and_a_feedthrough_controller_in_a_loop_step_plant_first(gain):
    """The uav declares its outputs free of direct feedthrough (wind_x/y excepted: they add lambda_x/y), so
    a loop uav -> gain -> uav is no algebraic loop: Gauss-Seidel steps the uav first and the gain sees its
    new output; wind_x -> gain -> lambda_x is one, and is named."""
    import fmus

    def master(src, dst):
        plants = {"uav": Plant(fmus.path("uav"), name="uav"), "k": Plant(gain, name="k")}
        try:
            return Master(plants=plants, start_ns=0, stop_ns=S, step_ns=S // 10, algorithm="gauss-seidel",
                          connections=[Connection("uav", src, "k", "u"), Connection("k", "y", "uav", dst)])
        finally:
            for p in plants.values():
                p.close()
    m = master("px", "v_cmd")
    assert m.plan.order == ("uav", "k") and [f"{c.src}.{c.src_var}" for c in m.plan.delayed] == ["k.y"]
    with pytest.raises(ScenarioError, match=r"algebraic loop uav\.wind_x -> k\.u, k\.y -> uav\.lambda_x"):
        master("wind_x", "lambda_x")
