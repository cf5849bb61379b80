"""coupling: the master's step order and algebraic loops, against the exact answers and libcosim.

1. A chain of 10 direct-feedthrough ``gain`` FMUs (bench/fmus/gain.c, y = k u, k from 0.90 to 1.08,
   ModelStructure declaring y's dependency on u), a unit step into the first at 0.1 s, 1 ms steps: the
   exact (monolithic) answer at the end of the chain is the product of the gains times the input, in the
   same instant. ``jacobi_error`` and ``gs_error``: the largest error over the run of Jacobi (ten steps
   late: O(1) for ten steps) and Gauss-Seidel (target ``gs_error`` <= 1e-12).
2. The cost per FMU-step of Gauss-Seidel on the compiled path against Jacobi on the compiled path, the
   same chain, interleaved rounds, medians (target ``gs_vs_jacobi`` <= 1.1).
3. A two-FMU algebraic loop (gains a: y = 0.5 u + 1, b: y = 0.8 u + 0.3, a.y -> b.u, b.y -> a.u), whose
   fixed point is a.u = (0.8 + 0.3) / (1 - 0.4): iterated to 1e-10 (``loops = "iterate"``), the error
   against the closed form from the first step on and the iterations per step; libcosim (the OSP master,
   libcosimpy, on the same system exported as .ssp) steps it with its one-step delay and reaches the fixed
   point only as the delay's transient dies out (0.4^k): its error over the first 10 steps beside ours.
"""

from __future__ import annotations

import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from cosim import ssp
from cosim.master import Connection, Event, Master
from cosim.observers import MemoryRecorder
from cosim.plant import Plant
from cosim.scenario import load as load_scenario
from fmus.build import build

HERE = Path(__file__).resolve().parent
S = 1_000_000_000
STEP_NS = 1_000_000
TARGETS = {"gs_error": 1e-12, "gs_vs_jacobi": 1.1}
KS = [0.9 + 0.02 * i for i in range(10)]
LOOP = {"a": {"k": 0.5, "b": 1.0}, "b": {"k": 0.8, "b": 0.3}}
LOOP_FIXED_POINT = (0.8 * 1.0 + 0.3) / (1 - 0.8 * 0.5)  # a.u


def chain(gain: Path, algorithm: str, steps: int) -> tuple[float, np.ndarray, np.ndarray]:
    """(stepping seconds, recorded times, chain end) of the 10-gain chain on the compiled path."""
    names = [f"g{i}" for i in range(10)]
    plants = {n: Plant(gain, name=n) for n in names}
    try:
        m = Master(plants=plants, start_ns=0, stop_ns=steps * STEP_NS, step_ns=STEP_NS,
                   connections=[Connection(names[i], "y", names[i + 1], "u") for i in range(9)],
                   start_values={n: {"k": k} for n, k in zip(names, KS)}, events=[Event(S // 10, "g0", "u", 1.0)],
                   record=[("g9", "y")], algorithm=algorithm, stepping="compiled")
        rec = MemoryRecorder()
        session = m.start([rec])
        t0 = time.perf_counter()
        session.run_to_end()
        dt = time.perf_counter() - t0
        session.finish(True)
        return dt, np.array(rec.times), rec.values[:, 0]
    finally:
        for p in plants.values():
            p.close()


def exact_chain(times: np.ndarray) -> np.ndarray:
    y = 1.0
    for k in KS:  # multiplied in the chain's order, as the FMUs do
        y = k * y
    return np.where(times > S // 10, y, 0.0)


def loop_fmulink(gain: Path, steps: int) -> tuple[np.ndarray, dict]:
    plants = {n: Plant(gain, name=n) for n in LOOP}
    try:
        m = Master(plants=plants, start_ns=0, stop_ns=steps * STEP_NS, step_ns=STEP_NS,
                   connections=[Connection("a", "y", "b", "u"), Connection("b", "y", "a", "u")], start_values=LOOP,
                   record=[("a", "u")], algorithm="gauss-seidel", loops="iterate", loop_tolerance=1e-10)
        rec = MemoryRecorder()
        result = m.run([rec])
        return rec.values[:, 0], result.loops[0]
    finally:
        for p in plants.values():
            p.close()


def loop_libcosim(gain: Path, steps: int, tmp: Path) -> np.ndarray | str:
    """a.u at steps 1.. under libcosim (one-step delay), or why it was not run."""
    try:
        from libcosimpy.CosimEnums import CosimVariableType
        from libcosimpy.CosimExecution import CosimExecution
        from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
        from libcosimpy.CosimObserver import CosimObserver
    except ImportError:
        return "libcosimpy is not installed (pip install -e '.[bench]')"
    toml = tmp / "loop.toml"
    toml.write_text(f'[simulation]\nstop_time = {steps * STEP_NS / 1e9!r}\nstep = {STEP_NS / 1e9!r}\nplant = "a"\n'
                    + "".join(f'[plants.{n}]\nfmu = "{gain}"\nstart_values = {{ k = {sv["k"]!r}, b = {sv["b"]!r} }}\n'
                              for n, sv in LOOP.items())
                    + '[[connections]]\nfrom = "a.y"\nto = "b.u"\n[[connections]]\nfrom = "b.y"\nto = "a.u"\n')
    path = ssp.export(load_scenario(toml), tmp / "loop.ssp")
    log_output_level(CosimLogLevel.ERROR)
    ex = CosimExecution.from_ssp_file(str(path), step_size=STEP_NS)
    obs = CosimObserver.create_time_series(buffer_size=steps + 2)
    ex.add_observer(obs)
    index = {info.name.decode(): info.index for info in ex.slave_infos()}
    u_vr = Plant(gain).variables["u"].valueReference
    obs.start_time_series(index["a"], u_vr, CosimVariableType.REAL)
    if not ex.simulate_until(steps * STEP_NS):
        raise RuntimeError("libcosim: simulate_until failed")
    rows = np.full(steps + 1, np.nan)  # libcosimpy 0.0.6 drops step 0 (see bench/system.py): read from step 1
    _, at, values = obs.time_series_real_samples(index["a"], u_vr, from_step=1, sample_count=steps)
    rows[np.asarray(at, dtype=np.int64)] = values
    return rows


def run(rounds: int = 5, steps: int = 20_000) -> dict:
    gain = build("gain", plants_dir=HERE / "fmus")
    _, t, y_j = chain(gain, "jacobi", 1000)
    _, _, y_gs = chain(gain, "gauss-seidel", 1000)
    exact = exact_chain(t)
    times = {"jacobi": [], "gauss-seidel": []}
    for _ in range(rounds):
        for alg in times:
            times[alg].append(chain(gain, alg, steps)[0])
    per = {alg: statistics.median(v) / (steps * 10) * 1e6 for alg, v in times.items()}
    u, iters = loop_fmulink(gain, 1000)
    with tempfile.TemporaryDirectory() as tmp:
        lc = loop_libcosim(gain, 1000, Path(tmp))
    ratios = {"gs_vs_jacobi": per["gauss-seidel"] / per["jacobi"]}
    result = {"bench": "coupling", "ratios": ratios, "targets": TARGETS, "rounds": rounds, "steps": steps,
              "gs_error": float(np.abs(y_gs - exact).max()), "jacobi_error": float(np.abs(y_j - exact).max()),
              "jacobi_steps_late": int(np.argmax(y_j != 0) - np.argmax(exact != 0)),
              "us_per_fmu_step": per, "loop_fixed_point": LOOP_FIXED_POINT,
              "loop_error": float(np.abs(u[1:] - LOOP_FIXED_POINT).max()),
              "loop_iterations_per_step": iters["iterations_mean"], "loop_iterations_max": iters["iterations_max"]}
    if isinstance(lc, str):
        result["libcosim_missing"] = lc
    else:
        result["libcosim_loop_error_first_10_steps"] = float(np.abs(lc[1:11] - LOOP_FIXED_POINT).max())
        result["libcosim_loop_error_end"] = float(abs(lc[-1] - LOOP_FIXED_POINT))
        result["loop_error_first_10_steps"] = float(np.abs(u[1:11] - LOOP_FIXED_POINT).max())
    return result


def table(r: dict) -> str:
    t = r["targets"]
    lines = [f"coupling: a chain of 10 direct-feedthrough gains, a unit step at 0.1 s (1 ms steps); "
             f"cost over {r['steps']} steps, median of {r['rounds']} rounds",
             f"jacobi_error {r['jacobi_error']:.3g} ({r['jacobi_steps_late']} steps late)",
             f"gs_error     {r['gs_error']:.3g}  (target <= {t['gs_error']:g}: "
             f"{'reached' if r['gs_error'] <= t['gs_error'] else 'NOT reached'})",
             "us per FMU-step, compiled: " + "  ".join(f"{k}={v:.4f}" for k, v in r["us_per_fmu_step"].items()),
             f"gs_vs_jacobi {r['ratios']['gs_vs_jacobi']:.4f}  (target <= {t['gs_vs_jacobi']}: "
             f"{'reached' if r['ratios']['gs_vs_jacobi'] <= t['gs_vs_jacobi'] else 'NOT reached'})",
             f"algebraic loop (fixed point a.u = {r['loop_fixed_point']:.12g}): iterated to 1e-10, error "
             f"{r['loop_error']:.3g} from the first step, {r['loop_iterations_per_step']:.2f} iterations per step "
             f"(at most {r['loop_iterations_max']})"]
    if "libcosim_missing" in r:
        lines.append(f"libcosim not measured: {r['libcosim_missing']}")
    else:
        lines.append(f"libcosim (one-step delay): error {r['libcosim_loop_error_first_10_steps']:.3g} over the first "
                     f"10 steps (fmulink {r['loop_error_first_10_steps']:.3g}), {r['libcosim_loop_error_end']:.3g} at "
                     f"the end")
    return "\n".join(lines)
