"""A co-simulation whose plant and stack talk only MAVLink: the vehicle endpoint on one side of a
transport, the controller stack on the other (``fmulink run SCENARIO --transport T``).

Transports: ``inproc`` (both sides in this thread, polled in turn, over an in-memory byte pair),
``loopback`` (the stack in a second thread, over ``loopback://``), ``udp`` and ``tcp`` (the stack in a
second thread, over sockets on 127.0.0.1 with ephemeral ports). Every transport carries the same
pymavlink-encoded frames, so in lockstep the plant receives the same float32-rounded commands and
the recorded results are bit-identical across transports.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from pathlib import Path

from .errors import FmulinkError
from .links import LoopbackLink, open_link
from .master import Master
from .mavlink import Channel, Tlog
from .stack import Stack
from .vehicle import Vehicle, VehicleSpec, resolve_profile, vehicle_inputs, vehicle_telemetry

TRANSPORTS = ("inproc", "loopback", "udp", "tcp")
GCS_SYSTEM, GCS_COMPONENT = 255, 190  # the stack's MAVLink identity (a companion / GCS)


def link_pair(transport: str):
    """(vehicle link, stack link) for ``transport``."""
    if transport in ("inproc", "loopback"):
        return LoopbackLink.pair(f"fmulink-{transport}")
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


def run(master: Master, plant_name: str, scenario, transport: str, observers, tlog_path: Path | None = None,
        log=None) -> SitlResult:
    """Run ``master``'s plant ``plant_name`` as a vehicle against the scenario's stack, in lockstep."""
    vlink, slink = link_pair(transport)
    tlog = Tlog(tlog_path) if tlog_path is not None else None
    spec = scenario.vehicle
    vchan = Channel(vlink, spec.system, spec.component, tlog=tlog)
    schan = Channel(slink, GCS_SYSTEM, GCS_COMPONENT)
    vehicle = Vehicle(master, plant_name, vchan, spec, lockstep=True, observers=observers, log=log)
    plant = master.plants[plant_name]
    profile = resolve_profile(spec, plant)
    telemetry = vehicle_telemetry(spec, plant) if profile == "generic" else None
    stack = Stack(schan, scenario.stack, spec, profile=profile, telemetry=telemetry, n_inputs=len(vehicle.inputs),
                  lockstep=True)
    errors: list[BaseException] = []
    thread = None
    try:
        vehicle.start()
        if transport == "inproc":
            while vehicle.poll(0.0):
                stack.poll(0.0)
            stack.poll(0.0)  # the goodbye heartbeat
        else:
            def stack_loop():
                try:
                    while stack.poll(0.05):
                        pass
                except BaseException as e:  # reported by the main thread
                    errors.append(e)

            thread = threading.Thread(target=stack_loop, name="fmulink-stack", daemon=True)
            thread.start()
            while vehicle.poll(0.05):
                if errors:
                    raise errors[0]
        result = vehicle.close(True)
    except FmulinkError as e:
        e.result = vehicle.close(False, e)
        raise
    finally:
        stack.done = True
        if thread is not None:
            thread.join(timeout=5)
        for ch in (vchan, schan):
            try:
                ch.close()
            except OSError:
                pass
    if errors:
        raise errors[0]
    return SitlResult(vehicle, stack, result)
