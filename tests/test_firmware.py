"""Real autopilot firmware in the loop (slow; skipped without a build).

``FMULINK_ARDUCOPTER`` names an ArduCopter SITL binary (``build/sitl/bin/arducopter`` of an ArduPilot
checkout; its stock parameters are read from that checkout's
``Tools/autotest/default_params/copter.parm``, or from ``FMULINK_ARDUCOPTER_DEFAULTS``);
``FMULINK_PX4`` names a PX4 SITL build folder (``build/px4_sitl_default``, with ``bin/px4`` and
``etc``). The tests bind the autopilots' default ports on 127.0.0.1 (ArduPilot 5760-5763 TCP and 9002
UDP; PX4 4560 TCP, 14540 and 18570 UDP). Each flight is the README's sequence: ``fmulink physics``
(or the firmware's own physics), the firmware, and ``fmulink stack`` flying a 10 m square at 5 m
(``ardupilot_square`` in GUIDED, ``px4_square`` in offboard), landing and disarming.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from fmpy.util import read_csv

from tests.conftest import REPO

ARDUCOPTER = os.environ.get("FMULINK_ARDUCOPTER")
PX4 = os.environ.get("FMULINK_PX4")
pytestmark = pytest.mark.slow
needs_arducopter = pytest.mark.skipif(not ARDUCOPTER, reason="FMULINK_ARDUCOPTER (an ArduCopter SITL binary) is not "
                                      "set: the firmware-in-the-loop flights need an in-session ArduPilot build")
needs_px4 = pytest.mark.skipif(not PX4, reason="FMULINK_PX4 (a PX4 SITL build folder) is not set: the "
                               "firmware-in-the-loop flights need an in-session PX4 build")


def _defaults() -> Path:
    p = os.environ.get("FMULINK_ARDUCOPTER_DEFAULTS")
    if p:
        return Path(p)
    p = Path(ARDUCOPTER).resolve().parents[3] / "Tools" / "autotest" / "default_params" / "copter.parm"
    if not p.is_file():
        pytest.skip(f"no copter.parm beside {ARDUCOPTER}: set FMULINK_ARDUCOPTER_DEFAULTS")
    return p


def _fmulink(*args, cwd: Path, log: Path):
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return subprocess.Popen([sys.executable, "-m", "fmulink", *args], cwd=cwd, env=env, stdout=log.open("w"),
                            stderr=subprocess.STDOUT)


def _stop(*procs) -> None:
    for p in procs:
        if p.poll() is None:
            p.terminate()
    for p in procs:
        try:
            p.wait(15)
        except subprocess.TimeoutExpired:
            p.kill()


def _fly(tmp_path: Path, physics: list[str] | None, firmware: list[str], scenario: str, link: str,
         env: dict | None = None) -> dict:
    """``fmulink physics PHYSICS`` (unless None: the firmware's own), the ``firmware`` command and the
    stack's ``scenario`` on ``link``; returns the stack's summary (the physics run folder is tmp/run)."""
    procs = []
    try:
        if physics is not None:
            procs.append(_fmulink("physics", *physics, "--out", str(tmp_path / "run"), "--stop-time", "3000",
                                  "--json", cwd=tmp_path, log=tmp_path / "physics.log"))
            time.sleep(2.0)
        procs.append(subprocess.Popen(firmware, cwd=tmp_path, env=dict(os.environ, **(env or {})),
                                      stdout=(tmp_path / "firmware.log").open("w"), stderr=subprocess.STDOUT))
        time.sleep(1.0)
        stack = _fmulink("stack", "--scenario", scenario, "--link", link, "--realtime", "--tlog",
                         str(tmp_path / "stack.tlog"), "--json", cwd=tmp_path, log=tmp_path / "stack.log")
        stack.wait(timeout=600)
        lines = (tmp_path / "stack.log").read_text().splitlines()
        print("\n".join(lines[-12:]))
        return json.loads(lines[-1])
    finally:
        _stop(*procs)


def _arducopter(model: str) -> list[str]:
    return [ARDUCOPTER, "--model", model, "--speedup", "1", "--defaults", str(_defaults()), "-I0"]


def _px4() -> list[str]:
    return [str(Path(PX4) / "bin" / "px4"), "-d", str(Path(PX4) / "etc")]


def _check_square(folder: Path) -> None:
    r = read_csv(folder / "results.csv")
    x, y, h = r["x"], r["y"], -r["z"]
    for cx, cy in ((10, 0), (10, 10), (0, 10)):
        assert np.min(np.hypot(x - cx, y - cy)) < 1.0  # every corner of the square flown
    cruise = h > 4.75
    assert cruise.sum() > 1000 and np.abs(h[cruise] - 5.0).max() < 0.5  # held at 5 m
    assert h[-1] < 0.05  # landed


@needs_arducopter
def test_arducopter_flies_the_square_on_fmulink_quadrotor_physics(tmp_path):
    summary = _fly(tmp_path, ["--autopilot", "ardupilot"], _arducopter("JSON:127.0.0.1"), "ardupilot_square",
                   "tcpout://127.0.0.1:5760")
    assert summary["status"] == "ok" and summary["phase"] == "landed", summary
    _check_square(tmp_path / "run")


@needs_arducopter
def test_arducopter_flies_the_square_on_its_own_physics(tmp_path):
    summary = _fly(tmp_path, None, _arducopter("quad"), "ardupilot_square", "tcpout://127.0.0.1:5760")
    assert summary["status"] == "ok" and summary["phase"] == "landed", summary


@needs_px4
def test_px4_flies_the_square_on_fmulink_quadrotor_physics(tmp_path):
    summary = _fly(tmp_path, ["--autopilot", "px4"], _px4(), "px4_square", "udpin://127.0.0.1:14540",
                   {"PX4_SIM_MODEL": "none_iris"})
    assert summary["status"] == "ok" and summary["phase"] == "landed", summary
    _check_square(tmp_path / "run")


@needs_px4
def test_px4_flies_the_square_on_its_own_physics(tmp_path):
    summary = _fly(tmp_path, None, _px4(), "px4_square", "udpin://127.0.0.1:14540", {"PX4_SIM_MODEL": "sihsim_quadx"})
    assert summary["status"] == "ok" and summary["phase"] == "landed", summary


SQUARE_EXPECT = """
[[expect]]
name = "takes off to 5 m and holds it"
value = "altitude"
min = 4.5
max = 5.5
when = "eventually"
for = 10.0
[[expect]]
name = "flies the square"
value = "path_error"
max = {path}
path = [[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0], [0.0, 0.0]]
[[expect]]
name = "lands at home"
landed = [0.0, 0.0]
radius = {radius}
[[expect]]
crash = "never"
[[expect]]
armed = false
[[expect]]
mode = "{land}"
"""


# PX4 lands where it is when LAND begins, which the stack asks for at the last waypoint while the
# vehicle still cruises: it touched down 2.3 m past home (measured); ArduCopter within 1.5 m
@pytest.mark.parametrize("autopilot, scenario, mode, path, radius", [
    ("ardupilot", "ardupilot_square", "LAND", 2.0, 1.5), ("px4", "px4_square", "LAND", 3.0, 3.0)])
def test_firmware_flight_judged_by_expectations_through_the_plugin(fmulink_firmware, fmulink_expect, autopilot,
                                                                    scenario, mode, path, radius):
    """The plugin's firmware fixture (physics + firmware started and stopped for the test) and the
    stack flying the square, its tlog beside the physics' truth: the verdict checks the truth
    (altitude, path, landing, no crash) and the firmware's own events (disarmed, its LAND mode by
    the autopilot's name)."""
    fw = fmulink_firmware(autopilot)
    log = fw.folder.parent / "stack.log"
    stack = subprocess.Popen([sys.executable, "-m", "fmulink", "stack", "--scenario", scenario, "--link", fw.stack_url,
                              "--realtime", "--tlog", str(fw.folder / "mavlink.tlog"), "--json"],
                             stdout=log.open("w"), stderr=subprocess.STDOUT)
    try:
        stack.wait(timeout=600)
    finally:
        if stack.poll() is None:
            stack.kill()
    summary = json.loads(log.read_text().splitlines()[-1])
    assert summary["status"] == "ok" and summary["phase"] == "landed", summary
    verdicts = fmulink_expect(fw, SQUARE_EXPECT.replace("{land}", mode).replace("{path}", str(path))
                              .replace("{radius}", str(radius)))
    assert len(verdicts) == 6
