"""A real-firmware flight in one command: ``fmulink run`` of a scenario with a ``[firmware]`` table.

fmulink's physics (the ``[physics]`` plant, served in this process on the compiled path), the
autopilot (:class:`bridge.firmware.Autopilot`, on a free instance and its ports) and the stack
(``fmulink stack`` flying the ``[stack]`` mission in a process of its own, its tlog in the run folder)
are started in the order the protocols need and stopped on every exit path:

- ArduPilot: the physics binds UDP 9002 + 10N; ArduCopter starts and waits on SERIAL0 (TCP
  5760 + 10N) for a client before it steps; the stack connects there; ArduCopter's first servo packet
  starts the physics.
- PX4: the physics listens on TCP 4560 + N; PX4 starts and connects (lockstep from its first
  controls); the stack listens on UDP 14540 + N, where PX4 sends its offboard link.

The flight ends when the stack's mission has ended (landed and disarmed, or the stack's error): the
autopilot is stopped and the physics ends with it (``"ended_by": {"by": "stack"}``); or at the stop
time (the stack and the autopilot stopped then); or with an error (the autopilot ended by itself,
never became ready, the run's wall-clock limit ``simulation.run_timeout``, the user's Ctrl-C or
SIGTERM): the error quotes the tail of ``firmware.log`` where it is the firmware's, and the recording
is kept, marked incomplete. The summary's ``"firmware"`` holds the instance, its
ports and the command line; ``"stack"`` the stack's own summary.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from contextlib import contextmanager
from dataclasses import replace
from pathlib import Path

import tomli_w

from base.errors import FmulinkError, Interrupted, ScenarioError
from cosim.master import Master, RunResult

from .firmware import READY_TEXT, Autopilot, FirmwareSpec, child_options, claim_instance, stop_group, system_id
from .flight_log import log_of
from .physics.ardupilot import ArduPilotDriver
from .physics.px4 import Px4Driver
from .vehicle_spec import VehicleSpec

STACK_LOG, STACK_SCENARIO = "stack.log", "stack.toml"
POLL = 0.1  # s between the watcher's looks at the processes


def vehicle_of(spec: FirmwareSpec, instance: int) -> VehicleSpec:
    """What the stack flies: the autopilot of ``instance`` (the uav profile in its own flavour)."""
    return VehicleSpec(profile="uav", flavour=spec.autopilot, system=system_id(spec.autopilot, instance))


def _source_root() -> str:
    return str(Path(__file__).resolve().parents[1])


class FirmwareFlight:
    """:func:`cosim.run.execute`'s driver for a firmware flight into ``folder`` (see the module docstring)."""

    def __init__(self, scenario, folder: Path, firmware: str | None = None, log=None):
        self.spec: FirmwareSpec = scenario.section("firmware")
        self.folder, self.override = Path(folder).resolve(), firmware
        self.log = log or (lambda s: None)
        self.instance = self.autopilot = self.stack = self.server = None
        self.physics = None
        self.ending: str | None = None  # why the watcher ended the flight
        self.failure: FmulinkError | None = None
        self._watching = threading.Event()
        self._watcher: threading.Thread | None = None
        self.transport = f"firmware {self.spec.autopilot}"
        self.deadline: float | None = None

    # -- the Driver protocol --------------------------------------------------------------------

    def prepare(self, scenario):
        spec = self.spec
        binary = spec.located(self.override)
        if spec.autopilot == "ardupilot":
            spec.parameter_files(binary)  # a missing parameter file is a load error, before anything starts
        sim = scenario.simulation
        if sim.run_timeout_s is not None:
            self.deadline = time.monotonic() + sim.run_timeout_s
        self.instance = claim_instance(spec.autopilot, spec.instance)
        ports = self.instance.ports
        physics = scenario.section("physics")
        physics = replace(physics, port=ports.physics, wait=spec.ready_timeout,
                          **({"speed": spec.speedup} if spec.autopilot == "px4" else {}))
        self.physics = (ArduPilotDriver if spec.autopilot == "ardupilot" else Px4Driver)(physics, log=self.log)
        self.transport = f"firmware {spec.autopilot} instance {self.instance.number} ({self.physics.transport})"
        self.folder.mkdir(parents=True, exist_ok=True)
        self.autopilot = Autopilot(spec, binary, self.instance, self.folder)
        self.server = self.physics.server = self.physics.server_class(physics, self.physics.host, self.log)
        self.server.peer_ended = self._peer_ended
        self._write_stack_scenario(scenario)
        self.log(f"starting {spec.autopilot} instance {self.instance.number}: {binary}")
        self.autopilot.start()
        if spec.autopilot == "ardupilot":  # it steps only once a client is on SERIAL0
            self._await(lambda: self.autopilot.said(READY_TEXT), f"listening on TCP {ports.mavlink}")
            self._start_stack()
        scenario = self.server.wait(scenario)
        if spec.autopilot == "px4":
            self._start_stack()
        self._watcher = threading.Thread(target=self._watch, name="fmulink-flight-watch", daemon=True)
        self._watcher.start()
        scenario = scenario.with_section("physics", physics)
        # the flight's own wall-clock limit (the watcher stops the firmware and the stack); its plant stays in
        # this process, on the compiled physics loop, not in the child process a run timeout puts a plant in
        return scenario.with_simulation(run_timeout_s=None) if sim.run_timeout_s is not None else scenario

    def driven(self, scenario, plants):
        return self.physics.driven(scenario, plants)

    def reads(self, scenario, plants):
        return self.physics.reads(scenario, plants)

    def sources(self, scenario, folder: Path) -> list:
        """The stack's tlog (the autopilot's messages on its own clock), for expectations."""
        return [log_of(scenario, folder)]

    def run(self, master: Master, observers, folder: Path, summary: dict) -> RunResult:
        ports = self.instance.ports
        summary["firmware"] = {"autopilot": self.spec.autopilot, "instance": self.instance.number,
                               "physics_port": ports.physics, "mavlink_port": ports.mavlink,
                               "command": (self.autopilot.work / "command").read_text().splitlines()[0],
                               "log": str(self.autopilot.log_path), "speedup": self.spec.speedup}
        summary["tlog"] = str(self.folder / "mavlink.tlog")
        try:
            result = self.physics.run(master, observers, folder, summary)
        except FmulinkError as e:
            with _shielded():
                self._stop_all()
            summary["stack"] = self._stack_summary()
            raise self.failure or e
        with _shielded():  # a second Ctrl-C or SIGTERM does not cut the stopping short
            self._stop_all()
        summary["stack"] = stack = self._stack_summary()
        if self.failure is not None:
            self.failure.result = replace(result, complete=False, ended_by=None)
            raise self.failure
        by = (result.ended_by or {}).get("by")
        if by == "signal":  # the user stopped the flight (Ctrl-C, SIGTERM): what was flown is kept, incomplete
            e = Interrupted(f"interrupted at t = {result.end_ns / 1e9:g} s; {self.spec.autopilot} and the stack stopped")
            e.result = replace(result, complete=False, ended_by=None)
            raise e
        if by == "autopilot" and self.ending is None:  # it ended before the mission did
            e = self.autopilot.died(f"at t = {result.end_ns / 1e9:g} s, the stack "
                                    + (f"{stack['phase']}" if stack.get("phase") else "stopped"))
            e.result = replace(result, complete=False, ended_by=None)
            raise e
        if self.ending is not None:
            result.ended_by = {"by": "stack", "reason": self.ending, "time_s": result.end_ns / 1e9}
        if stack.get("status") not in ("ok", None) and self.ending is not None:
            e = FmulinkError(f"the stack: {stack.get('error')} (its log: {self.folder / STACK_LOG})")
            e.result = result
            raise e
        return result

    def close(self) -> None:
        self._watching.set()
        with _shielded():
            self._stop_all()
        if self.server is not None:
            self.server.close()
        if self.instance is not None:
            self.instance.release()

    # -- the processes --------------------------------------------------------------------------

    def _write_stack_scenario(self, scenario) -> None:
        raw = scenario.to_toml_dict()
        raw["firmware"] = {**raw.get("firmware", {}), "instance": self.instance.number}
        raw.pop("expect", None)
        (self.folder / "firmware").mkdir(parents=True, exist_ok=True)
        (self.folder / "firmware" / STACK_SCENARIO).write_text(tomli_w.dumps(_clean(raw)))

    def _start_stack(self) -> None:
        url = self.instance.ports.stack_url(self.spec.autopilot)
        cmd = [sys.executable, "-m", "fmulink", "stack", "--scenario", str(self.folder / "firmware" / STACK_SCENARIO),
               "--link", url, "--realtime", "--tlog", str(self.folder / "mavlink.tlog"), "--json"]
        env = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in (_source_root(), os.environ.get("PYTHONPATH"))
                                                          if p))
        self.log(f"starting the stack on {url}")
        with (self.folder / STACK_LOG).open("wb") as out:
            self.stack = subprocess.Popen(cmd, cwd=self.folder, env=env, stdout=out, stderr=subprocess.STDOUT,
                                          stdin=subprocess.DEVNULL, **child_options())

    def _await(self, ready, what: str) -> None:
        limit = time.monotonic() + self.spec.ready_timeout
        while not ready():
            if not self.autopilot.alive():
                raise self.autopilot.died("before it was ready")
            if time.monotonic() > limit:
                raise FmulinkError(f"firmware: {self.spec.autopilot} was not {what} within "
                                   f"{self.spec.ready_timeout:g} s (firmware.ready_timeout); the tail of "
                                   f"{self.autopilot.log_path}: {self.autopilot.tail()}")
            time.sleep(POLL)

    def _watch(self) -> None:
        """While the physics serves: the stack's end stops the autopilot (the physics ends with it); the
        run's wall-clock limit stops both."""
        while not self._watching.wait(POLL):
            if (self.stack is not None and self.stack.poll() is not None and self.ending is None
                    and self.autopilot.alive()):  # (a stack that ended because the autopilot died is not the end)
                self.ending = f"the stack ended (exit {self.stack.returncode}): {self.spec.autopilot} stopped"
                self.autopilot.stop()
            if self.deadline is not None and time.monotonic() > self.deadline and self.failure is None:
                self.failure = FmulinkError(f"firmware flight: the run's wall-clock limit (simulation.run_timeout) "
                                            f"was reached; {self.spec.autopilot} and the stack stopped")
                self.autopilot.stop()

    def _peer_ended(self) -> str | None:
        """For the physics server: why its autopilot ended, once it has."""
        if self.ending is not None or self.failure is not None:
            return self.ending or str(self.failure)
        if self.autopilot is not None and self.autopilot.proc is not None and not self.autopilot.alive():
            return f"{self.spec.autopilot} ended by itself (exit {self.autopilot.proc.returncode})"
        return None

    def _stop_all(self) -> None:
        self._watching.set()
        if self.stack is not None:
            stop_group(self.stack, 10.0)
        if self.autopilot is not None:
            self.autopilot.stop()

    def _stack_summary(self) -> dict:
        try:
            lines = (self.folder / STACK_LOG).read_text(errors="replace").strip().splitlines()
            return json.loads(lines[-1]) if lines else {"status": "error", "error": "the stack wrote nothing"}
        except (OSError, ValueError):
            return {"status": "error", "error": f"no summary in {self.folder / STACK_LOG}"}


@contextmanager
def _shielded():
    """Ctrl-C and SIGTERM held off (in the main thread) while the processes are being stopped."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    held = {sig: signal.signal(sig, signal.SIG_IGN) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for sig, handler in held.items():
            signal.signal(sig, handler)


def _clean(d):
    if isinstance(d, dict):
        return {k: _clean(v) for k, v in d.items() if v is not None}
    if isinstance(d, list):
        return [_clean(v) for v in d]
    return d


def check_flight(scenario) -> None:
    """A firmware flight's scenario runs directly on its physics: no MAVLink transport of its own."""
    if scenario.simulation.transport != "direct":
        raise ScenarioError(f"{scenario.source}: simulation.transport: a firmware flight's MAVLink is the "
                            "autopilot's own; remove the transport")
