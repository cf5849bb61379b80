"""How a fleet's members are polled: by the link they are on (:class:`LinkGroups`: the ready ones of many
links read through :class:`bridge.link.transports.ReadySet`, what a shared link heard handed to the member
it is for), everyone's timers once a tick (:class:`Ticks`), and the cyclic garbage collector kept off
what exists while the fleet flies (:func:`frozen`)."""

from __future__ import annotations

import gc
import time
from contextlib import contextmanager
from typing import Sequence

from bridge.link.channel import Channel
from bridge.link.transports import ReadySet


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
        bridge.fleet.lanes)."""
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
