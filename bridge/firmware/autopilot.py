"""The autopilot process fmulink owns: real ArduCopter or PX4 SITL firmware on a claimed instance,
started, watched and stopped by fmulink (:mod:`bridge.firmware.flight` flies it).

An instance is claimed with a lock file (``$TMPDIR/fmulink-instances``, held by an flock the kernel
drops if the process dies) and only when its ports are free, so runs in parallel on one machine
(campaign workers, test workers) never meet.

:class:`Autopilot` is the process: its own process group, stdout and stderr in ``firmware.log``,
its working directory (eeprom, logs, parameters) in the run folder, stopped with SIGTERM and then
SIGKILL on every exit path.
"""

from __future__ import annotations

import errno
import fcntl
import os
import socket
import subprocess
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

from base import owned
from base.errors import FmulinkError

from bridge.firmware.spec import LOG, LOG_TAIL, MAX_INSTANCES, MODELS, FirmwareSpec, Ports, ports


# ---- instances -----------------------------------------------------------------------------------


def _free(kind: str, port: int) -> bool:
    """Whether ``port`` can be bound as its user binds it: a TCP port with SO_REUSEADDR, as ArduPilot's SERIAL0
    listener and fmulink's own TCP servers are, so the TIME_WAIT an ended flight leaves on it (an autopilot
    killed while its client was connected) is no reason to pass over the instance."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM if kind == "tcp" else socket.SOCK_DGRAM) as s:
        if kind == "tcp":
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


@dataclass
class Instance:
    """A claimed instance number: its ports are this run's until :meth:`release`."""

    autopilot: str
    number: int
    ports: Ports
    fd: int | None

    def release(self) -> None:
        if self.fd is not None:
            os.close(self.fd)  # the flock goes with it
            self.fd = None


def lock_dir() -> Path:
    d = Path(tempfile.gettempdir()) / "fmulink-instances"
    d.mkdir(parents=True, exist_ok=True)
    return d


def claim_instance(autopilot: str, wanted: int | None = None) -> Instance:
    """The instance ``wanted``, or the first whose lock is free and whose ports nobody holds."""
    candidates = [wanted] if wanted is not None else range(MAX_INSTANCES)
    busy = []
    for n in candidates:
        fd = os.open(lock_dir() / f"{autopilot}-{n}.lock", os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as e:
            os.close(fd)
            if e.errno not in (errno.EWOULDBLOCK, errno.EAGAIN):
                raise
            busy.append(f"{n} (another fmulink run)")
            continue
        p = ports(autopilot, n)
        taken = [f"{k} {port}" for k, port in p.bound if not _free(k, port)]
        if taken:
            os.close(fd)
            busy.append(f"{n} ({', '.join(taken)} in use)")
            continue
        return Instance(autopilot, n, p, fd)
    raise FmulinkError(f"firmware.instance: no free {autopilot} instance: " + "; ".join(busy[:6])
                       + (f" (and {len(busy) - 6} more)" if len(busy) > 6 else ""))


# ---- the process ---------------------------------------------------------------------------------


def command(spec: FirmwareSpec, firmware: Path, instance: int, work: Path) -> tuple[list[str], dict[str, str]]:
    """The firmware's command line and extra environment for ``instance``, its working folder ``work``."""
    if spec.autopilot == "ardupilot":
        files = [str(f) for f in spec.parameter_files(firmware)]
        if spec.params:
            extra = work / "fmulink.parm"
            extra.write_text("".join(f"{k} {v!r}\n" for k, v in spec.params.items()))
            files.append(str(extra))
        return ([str(firmware), "--model", spec.model or MODELS["ardupilot"], "--speedup", f"{max(spec.speedup, 1.0):g}",
                 "--defaults", ",".join(files), "-I", str(instance), *spec.args], {})
    env = {"PX4_SIM_MODEL": spec.model or MODELS["px4"], **{f"PX4_PARAM_{k}": f"{v:g}" for k, v in spec.params.items()}}
    if spec.speedup > 0:
        env["PX4_SIM_SPEED_FACTOR"] = f"{spec.speedup:g}"
    return [str(firmware / "bin" / "px4"), "-i", str(instance), "-d", str(firmware / "etc"), *spec.args], env


class Autopilot:
    """The firmware process of one run: ``start`` it in ``folder`` (its output in ``firmware.log``, its
    working directory ``folder/firmware``), ``stop`` it, read its ``tail``."""

    def __init__(self, spec: FirmwareSpec, firmware: Path, instance: Instance, folder: Path, name: str = ""):
        self.spec, self.firmware, self.instance, self.name = spec, firmware, instance, name
        self.log_path = folder / (f"firmware-{name}.log" if name else LOG)  # a fleet's: one per vehicle
        self.work = folder / "firmware" / name if name else folder / "firmware"
        self.proc: subprocess.Popen | None = None
        self.stopped_by_us = False
        self.started_at = 0.0

    def start(self) -> None:
        self.work.mkdir(parents=True, exist_ok=True)
        cmd, env = command(self.spec, self.firmware, self.instance.number, self.work)
        (self.work / "command").write_text(" ".join(cmd) + "\n" + "".join(f"{k}={v}\n" for k, v in env.items()))
        with self.log_path.open("wb") as log:
            try:
                self.proc = owned.start(cmd, cwd=self.work, env=dict(os.environ, **env), stdout=log,
                                        stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
            except OSError as e:
                raise FmulinkError(f"firmware: cannot start {cmd[0]}: {e.strerror or e}") from None
        self.started_at = time.monotonic()

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def tail(self) -> str:
        try:
            text = self.log_path.read_text(errors="replace")
        except OSError:
            return ""
        return " | ".join(line.strip() for line in text[-LOG_TAIL:].splitlines() if line.strip())

    def said(self, text: str) -> bool:
        try:
            return text in self.log_path.read_text(errors="replace")
        except OSError:
            return False

    def how(self) -> str:
        """How the process ended: ``exit N`` or ``signal N``."""
        code = self.proc.returncode if self.proc is not None else None
        return f"signal {-code}" if code is not None and code < 0 else f"exit {code}"

    def died(self, when: str) -> FmulinkError:
        """The error for a firmware that ended by itself ``when`` (with the tail of its log)."""
        how = self.how()
        who = f"{self.name}'s {self.spec.autopilot} (instance {self.instance.number})" if self.name else self.spec.autopilot
        return FmulinkError(f"firmware: {who} ended by itself ({how}) {when}; the tail of "
                            f"{self.log_path}: {self.tail()}")

    def stop(self, timeout: float | None = None) -> None:
        """SIGTERM, then SIGKILL after ``timeout`` s (default: the table's ``stop_timeout``)."""
        if self.proc is not None:
            self.stopped_by_us = self.stopped_by_us or self.proc.poll() is None
            owned.stop(self.proc, self.spec.stop_timeout if timeout is None else timeout)
