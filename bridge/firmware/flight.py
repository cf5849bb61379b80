"""A real-firmware flight in one command: ``fmulink run`` of a scenario with a ``[firmware]`` table.

fmulink's physics (the ``[physics]`` plant, served in this process on the compiled path), the
autopilot (:class:`bridge.firmware.autopilot.Autopilot`, on a free instance and its ports) and the stack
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

from base import owned
from base.errors import FmulinkError, Interrupted, ScenarioError
from cosim.master import Master, RunResult
from cosim.scenario import toml_text

from bridge.firmware import kept as kept_autopilots
from bridge.firmware.autopilot import Autopilot, claim_instance
from bridge.firmware.spec import LIVE, READY_TEXT, FirmwareSpec, system_id
from bridge.fleet.separation import fleet_summary
from bridge.link.flight_log import FIRMWARE_LINES, OBSERVER_TLOG, firmware_sources
from bridge.physics.ardupilot import ArduPilotDriver, JsonFleetDriver
from bridge.physics.px4 import Px4Driver, Px4FleetDriver

STACK_LOG, STACK_SCENARIO, OBSERVER_LOG = "stack.log", "stack.toml", "observer.log"
POLL = 0.1  # s between the watcher's looks at the processes


def _source_root() -> str:
    return str(Path(__file__).resolve().parents[1])


class FirmwareFlight:
    """:func:`cosim.run.execute`'s driver for a firmware flight into ``folder`` (see the module docstring); with a
    ``[fleet]``, one autopilot instance per vehicle on one master, one stack process flying them."""

    def __init__(self, scenario, folder: Path, firmware: str | None = None, log=None):
        self.spec: FirmwareSpec = scenario.section("firmware")
        self.fleet = scenario.section("fleet")
        self.names = [v.name for v in self.fleet.vehicles] if self.fleet is not None else [""]
        self.folder, self.override = Path(folder).resolve(), firmware
        self.log = log or (lambda s: None)
        self.instances: list = []
        self.autopilots: list[Autopilot] = []
        self.stack = None
        self.observer = None  # the observer's process (bridge.firmware.observer)
        self.physics = None
        self.ending: str | None = None  # why the watcher ended the flight
        self.failure: FmulinkError | None = None
        self._watching = threading.Event()
        self._watcher: threading.Thread | None = None
        self.transport = f"firmware {self.spec.autopilot}"
        self.deadline: float | None = None
        self.events: list | None = None  # the stack's events as they fired
        self.boot_key: tuple | None = None  # boot = "once": what a kept autopilot must be to fly this flight
        self.kept: kept_autopilots.Kept | None = None  # the kept autopilot this flight took (None: booted for it)
        self.live: dict[str, float] = {}  # the live parameters this flight flies with
        self.set_params: dict[str, float] = {}  # those its stack sets on a kept autopilot (where they differ)
        self.since_s = 0.0  # the autopilot's clock at this flight's start (0: booted for it)
        self.log_from = 0  # where this flight's part of the autopilot's output starts
        self.hand_on = False  # the flight ended as its mission did: its autopilot goes on to the next flight
        self.ended_s = 0.0  # where the physics ended, from its start (s)

    @property
    def instance(self):
        return self.instances[0]

    @property
    def autopilot(self) -> Autopilot:
        return self.autopilots[0]

    @property
    def flights_since_boot(self) -> int:
        """This flight's number among its autopilot's flights (1: booted for it)."""
        return 1 + (self.kept.flights if self.kept is not None else 0)

    # -- the Driver protocol --------------------------------------------------------------------

    def prepare(self, scenario):
        spec = self.spec
        binary = spec.located(self.override)
        if spec.autopilot == "ardupilot":
            spec.parameter_files(binary)  # a missing parameter file is a load error, before anything starts
        sim = scenario.simulation
        if sim.run_timeout_s is not None:
            self.deadline = time.monotonic() + sim.run_timeout_s
        self._take_kept(scenario, binary)
        if self.kept is not None:
            self.instances.append(self.kept.instance)
        else:
            wanted = list(spec.instances) or [spec.instance if self.fleet is None else None] * len(self.names)
            for n in wanted:
                self.instances.append(claim_instance(spec.autopilot, n))
        physics = scenario.section("physics")
        physics = replace(physics, port=self.instance.ports.physics, wait=spec.ready_timeout,
                          **({"speed": spec.speedup} if spec.autopilot == "px4" else {}))
        self.folder.mkdir(parents=True, exist_ok=True)
        if self.fleet is not None:
            fleet_driver = JsonFleetDriver if spec.autopilot == "ardupilot" else Px4FleetDriver
            self.physics = fleet_driver(physics, [i.ports.physics for i in self.instances], log=self.log)
            self.physics.bind()
            servers = self.physics.servers
        else:
            self.physics = (ArduPilotDriver if spec.autopilot == "ardupilot" else Px4Driver)(physics, log=self.log)
            if self.kept is not None:  # the socket its ArduPilot waits on
                self.physics.server = self.kept.server
                self.physics.server.next_flight(physics, self.log)
            else:
                self.physics.server = self.physics.server_class(physics, self.physics.host, self.log)
            self.physics.kept = self.boot_key is not None  # (the socket goes on with the autopilot)
            servers = [self.physics.server]
        numbers = ", ".join(str(i.number) for i in self.instances)
        self.transport = f"firmware {spec.autopilot} instance{'s' if len(self.instances) > 1 else ''} {numbers} " \
                         f"({self.physics.transport})"
        self._write_stack_scenario(scenario)
        if self.kept is not None:
            self.autopilots.append(self.kept.autopilot)
            self.log(f"flying the kept {spec.autopilot} instance {self.instance.number} (flight "
                     f"{self.flights_since_boot} since its boot, its clock at {self.since_s:g} s)")
        for inst, name in zip(self.instances if self.kept is None else (), self.names):
            self.autopilots.append(Autopilot(spec, binary, inst, self.folder, name))
            self.log(f"starting {spec.autopilot} instance {inst.number}{' (' + name + ')' if name else ''}: {binary}")
            self.autopilots[-1].start()
        if self.fleet is None:
            self._start_observer()
        for server, autopilot in zip(servers, self.autopilots):  # each server asks after its own autopilot
            server.peer_ended = lambda a=autopilot: self._peer_ended(a)
        if self.kept is not None:  # it steps on: its vehicle carried back to the start before its stack comes
            scenario = self.physics.server.wait(scenario)
            self.physics.server.carry_back(self.spec.settle)
            self._start_stack()
        else:
            if spec.autopilot == "ardupilot":  # each steps only once a client is on its SERIAL0
                for a in self.autopilots:
                    self._await(a, lambda a=a: a.said(READY_TEXT), f"listening on TCP {a.instance.ports.mavlink}")
                self._start_stack()
            scenario = self.physics.prepare(scenario) if self.fleet is not None else self.physics.server.wait(scenario)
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
        """The stack's tlog (the autopilot's messages on its own clock), the observer's and the firmware's
        stamped output lines, for expectations (a fleet's: the stack's, its events per vehicle,
        bridge.link.flight_log)."""
        return firmware_sources(scenario, folder, self.events, self.since_s)

    def run(self, master: Master, observers, folder: Path, summary: dict) -> RunResult:
        each = [{"autopilot": self.spec.autopilot, "instance": i.number, "physics_port": i.ports.physics,
                 "mavlink_port": i.ports.mavlink, "command": (a.work / "command").read_text().splitlines()[0],
                 "log": str(a.log_path), "speedup": self.spec.speedup} for i, a in zip(self.instances, self.autopilots)]
        if self.fleet is None:
            each[0].update(boot=self.spec.boot, since_s=self.since_s, flight_since_boot=self.flights_since_boot)
            if self.kept is not None:
                each[0]["log"] = str(self.folder / "firmware.log")  # (this flight's part of its output, after it)
        summary["firmware"] = each[0] if self.fleet is None else {"autopilot": self.spec.autopilot,
                                                                  "vehicles": dict(zip(self.names, each))}
        summary["tlog"] = str(self.folder / "mavlink.tlog")
        try:
            result = self.physics.run(master, observers, folder, summary)
        except FmulinkError as e:
            self._clocked(summary)
            with _shielded():
                self._stop_all()
            summary["stack"] = self._stack_summary()
            raise self.failure or e
        self._clocked(summary)
        with _shielded():  # a second Ctrl-C or SIGTERM does not cut the stopping short
            self._stop_all()
        summary["stack"] = stack = self._stack_summary()
        self.events = [dict(e, time_s=e["time_s"] - self.since_s) if isinstance(e.get("time_s"), (int, float)) else e
                       for e in stack.get("events") or []]  # the faults as they fired (on the flight's clock)
        summary["events"], summary["events_not_reached"] = self.events, stack.get("events_not_reached") or []
        if self.fleet is not None:
            try:
                summary["fleet"] = fleet_summary(folder, self.physics.expanded)
            except (OSError, ValueError, KeyError) as e:
                summary["fleet"] = {"vehicles": len(self.names), "error": f"no separation measured: {e}"}
        if self.failure is not None:
            self.failure.result = replace(result, complete=False, ended_by=None)
            raise self.failure
        by = (result.ended_by or {}).get("by")
        if by == "signal":  # the user stopped the flight (Ctrl-C, SIGTERM): what was flown is kept, incomplete
            e = Interrupted(f"interrupted at t = {result.end_ns / 1e9:g} s; {self.spec.autopilot} and the stack stopped")
            e.result = replace(result, complete=False, ended_by=None)
            raise e
        if by == "autopilot" and self.ending is None:  # it ended before the mission did
            dead = self._dead(result.ended_by.get("vehicle"))
            e = dead.died(f"at t = {result.end_ns / 1e9:g} s, the stack "
                          + (f"{stack['phase']}" if stack.get("phase") else "stopped"))
            e.result = replace(result, complete=False, ended_by=None)
            raise e
        if self.ending is not None:
            result.ended_by = {"by": "stack", "reason": self.ending, "time_s": result.end_ns / 1e9}
        if stack.get("status") not in ("ok", None) and self.ending is not None:
            e = FmulinkError(f"the stack: {stack.get('error')} (its log: {self.folder / STACK_LOG})")
            e.result = result
            raise e
        self.hand_on = (self.boot_key is not None and self.ending is not None and stack.get("phase") == "landed"
                        and self.autopilot.alive())
        self.ended_s = (result.end_ns - master.start_ns) / 1e9
        return result

    def close(self) -> None:
        self._watching.set()
        with _shielded():
            self._stop_all()
            self._own_log()
            if self.hand_on:  # landed and disarmed: kept, booted, for this process's next flight of its kind
                kept_autopilots.keep(kept_autopilots.Kept(
                    self.boot_key, self.autopilot, self.instance, self.physics.server, dict(self.live),
                    self.since_s + self.ended_s, self.flights_since_boot))
                return
            for a in self.autopilots:
                a.stop()
        if self.physics is not None:
            self.physics.kept = False
            self.physics.close()
        for i in self.instances:
            i.release()

    def _clocked(self, summary: dict) -> None:
        """A kept autopilot's clock at this flight's start: where its last flight left it, plus the time the
        physics spent carrying the vehicle back to the start."""
        if self.kept is not None:
            self.since_s = self.kept.since_s + self.physics.server.carried_s
            summary["firmware"]["since_s"] = self.since_s

    def _take_kept(self, scenario, binary: Path) -> None:
        """``boot = "once"``: this flight's key, and the kept autopilot it flies if there is one (its live
        parameters to set: those that differ; one that had a live parameter this flight does not set is not
        taken, as its stock value is not known here)."""
        spec = self.spec
        if spec.boot != "once" or self.fleet is not None:
            return
        stack = scenario.section("stack")
        if stack is not None and any(not ev.time.relative for ev in stack.events):
            self.log("boot = once: the stack has events at vehicle times, which a kept autopilot's clock would move: "
                     "booting for this flight")
            return
        self.boot_key = (spec.boot_key(), str(binary))
        self.live = {k: float(v) for k, v in spec.params.items() if k.startswith(LIVE[spec.autopilot])}
        k = kept_autopilots.take(self.boot_key)
        if k is None:
            return
        if any(n not in self.live for n in k.params):
            kept_autopilots.discard(k)
            return
        self.kept, self.since_s = k, k.since_s
        self.set_params = {n: v for n, v in self.live.items() if k.params.get(n) != v}
        try:
            self.log_from = k.autopilot.log_path.stat().st_size
        except OSError:
            self.log_from = 0

    def _own_log(self) -> None:
        """A kept autopilot's output during this flight, into this flight's firmware.log."""
        if self.kept is None:
            return
        a = self.kept.autopilot
        try:
            with a.log_path.open("rb") as f:
                f.seek(self.log_from)
                (self.folder / "firmware.log").write_bytes(f.read())
        except OSError:
            pass

    # -- the processes --------------------------------------------------------------------------

    def _write_stack_scenario(self, scenario) -> None:
        raw = scenario.to_toml_dict()
        numbers = [i.number for i in self.instances]
        raw["firmware"] = {**raw.get("firmware", {}),
                           **({"instances": numbers} if self.fleet is not None else {"instance": numbers[0]})}
        raw.pop("expect", None)
        if self.set_params:
            raw["stack"] = {**raw.get("stack", {}), "set_params": dict(self.set_params)}
        (self.folder / "firmware").mkdir(parents=True, exist_ok=True)
        (self.folder / "firmware" / STACK_SCENARIO).write_text(toml_text(raw))

    def _start_stack(self) -> None:
        url = self.instance.ports.stack_url(self.spec.autopilot)
        cmd = [sys.executable, "-m", "fmulink", "stack", "--scenario", str(self.folder / "firmware" / STACK_SCENARIO),
               "--realtime", "--tlog", str(self.folder / "mavlink.tlog"), "--json"]
        if self.fleet is None:  # a fleet's stack takes its instances' ports from its scenario
            cmd += ["--link", url]
        env = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in (_source_root(), os.environ.get("PYTHONPATH"))
                                                          if p))
        self.log(f"starting the stack on {url}" + (f" and {len(self.instances) - 1} more" if self.fleet else ""))
        with (self.folder / STACK_LOG).open("wb") as out:
            self.stack = owned.start(cmd, cwd=self.folder, env=env, stdout=out, stderr=subprocess.STDOUT,
                                     stdin=subprocess.DEVNULL)

    def _start_observer(self) -> None:
        """The observer (bridge.firmware.observer) on the instance's second port: observer.tlog and the
        firmware's output lines stamped with the vehicle's time (firmware.lines)."""
        a = self.autopilot
        cmd = [sys.executable, "-m", "bridge.firmware.observer", "--link",
               self.instance.ports.observer_url(self.spec.autopilot), "--tlog", str(self.folder / OBSERVER_TLOG),
               "--system", str(system_id(self.spec.autopilot, self.instance.number)), "--firmware-log",
               str(a.log_path), "--lines", str(self.folder / FIRMWARE_LINES),
               "--connect-timeout", str(self.spec.ready_timeout), "--firmware-log-from", str(self.log_from)]
        env = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in (_source_root(), os.environ.get("PYTHONPATH"))
                                                          if p))
        with (self.folder / OBSERVER_LOG).open("wb") as out:
            self.observer = owned.start(cmd, cwd=self.folder, env=env, stdout=out, stderr=subprocess.STDOUT,
                                        stdin=subprocess.DEVNULL)

    def _await(self, autopilot: Autopilot, ready, what: str) -> None:
        limit = time.monotonic() + self.spec.ready_timeout
        while not ready():
            if not autopilot.alive():
                raise autopilot.died("before it was ready")
            if time.monotonic() > limit:
                raise FmulinkError(f"firmware: {self.spec.autopilot} was not {what} within "
                                   f"{self.spec.ready_timeout:g} s (firmware.ready_timeout); the tail of "
                                   f"{autopilot.log_path}: {autopilot.tail()}")
            time.sleep(POLL)

    def _watch(self) -> None:
        """While the physics serves: the stack's end stops the autopilots (the physics ends with them); the
        run's wall-clock limit stops them all."""
        while not self._watching.wait(POLL):
            if (self.stack is not None and self.stack.poll() is not None and self.ending is None
                    and all(a.alive() for a in self.autopilots)):  # (not a stack that ended as an autopilot died)
                if self.boot_key is not None and self.stack.returncode == 0:  # boot once: the physics ends the run
                    self.ending = f"the stack ended (exit 0): {self.spec.autopilot} left waiting for its next flight"
                    self.physics.server.end_requested = self.ending
                    continue
                self.ending = f"the stack ended (exit {self.stack.returncode}): {self.spec.autopilot} stopped"
                for a in self.autopilots:
                    a.stop()
            if self.deadline is not None and time.monotonic() > self.deadline and self.failure is None:
                self.failure = FmulinkError(f"firmware flight: the run's wall-clock limit (simulation.run_timeout) "
                                            f"was reached; {self.spec.autopilot} and the stack stopped")
                for a in self.autopilots:
                    a.stop()

    def _peer_ended(self, autopilot: Autopilot) -> str | None:
        """For ``autopilot``'s physics server: why it ended, once it has (or why the flight cannot begin: the
        stack ended before it did)."""
        if self.ending is not None or self.failure is not None:
            return self.ending or str(self.failure)
        if self._watcher is None and self.stack is not None and self.stack.poll() is not None:
            tail = " | ".join(self._stack_log_tail())
            return f"the stack ended before the flight began (exit {self.stack.returncode}): {tail}"
        a = autopilot
        if a.proc is not None and not a.alive():
            return f"{self.spec.autopilot} instance {a.instance.number} ended by itself ({a.how()})"
        return None

    def _dead(self, vehicle: str | None) -> Autopilot:
        """The autopilot that ended the flight: in a fleet, the one of the vehicle the physics named (once one
        stops, its lockstep peers stop too, and end by themselves after it), else the first not running."""
        named = [a for a in self.autopilots if vehicle and a.name == vehicle]
        return next(iter(named), next((a for a in self.autopilots if not a.alive()), self.autopilot))

    def _stop_all(self) -> None:
        """Stop the stack, the autopilots (not one that goes on to the next flight) and the observer."""
        self._watching.set()
        if self.stack is not None:
            owned.stop(self.stack, 10.0)
        going_on = self.boot_key is not None and self.ending is not None and self.failure is None
        for a in self.autopilots if not going_on else ():
            a.stop()
        if self.observer is not None:  # after the autopilot: it hears the end
            owned.stop(self.observer, 5.0)

    def _stack_log_tail(self, lines: int = 3) -> list[str]:
        try:
            text = (self.folder / STACK_LOG).read_text(errors="replace")
        except OSError:
            return []
        return [line.strip() for line in text.strip().splitlines()[-lines:] if line.strip() and not line.startswith("{")]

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


def check_flight(scenario) -> None:
    """A firmware flight's scenario runs directly on its physics: no MAVLink transport of its own."""
    if scenario.simulation.transport != "direct":
        raise ScenarioError(f"{scenario.source}: simulation.transport: a firmware flight's MAVLink is the "
                            "autopilot's own; remove the transport")
