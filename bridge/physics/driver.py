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

from pathlib import Path

from base.errors import FmulinkError, Interrupted
from cosim.master import Master, RunResult, Session

from .spec import PhysicsSpec


class AutopilotEnded(Exception):
    """Raised inside a serve loop when its autopilot has ended (a normal end, not a :class:`FmulinkError`)."""

    def __init__(self, reason: str):
        super().__init__(reason)
        self.reason = reason


def finished(session: Session, by: str, reason: str) -> RunResult:
    """The result of a serve loop that ended normally before its stop time (``by`` whom and why)."""
    session.sample()  # a step the peer was answered for and not yet recorded
    session.ended_by = {"by": by, "reason": reason, "time_s": session.t_ns / 1e9}
    return session.finish(True)


def serving(session: Session, error: BaseException) -> RunResult:
    """What a serve loop's ``except`` makes of ``error``: the result of a normal end (the autopilot
    ended, the user stopped the run), or raise the run's error with its partial result."""
    if isinstance(error, AutopilotEnded):
        return finished(session, "autopilot", error.reason)
    if isinstance(error, KeyboardInterrupt):
        return finished(session, "signal", "stopped by its user (Ctrl-C or SIGTERM)")
    raise ended(session, error)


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
            self.server.close()

    def close(self) -> None:
        if self.server is not None:
            self.server.close()

