"""A co-simulation whose plant and stack talk only MAVLink: the vehicle endpoint on one side of a
transport, the controller stack on the other (``fmulink run SCENARIO --transport T``).

Both sides run in this process and thread, polled in turn (no Python object passes between them,
only bytes, and no thread hand-off costs a GIL switch per message). Transports: ``inproc`` (a bare
in-memory byte pipe), ``loopback`` (the thread-safe ``loopback://`` link), ``udp`` and ``tcp``
(sockets on 127.0.0.1 with ephemeral ports). Every transport carries the same pymavlink-encoded
frames, so in lockstep the plant receives the same float32-rounded commands and the recorded results
are bit-identical across transports. For the two sides in two processes, run ``fmulink vehicle`` and
``fmulink stack`` (:func:`serve`, :func:`client`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace
from pathlib import Path

from base.errors import FmulinkError, Interrupted
from cosim.master import Master, RunResult
from cosim.run import RunOutcome, default_out_dir, execute as execute_run

from bridge.link.channel import GCS_COMPONENT, GCS_SYSTEM, LOCKSTEP_SPIN, Channel, Tlog
from bridge.link.faults import Faults, FaultyLink
from bridge.fleet.runs import LockstepFleet
from bridge.firmware.flight import FirmwareFlight, check_flight
from bridge.link.flight_log import log_of
from bridge.link.transports import link_pair, open_link
from bridge.vehicle.mapping import UAV_VARIABLES, resolve_profile, vehicle_inputs, vehicle_signals, vehicle_telemetry
from bridge.stack.client import Stack
from bridge.vehicle.endpoint import Vehicle, fly, served
from bridge.vehicle.spec import VehicleSpec


@dataclass(frozen=True)
class LinkOptions:
    """How the MAVLink side of a run behaves beyond its URL."""

    signing_key: bytes | None = None  # MAVLink 2 signing on every channel
    faults: Faults | None = None  # injected into what each side sends
    fault_seed: int = 0
    resend_timeout: float | None = None  # lockstep re-request delay (default: the [vehicle] table's)


def _wrap(link, options: "LinkOptions", salt: int):
    if options.faults is not None and options.faults.any:
        return FaultyLink(link, options.faults, seed=options.fault_seed * 2 + salt)
    return link




def plan(master_plants, scenario) -> tuple[str, VehicleSpec, list[str]]:
    """(vehicle plant name, vehicle spec, driven inputs) for a scenario (its [vehicle] table, or the
    defaults)."""
    name, spec = _vehicle_plant(scenario)
    return name, spec, vehicle_inputs(spec, master_plants[name])


def _vehicle_plant(scenario) -> tuple[str, VehicleSpec]:
    """(the vehicle's plant name, its spec): the [vehicle] table's ``plant``, else the scenario's main plant."""
    spec = scenario.section("vehicle") or VehicleSpec()
    return spec.plant or scenario.main_plant.name, spec


@dataclass
class SitlResult:
    vehicle: Vehicle
    stack: Stack
    result: object


def _spec(spec: VehicleSpec, options: LinkOptions) -> VehicleSpec:
    return replace(spec, resend_timeout=options.resend_timeout) if options.resend_timeout else spec


def run(master: Master, plant_name: str, scenario, transport: str, observers, tlog_path: Path | None = None,
        log=None, options: LinkOptions = LinkOptions()) -> SitlResult:
    """Run ``master``'s plant ``plant_name`` as a vehicle against the scenario's stack, in lockstep."""
    vlink, slink = link_pair(transport)
    vlink, slink = _wrap(vlink, options, 0), _wrap(slink, options, 1)
    tlog = Tlog(tlog_path) if tlog_path is not None else None
    spec = _spec(scenario.section("vehicle") or VehicleSpec(), options)
    vchan = Channel(vlink, spec.system, spec.component, tlog=tlog, signing_key=options.signing_key)
    schan = Channel(slink, GCS_SYSTEM, GCS_COMPONENT, signing_key=options.signing_key, link_id=1)
    vehicle = Vehicle(master, plant_name, vchan, spec, lockstep=True, observers=observers, log=log,
                      connect_timeout=10.0)
    plant = master.plants[plant_name]
    profile = resolve_profile(spec, plant)
    telemetry = vehicle_telemetry(spec, plant) if profile == "generic" else None
    stack = Stack(schan, scenario.section("stack"), spec, profile=profile, telemetry=telemetry, n_inputs=len(vehicle.inputs),
                  lockstep=True)
    try:
        result = fly(vehicle, stack)
    except FmulinkError as e:
        e.stack = stack  # its events so far, for the summary
        raise
    finally:
        for ch in (vchan, schan):
            try:
                ch.close()
            except OSError:
                pass
    return SitlResult(vehicle, stack, result)


def serve(master: Master, plant_name: str, spec: VehicleSpec, url: str, *, realtime: bool, observers,
          tlog_path: Path | None = None, log=None, options: LinkOptions = LinkOptions()):
    """``fmulink vehicle``: the plant as a vehicle on ``url`` until the run ends or the user stops it.
    Returns (vehicle, result); raises like :func:`run`."""
    link = _wrap(open_link(url), options, 0)
    tlog = Tlog(tlog_path) if tlog_path is not None else None
    chan = Channel(link, spec.system, spec.component, tlog=tlog, signing_key=options.signing_key)
    vehicle = Vehicle(master, plant_name, chan, _spec(spec, options), lockstep=not realtime, observers=observers,
                      log=log)

    def loop():
        vehicle.start()
        wait = min(0.05, vehicle.spec.resend_timeout)  # the re-request check runs when a wait ends
        while vehicle.poll(0.002 / spec.speed) if realtime else vehicle.poll(wait, spin=LOCKSTEP_SPIN):
            pass

    try:
        return vehicle, served(vehicle, loop)
    except FmulinkError as e:  # (a KeyboardInterrupt is one by now: served)
        e.vehicle = vehicle
        raise
    finally:
        chan.close()


def client(stack_spec, vehicle_spec: VehicleSpec, url: str, *, profile: str, telemetry, n_inputs: int,
           realtime: bool, duration: float | None = None, until: float | None = None, log=None,
           options: LinkOptions = LinkOptions(), tlog_path: Path | None = None) -> Stack:
    """``fmulink stack``: the controller stack on ``url`` until the vehicle ends the run, ``duration``
    wall seconds pass, the vehicle's time reaches ``until`` s, or the user stops it."""
    link = _wrap(open_link(url), options, 1)
    tlog = Tlog(tlog_path) if tlog_path is not None else None
    chan = Channel(link, GCS_SYSTEM, GCS_COMPONENT, signing_key=options.signing_key, link_id=1, tlog=tlog)
    stack = Stack(chan, stack_spec, vehicle_spec, profile=profile, telemetry=telemetry, n_inputs=n_inputs,
                  lockstep=not realtime, log=log)
    t_end = None if duration is None else time.monotonic() + duration
    try:
        try:
            while stack.poll(0.02, spin=0.0 if realtime else LOCKSTEP_SPIN):
                if (t_end is not None and time.monotonic() >= t_end) or (until is not None and stack.vehicle_time_s >= until):
                    break
        except KeyboardInterrupt:
            raise Interrupted(f"interrupted after {stack.frames} frames") from None
    except FmulinkError as e:  # what the stack did up to then (its events) goes with the error: fmulink stack --json
        e.outcome = RunOutcome({"status": "incomplete" if isinstance(e, Interrupted) else "error",
                                "scenario": None, **stack.summary()}, None, None)
        raise
    finally:
        chan.close()
    return stack


# ---- drivers of cosim.run.execute: a run folder whose plant is a MAVLink vehicle -------------------


def link_summary(vehicle: Vehicle, stack: Stack | None) -> dict:
    """The MAVLink counters of a run (its summary's ``"mavlink"``)."""
    out = {"vehicle": dict(vehicle.stats.__dict__), "vehicle_link": vehicle.channel.stats.as_dict()}
    link = vehicle.channel.link
    if hasattr(link, "counts"):
        out["vehicle_faults"] = dict(link.counts)
    if stack is not None:
        out["stack_link"] = stack.channel.stats.as_dict()
        out["stack_frames"] = stack.frames
        if stack.event_log:
            out["stack_events"] = stack.event_log
        if hasattr(stack.channel.link, "counts"):
            out["stack_faults"] = dict(stack.channel.link.counts)
    return out


class _VehicleDriver:
    def __init__(self, options: LinkOptions | None, log):
        self.options, self.log = options or LinkOptions(), log
        self.scenario = None

    def prepare(self, scenario):
        return scenario

    def driven(self, scenario, plants) -> dict[str, list[str]]:
        self.scenario = scenario
        name, _, inputs = plan(plants, scenario)
        self.plant = name
        return {name: inputs}

    events: list | None = None  # the stack's events as they fired (the moments that name them), once flown

    def sources(self, scenario, folder: Path) -> list:
        """The run's MAVLink log, for expectations (events, MESSAGE.field columns, the planned path, the
        stack's named events)."""
        return [log_of(scenario, folder, self.events)]

    def signals(self, scenario, plants) -> dict[str, list[str]]:
        """The vehicle's own recorded values (a uav's altitude, ``pz``: bridge.vehicle.mapping.vehicle_signals)."""
        name, spec = _vehicle_plant(scenario)
        return {name: vehicle_signals(spec, plants[name])} if name in plants else {}

    def reads(self, scenario, plants) -> dict[str, list[str]]:
        spec = scenario.section("vehicle") or VehicleSpec()
        plant = plants[self.plant]
        if resolve_profile(spec, plant) == "uav":
            roles = [r for r in UAV_VARIABLES if r not in ("v_cmd", "wz_cmd")]
            return {self.plant: [spec.variables.get(r, UAV_VARIABLES[r]) for r in roles]}
        return {self.plant: vehicle_telemetry(spec, plant)}


class LockstepPair(_VehicleDriver):
    """The vehicle and the scenario's stack in this process, over ``transport``, in lockstep
    (``fmulink run --transport T``)."""

    def __init__(self, transport: str, options: LinkOptions | None = None, log=None):
        super().__init__(options, log)
        self.transport = transport

    def run(self, master: Master, observers, folder: Path, summary: dict) -> RunResult:
        tlog = folder / "mavlink.tlog"
        summary["tlog"] = str(tlog)
        try:
            out = run(master, self.plant, self.scenario, self.transport, observers, tlog, log=self.log,
                      options=self.options)
        except FmulinkError as e:
            stack = getattr(e, "stack", None)
            if stack is not None:
                self._events(summary, stack)
            raise
        summary["mavlink"] = link_summary(out.vehicle, out.stack)
        self._events(summary, out.stack)
        return out.result

    def _events(self, summary: dict, stack: Stack) -> None:
        """The summary's ``"events"`` (each fault as it fired: its moment and vehicle time) and
        ``"events_not_reached"`` (those whose moment never came)."""
        self.events = list(stack.event_log)
        summary["events"] = self.events
        summary["events_not_reached"] = stack.events_not_reached()


class Served(_VehicleDriver):
    """Only the vehicle, on ``url``, for a stack or client elsewhere (``fmulink vehicle``)."""

    def __init__(self, url: str, realtime: bool = True, options: LinkOptions | None = None, log=None):
        super().__init__(options, log)
        self.url, self.realtime, self.transport = url, realtime, url

    def run(self, master: Master, observers, folder: Path, summary: dict) -> RunResult:
        tlog = folder / "mavlink.tlog"
        summary["tlog"] = str(tlog)
        summary["mode"] = "realtime" if self.realtime else "lockstep"
        spec = self.scenario.section("vehicle") or VehicleSpec()
        try:
            vehicle, result = serve(master, self.plant, spec, self.url, realtime=self.realtime,
                                    observers=observers, tlog_path=tlog, log=self.log, options=self.options)
        except FmulinkError as e:
            if getattr(e, "vehicle", None) is not None:
                summary["mavlink"] = link_summary(e.vehicle, None)
            raise
        summary["mavlink"] = link_summary(vehicle, None)
        return result


def execute(scenario, out_dir: Path | None = None, options: LinkOptions | None = None, log=None,
            firmware: str | None = None, plot: bool = True):
    """:func:`cosim.run.execute` with the scenario's transport: over MAVLink (the vehicle and the stack
    in lockstep, :class:`LockstepPair`) unless it is ``direct``; a scenario with a ``[firmware]`` table
    flies that firmware (:class:`bridge.firmware.flight.FirmwareFlight`; ``firmware``: ``--firmware PATH``).
    ``plot=False``: no plot.png."""
    if scenario.section("firmware") is not None:
        check_flight(scenario)
        folder = Path(out_dir) if out_dir is not None else default_out_dir(scenario)
        return execute_run(scenario, folder, FirmwareFlight(scenario, folder, firmware, log), plot=plot)
    transport = scenario.simulation.transport
    if scenario.section("fleet") is not None:
        return execute_run(scenario, out_dir, LockstepFleet(transport, log), plot=plot)
    return execute_run(scenario, out_dir, LockstepPair(transport, options, log) if transport != "direct" else None,
                       plot=plot)
