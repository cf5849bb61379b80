"""system: a chain of FMUs from one .ssp, stepped by fmulink's compiled path and by four anchors.

The system (written as a scenario, exported with ``fmulink export-ssp``'s code): the ``stochastic``
plant (paper A eq. 1-2, sampled every step) feeds a chain of ``lag`` FMUs (bench/fmus/lag.c, a
first-order lag written for this benchmark) whose last one drives the ``uav`` plant's speed
command; N FMUs in all (10 for the ratios; 1, 10 and 100 for the scaling), N - 1 connections, a
1 ms step, every output of every FMU recorded (3 + (N - 2) + 12 values a step). All five hosts run
the same FMU binaries with the same start values and the same one-step-delay (Jacobi) exchanges:

  compiled   fmulink's master on its compiled path (cosim/native/stepper.c), MemoryRecorder;
  python     fmulink's master on its Python loop (``stepping = "python"``), MemoryRecorder;
  fmpy       a bare FMPy FMU2Slave loop doing the same calls, recording into a preallocated array;
  libcosim   the Open Simulation Platform's C++ master through libcosimpy on the same .ssp
             (fixed-step algorithm, its time-series observer on every output);
  c_host     bench/system_host.c: a plain C program that dlopens the same binaries, does the same
             exchanges and records into a preallocated buffer (the floor).

Only the stepping is timed (after initialisation, to the stop time), in one process for the
Python-driven hosts, interleaved over rounds; the median is kept. Every host's recording is
checked against the compiled path's, value by value: ``agree`` says who matches bit for bit, and
``max_abs_diff`` where they do not (libcosim: see ``libcosim_note``).

Figures: microseconds per FMU step (loop time / (steps x N)). Ratios and targets:
``compiled_vs_c_host`` <= 2, ``compiled_vs_libcosim`` <= 0.2, ``compiled_vs_fmpy`` <= 0.1,
``compiled_us_per_fmu_step`` <= 0.3. ``compiled_csv_us_per_fmu_step`` (information): the compiled
path recording to results.csv as ``fmulink run`` does, instead of memory (its cost is the text:
CPython's shortest float repr, ~0.5 us a value), and ``libcosim_without_observer_us_per_fmu_step``
(libcosim's own per-step cost with nothing recorded).
"""

from __future__ import annotations

import shutil
import statistics
import subprocess
import tempfile
import time
from pathlib import Path

import fmpy
import numpy as np
from fmpy.fmi2 import FMU2Slave

from fmus.build import _fmi_headers_dir, build, compiler, run_compiler
from cosim import ssp
from cosim.observers import CsvRecorder, MemoryRecorder
from cosim.run import build_master, checked_plants
from cosim.scenario import load as load_scenario

HERE = Path(__file__).resolve().parent
STEP_NS = 1_000_000
TARGETS = {"compiled_vs_c_host": 2.0, "compiled_vs_libcosim": 0.2, "compiled_vs_fmpy": 0.1,
           "compiled_us_per_fmu_step": 0.3}
HOSTS = ("compiled", "python", "fmpy", "libcosim", "c_host")
LIBCOSIM_NOTE = ("libcosim's communication points are the same integer nanoseconds, but it passes each step size to "
                 "fmi2DoStep as the difference of two double time points, t_k+1/1e9 - t_k/1e9 "
                 "(cosim::to_double_duration in include/cosim/time.hpp), which differs from 0.001 by an ulp at "
                 "some steps; fmulink, FMPy's loop and the C host pass step_ns/1e9. FMUs whose step depends on h "
                 "(the lags' exp(-h/tau), the uav's RK4) therefore differ by rounding; the stochastic plant, "
                 "which counts samples, agrees bit for bit. Its initial values (step 0) are not compared: "
                 "libcosimpy 0.0.6 drops samples numbered 0.")


def chain_ssp(n: int, steps: int, folder: Path) -> Path:
    """The N-FMU chain as an .ssp in ``folder`` (see the module doc)."""
    lag = build("lag", plants_dir=HERE / "fmus")
    names = ["head"] + [f"lag{i}" for i in range(1, n - 1)] + (["uav"] if n > 1 else [])
    lines = [f"[simulation]\nstop_time = {steps * STEP_NS / 1e9!r}\nstep = {STEP_NS / 1e9!r}\nseed = 7\n"
             'plant = "head"\n', '[plants.head]\nfmu = "stochastic"\nstart_values = { Ts = 0.001 }\n']
    for i, name in enumerate(names[1:-1]):
        lines.append(f'[plants.{name}]\nfmu = "{lag}"\nstart_values = {{ tau = {0.01 + 0.001 * (i % 7)!r} }}\n')
    if n > 1:
        lines.append('[plants.uav]\nfmu = "uav"\n')
    for src, dst in zip(names, names[1:]):
        dst_var = "v_cmd" if dst == "uav" else "u"
        lines.append(f'[[connections]]\nfrom = "{src}.{"y"}"\nto = "{dst}.{dst_var}"\n')
    toml = folder / f"chain{n}.toml"
    toml.write_text("\n".join(lines))
    return ssp.export(load_scenario(toml), folder / f"chain{n}.ssp")


class System:
    """One chain, opened once: its scenario and what every host needs to do the same work."""

    def __init__(self, path: Path, steps: int):
        self.path, self.steps = path, steps
        self.scenario = ssp.load(path)
        with checked_plants(self.scenario) as plants:
            m = build_master(self.scenario, plants)
            self.n = len(plants)
            self.columns = m.columns
            self.units = []  # (name, fmu path, start values, inputs, outputs as (name, kind, vr))
            for name, plant in plants.items():
                inputs = [c.dst_var for c in m.connections if c.dst == name]
                outs = [(v, plant.variables[v].type, plant.variables[v].valueReference) for v in plant.recordable()]
                self.units.append((name, plant.path, dict(m.start_values.get(name, {})), inputs, outs))
            self.connections = [(c.src, c.src_var, c.dst, c.dst_var) for c in m.connections]

    # ---- the hosts: each returns (loop seconds, recording as (steps + 1) x columns) -------------

    def fmulink(self, stepping: str, csv: Path | None = None):
        with checked_plants(self.scenario) as plants:
            master = build_master(self.scenario, plants)
            master.stepping = stepping
            rec = MemoryRecorder() if csv is None else CsvRecorder(csv)
            session = master.start([rec])
            t0 = time.perf_counter()
            session.run_to_end()
            dt = time.perf_counter() - t0
            session.finish(True)
            assert session.stepping == stepping, session.stepping_reason
            return dt, (rec.values if csv is None else None)

    def fmpy(self):
        md_of = {}
        fmus_, unzips = [], []
        try:
            for name, path, sv, _, _ in self.units:
                md = md_of.setdefault(path, fmpy.read_model_description(str(path)))
                unzips.append(fmpy.extract(str(path)))
                fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzips[-1], modelIdentifier=md.coSimulation.modelIdentifier,
                                instanceName=name)
                fmu.instantiate()
                fmu.setupExperiment(startTime=0.0, stopTime=self.steps * STEP_NS / 1e9)
                variables = {v.name: v for v in md.modelVariables}
                for var, value in sv.items():
                    (fmu.setReal if variables[var].type == "Real" else fmu.setInteger)(
                        [variables[var].valueReference], [value])
                fmu.enterInitializationMode()
                fmu.exitInitializationMode()
                fmus_.append((fmu, variables))
            plan = []  # per unit: (fmu, input vrs, real vrs, int vrs, real columns, int columns)
            col = 0
            for (fmu, variables), (_, _, _, inputs, outs) in zip(fmus_, self.units):
                rv = [vr for _, kind, vr in outs if kind == "Real"]
                iv = [vr for _, kind, vr in outs if kind != "Real"]
                rc = [col + i for i, (_, kind, _) in enumerate(outs) if kind == "Real"]
                ic = [col + i for i, (_, kind, _) in enumerate(outs) if kind != "Real"]
                plan.append((fmu, [variables[v].valueReference for v in inputs], rv, iv, rc, ic))
                col += len(outs)
            out_col = {}
            c = 0
            for name, _, _, _, outs in self.units:
                for v, _, _ in outs:
                    out_col[(name, v)] = c
                    c += 1
            # each unit's inputs in order, from their sources' columns
            feeds = [[out_col[(s, sv)] for s, sv, d, dv in self.connections if d == name]
                     for name, _, _, _, _ in self.units]
            rows = np.empty((self.steps + 1, c))
            row = rows[0]
            for fmu, _, rv, iv, rc, ic in plan:
                row[rc] = fmu.getReal(rv)
                if iv:
                    row[ic] = fmu.getInteger(iv)
            h = STEP_NS / 1e9
            t0 = time.perf_counter()
            for k in range(self.steps):
                t = (k * STEP_NS) / 1e9
                nxt = rows[k + 1]
                ins = [row[f].tolist() for f in feeds]  # the exchanges: outputs at t_k into inputs
                for (fmu, uv, rv, iv, rc, ic), u in zip(plan, ins):
                    if uv:
                        fmu.setReal(uv, u)
                    fmu.doStep(currentCommunicationPoint=t, communicationStepSize=h)
                    nxt[rc] = fmu.getReal(rv)
                    if iv:
                        nxt[ic] = fmu.getInteger(iv)
                row = nxt
            return time.perf_counter() - t0, rows
        finally:
            for fmu, _ in fmus_:
                fmu.terminate()
                fmu.freeInstance()
            for u in unzips:
                shutil.rmtree(u, ignore_errors=True)

    def libcosim(self, observe: bool = True):
        from libcosimpy.CosimEnums import CosimVariableType
        from libcosimpy.CosimExecution import CosimExecution
        from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
        from libcosimpy.CosimObserver import CosimObserver

        log_output_level(CosimLogLevel.ERROR)
        ex = CosimExecution.from_ssp_file(str(self.path), step_size=STEP_NS)
        obs = CosimObserver.create_time_series(buffer_size=self.steps + 2)
        ex.add_observer(obs)
        index = {info.name.decode(): info.index for info in ex.slave_infos()}
        watched = []
        for name, _, _, _, outs in self.units if observe else ():
            for v, kind, vr in outs:
                vt = CosimVariableType.REAL if kind == "Real" else CosimVariableType.INTEGER
                obs.start_time_series(index[name], vr, vt)
                watched.append((index[name], vr, kind))
        ex.step(1)  # initialisation and the first step, untimed (libcosim initialises in its first step)
        t0 = time.perf_counter()
        ok = ex.simulate_until(self.steps * STEP_NS)
        dt = time.perf_counter() - t0
        if not ok:
            raise RuntimeError("libcosim: simulate_until failed")
        dt *= self.steps / (self.steps - 1)  # per step as the others: one step ran untimed
        if not observe:
            return dt, None
        # row 0 (the initial values) stays NaN: libcosimpy 0.0.6 drops one sample per step numbered 0 it
        # returns (it trims its arrays by counting zeros), so steps are read from step 1 on
        rows = np.full((self.steps + 1, len(watched)), np.nan)
        for c, (slave, vr, kind) in enumerate(watched):
            get = obs.time_series_real_samples if kind == "Real" else obs.time_series_integer_samples
            _, steps_, values = get(slave, vr, from_step=1, sample_count=self.steps)
            rows[np.asarray(steps_, dtype=np.int64), c] = values
        return dt, rows

    def c_host(self, exe: Path, tmp: Path):
        lines = [f"steps {self.steps} step_ns {STEP_NS} start_ns 0", f"units {len(self.units)}"]
        unzips = []
        index = {u[0]: i for i, u in enumerate(self.units)}
        try:
            for name, path, sv, inputs, outs in self.units:
                md = fmpy.read_model_description(str(path))
                unzip = fmpy.extract(str(path))
                unzips.append(unzip)
                mid = md.coSimulation.modelIdentifier
                so = Path(unzip) / "binaries" / fmpy.platform / f"{mid}{fmpy.sharedLibraryExtension}"
                variables = {v.name: v for v in md.modelVariables}
                reals = [(variables[v].valueReference, x) for v, x in sv.items() if variables[v].type == "Real"]
                ints = [(variables[v].valueReference, x) for v, x in sv.items() if variables[v].type != "Real"]
                lines.append(f"unit {so} {md.guid} {Path(unzip, 'resources').as_uri()} {name}")
                lines.append(f"reals {len(reals)} " + " ".join(f"{vr} {float(x)!r}" for vr, x in reals))
                lines.append(f"ints {len(ints)} " + " ".join(f"{vr} {int(x)}" for vr, x in ints))
                lines.append(f"inputs {len(inputs)} " + " ".join(str(variables[v].valueReference) for v in inputs))
                lines.append(f"outputs {len(outs)} " + " ".join(f"{0 if k == 'Real' else 1} {vr}" for _, k, vr in outs))
            lines.append(f"connections {len(self.connections)}")
            for s, sv_, d, dv in self.connections:
                src_outs = [v for v, _, _ in self.units[index[s]][4]]
                lines.append(f"{index[s]} {src_outs.index(sv_)} {index[d]} {self.units[index[d]][3].index(dv)}")
            cfg, out = tmp / "host.cfg", tmp / "host.bin"
            cfg.write_text("\n".join(lines) + "\n")
            proc = subprocess.run([str(exe), str(cfg), str(out)], capture_output=True, text=True, timeout=600)
            if proc.returncode:
                raise RuntimeError(f"system_host failed: {proc.stderr.strip()}")
            dt = float(proc.stdout.split()[1])
            return dt, np.fromfile(out).reshape(self.steps + 1, -1)
        finally:
            for u in unzips:
                shutil.rmtree(u, ignore_errors=True)


def build_host(tmp: Path) -> Path:
    exe = tmp / "system_host"
    run_compiler(compiler() + ["-O2", "-std=c99", "-Wall", f"-I{_fmi_headers_dir()}", "-o", str(exe),
                               str(HERE / "system_host.c"), "-ldl"], "compiling bench/system_host.c")
    return exe


def _libcosim_available() -> str | None:
    try:
        import libcosimpy  # noqa: F401
    except ImportError:
        return "libcosimpy is not installed (pip install -e '.[bench]')"
    return None


def measure(system: System, hosts, exe: Path, tmp: Path, rounds: int):
    """Median loop seconds per host over interleaved rounds, and each host's recording (last round)."""
    times = {h: [] for h in hosts}
    rec = {}
    for _ in range(rounds):
        for h in hosts:
            if h == "compiled":
                dt, rec[h] = system.fmulink("compiled")
            elif h == "python":
                dt, rec[h] = system.fmulink("python")
            elif h == "fmpy":
                dt, rec[h] = system.fmpy()
            elif h == "libcosim":
                dt, rec[h] = system.libcosim()
            else:
                dt, rec[h] = system.c_host(exe, tmp)
            times[h].append(dt)
    return {h: statistics.median(v) for h, v in times.items()}, rec


def compare(ref: np.ndarray, other: np.ndarray, from_row: int = 0) -> dict:
    """How ``other`` differs from ``ref`` (rows from ``from_row`` on)."""
    if ref.shape != other.shape:
        return {"bit_identical": False, "shape": [list(ref.shape), list(other.shape)]}
    ref, other = ref[from_row:], other[from_row:]
    same = ref.tobytes() == other.tobytes()
    diff = np.abs(ref - other)
    bad = np.argwhere(~(diff <= 0))  # NaN-aware: a NaN on either side counts as different
    first = None if not len(bad) else {"step": int(bad[0][0]) + from_row, "column": int(bad[0][1])}
    return {"bit_identical": same, "max_abs_diff": float(np.nanmax(diff)) if diff.size else 0.0,
            "differing_values": int(len(bad)), "first_difference": first}


def run(rounds: int = 3, steps: int = 100_000) -> dict:
    hosts = list(HOSTS)
    missing = _libcosim_available()
    if missing:
        hosts.remove("libcosim")
    tmp = Path(tempfile.mkdtemp(prefix="fmulink-bench-system-"))
    try:
        exe = build_host(tmp)
        system = System(chain_ssp(10, steps, tmp), steps)
        med, rec = measure(system, hosts, exe, tmp, rounds)
        per = {h: med[h] / (steps * system.n) * 1e6 for h in hosts}
        csv_dt, _ = system.fmulink("compiled", csv=tmp / "results.csv")
        bare_libcosim = None if missing else system.libcosim(observe=False)[0] / (steps * system.n) * 1e6
        agree = {h: compare(rec["compiled"], rec[h], 1 if h == "libcosim" else 0) for h in hosts if h != "compiled"}
        for a in agree.values():
            if a.get("first_difference"):
                a["first_difference"]["column"] = system.columns[a["first_difference"]["column"]]
        ratios = {"compiled_vs_c_host": per["compiled"] / per["c_host"],
                  "compiled_vs_fmpy": per["compiled"] / per["fmpy"],
                  "compiled_vs_python": per["compiled"] / per["python"]}
        if "libcosim" in per:
            ratios["compiled_vs_libcosim"] = per["compiled"] / per["libcosim"]
        scaling = {10: per}  # the chain measured above; 1 and 100 FMUs once each (100 at a tenth of the steps)
        for n, n_steps in ((1, steps), (100, max(1000, steps // 10))):
            m, _ = measure(System(chain_ssp(n, n_steps, tmp), n_steps), hosts, exe, tmp, 1)
            scaling[n] = {h: m[h] / (n_steps * n) * 1e6 for h in hosts}
        measured = {**ratios, "compiled_us_per_fmu_step": per["compiled"]}
        result = {
            "bench": "system", "fmus": system.n, "steps": steps, "rounds": rounds, "columns": len(system.columns),
            "us_per_fmu_step": per, "compiled_us_per_fmu_step": per["compiled"],
            "compiled_csv_us_per_fmu_step": csv_dt / (steps * system.n) * 1e6,
            "ratios": ratios, "targets": TARGETS,
            "reached": {k: measured[k] <= v for k, v in TARGETS.items() if k in measured},
            "agree_with_compiled": agree,
            "scaling_us_per_fmu_step": {str(n): scaling[n] for n in (1, 10, 100)},
        }
        if missing:
            result["libcosim_missing"] = missing
        else:
            result["libcosim_note"] = LIBCOSIM_NOTE
            result["libcosim_without_observer_us_per_fmu_step"] = bare_libcosim
        return result
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def table(r: dict) -> str:
    lines = [f"system: a chain of {r['fmus']} FMUs, {r['steps']} steps of 1 ms, {r['columns']} outputs recorded "
             f"(median of {r['rounds']} rounds)", f"{'host':<10} {'us/FMU step':>12}  agrees with compiled"]
    for h, us in r["us_per_fmu_step"].items():
        a = r["agree_with_compiled"].get(h)
        note = "-" if a is None else ("bit for bit" if a["bit_identical"] else
                                      f"no: {a.get('differing_values')} values, max |diff| {a.get('max_abs_diff'):.3g}")
        lines.append(f"{h:<10} {us:>12.4f}  {note}")
    lines.append(f"compiled, recording results.csv: {r['compiled_csv_us_per_fmu_step']:.4f} us/FMU step")
    if "libcosim_without_observer_us_per_fmu_step" in r:
        lines.append(f"libcosim without any observer: {r['libcosim_without_observer_us_per_fmu_step']:.4f} us/FMU step")
    for k, v in r["ratios"].items():
        t = r["targets"].get(k)
        lines.append(f"{k:<28} {v:8.4f}" + (f"  (target <= {t}: {'reached' if v <= t else 'NOT reached'})" if t else ""))
    t = r["targets"]["compiled_us_per_fmu_step"]
    lines.append(f"{'compiled_us_per_fmu_step':<28} {r['compiled_us_per_fmu_step']:8.4f}  (target <= {t}: "
                 f"{'reached' if r['compiled_us_per_fmu_step'] <= t else 'NOT reached'})")
    lines.append("scaling, us per FMU step:  " + "  ".join(r["us_per_fmu_step"].keys()))
    for n, per in r["scaling_us_per_fmu_step"].items():
        lines.append(f"  {n:>3} FMUs: " + "  ".join(f"{h}={us:.4f}" for h, us in per.items()))
    if "libcosim_missing" in r:
        lines.append(f"libcosim not measured: {r['libcosim_missing']}")
    return "\n".join(lines)
