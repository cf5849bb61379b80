"""Shared fixtures: the built plant FMUs, a CLI runner, and makers of broken FMUs."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

import fmus

REPO = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="session")
def fmu():
    """fmu("uav") -> path of the built plant FMU; fmu("uav", ("me",)) -> a model-exchange-only build."""
    return lambda name, interfaces=None: fmus.path(name, interfaces)


_SERVER = None


def run_cli(*args: str, cwd: Path | None = None, timeout: float = 120) -> subprocess.CompletedProcess:
    """Run `fmulink ARGS` as a user would, in a process of its own, on this checkout's code (forked from a
    process that has imported fmulink already: tests/forked_cli.py)."""
    global _SERVER
    from tests.forked_cli import Server

    env = dict(os.environ)
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    if _SERVER is None:
        import atexit

        _SERVER = Server(str(REPO))
        atexit.register(_SERVER.close)
    return _SERVER.run(args, cwd or REPO, env, timeout)


@pytest.fixture
def cli():
    return run_cli


def assert_one_line_error(proc: subprocess.CompletedProcess, *needles: str) -> str:
    """Exit status 2, exactly one line on stderr starting with `fmulink: error:`, no traceback."""
    assert proc.returncode == 2, (proc.returncode, proc.stdout, proc.stderr)
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith("fmulink: error: "), lines[0]
    assert "Traceback" not in proc.stderr and "Traceback" not in proc.stdout
    for n in needles:
        assert n in lines[0], (n, lines[0])
    return lines[0]


def rezip(src: Path, dst: Path, drop=lambda name: False, replace: dict[str, bytes] | None = None) -> Path:
    """Copy FMU `src` to `dst`, leaving out members for which drop(name) is true, replacing others."""
    replace = replace or {}
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w") as zout:
        for item in zin.infolist():
            if drop(item.filename):
                continue
            zout.writestr(item, replace.get(item.filename, zin.read(item.filename)))
    return dst


@pytest.fixture
def write_scenario(tmp_path):
    def write(text: str, name: str = "s.toml") -> Path:
        p = tmp_path / name
        p.write_text(text)
        return p

    return write


def pytest_xdist_auto_num_workers(config):
    """`-n auto`: one worker more than the cores. Part of many tests is waiting (real-time flights, other
    processes starting, a peer's timeout), and a third worker keeps both cores of a 2-core machine busy
    through it; every test is safe beside the others (ports from the OS, folders in tmp_path, the FMU
    cache built under a lock)."""
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:
        cores = os.cpu_count() or 1
    return cores + 1


_WARMING = None  # the controller's thread that builds and compiles what every worker needs (pytest_sessionstart)


def _warm(np, lanes, frames, PlanarAutopilot, position_laws, separation, EKF, Gaussian, two_link_model,
          library) -> None:
    """Build the plant FMUs and the estimator kernel (each under the build cache's lock) and compile numba's
    passes into its cache, once: on a fresh clone each worker and each process it starts would otherwise
    compile the same passes side by side until the first had written its cache (the fleet lanes alone
    take some 8 s of CPU). A failure here is left for the tests that need the thing to report."""
    try:
        for name in fmus.PLANTS:
            fmus.path(name)
        library("ekf_arm")
        frames.warm()
        lanes.warm()
        PlanarAutopilot(1.5, 0.5, 1.0, 1.0)
        position_laws(np.zeros((1, 2)), np.zeros((1, 3)), np.ones((1, 4)))
        separation(np.zeros((2, 2, 2)))
        ekf = EKF(two_link_model(0.001, np.eye(4) * 1e-6, np.eye(2) * 1e-4))
        ekf.update(ekf.predict(Gaussian(np.zeros(4), np.eye(4)), np.zeros(2)), np.zeros(2))
    except Exception:  # noqa: BLE001 - a cache warmed or not: the tests say what is wrong
        pass


def pytest_sessionstart(session):
    """xdist's controller, which runs no test itself, warms the caches (:func:`_warm`) in a thread while the
    workers start and collect; a worker that needs a thing first waits on the build lock or compiles it
    itself, as it would without this. (The modules are imported here, before the thread: two threads
    importing numpy at once can see it half initialised.)"""
    global _WARMING
    if hasattr(session.config, "workerinput") or session.config.getvalue("dist") == "no":
        return
    import threading

    import numpy as np

    from bridge.fleet import lanes
    from bridge.link import frames
    from bridge.vehicle.position_loop import PlanarAutopilot, position_laws
    from cosim.observers import separation
    from estimators import EKF, Gaussian
    from estimators.arm import two_link_model
    from estimators.compiled import library

    _WARMING = threading.Thread(target=_warm, name="fmulink-warm", daemon=True,
                                args=(np, lanes, frames, PlanarAutopilot, position_laws, separation, EKF, Gaussian,
                                      two_link_model, library))
    _WARMING.start()


def pytest_sessionfinish(session):
    if _WARMING is not None:
        _WARMING.join()


def pytest_collection_modifyitems(config, items):
    """The slow end-to-end tests first (in their order), the rest after: xdist's load scheduling then deals
    the long ones out to the workers at the start and the short ones fill in behind them, instead of a long
    one starting last and the run waiting for it alone."""
    items.sort(key=lambda item: item.get_closest_marker("slow") is None)


def pytest_report_header(config):
    return f"fmulink FMU cache: {fmus.build.cache_dir()}; C compiler: {shutil.which('cc') or shutil.which('gcc')}"


FMU_SOURCES = REPO / "tests" / "fmus"


def build_c_fmu(name: str, out_dir: Path, *, edit: dict[str, str] | None = None,
                resources: dict[str, str] | None = None, fmi3: bool = False) -> Path:
    """Compile tests/fmus/NAME.c into an FMU with tests/fmus/NAME.xml (each `edit` old -> new applied to
    the XML) and `resources` (file name -> text) in resources/; returns the .fmu path."""
    import fmpy

    from fmus import build

    xml = (FMU_SOURCES / f"{name}.xml").read_text()
    for old, new in (edit or {}).items():
        assert old in xml, (name, old)
        xml = xml.replace(old, new)
    out_dir.mkdir(parents=True, exist_ok=True)
    platform = fmpy.platform_tuple if fmi3 else fmpy.platform
    binary = out_dir / f"{name}{fmpy.sharedLibraryExtension}"
    subprocess.run(build.compiler() + ["-shared", "-fPIC", "-O1", "-std=c99", "-Wall", f"-I{build._fmi_headers_dir()}",
                                       "-o", str(binary), str(FMU_SOURCES / f"{name}.c"), "-lm"],
                   check=True, capture_output=True, timeout=120)
    fmu_path = out_dir / f"{name}.fmu"
    with zipfile.ZipFile(fmu_path, "w") as z:
        z.writestr("modelDescription.xml", xml)
        z.write(binary, f"binaries/{platform}/{binary.name}")
        for fname, text in (resources or {}).items():
            z.writestr(f"resources/{fname}", text)
    return fmu_path


@pytest.fixture
def c_fmu(tmp_path):
    """c_fmu("probe2", edit={...}, resources={...}) -> a test FMU built from tests/fmus (see build_c_fmu)."""
    count = iter(range(1000))
    return lambda name, **kw: build_c_fmu(name, tmp_path / f"{name}-{next(count)}", **kw)
