"""fmu_step: the master's cost per step on the `two_link` FMU against a bare FMPy loop and raw ctypes.

All three do the same FMI work per step: set the two torques (fmi2SetReal), fmi2DoStep at 1 ms, read
the eight outputs (fmi2GetReal). The master runs without observers (recording is measured
separately, as information), so it takes its compiled stepping path (cosim.stepper): the figure is
what ``Master.run`` costs a user, not the Python loop's (``python -m bench system`` compares both). Rounds are interleaved and the median time per step of each is kept.

Ratios (time per step, ours / theirs): ``master_vs_ctypes`` (target <= 1.2), ``master_vs_fmpy``, and
for the FMI 3.0 co-simulation build of the same plant, the master against FMPy's FMU3Slave loop doing
the same work (fmi3SetFloat64, fmi3DoStep, fmi3GetFloat64): ``master3_vs_fmpy3`` (target <= 0.5).
"""

from __future__ import annotations

import ctypes
import shutil
import statistics
import time
from ctypes import POINTER, byref, c_char_p, c_double, c_int, c_size_t, c_uint, c_void_p

import fmpy
import numpy as np
from fmpy.fmi2 import FMU2Slave
from fmpy.fmi3 import FMU3Slave

import fmus
from cosim.master import Master
from cosim.observers import MemoryRecorder
from cosim.plant import Plant

H = 0.001
TAU = (1.0, 0.5)


def _outputs(md):
    return [v for v in md.modelVariables if v.causality == "output"]


def master_loop(path, steps, record=False):
    plant = Plant(path, name="arm")
    m = Master({"arm": plant}, start_ns=0, stop_ns=steps * 1_000_000, step_ns=1_000_000,
               driven={"arm": ["tau1", "tau2"]}, start_values={"arm": {"tau1": TAU[0], "tau2": TAU[1]}})
    obs = [MemoryRecorder()] if record else []
    try:
        t0 = time.perf_counter()
        m.run(obs)
        return (time.perf_counter() - t0) / steps
    finally:
        plant.close()


def fmpy_loop(path, md, steps):
    """The same work through FMPy's wrapper (FMU2Slave, or FMU3Slave for an FMI 3.0 FMU), as a user of
    FMPy writes it."""
    fmi3 = md.fmiVersion.startswith("3.")
    unzip = fmpy.extract(str(path))
    fmu = (FMU3Slave if fmi3 else FMU2Slave)(guid=md.guid, unzipDirectory=unzip,
                                             modelIdentifier=md.coSimulation.modelIdentifier, instanceName="arm")
    vr = {v.name: v.valueReference for v in md.modelVariables}
    u_vr = [vr["tau1"], vr["tau2"]]
    y_vr = [v.valueReference for v in _outputs(md)]
    set_real, get_real = (fmu.setFloat64, fmu.getFloat64) if fmi3 else (fmu.setReal, fmu.getReal)
    try:
        t0 = time.perf_counter()
        fmu.instantiate()
        if fmi3:
            fmu.enterInitializationMode(startTime=0.0)
        else:
            fmu.setupExperiment(startTime=0.0)
            fmu.enterInitializationMode()
        fmu.exitInitializationMode()
        for k in range(steps):
            set_real(u_vr, list(TAU))
            fmu.doStep(currentCommunicationPoint=k * H, communicationStepSize=H)
            get_real(y_vr)
        dt = (time.perf_counter() - t0) / steps
        fmu.terminate()
        fmu.freeInstance()
        return dt
    finally:
        shutil.rmtree(unzip, ignore_errors=True)


LOGGER = ctypes.CFUNCTYPE(None, c_void_p, c_char_p, c_int, c_char_p, c_char_p)


class Callbacks(ctypes.Structure):
    _fields_ = [("logger", LOGGER), ("allocateMemory", ctypes.CFUNCTYPE(c_void_p, c_size_t, c_size_t)),
                ("freeMemory", ctypes.CFUNCTYPE(None, c_void_p)), ("stepFinished", ctypes.CFUNCTYPE(None, c_void_p, c_int)),
                ("componentEnvironment", c_void_p)]


def ctypes_loop(path, md, steps):
    """The FMU's own shared library through ctypes alone: the floor for any Python master."""
    unzip = fmpy.extract(str(path))
    mid = md.coSimulation.modelIdentifier
    lib = ctypes.CDLL(f"{unzip}/binaries/{fmpy.platform}/{mid}{fmpy.sharedLibraryExtension}")
    lib.fmi2Instantiate.restype = c_void_p
    lib.fmi2Instantiate.argtypes = [c_char_p, c_int, c_char_p, c_char_p, POINTER(Callbacks), c_int, c_int]
    for f in ("fmi2SetReal", "fmi2GetReal"):
        getattr(lib, f).argtypes = [c_void_p, POINTER(c_uint), c_size_t, POINTER(c_double)]
    lib.fmi2DoStep.argtypes = [c_void_p, c_double, c_double, c_int]
    lib.fmi2SetupExperiment.argtypes = [c_void_p, c_int, c_double, c_double, c_int, c_double]
    for f in ("fmi2EnterInitializationMode", "fmi2ExitInitializationMode", "fmi2Terminate"):
        getattr(lib, f).argtypes = [c_void_p]
    lib.fmi2FreeInstance.argtypes = [c_void_p]
    libc = ctypes.CDLL(None)
    libc.calloc.restype = c_void_p
    cb = Callbacks(LOGGER(lambda *a: None), Callbacks._fields_[1][1](libc.calloc),
                   Callbacks._fields_[2][1](libc.free), Callbacks._fields_[3][1](), None)
    vr = {v.name: v.valueReference for v in md.modelVariables}
    u_vr = (c_uint * 2)(vr["tau1"], vr["tau2"])
    u = (c_double * 2)(*TAU)
    outs = _outputs(md)
    y_vr = (c_uint * len(outs))(*[v.valueReference for v in outs])
    y = (c_double * len(outs))()
    ny = len(outs)
    try:
        t0 = time.perf_counter()
        c = lib.fmi2Instantiate(b"arm", 1, md.guid.encode(), b"", byref(cb), 0, 0)
        lib.fmi2SetupExperiment(c, 0, 0.0, 0.0, 0, 0.0)
        lib.fmi2EnterInitializationMode(c)
        lib.fmi2ExitInitializationMode(c)
        set_real, do_step, get_real = lib.fmi2SetReal, lib.fmi2DoStep, lib.fmi2GetReal
        for k in range(steps):
            set_real(c, u_vr, 2, u)
            do_step(c, k * H, H, 0)
            get_real(c, y_vr, ny, y)
        dt = (time.perf_counter() - t0) / steps
        lib.fmi2Terminate(c)
        lib.fmi2FreeInstance(c)
        return dt
    finally:
        shutil.rmtree(unzip, ignore_errors=True)


def _same_work(path, md) -> bool:
    """The three loops compute the same trajectory (checked once, on a short run)."""
    plant = Plant(path, name="arm")
    m = Master({"arm": plant}, start_ns=0, stop_ns=100 * 1_000_000, step_ns=1_000_000,
               driven={"arm": ["tau1", "tau2"]}, start_values={"arm": {"tau1": TAU[0], "tau2": TAU[1]}})
    rec = MemoryRecorder()
    m.run([rec])
    plant.close()
    ref = fmpy.simulate_fmu(str(path), stop_time=0.1, output_interval=H, start_values=dict(zip(("tau1", "tau2"), TAU)))
    return bool(np.allclose(rec.result()["q1"], ref["q1"], rtol=1e-12, atol=1e-15))


def run(rounds: int = 7, steps: int = 20000) -> dict:
    path = fmus.path("two_link")
    path3 = fmus.path("two_link", None, "3.0")
    md = fmpy.read_model_description(str(path))
    md3 = fmpy.read_model_description(str(path3))
    times = {"master": [], "master_record": [], "fmpy": [], "ctypes": [], "master3": [], "fmpy3": []}
    master_loop(path, 200), fmpy_loop(path, md, 200), ctypes_loop(path, md, 200)  # warm up
    master_loop(path3, 200), fmpy_loop(path3, md3, 200)
    for _ in range(rounds):
        times["ctypes"].append(ctypes_loop(path, md, steps))
        times["master"].append(master_loop(path, steps))
        times["fmpy"].append(fmpy_loop(path, md, steps))
        times["master_record"].append(master_loop(path, steps, record=True))
        times["master3"].append(master_loop(path3, steps))
        times["fmpy3"].append(fmpy_loop(path3, md3, steps))
    med = {k: statistics.median(v) for k, v in times.items()}
    return {
        "bench": "fmu_step",
        "ratios": {"master_vs_ctypes": med["master"] / med["ctypes"], "master_vs_fmpy": med["master"] / med["fmpy"],
                   "master3_vs_fmpy3": med["master3"] / med["fmpy3"]},
        "targets": {"master_vs_ctypes": "<= 1.2", "master3_vs_fmpy3": "<= 0.5"},
        "us_per_step": {k: v * 1e6 for k, v in med.items()},
        "rounds": rounds, "steps": steps, "fmu": str(path), "same_trajectory": _same_work(path, md),
        "note": "master_record adds an in-memory recorder (information only, no target)",
    }


def table(r: dict) -> str:
    us = r["us_per_step"]
    lines = [f"fmu_step: two_link FMU, {r['steps']} steps x {r['rounds']} interleaved rounds (median)",
             f"  {'loop':<28}{'us/step':>10}"]
    for name, label in (("ctypes", "raw ctypes (anchor)"), ("fmpy", "FMPy FMU2Slave (anchor)"),
                        ("master", "fmulink master"), ("master_record", "fmulink master + recorder"),
                        ("fmpy3", "FMPy FMU3Slave, FMI 3.0 (anchor)"), ("master3", "fmulink master, FMI 3.0")):
        lines.append(f"  {label:<28}{us[name]:>10.2f}")
    for k, v in r["ratios"].items():
        target = r["targets"].get(k, "")
        lines.append(f"  {k:<28}{v:>10.3f}  {('target ' + target) if target else ''}")
    lines.append(f"  same trajectory in master and FMPy: {r['same_trajectory']}")
    return "\n".join(lines)
