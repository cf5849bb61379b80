"""The physics servers as :func:`cosim.run.execute`'s driver: ``fmulink physics`` writes a run folder.

A server (:class:`bridge.physics.ardupilot.ArduPilotJson`, :class:`bridge.physics.px4.Px4Hil`) takes
``(spec, host, log)``, waits for its autopilot in ``wait(scenario) -> scenario as run``, steps the master
in ``serve(master, plant, observers)``, counts in ``stats`` and ``close``s.

How a physics run ends (the summary's ``"ended_by"``): at the scenario's stop time; when its autopilot
ended (PX4 closed the simulator connection, ArduPilot sent nothing for ``peer_timeout`` s, or whoever
owns the autopilot said it ended: ``server.peer_ended``), ``{"by": "autopilot", "reason"}``; when its
user stopped it (Ctrl-C, SIGTERM), ``{"by": "signal"}``. All three are normal ends (status ok, every
step served recorded); an error (a send that fails, a plant that fails, a state that is not finite)
ends it incomplete.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

from base.errors import FmulinkError, Interrupted, LinkError
from cosim.master import Master, RunResult, Session

from bridge.fleet.spec import expand
from bridge.physics.spec import PhysicsSpec


class AutopilotEnded(Exception):
    """Raised inside a serve loop when its autopilot has ended (a normal end, not a :class:`FmulinkError`):
    why, and in a fleet the vehicle whose autopilot it was."""

    def __init__(self, reason: str, vehicle: str | None = None):
        super().__init__(f"{vehicle}: {reason}" if vehicle else reason)
        self.reason, self.vehicle = reason, vehicle

    def of(self, vehicle: str) -> "AutopilotEnded":
        """This end, as the end of ``vehicle``'s autopilot."""
        return AutopilotEnded(self.reason, vehicle)


def finished(session: Session, by: str, reason: str, vehicle: str | None = None) -> RunResult:
    """The result of a serve loop that ended normally before its stop time (``by`` whom, why, and in a fleet
    whose autopilot: ``ended_by``'s ``"vehicle"``)."""
    session.sample()  # a step the peer was answered for and not yet recorded
    session.ended_by = {"by": by, "reason": f"{vehicle}: {reason}" if vehicle else reason, "time_s": session.t_ns / 1e9}
    if vehicle:
        session.ended_by["vehicle"] = vehicle
    return session.finish(True)


def serving(session: Session, error: BaseException) -> RunResult:
    """What a serve loop's ``except`` makes of ``error``: the result of a normal end (the autopilot
    ended, the user stopped the run), or raise the run's error with its partial result."""
    if isinstance(error, AutopilotEnded):
        return finished(session, "autopilot", error.reason, error.vehicle)
    if isinstance(error, KeyboardInterrupt):
        return finished(session, "signal", "stopped by its user (Ctrl-C or SIGTERM)")
    raise ended(session, error)


def serve_fleet(session: Session, servers: list, clock, steps) -> RunResult:
    """A fleet's serve loop: ``steps()`` steps the session to its end (or raises); the run then ends as one
    server's does (:func:`serving`: the autopilot's or the user's normal end, an error with its partial
    result; a failed receive named), every server's ``stats.loop_s`` the loop's wall time."""
    t0 = clock()
    try:
        steps()
    except (KeyboardInterrupt, AutopilotEnded, FmulinkError) as e:
        return serving(session, e)
    except OSError as e:
        return serving(session, LinkError(f"the fleet's physics: receive failed: {e.strerror or e}"))
    finally:
        for s in servers:
            s.stats.loop_s = clock() - t0
    session.sample()  # a step served and not yet recorded
    return session.finish(True)


def ended(session: Session, error: BaseException) -> FmulinkError:
    """The error a serve loop ends with (Ctrl-C becomes :class:`Interrupted`), its session finished as
    incomplete and the partial result attached as ``.result``: raise what this returns."""
    if not isinstance(error, FmulinkError):
        error = Interrupted(f"interrupted at t = {session.t_ns / 1e9:g} s")
    try:
        session.sample()  # a step the peer was answered for and not yet recorded
    except FmulinkError:
        pass  # the recorder failing too: the run's own error is the one reported
    error.result = session.finish(False, error)
    return error


class Server:
    """What the physics servers of both autopilots share: their owner's word on the autopilot (``peer_ended``:
    () -> why it ended, or None) and the silence rule (:meth:`silent`)."""

    awaited = "frame"  # what the autopilot sends every step
    autopilot = "the autopilot"
    peer_ended = None

    def silent(self, session, seconds: float) -> None:
        """The autopilot has sent no :attr:`awaited` for ``seconds``: raise :class:`AutopilotEnded` once its
        owner says it ended (``peer_ended``) or past ``spec.peer_timeout``."""
        why = self.peer_ended() if self.peer_ended is not None else None
        if why is None and seconds > self.spec.peer_timeout:
            why = f"no {self.awaited} for {self.spec.peer_timeout:g} s: {self.autopilot} stopped"
        if why is not None:
            raise AutopilotEnded(why)


class Quiet:
    """How long the peer of a compiled frame loop has been silent, from a count of what it sent (frames,
    controls) read at each return of the loop that found nothing for ``wait`` s."""

    def __init__(self, clock, wait: float):
        self.clock, self.wait = clock, wait
        self.seen = self.since = None

    def seconds(self, heard: int) -> float:
        now = self.clock()
        if heard != self.seen:  # the peer was heard since the last look: silent for the loop's wait
            self.seen, self.since = heard, now - self.wait
        return now - self.since


class PhysicsDriver:
    """Runs ``server_class`` for the scenario's plant; the summary gets its counters as ``"physics"``."""

    server_class: type
    label: str  # how the summary's "transport" names it

    def __init__(self, spec: PhysicsSpec, host: str = "127.0.0.1", log=None):
        self.spec, self.host, self.log = spec, host, log
        self.server = None
        self.kept = False  # the server outlives the run (bridge.firmware.kept): its owner closes it
        self.transport = self.label.format(host=host, port=spec.port)

    def prepare(self, scenario):
        """Listen and wait for the autopilot; the scenario as the server runs it."""
        self.server = self.server_class(self.spec, self.host, self.log)
        try:
            return self.server.wait(scenario)
        except BaseException:
            self.server.close()
            raise

    def driven(self, scenario, plants) -> dict[str, list[str]]:
        self.plant = self.spec.plant or scenario.main_plant.name
        return {self.plant: list(self.spec.motors)}

    def reads(self, scenario, plants) -> dict[str, list[str]]:
        return {self.plant: [self.spec.role(r) for r in self.spec.roles()]}

    def run(self, master: Master, observers, folder: Path, summary: dict) -> RunResult:
        try:
            return self.server.serve(master, self.plant, observers)
        finally:
            summary["physics"] = {"autopilot": self.spec.autopilot, **self.server.stats.__dict__}
            if not self.kept:
                self.server.close()

    def close(self) -> None:
        if self.server is not None and not self.kept:
            self.server.close()


class FleetDriver:
    """A ``[fleet]`` of autopilot instances on fmulink's physics: the scenario's plant once per vehicle
    (:func:`bridge.fleet.spec.expand`), instance i's ``server_class`` on ``ports[i]``, one master, served
    by ``fleet_class(servers, names, log).serve``; the summary's ``"physics"`` has each vehicle's counters."""

    server_class: type
    fleet_class: type
    label: str  # how the summary's "transport" names it, with {host} and {ports}

    def __init__(self, spec: PhysicsSpec, ports: list[int], host: str = "127.0.0.1", log=None):
        self.spec, self.ports, self.host, self.log = spec, list(ports), host, log
        self.servers: list = []
        self.transport = self.label.format(host=host, ports=", ".join(map(str, self.ports)))

    def bind(self) -> None:
        """Listen on every instance's port (before the instances start)."""
        for port in self.ports:
            self.servers.append(self.server_class(replace(self.spec, port=port), self.host, self.log))

    def prepare(self, scenario):
        if not self.servers:
            self.bind()
        scenario = self.expanded = expand(scenario)
        self.names = [v.name for v in scenario.section("fleet").vehicles]
        return self.wait(scenario)

    def wait(self, scenario):
        """Wait for every instance; the scenario as the fleet runs it."""
        raise NotImplementedError

    def driven(self, scenario, plants) -> dict[str, list[str]]:
        return {n: list(self.spec.motors) for n in self.names}

    def reads(self, scenario, plants) -> dict[str, list[str]]:
        return {n: [self.spec.role(r) for r in self.spec.roles()] for n in self.names}

    def run(self, master: Master, observers, folder: Path, summary: dict) -> RunResult:
        try:
            return self.fleet_class(self.servers, self.names, self.log).serve(master, self.names, observers)
        finally:
            summary["physics"] = {"autopilot": self.spec.autopilot,
                                  "vehicles": {n: dict(s.stats.__dict__) for n, s in zip(self.names, self.servers)}}

    def close(self) -> None:
        for s in self.servers:
            s.close()
