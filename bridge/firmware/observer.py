"""A firmware flight's observer: a second MAVLink connection to the autopilot, one that no fault cuts.

The stack's link is what a flight test cuts, and the stack's tlog is that link's record: it holds what
reached the stack's socket, nothing that a faulty link dropped, and nothing once the stack has ended.
The observer's record depends on neither. It connects to another of the instance's
ports (ArduPilot SERIAL1, TCP 5762 + 10N; PX4's GCS link, UDP 18570 + N) and records all it hears
there in ``observer.tlog``, which expectations read with ``source = "observer"``
(:func:`bridge.link.flight_log.log_of`). It does not look like a ground station to the autopilot:
its heartbeats (system 250, MAV_TYPE_GENERIC, autopilot INVALID) are none of those that ArduPilot's
GCS failsafe (SYSID_MYGCS) or PX4's GCS and onboard-controller checks count, and it only asks for the
autopilot's SYSTEM_TIME at 50 Hz on its own link, which gives every frame of its log the vehicle's clock
(a frame is timed by the SYSTEM_TIME that follows it: never early).

It also stamps the firmware's own output (``firmware.log``, the process's stdout) line by line with the
latest vehicle time heard, into ``firmware.lines`` (``seconds<TAB>line``): expectations read those lines
with ``source = "firmware"``.

It runs in a process of its own (``python -m bridge.firmware.observer``; the flight's physics loop holds
the interpreter), owned by the flight (:mod:`base.owned`), and ends on SIGTERM, when the autopilot closes
its link, or when its owner ends.
"""

from __future__ import annotations

import argparse
import signal
import sys
import time
from pathlib import Path

from base.errors import FmulinkError, LinkClosed
from bridge.link.channel import Channel, Tlog
from bridge.link.flight_log import MAV
from bridge.link.transports import open_link

OBSERVER_SYSTEM, OBSERVER_COMPONENT = 250, 25  # MAV_COMP_ID_USER1: no GCS (255), no onboard computer
CLOCK_INTERVAL_US = 20_000  # SYSTEM_TIME at 50 Hz on the observer's link
HEARTBEAT_S = 1.0  # wall s between its heartbeats (the autopilot learns the link from them: PX4's UDP partner)


class Observer:
    """Records what the autopilot (MAVLink ``system``) says on ``url`` into ``tlog``, and stamps the new lines
    of ``firmware_log`` into ``lines`` with the vehicle's time."""

    def __init__(self, url: str, tlog: Path, system: int = 1, firmware_log: Path | None = None,
                 lines: Path | None = None, connect_timeout: float = 120.0, log_from: int = 0):
        self.system = system
        self.channel = Channel(open_link(url, connect_timeout), OBSERVER_SYSTEM, OBSERVER_COMPONENT, tlog=Tlog(tlog))
        self.mav = self.channel.mav
        self.firmware_log, self.lines = firmware_log, lines
        self._read = log_from  # bytes of firmware_log stamped so far (or the earlier flights': a kept firmware's)
        self._lines = lines.open("w") if lines is not None else None
        self.clock_s = 0.0  # the vehicle's latest time heard (time_boot_ms)
        self.asked = False  # the autopilot acknowledged the SYSTEM_TIME interval
        self.stopped = False

    def run(self) -> None:
        next_beat = 0.0
        try:
            while not self.stopped:
                now = time.monotonic()
                if now >= next_beat:
                    self._beat()
                    next_beat = now + HEARTBEAT_S
                for m in self.channel.recv(0.05):
                    self._heard(m)
                self._stamp_lines()
                self.channel.tlog.flush()
        except LinkClosed:
            pass  # the autopilot ended
        finally:
            self._stamp_lines()
            self.close()

    def _beat(self) -> None:
        self.channel.send(self.mav.heartbeat_encode(MAV.MAV_TYPE_GENERIC, MAV.MAV_AUTOPILOT_INVALID, 0, 0,
                                                    MAV.MAV_STATE_ACTIVE))
        if not self.asked:
            self.channel.send(self.mav.command_long_encode(
                self.system, 1, MAV.MAV_CMD_SET_MESSAGE_INTERVAL, 0, MAV.MAVLINK_MSG_ID_SYSTEM_TIME,
                CLOCK_INTERVAL_US, 0, 0, 0, 0, 0))

    def _heard(self, m) -> None:
        if m.get_srcSystem() != self.system:
            return
        ms = getattr(m, "time_boot_ms", None)
        if ms is not None:
            self.clock_s = max(self.clock_s, ms / 1e3)
        elif (m.get_type() == "COMMAND_ACK" and m.command == MAV.MAV_CMD_SET_MESSAGE_INTERVAL
              and m.result == MAV.MAV_RESULT_ACCEPTED):
            self.asked = True

    def _stamp_lines(self) -> None:
        """The firmware's complete new output lines, each after the vehicle time it was read at."""
        if self._lines is None or self.firmware_log is None:
            return
        try:
            with self.firmware_log.open("rb") as f:
                f.seek(self._read)
                data = f.read()
        except OSError:
            return
        end = data.rfind(b"\n")
        if end < 0:
            return
        self._read += end + 1
        for line in data[:end].decode("utf-8", "replace").splitlines():
            if line.strip():
                self._lines.write(f"{self.clock_s:.3f}\t{line.rstrip()}\n")
        self._lines.flush()

    def close(self) -> None:
        self.channel.close()
        if self._lines is not None:
            self._lines.close()
            self._lines = None


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bridge.firmware.observer", description=__doc__.split("\n")[0])
    ap.add_argument("--link", required=True, help="the autopilot's observer port (tcpout://..., udpout://...)")
    ap.add_argument("--tlog", required=True, type=Path)
    ap.add_argument("--system", type=int, default=1, help="the autopilot's MAVLink system id")
    ap.add_argument("--firmware-log", type=Path, help="the firmware's output, stamped into --lines")
    ap.add_argument("--lines", type=Path)
    ap.add_argument("--firmware-log-from", type=int, default=0, help="the byte of --firmware-log to start at")
    ap.add_argument("--connect-timeout", type=float, default=120.0)
    a = ap.parse_args(argv)
    try:
        observer = Observer(a.link, a.tlog, a.system, a.firmware_log, a.lines, a.connect_timeout,
                            a.firmware_log_from)
    except FmulinkError as e:
        print(f"observer: {e}", file=sys.stderr)
        return 1

    def stop(*_):
        observer.stopped = True

    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    observer.run()
    return 0


if __name__ == "__main__":
    from base.exits import lean_exit

    lean_exit()
    sys.exit(main())
