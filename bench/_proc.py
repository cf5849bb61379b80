"""What the process-level benchmarks share: this checkout's fmulink in a child process, free ports on
127.0.0.1, a child's resident memory and open descriptors from /proc, and stopping a child."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent


def env() -> dict:
    """The environment a child needs to import this checkout's packages."""
    return dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))


def free_port(kind=socket.SOCK_DGRAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def rss_kb(pid: int) -> int:
    """The process's resident set (VmRSS), kB; 0 if it is gone."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except OSError:
        pass
    return 0


def open_fds(pid: int) -> int | None:
    try:
        return len(os.listdir(f"/proc/{pid}/fd"))
    except OSError:
        return None


def served_vehicle(args: list[str], port: int) -> tuple[subprocess.Popen, socket.socket]:
    """``fmulink vehicle ARGS --link udpin://127.0.0.1:PORT`` in its own process, and a non-blocking UDP
    socket connected to it (4 MB receive buffer) that a bench talks to it through."""
    proc = subprocess.Popen([sys.executable, "-m", "fmulink", "vehicle", *args, "--link", f"udpin://127.0.0.1:{port}"],
                            env=env(), cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
    sock.connect(("127.0.0.1", port))
    sock.setblocking(False)
    return proc, sock


def stop(proc: subprocess.Popen, timeout: float = 30) -> None:
    """SIGTERM ``proc`` if it still runs (it writes its run folder and exits), SIGKILL it after ``timeout`` s."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
    try:
        proc.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
