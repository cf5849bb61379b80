"""The ``[fleet]`` table: many vehicles of the scenario's plant in one co-simulation (:mod:`bridge.fleet`).

    [fleet]
    count = 3                           # vehicles v1..vN, each its own instance of the scenario's plant FMU
                                        # (250 to a shared link: MAVLink system ids)
    spacing = [0.0, 4.0]                # vehicle i (from 0) starts at i * spacing (north, east), m
    vehicles = [{ name = "lead", start = [0.0, 0.0] }, { name = "wing", start = [0.0, 4.0] }]
                                        # or named vehicles, each with its start (instead of count/spacing)
    missions = [[[10.0, 0.0]], [[10.0, 4.0]]]   # per vehicle, its waypoints (default: the [stack]'s, moved
                                        # by the vehicle's start)
    separation_radius = 1.0             # two vehicles closer than this (m, horizontal): a recorded encounter
    link = "per_vehicle"                # per_vehicle: one link each (served: the URL's port + i, as PX4 -i);
                                        # shared: one link, the vehicles told apart by system id (as a GCS
                                        # sees a fleet); past 250 vehicles, link k (the URL's port + k)
                                        # holds vehicles 250k+1..250k+250, system ids 1..250 on each

Each vehicle is a plant of its own (named as the vehicle), the main plant's FMU with its start
position set (``[vehicle]``'s start variables: the uav's ``px0``/``py0``) and its own seed (the run's
seed + its index), MAVLink system id 1..N, one link each (a port apart), all on one clock and one
master. Positions are in one frame shared by the fleet (each vehicle's LOCAL_POSITION_NED is in it),
as the autopilots of one world with one home.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any, Mapping

from base.errors import FmulinkError, ScenarioError
from base.tables import TableReader

LINKS = ("per_vehicle", "shared")
MAX_VEHICLES = 250  # MAVLink system ids 1..250 on one link (255 is the ground, 251-254 kept free)
MAX_LINKS = 4000  # vehicles with a link each
START_VARIABLES = {"uav": ("px0", "py0"), "quadrotor": ("x0", "y0")}  # a built-in plant's start position


@dataclass(frozen=True)
class FleetVehicle:
    name: str
    start: tuple[float, float]
    system: int
    mission: tuple[tuple[float, float], ...] | None = None


@dataclass(frozen=True)
class FleetSpec:
    """The ``[fleet]`` table of a scenario."""

    vehicles: tuple[FleetVehicle, ...]
    separation_radius: float = 1.0
    link: str = "per_vehicle"

    @property
    def names(self) -> list[str]:
        return [v.name for v in self.vehicles]

    @property
    def n_links(self) -> int:
        """How many links the fleet is on: one per vehicle, or one per 250 shared."""
        n = len(self.vehicles)
        return n if self.link == "per_vehicle" else -(-n // MAX_VEHICLES)

    def link_of(self, i: int) -> int:
        """The link vehicle ``i`` (from 0) is on."""
        return i if self.link == "per_vehicle" else i // MAX_VEHICLES


def _point(r: TableReader, key: str, v) -> tuple[float, float]:
    if (not isinstance(v, list) or len(v) != 2
            or not all(isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) for x in v)):
        raise r.error(key, f"expected [north, east] in m, got {v!r}")
    return float(v[0]), float(v[1])


def parse_fleet(raw: Mapping[str, Any], source: str) -> FleetSpec:
    r = TableReader(source, raw, "fleet", {"count", "spacing", "vehicles", "missions", "separation_radius", "link"})
    if ("count" in raw) == ("vehicles" in raw):
        raise r.error("count", "give count (with spacing) or vehicles, one of them")
    if "vehicles" in raw:
        items = r.get("vehicles", (list,), "an array of { name, start } tables")
        if "spacing" in raw:
            raise r.error("spacing", "with vehicles, each vehicle has its start")
        names, starts = [], []
        for i, item in enumerate(items):
            vr = TableReader(source, item, f"fleet.vehicles[{i}]", {"name", "start"})
            name = vr.get("name", (str,), "a name", required=True)
            if not name.replace("_", "").isalnum() or not name[0].isalpha():
                raise vr.error("name", f"expected a plant name (a letter, then letters, digits, _), got {name!r}")
            names.append(name)
            starts.append(_point(vr, "start", vr.get("start", (list,), "[north, east]", required=True)))
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise r.error("vehicles", f"two vehicles are named {dup[0]!r}")
    else:
        count = r.get("count", (int,), "a number of vehicles")
        if not 1 <= count <= MAX_LINKS:
            raise r.error("count", f"expected 1..{MAX_LINKS} (links, or shared links of 250), got {count}")
        spacing = _point(r, "spacing", r.get("spacing", (list,), "[north, east]", [0.0, 4.0]))
        names = [f"v{i + 1}" for i in range(count)]
        starts = [(i * spacing[0], i * spacing[1]) for i in range(count)]
    if not names:
        raise r.error("vehicles", "a fleet needs a vehicle")
    missions = [None] * len(names)
    if "missions" in raw:
        ms = r.get("missions", (list,), "an array of waypoint arrays, one per vehicle")
        if len(ms) != len(names):
            raise r.error("missions", f"expected one waypoint array per vehicle ({len(names)}), got {len(ms)}")
        for i, m in enumerate(ms):
            if not isinstance(m, list) or not m:
                raise r.error(f"missions[{i}]", f"expected waypoints [[north, east], ...], got {m!r}")
            missions[i] = tuple(_point(r, f"missions[{i}][{j}]", p) for j, p in enumerate(m))
    radius = float(r.get("separation_radius", (int, float), "metres", 1.0))
    if not (radius > 0 and math.isfinite(radius)):
        raise r.error("separation_radius", f"must be positive, got {radius}")
    link = r.get("link", (str,), "per_vehicle or shared", "per_vehicle")
    if link not in LINKS:
        raise r.error("link", f"expected one of {', '.join(LINKS)}, got {link!r}")
    # system ids 1..N (past 250 they start again at 1: on a link of their own, or the next shared link)
    vehicles = tuple(FleetVehicle(n, s, 1 + i % MAX_VEHICLES, m) for i, (n, s, m) in enumerate(zip(names, starts, missions)))
    return FleetSpec(vehicles, radius, link)


class FleetSection:
    """The ``[fleet]`` table as a scenario section; it needs a ``[vehicle]`` (or a ``[firmware]``: each vehicle
    an autopilot instance) and a ``[stack]`` (the mission every vehicle flies) and one plant, whose FMU
    each vehicle gets."""

    name = "fleet"

    def parse(self, table: Mapping[str, Any], source: str, core, parsed) -> FleetSpec:
        spec = parse_fleet(table, source)
        if len(core.plants) != 1:
            raise ScenarioError(f"{source}: fleet: a fleet is of one plant; the scenario has {len(core.plants)}")
        if parsed.get("vehicle") is None and parsed.get("firmware") is None:
            raise ScenarioError(f"{source}: fleet: a fleet needs a [vehicle] table (each vehicle's mapping), or a "
                                "[firmware] (each vehicle an autopilot instance)")
        fw = parsed.get("firmware")
        if fw is not None and fw.instances and len(fw.instances) != len(spec.vehicles):
            raise ScenarioError(f"{source}: firmware.instances: {len(fw.instances)} instances for "
                                f"{len(spec.vehicles)} vehicles")
        plant = core.plants[0].name
        if plant in spec.names and len(spec.names) > 1:
            raise ScenarioError(f"{source}: fleet: a vehicle is named as the plant {plant!r}")
        stack = parsed.get("stack")
        if stack is not None and stack.controller == "formation":
            slots = stack.params.get("formation_offsets") or ()
            if len(slots) != len(spec.vehicles):
                raise ScenarioError(f"{source}: stack.formation_offsets: the formation has {len(slots)} slots for "
                                    f"{len(spec.vehicles)} vehicles: one offset [north, east] per vehicle")
            if any(v.mission is not None for v in spec.vehicles):
                raise ScenarioError(f"{source}: fleet.missions: a formation flies the [stack] waypoints, every "
                                    "vehicle its slot")
        elif stack is not None and "formation_offsets" in stack.params:
            raise ScenarioError(f"{source}: stack.formation_offsets: for controller = \"formation\"")
        return spec


SECTION = FleetSection()


def start_variables(fmu: str) -> tuple[str, str]:
    """The plant parameters that set a vehicle's start position (north, east)."""
    from pathlib import Path

    return START_VARIABLES.get(Path(fmu).stem if fmu.endswith(".fmu") else fmu, ("px0", "py0"))


def expand(scenario):
    """The scenario with one plant per vehicle (the plant's FMU, its start position and start values), the
    vehicles' paths as the plot's tracks, and the first vehicle's plot columns, named by vehicle."""
    fleet: FleetSpec = scenario.section("fleet")
    base = scenario.plants[0]
    xs, ys = start_variables(base.fmu)
    plants = tuple(replace(base, name=v.name, start_values={**dict(base.start_values), xs: v.start[0],
                                                             ys: v.start[1]}) for v in fleet.vehicles)
    first = fleet.vehicles[0].name
    named = (lambda plant, c: f"{plant}.{c}") if len(plants) > 1 else (lambda plant, c: c)  # columns as recorded
    plot = tuple(named(first, c) for c in scenario.plot) if scenario.plot is not None else None
    track = scenario.track or ("px", "py")
    tracks = tuple(tuple(named(v.name, c) for c in track) for v in fleet.vehicles)
    events = tuple(replace(e, plant=v.name) for e in scenario.events for v in fleet.vehicles)  # every vehicle's
    record = (tuple((v.name, var) for v in fleet.vehicles for _, var in scenario.record)
              if scenario.record is not None else None)  # each vehicle's columns, as the plant's were named
    return replace(scenario, plants=plants, simulation=replace(scenario.simulation, plant=first), plot=plot,
                   track=tracks[0], tracks=tracks, record=record, events=events, written=scenario)


PEER_S_PER_VEHICLE = 0.05  # a fleet's peer timeout grows with it: a step answers every vehicle in turn
RESEND_S_PER_VEHICLE = 0.001  # and its lockstep re-request delay (resends that outpace the answers are a flood)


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
