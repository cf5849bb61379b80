"""A fleet's run, as :func:`cosim.run.execute`'s driver: the vehicles and their stacks in this process over
the scenario's transport (:class:`LockstepFleet`, ``fmulink run`` of a ``[fleet]`` scenario), or the
vehicles alone for a stack or ground station elsewhere (:class:`ServedFleet`, ``fmulink vehicle``).
The scenario is expanded to one plant per vehicle; the fleet's tlog (one, every system id) is its
recording of events."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

from cosim.master import Master, RunResult

from bridge.fleet import lanes
from bridge.fleet.polling import frozen
from bridge.fleet.separation import fleet_summary
from bridge.fleet.spec import PEER_S_PER_VEHICLE, RESEND_S_PER_VEHICLE, FleetSpec, expand, links_of
from bridge.fleet.stacks import FleetStack, missions
from bridge.fleet.vehicles import Fleet
from bridge.link.channel import GCS_COMPONENT, GCS_SYSTEM, LOCKSTEP_SPIN, Channel, Tlog
from bridge.link.flight_log import log_of
from bridge.link.transports import link_pair
from bridge.stack.client import Stack
from bridge.vehicle.endpoint import fly, served
from bridge.vehicle.mapping import resolve_profile, vehicle_inputs, vehicle_signals
from bridge.vehicle.spec import VehicleSpec


class _FleetDriver:
    """What the fleet's drivers share: the scenario expanded to one plant per vehicle, each vehicle's inputs
    and outputs, and the fleet's tlog as a source of events per vehicle (``system = N``; its MESSAGE.field
    columns mix the vehicles and are not offered: bridge.link.flight_log)."""

    log = None
    connect_timeout: float | None = 10.0  # in this process the stack is there at once; served: wait for it

    def prepare(self, scenario):
        self.original = scenario
        self.scenario = expand(scenario)
        return self.scenario

    def driven(self, scenario, plants) -> dict[str, list[str]]:
        spec = scenario.section("vehicle")
        return {v.name: vehicle_inputs(spec, plants[v.name]) for v in scenario.section("fleet").vehicles}

    def signals(self, scenario, plants) -> dict[str, list[str]]:
        """Each vehicle's own recorded values (a uav's altitude, ``v1.pz``: bridge.vehicle.mapping.vehicle_signals)."""
        spec = scenario.section("vehicle")
        return {v.name: vehicle_signals(spec, plants[v.name]) for v in scenario.section("fleet").vehicles}

    def reads(self, scenario, plants) -> dict[str, list[str]]:
        from bridge.vehicle.mapping import UAV_VARIABLES

        spec = scenario.section("vehicle")
        out = {}
        for v in scenario.section("fleet").vehicles:
            if resolve_profile(spec, plants[v.name]) == "uav":
                out[v.name] = [spec.variables.get(r, UAV_VARIABLES[r]) for r in UAV_VARIABLES
                               if r not in ("v_cmd", "wz_cmd")]
        return out

    def sources(self, scenario, folder: Path) -> list:
        return [log_of(scenario, folder)]

    def _vehicles(self, master, links: list, lockstep: bool, tlog) -> tuple["Fleet", list[Channel]]:
        """The fleet's vehicles on ``links`` (one, shared, or one per vehicle)."""
        fleet: FleetSpec = self.scenario.section("fleet")
        vspec: VehicleSpec = self.scenario.section("vehicle")
        chans = [Channel(links[fleet.link_of(i)], v.system, vspec.component, tlog=tlog)
                 for i, v in enumerate(fleet.vehicles)]
        # a fleet's step waits for every vehicle's command: a vehicle's silence is judged against a step of N
        n = len(fleet.vehicles)  # and a frame is sent again only once a step of N has had its time
        peer, resend = max(vspec.peer_timeout, PEER_S_PER_VEHICLE * n), max(vspec.resend_timeout, RESEND_S_PER_VEHICLE * n)
        specs = [replace(vspec, system=v.system, plant=v.name, peer_timeout=peer, resend_timeout=resend)
                 for v in fleet.vehicles]
        return Fleet(master, [(v.name, sp, c) for v, sp, c in zip(fleet.vehicles, specs, chans)], self.observers,
                     log=self.log, lockstep=lockstep,
                     connect_timeout=self.connect_timeout), chans

    def _summary(self, summary: dict, vehicles: "Fleet", folder: Path) -> None:
        summary["mavlink"] = {"vehicles": [dict(v.stats.__dict__) for v in vehicles.vehicles]}
        try:
            summary["fleet"] = fleet_summary(folder, self.scenario)
        except (OSError, ValueError, KeyError) as e:  # a recording cut short: the run's own error is the one
            summary["fleet"] = {"vehicles": len(vehicles.vehicles), "error": f"no separation measured: {e}"}

class LockstepFleet(_FleetDriver):
    """The fleet's vehicles and their stacks in this process over ``transport``, one link pair per vehicle or
    one shared (``[fleet] link``), in lockstep (``fmulink run`` of a ``[fleet]`` scenario)."""

    def __init__(self, transport: str, log=None):
        self.transport, self.log = transport, log

    def run(self, master: Master, observers, folder: Path, summary: dict) -> RunResult:
        scenario, self.observers = self.scenario, observers
        fleet: FleetSpec = scenario.section("fleet")
        lanes.warm()  # compiled before any vehicle's clock starts (on a cold cache it takes seconds, which the
        # vehicles' connect timeout would count as their stacks' silence)
        tlog = Tlog(folder / "mavlink.tlog")  # one tlog, every system id (as a ground station sees a fleet)
        summary.update(tlog=str(folder / "mavlink.tlog"), link=fleet.link)
        pairs = [link_pair(self.transport) for _ in range(fleet.n_links)]
        vehicles, vchans = self._vehicles(master, [vl for vl, _ in pairs], True, tlog)
        schans = [Channel(sl, GCS_SYSTEM, GCS_COMPONENT, link_id=1) for _, sl in pairs]
        specs = [v.spec for v in vehicles.vehicles]
        profile = vehicles.vehicles[0].profile
        n_inputs = len(vehicles.vehicles[0].inputs)
        ground = [schans[fleet.link_of(i)] for i in range(len(specs))]  # shared: a ground channel for its vehicles
        board: dict = {}  # what the vehicles' laws share (a formation)
        stacks = FleetStack([Stack(ch, st, sp, profile=profile, n_inputs=n_inputs, lockstep=True, slot=(i, board),
                                   name=fleet.vehicles[i].name)
                             for i, (ch, st, sp) in enumerate(zip(ground, missions(fleet, scenario.section("stack")),
                                                                 specs))])
        try:
            result = fly(vehicles, stacks, frozen())
        finally:
            _close(vchans + schans, tlog)
            self._summary(summary, vehicles, folder)
            summary["mavlink"]["stack_frames"] = stacks.frames
        return result


class ServedFleet(_FleetDriver):
    """The fleet's vehicles only, for a stack or ground station elsewhere (``fmulink vehicle`` of a
    ``[fleet]`` scenario): on ``url`` shared by system id, or one link each on the URL's port + i."""

    connect_timeout = None  # as fmulink vehicle: it waits for its stack or ground station

    def __init__(self, url: str, realtime: bool = True, log=None):
        self.url, self.realtime, self.log, self.transport = url, realtime, log, url

    def run(self, master: Master, observers, folder: Path, summary: dict) -> RunResult:
        from bridge.link.transports import open_link

        fleet: FleetSpec = self.scenario.section("fleet")
        self.observers = observers
        tlog = Tlog(folder / "mavlink.tlog")
        summary.update(tlog=str(folder / "mavlink.tlog"), mode="realtime" if self.realtime else "lockstep",
                       link=fleet.link)
        urls = links_of(fleet, self.url)
        links = []
        try:
            for u in urls:
                links.append(open_link(u))
        except BaseException:
            for link in links:
                link.close()
            raise
        vehicles, chans = self._vehicles(master, links, not self.realtime, tlog)
        def loop():
            vehicles.start()
            wait = min(0.05, vehicles.vehicles[0].spec.resend_timeout)
            with frozen():
                while vehicles.poll(0.002) if self.realtime else vehicles.poll(wait, spin=LOCKSTEP_SPIN):
                    pass

        try:
            result = served(vehicles, loop)
        finally:
            _close(chans, tlog)
            self._summary(summary, vehicles, folder)
        return result

def _close(chans: list[Channel], tlog: Tlog) -> None:
    for ch in chans:
        try:
            ch.close()
        except OSError:
            pass
    tlog.close()
