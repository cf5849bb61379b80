"""fmulink's pytest plugin (installed with fmulink, entry point ``pytest11: fmulink``): MAVLink loopback
tests of your own client against fmulink's vehicle, with the run's expectations as assertions.

    from pymavlink import mavutil

    def test_my_client_takes_off(fmulink_vehicle, fmulink_expect):
        vehicle = fmulink_vehicle("default")                  # a scenario file or shipped name
        mav = mavutil.mavlink_connection(vehicle.url)          # udpin:127.0.0.1:PORT, as PX4 SITL's 14540
        ...                                                    # your client flies it
        summary = vehicle.stop()                               # SIGTERM: the run folder is written
        fmulink_expect(vehicle, '''
            [[expect]]
            armed = true
            [[expect]]
            value = "altitude"
            min = 1.5
            when = "eventually"
        ''')                                                   # fails the test with the verdicts' table

``fmulink_vehicle(scenario, *, plant=None, lockstep=False, stop_time=None, args=())`` starts ``fmulink
vehicle`` in a process of its own (as a user starts it), sending to a free UDP port on 127.0.0.1;
the handle has ``url`` (what a pymavlink client opens: ``udpin:127.0.0.1:PORT``), ``mavsdk_url``
(``udpin://127.0.0.1:PORT``, for ``Mavsdk.add_any_connection``), ``port``, ``folder`` (the run folder), ``process``,
``stop() -> summary`` and ``summary``. Every vehicle a test started is stopped when the test ends
(SIGTERM, then SIGKILL after 10 s). Run folders live under ``--fmulink-runs DIR`` (default
``fmulink-runs`` in the directory pytest runs from), one folder per test: removed when the test
passed, kept when it failed, and named in the test's report.

``fmulink_firmware(autopilot, scenario=None)`` flies real firmware on fmulink's quadrotor physics:
``autopilot`` "ardupilot" (the ArduCopter SITL binary ``FMULINK_ARDUCOPTER``, its stock parameters
from its checkout's copter.parm or ``FMULINK_ARDUCOPTER_DEFAULTS``) or "px4" (the PX4 SITL build
folder ``FMULINK_PX4``); the test is skipped, saying which variable is missing, without it. It starts
``fmulink physics`` and the firmware (its own process group, its output in ``firmware.log``, its
working directory in the run folder), waits until the firmware takes clients (ArduCopter listening on
SERIAL0, which it waits for before it steps) or is in lockstep (PX4), and hands the test ``url``
(pymavlink: ``tcp:127.0.0.1:5760`` or ``udpin:127.0.0.1:14540``), ``stack_url`` and ``system`` (for
``fmulink stack --link STACK_URL --system SYSTEM``: PX4's instance N is system N + 1), ``folder`` (the physics run folder: a client that writes its tlog to
``folder / "mavlink.tlog"`` gets its events checked beside the physics' truth). Each firmware run takes a free instance and its ports
(:mod:`bridge.firmware.autopilot`), so tests may fly firmware in parallel.

``fmulink_expect(run, expectations)`` evaluates ``[[expect]]`` entries (TOML text, a scenario file,
or None for the run's own scenario) on a run folder (a handle or a path) and fails the test, with
the table, unless all pass; it returns the verdicts.
"""

from __future__ import annotations

import json
import shutil
import socket
import subprocess
import sys
import tempfile
import textwrap
import time
from dataclasses import dataclass, field
from pathlib import Path

import pytest


def pytest_addoption(parser) -> None:
    group = parser.getgroup("fmulink")
    group.addoption("--fmulink-runs", metavar="DIR", default=None,
                    help="where fmulink fixtures write their run folders (default: ./fmulink-runs); kept for "
                    "failed tests, removed for passed ones")


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    outcome = yield
    report = outcome.get_result()
    if report.when == "call":
        item.stash[_FAILED] = report.failed
    elif report.when == "setup" and report.failed:
        item.stash[_FAILED] = True


_FAILED = pytest.StashKey[bool]()


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@dataclass
class VehicleRun:
    """A running ``fmulink vehicle``: the client opens ``url``; ``stop()`` ends it and returns its summary."""

    url: str  # pymavlink: udpin:127.0.0.1:PORT
    mavsdk_url: str  # MAVSDK: udpin://127.0.0.1:PORT
    port: int
    folder: Path
    process: subprocess.Popen
    log: Path
    scenario: str
    summary: dict | None = field(default=None)

    def alive(self) -> bool:
        return self.process.poll() is None

    def stop(self, timeout: float = 10.0) -> dict:
        """SIGTERM (the vehicle writes its run folder, as on Ctrl-C), SIGKILL after ``timeout`` s."""
        _stop_group(self.process, timeout)
        summary = self.folder / "summary.json"
        self.summary = json.loads(summary.read_text()) if summary.is_file() else {
            "status": "error", "error": f"the vehicle wrote no summary (exit {self.process.returncode}); its log: "
                                        + self.log.read_text()[-2000:]}
        return self.summary

    def wait_ready(self, timeout: float = 60.0) -> None:
        """Until the vehicle has written its run folder's summary (it is stepping), or fail."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if (self.folder / "summary.json").is_file():
                return
            if self.process.poll() is not None:
                raise RuntimeError(f"fmulink vehicle ended (exit {self.process.returncode}) before it was ready: "
                                   + self.log.read_text()[-2000:])
            time.sleep(0.05)
        raise TimeoutError(f"fmulink vehicle was not ready within {timeout:g} s: " + self.log.read_text()[-2000:])


def _runs_root(config) -> Path:
    opt = config.getoption("fmulink_runs", None)
    return Path(opt) if opt else Path(config.invocation_params.dir) / "fmulink-runs"


@pytest.fixture
def fmulink_run_dir(request) -> Path:
    """This test's folder for fmulink runs (kept if the test fails, removed if it passes)."""
    name = "".join(c if c.isalnum() or c in "-_." else "_" for c in request.node.nodeid)[-150:]
    root = _runs_root(request.config)
    root.mkdir(parents=True, exist_ok=True)
    folder = Path(tempfile.mkdtemp(prefix=name + "-", dir=root))
    yield folder
    if request.node.stash.get(_FAILED, False):
        request.node.add_report_section("teardown", "fmulink", f"fmulink run folder kept: {folder}")
    else:
        shutil.rmtree(folder, ignore_errors=True)
        try:
            root.rmdir()  # only when empty
        except OSError:
            pass


@pytest.fixture
def fmulink_vehicle(fmulink_run_dir):
    """A factory: ``fmulink_vehicle(scenario, plant=None, lockstep=False, stop_time=None, args=())``."""
    started: list[VehicleRun] = []

    def start(scenario: str | Path = "default", *, plant: str | None = None, lockstep: bool = False,
              stop_time: float | None = None, args=(), ready: bool = True) -> VehicleRun:
        port = _free_udp_port()
        folder = fmulink_run_dir / f"vehicle-{len(started)}"
        log = fmulink_run_dir / f"vehicle-{len(started)}.log"
        cmd = [sys.executable, "-m", "fmulink", "vehicle", "--scenario", str(scenario), "--link",
               f"udpout://127.0.0.1:{port}", "--lockstep" if lockstep else "--realtime", "--out", str(folder), "--json"]
        if plant is not None:
            cmd += ["--plant", str(plant)]
        if stop_time is not None:
            cmd += ["--stop-time", str(stop_time)]
        cmd += [str(a) for a in args]
        from base import owned

        proc = owned.start(cmd, stdout=log.open("w"), stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
        run = VehicleRun(f"udpin:127.0.0.1:{port}", f"udpin://127.0.0.1:{port}", port, folder, proc, log, str(scenario))
        started.append(run)
        if ready:
            run.wait_ready()
        return run

    yield start
    for run in started:
        run.stop()


@dataclass
class FirmwareRun:
    """Firmware on fmulink's physics: clients open ``url`` (pymavlink) or ``stack_url`` (fmulink stack) and
    talk to MAVLink system ``system``."""

    autopilot: str
    url: str
    stack_url: str
    folder: Path
    physics: subprocess.Popen | None  # None: the firmware's own physics
    firmware: object  # bridge.firmware.autopilot.Autopilot
    log: Path
    instance: object  # bridge.firmware.autopilot.Instance
    system: int

    def stop(self, timeout: float = 10.0) -> dict:
        """SIGTERM to the firmware's and the physics' process groups (SIGKILL after ``timeout`` s); the
        physics run's summary."""
        self.firmware.stop(timeout)
        if self.physics is not None:
            _stop_group(self.physics, timeout)
        self.instance.release()
        summary = self.folder / "summary.json"
        return json.loads(summary.read_text()) if summary.is_file() else {"status": "error"}


def _stop_group(p: subprocess.Popen, timeout: float) -> None:
    from base import owned

    owned.stop(p, timeout)


def start_firmware(autopilot: str, folder: Path, scenario: str | None = None, ready_timeout: float = 120.0,
                   model: str | None = None) -> FirmwareRun:
    """Firmware on a free instance, in ``folder``: ``fmulink physics`` serving it (its run folder
    ``folder/physics``; ``model``: the firmware's own physics instead, PX4 "sihsim_quadx", ArduPilot "quad",
    and no fmulink physics) and the firmware, returned once it takes clients (ArduCopter listening on
    SERIAL0, which it waits for before it steps; PX4 in lockstep with the physics). Skips the test, saying
    which variable is missing, without the firmware. Stop it with ``stop()``."""
    from base import owned
    from base.errors import ScenarioError
    from bridge.firmware.autopilot import Autopilot, claim_instance
    from bridge.firmware.spec import READY_TEXT, FirmwareSpec, system_id

    if autopilot not in ("ardupilot", "px4"):
        raise ValueError(f"autopilot is ardupilot or px4, got {autopilot!r}")
    spec = FirmwareSpec(autopilot=autopilot, ready_timeout=ready_timeout, model=model)
    try:
        binary = spec.located()
        if autopilot == "ardupilot":
            spec.parameter_files(binary)
    except ScenarioError as e:
        pytest.skip(f"no {autopilot} firmware for this test: {e}")
    instance = claim_instance(autopilot)
    physics_folder = folder / "physics"
    physics = None
    if model is None:
        physics = owned.start([sys.executable, "-m", "fmulink", "physics", "--autopilot", autopilot, "--out",
                                    str(physics_folder), "--stop-time", "3000", "--port", str(instance.ports.physics),
                                    "--json"] + (["--scenario", scenario] if scenario else []),
                                   stdout=(folder / "physics.log").open("w"), stderr=subprocess.STDOUT,
                                   stdin=subprocess.DEVNULL)
    firmware = Autopilot(spec, binary, instance, folder)
    p = instance.ports
    run = FirmwareRun(autopilot, f"tcp:127.0.0.1:{p.mavlink}" if autopilot == "ardupilot"
                      else f"udpin:127.0.0.1:{p.mavlink}", p.stack_url(autopilot), physics_folder, physics, firmware,
                      firmware.log_path, instance, system_id(autopilot, instance.number))
    try:
        deadline = time.monotonic() + ready_timeout
        listening = f"waiting for {'ArduPilot' if autopilot == 'ardupilot' else 'PX4'} on"

        def wait(ready, what: str) -> None:
            while not ready():
                if physics is not None and physics.poll() is not None:
                    raise RuntimeError(f"fmulink physics ended (exit {physics.returncode}) before the flight: "
                                       + (folder / "physics.log").read_text()[-1500:])
                if firmware.proc is not None and not firmware.alive():
                    raise RuntimeError(str(firmware.died("before the flight")))
                if time.monotonic() > deadline:
                    raise TimeoutError(f"{autopilot} was not {what} within {ready_timeout:g} s: " + firmware.tail())
                time.sleep(0.1)

        if physics is not None:  # the physics listens before the firmware looks for it
            wait(lambda: listening in (folder / "physics.log").read_text(errors="replace"), "given its physics")
        firmware.start()
        if autopilot == "ardupilot":  # ArduCopter SITL waits for a client on SERIAL0 before it steps
            wait(lambda: firmware.said(READY_TEXT), "ready for a client")
        elif physics is not None:  # the physics writes its summary once in lockstep with PX4
            wait(lambda: (physics_folder / "summary.json").is_file(), "in lockstep")
    except BaseException:
        run.stop()
        raise
    return run


@pytest.fixture
def fmulink_firmware(fmulink_run_dir):
    """A factory: ``fmulink_firmware(autopilot, scenario=None, ready_timeout=120, model=None)``
    (:func:`start_firmware` in the test's run folder); every firmware it started is stopped when the test ends."""
    started: list[FirmwareRun] = []

    def start(autopilot: str, scenario: str | None = None, ready_timeout: float = 120.0,
              model: str | None = None) -> FirmwareRun:
        run = start_firmware(autopilot, fmulink_run_dir, scenario, ready_timeout, model)
        started.append(run)
        return run

    yield start
    for run in started:
        run.stop()


def check(run, expectations: str | Path | None = None):
    """The verdicts of ``expectations`` (``[[expect]]`` TOML text, a scenario file, or None: the run's own
    scenario) on ``run`` (a :class:`VehicleRun` or a run folder)."""
    from bridge import scenario as sc
    from bridge.link.flight_log import run_sources
    from cosim.verdicts import expect

    folder = Path(run.folder if isinstance(run, (VehicleRun, FirmwareRun)) else run)
    own = folder / "scenario.toml"
    if expectations is None:
        scenario = sc.load(own)
    elif isinstance(expectations, Path) or (isinstance(expectations, str) and "[[expect]]" not in expectations):
        scenario = sc.load(expectations)
    else:  # entries written in the test: over the run's own scenario
        import tomllib

        raw = tomllib.loads(own.read_text())
        raw["expect"] = tomllib.loads(textwrap.dedent(expectations)).get("expect", [])
        scenario = sc.parse(raw, f"{own} + the test's [[expect]]", folder, raw.get("name", "run"))
    scenario = sc.as_recorded(scenario)
    return expect.check_folder(scenario, folder, run_sources(scenario, folder))


@pytest.fixture
def fmulink_expect():
    """``fmulink_expect(run, expectations=None)``: the verdicts; fails the test unless every one passed."""
    from cosim.verdicts.expect import table

    def judge(run, expectations: str | Path | None = None):
        if isinstance(run, VehicleRun) and run.alive():
            run.stop()
        elif isinstance(run, FirmwareRun):
            run.stop()
        verdicts = check(run, expectations)
        if not verdicts:
            pytest.fail("no [[expect]] entries to check", pytrace=False)
        if not all(v.passed for v in verdicts):
            pytest.fail("fmulink expectations failed:\n" + table(verdicts), pytrace=False)
        return verdicts

    return judge
