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
