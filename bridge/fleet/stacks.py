"""The stack side of a fleet (:class:`FleetStack`): one :class:`bridge.stack.client.Stack` per vehicle, each
flying its vehicle's mission, polled in turn in one process; ``fmulink stack`` of a ``[fleet]`` scenario
(:func:`client_fleet`)."""

from __future__ import annotations

import time
from dataclasses import replace
from pathlib import Path
from typing import Sequence

from base.errors import FmulinkError, Interrupted

from bridge.fleet.lanes import FrameLane
from bridge.fleet.polling import LinkGroups, frozen
from bridge.fleet.spec import RESEND_S_PER_VEHICLE, FleetSpec, links_of
from bridge.link.channel import GCS_COMPONENT, GCS_SYSTEM, LOCKSTEP_SPIN, Channel, Tlog
from bridge.link.transports import coalesced
from bridge.stack.client import Stack
from bridge.stack.spec import StackSpec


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
            wps = tuple((float(p[0]) + v.start[0], float(p[1]) + v.start[1], *map(float, p[2:])) for p in base)
        out.append(replace(stack, params={**dict(stack.params), "waypoints": [list(p) for p in wps]}) if wps else stack)
    return out

def client_fleet(scenario, *, realtime: bool, url: str | None = None, autopilots: Sequence[tuple] | None = None,
                 duration: float | None = None, until: float | None = None, log=None,
                 tlog_path: Path | None = None) -> FleetStack:
    """``fmulink stack`` of a ``[fleet]`` scenario: one stack per vehicle in this process, until every vehicle
    has ended the run (or ``duration`` wall seconds, or every vehicle's time has reached ``until`` s). The
    links: ``autopilots``, a firmware fleet's (vehicle spec, URL) per vehicle, each flown in its own frame
    (bridge.firmware.spec.fleet_links), else ``url`` shared by system id or one per vehicle on its port + i."""
    from bridge.link.transports import open_link

    fleet: FleetSpec = scenario.section("fleet")
    if autopilots is not None:
        specs, urls = [a[0] for a in autopilots], [a[1] for a in autopilots]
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
    ground = [chans[fleet.link_of(i)] for i in range(len(specs))] if autopilots is None else chans
    board: dict = {}
    names = [v.name for v in fleet.vehicles]
    say = log or (lambda m: None)
    origins = [v.start if autopilots is not None else (0.0, 0.0) for v in fleet.vehicles]  # an autopilot's frame:
    # its start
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
