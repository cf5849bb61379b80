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

from dataclasses import dataclass
from pathlib import Path

from .errors import FmulinkError
from .links import Faults, FaultyLink, InprocLink, LoopbackLink, open_link
from .master import Master
from .mavlink import Channel, Tlog
from .stack import Stack
from .vehicle import Vehicle, VehicleSpec, resolve_profile, vehicle_inputs, vehicle_telemetry

TRANSPORTS = ("inproc", "loopback", "udp", "tcp")


class Interrupted(FmulinkError):
    """The user stopped the run (Ctrl-C / SIGTERM)."""

    kind = "interrupted"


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
GCS_SYSTEM, GCS_COMPONENT = 255, 190  # the stack's MAVLink identity (a companion / GCS)
SPIN = 0.002  # lockstep across processes: poll without blocking this long before sleeping in recv


def link_pair(transport: str):
    """(vehicle link, stack link) for ``transport``."""
    if transport == "inproc":
        return InprocLink.pair()
    if transport == "loopback":
        return LoopbackLink.pair("fmulink")
    if transport == "udp":  # as PX4 SITL: the vehicle sends to the port the stack listens on
        s = open_link("udpin://127.0.0.1:0")
        return open_link(f"udpout://127.0.0.1:{s.local_address[1]}"), s
    if transport == "tcp":
        v = open_link("tcpin://127.0.0.1:0")
        return v, open_link(f"tcpout://127.0.0.1:{v.local_address[1]}")
    raise FmulinkError(f"unknown transport {transport!r} (transports: {', '.join(TRANSPORTS)})")


def plan(master_plants, scenario) -> tuple[str, VehicleSpec, list[str]]:
    """(vehicle plant name, vehicle spec, driven inputs) for a scenario with a [vehicle] table."""
    spec = scenario.vehicle
    name = spec.plant or scenario.main_plant.name
    return name, spec, vehicle_inputs(spec, master_plants[name])


@dataclass
class SitlResult:
    vehicle: Vehicle
    stack: Stack
    result: object


def _spec(spec: VehicleSpec, options: LinkOptions) -> VehicleSpec:
    from dataclasses import replace

    return replace(spec, resend_timeout=options.resend_timeout) if options.resend_timeout else spec


def run(master: Master, plant_name: str, scenario, transport: str, observers, tlog_path: Path | None = None,
        log=None, options: LinkOptions = LinkOptions()) -> SitlResult:
    """Run ``master``'s plant ``plant_name`` as a vehicle against the scenario's stack, in lockstep."""
    vlink, slink = link_pair(transport)
    vlink, slink = _wrap(vlink, options, 0), _wrap(slink, options, 1)
    tlog = Tlog(tlog_path) if tlog_path is not None else None
    spec = _spec(scenario.vehicle, options)
    vchan = Channel(vlink, spec.system, spec.component, tlog=tlog, signing_key=options.signing_key)
    schan = Channel(slink, GCS_SYSTEM, GCS_COMPONENT, signing_key=options.signing_key, link_id=1)
    vehicle = Vehicle(master, plant_name, vchan, spec, lockstep=True, observers=observers, log=log,
                      connect_timeout=10.0)
    plant = master.plants[plant_name]
    profile = resolve_profile(spec, plant)
    telemetry = vehicle_telemetry(spec, plant) if profile == "generic" else None
    stack = Stack(schan, scenario.stack, spec, profile=profile, telemetry=telemetry, n_inputs=len(vehicle.inputs),
                  lockstep=True)
    try:
        vehicle.start()
        while vehicle.poll(0.0) and stack.poll(0.0):
            pass
        for _ in range(100):  # the goodbye heartbeat
            if not stack.poll(0.001):
                break
        result = vehicle.close(True)
    except FmulinkError as e:
        e.result = vehicle.close(False, e)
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
    try:
        vehicle.start()
        while vehicle.poll(0.002) if realtime else vehicle.poll(0.05, spin=SPIN):
            pass
        return vehicle, vehicle.close(True)
    except KeyboardInterrupt:
        e = Interrupted(f"interrupted at t = {vehicle.session.t_ns / 1e9 if vehicle.session else 0:g} s")
        e.result = vehicle.close(False, e)
        e.vehicle = vehicle
        raise e from None
    except FmulinkError as e:
        e.result = vehicle.close(False, e)
        e.vehicle = vehicle
        raise
    finally:
        chan.close()


def client(stack_spec, vehicle_spec: VehicleSpec, url: str, *, profile: str, telemetry, n_inputs: int,
           realtime: bool, duration: float | None = None, log=None, options: LinkOptions = LinkOptions(),
           tlog_path: Path | None = None) -> Stack:
    """``fmulink stack``: the controller stack on ``url`` until the vehicle ends the run, ``duration``
    wall seconds pass, or the user stops it."""
    import time

    link = _wrap(open_link(url), options, 1)
    tlog = Tlog(tlog_path) if tlog_path is not None else None
    chan = Channel(link, GCS_SYSTEM, GCS_COMPONENT, signing_key=options.signing_key, link_id=1, tlog=tlog)
    stack = Stack(chan, stack_spec, vehicle_spec, profile=profile, telemetry=telemetry, n_inputs=n_inputs,
                  lockstep=not realtime, log=log)
    t_end = None if duration is None else time.monotonic() + duration
    try:
        while stack.poll(0.02, spin=0.0 if realtime else SPIN):
            if t_end is not None and time.monotonic() >= t_end:
                break
    except KeyboardInterrupt:
        raise Interrupted(f"interrupted after {stack.frames} frames") from None
    finally:
        chan.close()
    return stack
