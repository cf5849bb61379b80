"""The FMU build: sources in, a cached, self-describing .fmu out; a clear error without a compiler."""

from __future__ import annotations

import zipfile

import fmpy
import pytest

import fmus
from fmus import build as fb
from base.errors import BuildError


def test_build_is_cached_and_keyed(tmp_path, monkeypatch):
    monkeypatch.setenv("FMULINK_CACHE", str(tmp_path))
    a = fmus.path("stochastic")
    mtime = a.stat().st_mtime_ns
    assert fmus.path("stochastic") == a and a.stat().st_mtime_ns == mtime  # second call: no rebuild
    assert a.is_relative_to(tmp_path)
    me = fmus.path("uav", ("me",))
    assert me != fmus.path("uav") and me.name == "uav_me.fmu"


def test_fmu_carries_its_sources_and_binary(fmu):
    with zipfile.ZipFile(fmu("two_link")) as z:
        names = set(z.namelist())
    assert f"binaries/{fmpy.platform}/two_link{fmpy.sharedLibraryExtension}" in names
    for f in ("two_link.c", "two_link.toml", "two_link_vars.h", "two_link_fmu.c", "model.h", "fmi2_glue.c"):
        assert f"sources/{f}" in names, f


def test_no_compiler_is_a_build_error(tmp_path, monkeypatch):
    monkeypatch.setenv("FMULINK_CACHE", str(tmp_path))
    monkeypatch.setenv("CC", str(tmp_path / "no-such-cc"))
    with pytest.raises(BuildError, match="does not run"):
        fmus.path("uav")


def test_unknown_plant():
    with pytest.raises(BuildError, match="unknown plant 'rocket'"):
        fmus.path("rocket")


def test_interfaces_follow_the_declaration():
    assert fb.load_interface("stochastic").interfaces == ("cs",)
    assert fb.load_interface("uav").interfaces == ("cs", "me")
    with pytest.raises(BuildError, match="supports interfaces"):
        fmus.path("stochastic", ("me",))


def test_fmpy_command_line_accepts_the_fmus(fmu, tmp_path):
    import subprocess
    import sys

    for name in ("stochastic", "uav", "two_link"):
        v = subprocess.run([sys.executable, "-m", "fmpy.cli", "validate", str(fmu(name))],
                           capture_output=True, text=True)
        assert v.returncode == 0 and "No problems found" in v.stdout, v.stdout + v.stderr
    out = tmp_path / "sim.csv"
    s = subprocess.run([sys.executable, "-m", "fmpy.cli", "simulate", str(fmu("uav")), "--output-file",
                        str(out)], capture_output=True, text=True)
    assert s.returncode == 0, s.stderr
    assert len(fmpy.util.read_csv(str(out))) > 100
