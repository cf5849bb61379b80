"""The vehicle side of a fleet (:class:`Fleet`): N vehicle endpoints (:class:`bridge.vehicle.endpoint.Vehicle`,
each its own plant of the master, its own MAVLink system id and link) sharing one master session.

In lockstep the master steps once every vehicle has the command that answers the step (each vehicle's
inputs set from its own command), then every vehicle publishes its next frame. A step of the fleet is
one compiled step over every vehicle's plant (:meth:`cosim.master.Session.stepper`), its telemetry packed
for every vehicle at once (:mod:`bridge.fleet.frames`), its frames coalesced into datagrams
(:func:`bridge.link.transports.coalesced`); the commands of a poll that steer to a position are set
together, in one compiled pass of the position loop (:class:`FleetLaws`).
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from base.errors import FmulinkError
from cosim.master import Master

from bridge.fleet.frames import FleetFrames, batched
from bridge.fleet.lanes import SetpointLane
from bridge.fleet.polling import LinkGroups
from bridge.link.channel import Channel
from bridge.link.transports import coalesced
from bridge.vehicle.endpoint import Vehicle
from bridge.vehicle.position_loop import position_laws
from bridge.vehicle.spec import VehicleSpec

BLOCK = 250  # vehicles a fleet's step frames at a time (a shared link's worth)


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
        self._frames: FleetFrames | None = None  # the fleet's telemetry packed at once (bridge.fleet.frames)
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
    poll in one compiled pass of the position loop's law (:func:`bridge.vehicle.position_loop.position_laws`), and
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
