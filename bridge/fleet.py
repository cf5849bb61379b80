"""A fleet: many vehicles in one co-simulation, one clock, one master, and one stack flying them all.

The vehicle side (:class:`Fleet`) is N vehicle endpoints (:class:`bridge.vehicle.Vehicle`, each its own
plant of the master, its own MAVLink system id and link) sharing one master session: in lockstep the
master steps once every vehicle has the command that answers the step (each vehicle's inputs set from
its own command), then every vehicle publishes its next frame. The stack side (:class:`FleetStack`) is
one :class:`bridge.stack.Stack` per vehicle, each flying its vehicle's mission, polled in turn in one
process. ``fmulink run`` of a scenario with a ``[fleet]`` table (:mod:`bridge.fleet_spec`) runs both in
this process over the scenario's transport (:class:`LockstepFleet`), one link per vehicle.

A step of the fleet is one compiled step over every vehicle's plant (:meth:`cosim.master.Session.stepper`),
its telemetry packed for every vehicle at once (:mod:`bridge.fleet_frames`), and its frames go out
coalesced into datagrams (:func:`bridge.links.coalesced`); a poll reads the fleet's links (:class:`LinkGroups`:
the ready ones of many, through :class:`bridge.links.ReadySet`) and hands each vehicle (each stack) what it
heard; everyone's timers run once a tick (:class:`Ticks`).

The separation of every pair is measured from the recorded paths: the ``min_separation`` of
expectations (:mod:`cosim.expect`), the plot's separation panel, and the summary's
``"fleet"``: the minimum over the run, when and between whom, and every encounter closer than
``separation_radius`` (its start, end and closest distance).
"""

from __future__ import annotations

import gc
import time
from contextlib import contextmanager
from dataclasses import replace
from pathlib import Path
from typing import Sequence

import numpy as np

from base.errors import FmulinkError, Interrupted
from cosim.master import Master, RunResult, interrupted
from cosim.observers import separation

from .channel import GCS_COMPONENT, GCS_SYSTEM, LOCKSTEP_SPIN, Channel, Tlog
from .flight_log import log_of
from .fleet_frames import FleetFrames, batched
from .fleet_lanes import FrameLane, SetpointLane
from .fleet_spec import FleetSpec, expand
from .links import ReadySet, coalesced, link_pair
from .mapping import resolve_profile, vehicle_inputs, vehicle_signals
from .position_loop import position_laws
from .stack import Stack
from .stack_spec import StackSpec
from .vehicle import Vehicle
from .vehicle_spec import VehicleSpec


class Fleet:
    """The vehicles of one master session (see the module docstring)."""

    def __init__(self, master: Master, vehicles: Sequence[tuple[str, VehicleSpec, Channel]], observers, log=None,
                 connect_timeout: float | None = 10.0, lockstep: bool = True):
        self.master, self.observers, self.log = master, list(observers), log or (lambda s: None)
        self.vehicles = [Vehicle(master, name, chan, spec, lockstep=lockstep, log=self._logger(name),
                                 connect_timeout=connect_timeout, fleet=self)
                         for name, spec, chan in vehicles]
        self.links = [v.channel.link for v in self.vehicles]
        self._groups = LinkGroups([v.channel for v in self.vehicles], [v.spec.system for v in self.vehicles])
        self.session = None
        self._frames: FleetFrames | None = None  # the fleet's telemetry packed at once (bridge.fleet_frames)
        self._arrived: set[int] = set()
        self.done = False

    def _logger(self, name: str):
        return lambda m: self.log(f"{name}: {m}")

    def start(self) -> None:
        self.session = self.master.start(self.observers)
        # every vehicle's plant in one compiled step when the run allows it, recorded once the vehicles' own state
        self._advance, self._sample = self.session.split_stepper()  # (their altitudes) has followed it
        for v in self.vehicles:
            v.attach(self.session)
        self._frames = FleetFrames(self.vehicles) if batched(self.vehicles) else None
        table = self.session.table_of([v.plant for v in self.vehicles])
        self._laws = FleetLaws(self.vehicles, table) if table is not None and FleetLaws.fits(self.vehicles) else None
        for ch, members in self._groups.groups:  # a shared link's usual datagram taken whole
            if len(members) > 1 and SetpointLane.fits([self.vehicles[i] for i in members]):
                ch.whole = SetpointLane(self, members, self._groups)

    def arrived(self, vehicle: Vehicle) -> None:
        """``vehicle`` has the command that answers this step: once every vehicle has, the master steps."""
        if self._laws is None or not self._laws.take(vehicle):  # else set with the poll's others (FleetLaws)
            vehicle.apply_inputs()  # now, from the outputs the step starts from (they hold till it): while the
        self._arrived.add(id(vehicle))  # stacks still answer the others
        if len(self._arrived) < len(self.vehicles):
            return
        self._arrived.clear()
        if self._laws is not None:
            self._laws.apply()
        now = self.vehicles[0].clock()
        for v in self.vehicles:
            v.stepping(now)
        self._advance()
        try:
            with coalesced(self.links):  # the fleet's frames in as few datagrams as fit
                if self._frames is None:
                    for v in self.vehicles:
                        v.after_step()
                else:  # a block of vehicles at a time (their stacks start on it while the next is made): each
                    n, t = len(self.vehicles), self.session.t_ns  # vehicle's state, then the block's heartbeats
                    for lo in range(0, n, BLOCK):  # (due on the session's time) and frames, each packed for the
                        hi = min(n, lo + BLOCK)  # block at once
                        for v in self.vehicles[lo:hi]:
                            v.settle()
                        self._frames.heartbeats(lo, hi, t)
                        self._frames.publish(lo, hi, self.vehicles[lo].clock())
        finally:
            self._sample()  # the step recorded, the vehicles' own state (their signals) after it
        self.done = self.session.done

    def poll(self, timeout: float = 0.0, spin: float = 0.0) -> bool:
        """What arrived on the fleet's links (``timeout`` s on the first), each message handed to the
        vehicle it is for (every vehicle of its link for a broadcast); False once the run is over."""
        for i, msgs in self._groups.heard(timeout, spin):
            v = self.vehicles[i]
            v.take(msgs)
            if self.done:
                return False
        if self._laws is not None:
            self._laws.apply()
        return not self.done

    def close(self, complete: bool, error: FmulinkError | None = None):
        """Every vehicle's goodbye (its stack ends on it), then the session's end (the recording, the plot)."""
        self._groups.close()
        session = self.session
        for v in self.vehicles:
            v.close(complete, error, finish=False)
        result = session.finish(complete, error) if session is not None else None
        self.session = None
        return result


class FleetLaws:
    """The inputs of the vehicles whose command of this step steers to a position target and nothing else
    (uav, lockstep: ``Vehicle.position_target``, the usual flying step), set together: the commands of a
    poll in one compiled pass of the position loop's law (:func:`bridge.position_loop.position_laws`), and
    those still waiting as the step begins; from the outputs the step starts from, each vehicle's inputs
    what its own ``apply_inputs`` sets, read and written as the rows of the plants' table
    (:class:`cosim.master.Table`). The others apply their own as their commands come."""

    def __init__(self, vehicles: Sequence[Vehicle], table):
        first = vehicles[0]
        self.index = {id(v): i for i, v in enumerate(vehicles)}
        self.u, self.y = table.u, table.y  # vehicle i's plant is row i (Session.table_of)
        self.pose = np.array(first._pose_idx)
        self.v_in, self.wz_in = first._input_idx
        self.limits = np.array([(a.v_max, a.wz_max, a.kp_pos, a.kp_yaw) for a in (v.autopilot for v in vehicles)],
                               dtype=float)
        self.targets: dict[int, tuple[float, float]] = {}

    @staticmethod
    def fits(vehicles: Sequence[Vehicle]) -> bool:
        """uav vehicles in lockstep, their plants' poses and inputs at the same indices."""
        first = vehicles[0] if vehicles else None
        return first is not None and all(v.profile == "uav" and v.lockstep and v._pose_idx == first._pose_idx
                                         and v._input_idx == first._input_idx for v in vehicles)

    def take(self, vehicle: Vehicle) -> bool:
        """True if ``vehicle``'s inputs are its position target's law, left to :meth:`apply`; else False (and
        a target it had this step is forgotten: the command after it rules)."""
        i = self.index[id(vehicle)]
        target = vehicle.position_target
        if target is None:
            self.targets.pop(i, None)
            return False
        self.targets[i] = target
        return True

    def apply(self) -> None:
        """Every taken vehicle's inputs, set."""
        if not self.targets:
            return
        rows = np.fromiter(self.targets, np.intp, len(self.targets))
        out = position_laws(list(self.targets.values()), self.y[rows][:, self.pose], self.limits[rows])
        self.u[rows, self.v_in] = out[:, 0]
        self.u[rows, self.wz_in] = out[:, 1]
        self.targets = {}


class LinkGroups:
    """A fleet's members (vehicles, or the stacks flying them) by the link they are on: a link of its own
    (what it hears is its member's), or one link for up to 250 of them (told apart by system id, as a
    ground station sees a fleet). :meth:`heard` reads the links once (one selector over many UDP links:
    only the ready ones) and says, member by member, what it heard; every member that heard nothing
    since the last tick (:class:`Ticks`) also gets its turn (an empty list) then, for its timers."""

    def __init__(self, channels: Sequence[Channel], systems: Sequence[int], by_source: bool = False):
        self.by_source = by_source  # route what a shared link heard by its source system (a stack), else by
        groups: dict[int, tuple[Channel, list[int]]] = {}  # its target system (a vehicle)
        for i, ch in enumerate(channels):
            groups.setdefault(id(ch.link), (ch, []))[1].append(i)
        self.groups = list(groups.values())
        self.systems = list(systems)
        self._by_system = [{self.systems[i]: i for i in members} for _, members in self.groups]
        self.n = len(channels)
        links = [ch.link for ch, _ in self.groups]
        self._ready = ReadySet.of(links) if len(links) > 1 else None
        self._ticks = Ticks(self.n)
        self._served: set[int] = set()  # members that heard something since the last tick

    def heard(self, timeout: float = 0.0, spin: float = 0.0):
        """(member index, messages) for each member that heard something, then, once a tick, every member that
        heard nothing since the last."""
        if self._ready is not None:  # many links: read the ready ones, a datagram each on a link of its own
            ready = [(g, 1 if len(self.groups[g][1]) == 1 else None) for g in self._ready.ready(timeout, spin)]
        else:
            ready = [(g, None) for g in range(len(self.groups))]
        served = self._served
        first = True
        for g, datagrams in ready:
            ch, members = self.groups[g]
            if datagrams is None:
                msgs = ch.recv(timeout if first else 0.0, spin if first else 0.0)
            else:
                msgs = ch.recv(0.0, datagrams=datagrams)
            first = False
            if not msgs:
                continue
            if len(members) == 1:
                served.add(members[0])
                yield members[0], msgs
                continue
            for i, box in self._route(msgs, members, self._by_system[g]):
                served.add(i)
                yield i, box
        if self._ticks.due():  # the members that heard nothing since the last tick (the others ran their timers)
            self._served = set()
            for i in range(self.n):
                if i not in served:
                    yield i, []

    def took(self, members) -> None:
        """These members heard something outside :meth:`heard` (a lane took their datagram whole:
        bridge.fleet_lanes)."""
        self._served.update(members)

    def _route(self, msgs: list, members: list[int], systems: dict[int, int]):
        boxes: dict[int, list] = {}
        if self.by_source:  # a stack hears its vehicle's messages
            for m in msgs:
                i = systems.get(m.get_srcSystem())
                if i is not None:
                    boxes.setdefault(i, []).append(m)
        else:  # a vehicle hears what is addressed to it, and broadcasts
            for m in msgs:
                target = getattr(m, "target_system", 0)
                if target == 0:
                    for i in members:
                        boxes.setdefault(i, []).append(m)
                else:
                    i = systems.get(target)
                    if i is not None:
                        boxes.setdefault(i, []).append(m)
        return sorted(boxes.items())

    def close(self) -> None:
        if self._ready is not None:
            self._ready.close()


class FleetStack:
    """One stack per vehicle, polled in turn: each on its own channel, or many on one channel (each hears
    its own vehicle only), each flying its own mission."""

    def __init__(self, stacks: Sequence[Stack]):
        self.stacks = list(stacks)
        self._groups = LinkGroups([s.channel for s in self.stacks], [s.target for s in self.stacks], by_source=True)
        self._links = [ch.link for ch, members in self._groups.groups if len(members) > 1]  # shared links
        for ch, members in self._groups.groups:  # a shared link's usual datagram taken whole
            if len(members) > 1 and FrameLane.fits([self.stacks[i] for i in members]):
                ch.whole = FrameLane(self.stacks, members, self._groups)

    def poll(self, timeout: float = 0.0, spin: float = 0.0) -> bool:
        """False once every vehicle has ended the run (``timeout`` and ``spin`` as Channel.recv's, on the
        first link)."""
        with coalesced(self._links):  # the stacks' answers in as few datagrams as fit
            for i, msgs in self._groups.heard(timeout, spin):
                self.stacks[i].take(msgs)
        return any(not s.done for s in self.stacks)

    @property
    def frames(self) -> int:
        return sum(s.frames for s in self.stacks)


def missions(fleet: FleetSpec, stack: StackSpec) -> list[StackSpec]:
    """Each vehicle's stack: its own mission, or the [stack]'s waypoints moved by its start (and a command
    sent again only once a round over N vehicles has had its time)."""
    stack = replace(stack, command_retry=max(stack.command_retry, RESEND_S_PER_VEHICLE * len(fleet.vehicles)))
    if stack.controller == "formation":  # one formation flies the [stack] waypoints, every vehicle its slot
        return [stack] * len(fleet.vehicles)
    out = []
    base = stack.params.get("waypoints")
    for v in fleet.vehicles:
        wps = v.mission
        if wps is None and base:
            wps = tuple((float(p[0]) + v.start[0], float(p[1]) + v.start[1]) for p in base)
        out.append(replace(stack, params={**dict(stack.params), "waypoints": [list(p) for p in wps]}) if wps else stack)
    return out


def encounters(t: np.ndarray, best: np.ndarray, pair: np.ndarray, names: Sequence[str], radius: float) -> list[dict]:
    """Every stretch of samples with two vehicles closer than ``radius``: start, end, the closest distance and
    its pair."""
    out = []
    close = best < radius
    if not close.any():
        return out
    edges = np.flatnonzero(np.diff(np.concatenate([[0], close.astype(int), [0]])))
    for a, b in zip(edges[::2], edges[1::2]):
        k = a + int(np.argmin(best[a:b]))
        out.append({"from_s": float(t[a]), "to_s": float(t[b - 1]), "closest": float(best[k]),
                    "pair": [names[pair[k, 0]], names[pair[k, 1]]], "at_s": float(t[k])})
    return out


def fleet_summary(folder: Path, scenario) -> dict:
    """The summary's ``"fleet"``: vehicles, the minimum separation (when, whom) and the encounters."""
    from fmpy.util import read_csv

    fleet: FleetSpec = scenario.section("fleet")
    r = read_csv(folder / "results.csv")
    out = {"vehicles": len(fleet.vehicles), "separation_radius": fleet.separation_radius}
    if len(fleet.vehicles) < 2 or len(r) == 0:
        return out
    paths = np.stack([np.stack([r[c] for c in tr[:2]], axis=1) for tr in scenario.tracks], axis=1)
    best, pair = separation(paths)
    k = int(np.argmin(best))
    names = fleet.names
    out.update(min_separation=float(best[k]), min_separation_at_s=float(r["time"][k]),
               min_separation_pair=[names[pair[k, 0]], names[pair[k, 1]]],
               encounters=encounters(r["time"], best, pair, names, fleet.separation_radius))
    return out


# ---- the driver of cosim.run.execute: the fleet and its stacks in this process ---------------------


class Ticks:
    """When every member of a fleet of ``n`` runs its timers (resends, retries, heartbeats) though it heard
    nothing: :meth:`due` once per 10 ms, longer past 100 members (their timeouts grow with N too)."""

    def __init__(self, n: int):
        self.every, self.last = 0.01 * max(1.0, n / 100), 0.0

    def due(self) -> bool:
        now = time.monotonic()
        if now - self.last < self.every:
            return False
        self.last = now
        return True


BLOCK = 250  # vehicles a fleet's step frames at a time (a shared link's worth)
PEER_S_PER_VEHICLE = 0.05  # a fleet's peer timeout grows with it: a step answers every vehicle in turn
RESEND_S_PER_VEHICLE = 0.001  # and its lockstep re-request delay (resends that outpace the answers are a flood)


class _FleetDriver:
    """What the fleet's drivers share: the scenario expanded to one plant per vehicle, each vehicle's inputs
    and outputs, and the fleet's tlog as a source of events per vehicle (``system = N``; its MESSAGE.field
    columns mix the vehicles and are not offered: bridge.flight_log)."""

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
        """Each vehicle's own recorded values (a uav's altitude, ``v1.pz``: bridge.mapping.vehicle_signals)."""
        spec = scenario.section("vehicle")
        return {v.name: vehicle_signals(spec, plants[v.name]) for v in scenario.section("fleet").vehicles}

    def reads(self, scenario, plants) -> dict[str, list[str]]:
        from .mapping import UAV_VARIABLES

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
            vehicles.start()
            with frozen():
                while vehicles.poll(0.0) and stacks.poll(0.0):
                    pass
            for _ in range(100):  # the goodbye heartbeats
                if not stacks.poll(0.001):
                    break
            result = vehicles.close(True)
        except FmulinkError as e:
            e.result = vehicles.close(False, e)
            raise
        except KeyboardInterrupt:  # the user stopped it: what was flown recorded, marked incomplete
            e = interrupted(vehicles.session)
            e.result = vehicles.close(False, e)
            raise e from None
        finally:
            _close(vchans + schans, tlog)
            self._summary(summary, vehicles, folder)
            summary["mavlink"]["stack_frames"] = stacks.frames
        return result


@contextmanager
def frozen():
    """While a fleet flies: what exists when it starts (its vehicles, plants, stacks, channels) kept out of the
    cyclic garbage collector's passes (``gc.freeze``), which otherwise walk all of it again and again (a
    full pass held a step of 1000 vehicles for 0.4 s); given back to the collector afterwards."""
    gc.collect()
    gc.freeze()
    try:
        yield
    finally:
        gc.unfreeze()


def _close(chans: list[Channel], tlog: Tlog) -> None:
    for ch in chans:
        try:
            ch.close()
        except OSError:
            pass
    tlog.close()


def links_of(fleet: FleetSpec, url: str) -> list[str]:
    """The URLs of a fleet served on ``url``: one shared link (more past 250 vehicles: link k on the URL's
    port + k), or one per vehicle on the URL's port + i."""
    if fleet.n_links == 1:
        return [url]
    last = url_for(url, fleet.n_links - 1)
    if int(last.rpartition(":")[2]) > 65535:
        links = "a link each" if fleet.link == "per_vehicle" else f"on {fleet.n_links} shared links"
        raise FmulinkError(f"{url}: a fleet of {len(fleet.vehicles)} vehicles, {links} from this port, needs ports "
                           f"up to {last.rpartition(':')[2]} (the last is 65535): serve it from a lower port")
    return [url_for(url, k) for k in range(fleet.n_links)]


def url_for(url: str, i: int) -> str:
    """Vehicle ``i``'s link of a fleet served one link each: the URL's port + i (PX4's ``-i`` rule)."""
    head, sep, port = url.rpartition(":")
    if not sep or not port.isdigit():
        raise FmulinkError(f"{url}: a fleet served one link per vehicle needs a URL with a port (vehicle i on "
                           "port + i); or set [fleet] link = \"shared\"")
    return f"{head}:{int(port) + i}"


class ServedFleet(_FleetDriver):
    """The fleet's vehicles only, for a stack or ground station elsewhere (``fmulink vehicle`` of a
    ``[fleet]`` scenario): on ``url`` shared by system id, or one link each on the URL's port + i."""

    connect_timeout = None  # as fmulink vehicle: it waits for its stack or ground station

    def __init__(self, url: str, realtime: bool = True, log=None):
        self.url, self.realtime, self.log, self.transport = url, realtime, log, url

    def run(self, master: Master, observers, folder: Path, summary: dict) -> RunResult:
        from .links import open_link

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
        try:
            vehicles.start()
            wait = min(0.05, vehicles.vehicles[0].spec.resend_timeout)
            with frozen():
                while vehicles.poll(0.002) if self.realtime else vehicles.poll(wait, spin=LOCKSTEP_SPIN):
                    pass
            result = vehicles.close(True)
        except KeyboardInterrupt:
            e = interrupted(vehicles.session)
            e.result = vehicles.close(False, e)
            raise e from None
        except FmulinkError as e:
            e.result = vehicles.close(False, e)
            raise
        finally:
            _close(chans, tlog)
            self._summary(summary, vehicles, folder)
        return result


def client_fleet(scenario, *, realtime: bool, url: str | None = None, duration: float | None = None,
                 until: float | None = None, log=None, tlog_path: Path | None = None) -> FleetStack:
    """``fmulink stack`` of a ``[fleet]`` scenario: one stack per vehicle in this process, until every vehicle
    has ended the run (or ``duration`` wall seconds, or every vehicle's time has reached ``until`` s). The links: a firmware fleet's instances' MAVLink ports
    (``[firmware] instances``), else ``url`` shared by system id or one per vehicle on its port + i."""

    from .firmware import ports, vehicle_of
    from .links import open_link

    fleet: FleetSpec = scenario.section("fleet")
    fw = scenario.section("firmware")
    if fw is not None:
        numbers = list(fw.instances) or list(range(len(fleet.vehicles)))
        specs = [vehicle_of(fw, n) for n in numbers]
        urls = [ports(fw.autopilot, n).stack_url(fw.autopilot) for n in numbers]
    else:
        if url is None:
            raise FmulinkError("fmulink stack: --link URL is required for a fleet of fmulink vehicles")
        vspec = scenario.section("vehicle")
        specs = [replace(vspec, system=v.system) for v in fleet.vehicles]
        urls = links_of(fleet, url)
    tlog = Tlog(tlog_path) if tlog_path is not None else None
    chans = []
    try:
        for u in urls:
            chans.append(Channel(open_link(u), GCS_SYSTEM, GCS_COMPONENT, link_id=1, tlog=tlog))
    except BaseException:
        for ch in chans:
            ch.close()
        raise
    ground = [chans[fleet.link_of(i)] for i in range(len(specs))] if fw is None else chans
    board: dict = {}
    names = [v.name for v in fleet.vehicles]
    say = log or (lambda m: None)
    origins = [v.start if fw is not None else (0.0, 0.0) for v in fleet.vehicles]  # an autopilot's frame: its start
    stacks = FleetStack([Stack(ch, st, sp, profile="uav", n_inputs=2, lockstep=not realtime, slot=(i, board),
                               log=lambda m, n=names[i]: say(f"{n}: {m}"), origin=origins[i], name=names[i])
                         for i, (ch, st, sp) in enumerate(zip(ground, missions(fleet, scenario.section("stack")), specs))])
    t_end = None if duration is None else time.monotonic() + duration
    try:
        with frozen():
            while stacks.poll(0.02, spin=0.0 if realtime else LOCKSTEP_SPIN):
                if t_end is not None and time.monotonic() >= t_end:
                    break
                if until is not None and min(s.vehicle_time_s for s in stacks.stacks) >= until:
                    break
    except KeyboardInterrupt:
        raise Interrupted(f"interrupted after {stacks.frames} frames") from None
    finally:
        for ch in chans:
            ch.close()
    return stacks
