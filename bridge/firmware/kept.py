"""Booted autopilots kept for the next flight (``[firmware] boot = "once"``): ArduCopter boots and aligns its EKF
in about 45 of a step flight's 92 simulated s, so a tune or a campaign that flies hundreds of flights keeps it.

A flight that ended as its mission did (landed, disarmed, the stack's status ok, the firmware running) hands
its autopilot here with what goes with it: the claimed instance, the physics server's socket (ArduPilot waits
on it for the reply to its last servo packet, its clock stopped), the parameters in effect and the vehicle
time it stopped at. The next flight of this process whose ``[firmware]`` table has the same
:meth:`FirmwareSpec.boot_key <bridge.firmware.spec.FirmwareSpec.boot_key>` takes it (:func:`take`): its stack
sets the parameters that differ over PARAM_SET before it arms (only the families the firmware reads while it
runs, :data:`~bridge.firmware.spec.LIVE`), its physics starts again from the plant's start (a new FMU
instance, the JSON timestamps from 0: ArduPilot's "physics reset", its own clock going on), and its times are
read relative to where the autopilot's clock was (``since_s``: the summary's ``firmware.since_s``).

One autopilot is kept per process (the latest); a flight that ends otherwise stops its autopilot (the next boots
afresh). Kept autopilots are fmulink's children like any (:mod:`base.owned`): stopped at this process's exit,
killed by the kernel with it.
"""

from __future__ import annotations

import atexit
import threading
from dataclasses import dataclass, field

STOP_S = 1.0  # s a kept autopilot has to end on SIGTERM (idle, waiting on its physics: ArduCopter ignores it)
_LOCK = threading.Lock()
_KEPT: dict[tuple, "Kept"] = {}


@dataclass
class Kept:
    """A booted autopilot between flights."""

    key: tuple  # FirmwareSpec.boot_key of the flights it flies
    autopilot: object  # bridge.firmware.autopilot.Autopilot, running
    instance: object  # its claimed Instance
    server: object  # the physics server (bridge.physics.ardupilot.ArduPilotJson) ArduPilot waits on
    params: dict = field(default_factory=dict)  # the live parameters in effect (as booted, then as set)
    since_s: float = 0.0  # the autopilot's clock where its next flight begins
    flights: int = 1  # flights it has flown


def take(key: tuple) -> Kept | None:
    """The kept autopilot for ``key`` (now this caller's), or None; one that died meanwhile is stopped."""
    with _LOCK:
        k = _KEPT.pop(key, None)
    if k is not None and not k.autopilot.alive():
        discard(k)
        return None
    return k


def keep(k: Kept) -> None:
    """Keep ``k`` for the next flight of its key; one kept before it is stopped (a process keeps one: a suite
    of flights of many kinds does not pile up idle firmware)."""
    with _LOCK:
        old = list(_KEPT.values())
        _KEPT.clear()
        _KEPT[k.key] = k
    for o in old:
        discard(o)


def discard(k: Kept) -> None:
    """Stop ``k``'s autopilot and let its socket and instance go."""
    try:
        k.autopilot.stop(STOP_S)
    finally:
        k.server.close()
        k.instance.release()


def stop_all() -> None:
    """Stop every kept autopilot (at exit; a test's or a tune's end)."""
    with _LOCK:
        kept = list(_KEPT.values())
        _KEPT.clear()
    for k in kept:
        discard(k)


atexit.register(stop_all)
