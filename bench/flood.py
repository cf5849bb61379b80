"""flood: 10^5 valid frames per second at a real-time vehicle for 10 s; it must keep its pace and answer.

``fmulink vehicle --scenario default --realtime`` (the uav, 50 ms steps) on UDP (its own process)
gets valid GCS HEARTBEATs from the bench's socket at 10^5 frames per second for 10 s, and in between,
ten times a second, a COMMAND_LONG (REQUEST_MESSAGE AUTOPILOT_VERSION) that it must acknowledge.
Figures: frames sent, frames the vehicle parsed, frames the kernel dropped at the vehicle's socket
(``/proc/net/udp``: the queue is the kernel's bounded buffer, fmulink keeps none of its own), the
step lateness and step-period jitter (p50, p99, max, ms) the vehicle measured on itself, the
heartbeats heard per 2 s window, the commands acknowledged out of those sent, and the vehicle's RSS
before and after.
"""

from __future__ import annotations

import json
import tempfile
import time
from pathlib import Path

from pymavlink.dialects.v20 import ardupilotmega as mav2

from bench._proc import free_port, rss_kb, served_vehicle, stop


def _udp_drops(port: int) -> int | None:
    """The kernel's drop counter of the UDP socket bound to 127.0.0.1:port (/proc/net/udp)."""
    try:
        for line in Path("/proc/net/udp").read_text().splitlines()[1:]:
            f = line.split()
            if f[1].endswith(f":{port:04X}"):
                return int(f[-1])
    except OSError:
        return None
    return None


def run(rate: int = 100_000, seconds: float = 10.0, folder: Path | None = None) -> dict:
    """The flood; the vehicle's run folder (reported as ``folder``) goes under ``folder`` (default: a new
    temporary one, kept for inspection)."""
    port = free_port()
    out = Path(tempfile.mkdtemp(prefix="fmulink-flood-", dir=folder))
    proc, sock = served_vehicle(["--scenario", "default", "--realtime", "--stop-time", "1000000", "--out", str(out)],
                                port)
    enc = mav2.MAVLink(None, 255, 190)
    rx = mav2.MAVLink(None, 255, 190)
    rx.robust_parsing = True
    beat = enc.heartbeat_encode(6, 8, 0, 0, 4, 3).pack(enc)
    heartbeats, acks = [], 0

    def drain():
        nonlocal acks
        while True:
            try:
                data = sock.recv(65536)
            except (BlockingIOError, ConnectionRefusedError):
                return
            for m in rx.parse_buffer(data) or []:
                if m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 1:
                    heartbeats.append(time.monotonic())
                elif m.get_type() == "COMMAND_ACK" and m.command == mav2.MAV_CMD_REQUEST_MESSAGE:
                    acks += 1

    try:
        deadline = time.monotonic() + 60
        while not heartbeats:
            if proc.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"the vehicle did not start: {proc.stderr.read().decode()[-400:]}")
            sock.send(beat)
            time.sleep(0.1)
            drain()
        time.sleep(2.0)  # settled
        drain()
        drops0 = _udp_drops(port) or 0
        rss0 = rss_kb(proc.pid)
        hb_from = len(heartbeats)
        acks0 = acks
        t0 = time.monotonic()
        sent, commands = 0, 0
        batch = max(1, rate // 1000)  # one batch per millisecond
        next_cmd = t0
        while (now := time.monotonic()) < t0 + seconds:
            due = int((now - t0) * rate)
            while sent < due:
                for _ in range(min(batch, due - sent)):
                    try:
                        sock.send(beat)
                    except BlockingIOError:
                        break
                    sent += 1
                else:
                    continue
                break
            if now >= next_cmd:
                cmd = enc.command_long_encode(1, 1, mav2.MAV_CMD_REQUEST_MESSAGE, 0, 148, 0, 0, 0, 0, 0, 0).pack(enc)
                try:
                    sock.send(cmd)
                    commands += 1
                except BlockingIOError:
                    pass
                next_cmd += 0.1
            drain()
        flood_s = time.monotonic() - t0
        time.sleep(1.0)
        drain()
        drops = (_udp_drops(port) or 0) - drops0
        rss1 = rss_kb(proc.pid)
        crashed = proc.poll() is not None
    finally:
        stop(proc)
        sock.close()
    summary = json.loads((out / "summary.json").read_text())
    mav = summary.get("mavlink", {})
    beats = [t for t in heartbeats[hb_from:] if t <= t0 + flood_s]
    windows = [sum(1 for t in beats if t0 + 2 * i <= t < t0 + 2 * (i + 1)) for i in range(int(flood_s // 2))]
    return {
        "bench": "flood", "rate": rate, "seconds": seconds, "frames": sent, "sent_per_s": round(sent / flood_s),
        "parsed": (mav.get("vehicle_link") or {}).get("received"), "kernel_drops": drops, "crashed": crashed,
        "pacing_ms": (mav.get("vehicle") or {}).get("pacing_ms"),
        "heartbeats_per_2s": {"min": min(windows) if windows else None, "max": max(windows) if windows else None,
                              "windows": len(windows)},
        "commands": {"sent": commands, "acknowledged": acks - acks0},
        "rss_kb": {"before": rss0, "after": rss1}, "folder": str(out),
    }


def table(r: dict) -> str:
    p = r["pacing_ms"] or {}
    return "\n".join([
        f"flood: {r['frames']} valid frames in {r['seconds']} s ({r['sent_per_s']}/s asked {r['rate']}/s) at a "
        f"real-time vehicle",
        f"  parsed by the vehicle {r['parsed']}, dropped by the kernel's bounded socket buffer {r['kernel_drops']}",
        f"  step lateness {p.get('lateness')} ms, step period jitter {p.get('period_jitter')} ms over {p.get('steps')} "
        "steps",
        f"  heartbeats per 2 s window {r['heartbeats_per_2s']}, commands acknowledged "
        f"{r['commands']['acknowledged']} / {r['commands']['sent']}",
        f"  RSS {r['rss_kb']['before']} -> {r['rss_kb']['after']} kB, crashed {r['crashed']}",
    ])
