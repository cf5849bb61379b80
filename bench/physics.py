"""physics: frames per second of the autopilot physics backends stepping the quadrotor FMU.

Each backend runs as a user runs it (``fmulink physics --autopilot ardupilot|px4``, recording its run
folder) against a synthetic autopilot client in this process that does what the firmware does, in
lockstep: ArduPilot's servo packet -> one JSON reply; PX4's HIL_SENSOR (+ HIL_GPS, HIL_STATE_QUATERNION)
-> one HIL_ACTUATOR_CONTROLS. The anchor is a bare responder in its own process speaking the same
protocol with a constant state and no model (the protocol's floor: sockets, framing, the codec).
Both run at once and the client alternates bursts between them, so each burst of ours is measured
beside one of the anchor's; the median of the pairs' ratios is kept.

Placement: a lockstep pair's frame rate is mostly how fast the kernel hands each packet to the other
process, and on a small shared machine that depends on where the scheduler puts the two processes
(on this 2-core VM the bare responder's round trip moved between 9 and 120 us from one run to the
next, while ours, busier, was kept apart from the client). So the client and the responder (bare or
ours) are pinned to one CPU (``one_cpu``): every frame is then a strict hand-off, and the ratio
compares what each side costs. ``two_cpus`` pins them to two CPUs (the physics beside the firmware,
the hand-off a cross-CPU wake-up), reported as information.

Ratios: ``ardupilot_json_vs_bare`` and ``px4_hil_vs_bare`` (frames per second over the bare
responder's, one CPU; targets >= 0.8 each).
"""

from __future__ import annotations

import json
import os
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from bench._proc import free_port
from bench._proc import env as child_env

BARE_JSON = r"""
import socket, sys
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM); s.bind(("127.0.0.1", int(sys.argv[1])))
reply = b'\n{"timestamp":0.0,"imu":{"gyro":[0.0,0.0,0.0],"accel_body":[0.0,0.0,-9.80665]},"position":[0.0,0.0,0.0],"velocity":[0.0,0.0,0.0],"quaternion":[1.0,0.0,0.0,0.0]}\n'
for _ in range(int(sys.argv[2])):
    data, addr = s.recvfrom(65536)
    s.sendto(reply, addr)
"""

BARE_HIL = r"""
import socket, sys
from pymavlink.dialects.v20 import ardupilotmega as mavlink
srv = socket.socket(); srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
srv.bind(("127.0.0.1", int(sys.argv[1]))); srv.listen(1)
conn, _ = srv.accept(); conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
mav = mavlink.MAVLink(None, 1, 51)
parser = mavlink.MAVLink(None, 1, 51); parser.robust_parsing = True
while not any(m.get_type() == "HEARTBEAT" for m in parser.parse_buffer(conn.recv(65536)) or []):
    pass
for k in range(int(sys.argv[2])):
    conn.sendall(mav.hil_sensor_encode(4000 * (k + 1), 0, 0, -9.8, 0, 0, 0, 0.2, 0, 0.4, 955.0, 0, 500.0, 12.0,
                                       0x1FFF, 0).pack(mav))
    while not any(m.get_type() == "HIL_ACTUATOR_CONTROLS" for m in parser.parse_buffer(conn.recv(65536)) or []):
        pass
"""


def _ours(autopilot: str, port: int, seconds: float, out: Path, cpu: int | None) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "fmulink", "physics", "--autopilot", autopilot, "--port", str(port),
                             "--stop-time", repr(seconds), "--speed", "0", "--out", str(out), "--json"], env=child_env(),
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, preexec_fn=_pin(cpu))


def _pin(cpu: int | None):
    return None if cpu is None else (lambda: os.sched_setaffinity(0, {cpu}))


class JsonClient:
    """ArduPilot's side of one responder: a servo packet, wait for the reply (frame counts go on)."""

    def __init__(self, port: int):
        from bridge.physics.ardupilot import servo_packet

        self.packet, self.addr, self.k = servo_packet, ("127.0.0.1", port), 0
        self.s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.s.settimeout(0.5)

    def burst(self, frames: int) -> float:
        """``frames`` frames in lockstep: frames per second."""
        pkts = [self.packet(1000, self.k + i, [1500] * 4) for i in range(frames)]
        i, t0, deadline = 0, time.perf_counter(), time.monotonic() + 60
        while i < frames:
            self.s.sendto(pkts[i], self.addr)
            try:
                self.s.recv(65536)
            except TimeoutError:
                if time.monotonic() > deadline:
                    raise RuntimeError(f"bench physics: no reply from 127.0.0.1:{self.addr[1]}") from None
                continue  # not listening yet: ArduPilot resends too
            i += 1
        self.k += frames
        return frames / (time.perf_counter() - t0)

    def close(self) -> None:
        self.s.close()


class HilClient:
    """PX4's side of one responder: connect, HEARTBEAT, answer each HIL_SENSOR with HIL_ACTUATOR_CONTROLS."""

    def __init__(self, port: int):
        from pymavlink.dialects.v20 import ardupilotmega as mavlink

        mav = mavlink.MAVLink(None, 1, 1)
        self.parser = mavlink.MAVLink(None, 1, 1)
        self.parser.robust_parsing = True
        deadline = time.monotonic() + 30
        while True:
            try:
                self.c = socket.create_connection(("127.0.0.1", port), timeout=1)
                break
            except OSError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.05)
        self.c.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.c.sendall(mav.heartbeat_encode(2, 12, 0, 0, 0).pack(mav))
        self.c.sendall(mav.command_long_encode(1, 51, 511, 0, 115, 5000, 0, 0, 0, 0, 0).pack(mav))  # as PX4 asks
        self.controls = mav.hil_actuator_controls_encode(0, [0.5] * 4 + [0.0] * 12, 129, 1).pack(mav)
        self.c.settimeout(10)

    def burst(self, frames: int) -> float:
        k, t0 = 0, time.perf_counter()
        while k < frames:
            data = self.c.recv(65536)
            if not data:
                raise RuntimeError("bench physics: the responder closed the connection")
            for m in self.parser.parse_buffer(data) or []:
                if m.get_type() == "HIL_SENSOR":
                    self.c.sendall(self.controls)
                    k += 1
        return frames / (time.perf_counter() - t0)

    def close(self) -> None:
        self.c.close()


def paired(autopilot: str, bursts: int, frames: int, tmp: Path, cpus: tuple[int, int] | None = None) -> list:
    """Bare responder and ours both running; the client alternates ``bursts`` bursts of ``frames`` frames
    between them (after a warm-up): [(ours, bare) frames per second] per pair. ``cpus``: (client's CPU,
    responders' CPU), None: unpinned."""
    kind = socket.SOCK_DGRAM if autopilot == "ardupilot" else socket.SOCK_STREAM
    client = JsonClient if autopilot == "ardupilot" else HilClient
    warmup = 200
    total = warmup + bursts * frames
    mask = os.sched_getaffinity(0) if cpus else None
    procs, clients = [], []
    try:
        if cpus:
            os.sched_setaffinity(0, {cpus[0]})
        bare_port, ours_port = free_port(kind), free_port(kind)
        procs.append(subprocess.Popen([sys.executable, "-c", BARE_JSON if autopilot == "ardupilot" else BARE_HIL,
                                       str(bare_port), str(total + 1)], env=child_env(), preexec_fn=_pin(cpus and cpus[1])))
        # ArduPilot: the first packet is answered with the initial state, each later one is a step
        seconds = (total - 1) * 0.001 if autopilot == "ardupilot" else total * 0.004
        procs.append(_ours(autopilot, ours_port, seconds, tmp / f"{autopilot}-run", cpus and cpus[1]))
        time.sleep(0.3)
        bare, ours = client(bare_port), client(ours_port)
        clients += [bare, ours]
        bare.burst(warmup), ours.burst(warmup)
        pairs = [(ours.burst(frames), bare.burst(frames)) for _ in range(bursts)]
        ours.close()
        out, _ = procs[1].communicate(timeout=120)
    finally:
        for c in clients:
            c.close()
        for p in procs:
            if p.poll() is None:
                p.kill()
            p.wait()
        if mask:
            os.sched_setaffinity(0, mask)
    summary = json.loads(out.strip().splitlines()[-1]) if out.strip() else {}
    if summary.get("status") != "ok":
        raise RuntimeError(f"bench physics: the {autopilot} run did not end ok: {summary.get('error', out[-300:])}")
    return pairs


def placements() -> dict[str, tuple[int, int] | None]:
    """The CPU pairs this machine offers for each placement (Linux; elsewhere both run unpinned)."""
    cpus = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
    if not cpus:
        return {"unpinned": None}
    out = {"one_cpu": (cpus[-1], cpus[-1])}
    if len(cpus) > 1:
        out["two_cpus"] = (cpus[0], cpus[-1])
    return out


def run(rounds: int = 3, steps: int = 6000) -> dict:
    """``rounds`` x 4 paired bursts of ``steps`` / 4 frames per backend and placement; the ratio is the median
    of the pairs' ratios (each burst of ours beside one of the bare responder's, a fraction of a second
    apart, so the machine's drift cancels), frames per second the medians of each side."""
    where = placements()
    bursts, frames = 4 * rounds, max(100, steps // 4)
    res: dict = {p: {} for p in where}
    with tempfile.TemporaryDirectory() as d:
        for autopilot in ("ardupilot", "px4"):
            for place, cpus in where.items():
                pairs = paired(autopilot, bursts, frames, Path(d), cpus)
                res[place][autopilot] = (statistics.median(o / b for o, b in pairs),
                                         statistics.median(o for o, _ in pairs), statistics.median(b for _, b in pairs),
                                         (min(o / b for o, b in pairs), max(o / b for o, b in pairs)))
    head = next(iter(where))
    names = {"ardupilot": "ardupilot_json_vs_bare", "px4": "px4_hil_vs_bare"}

    def entry(v):
        return {"ratio": v[0], "frames_per_s": v[1], "bare_frames_per_s": v[2], "ratio_range": list(v[3])}

    return {"bench": "physics", "ratios": {names[a]: v[0] for a, v in res[head].items()},
            "targets": {names[a]: ">= 0.8" for a in res[head]}, "placement": head,
            "frames_per_s": {a: v[1] for a, v in res[head].items()},
            "bare_frames_per_s": {a: v[2] for a, v in res[head].items()},
            "ratio_range": {names[a]: list(v[3]) for a, v in res[head].items()},
            "other_placements": {p: {names[a]: entry(v) for a, v in f.items()} for p, f in res.items() if p != head},
            "bursts": bursts, "frames_per_burst": frames,
            "note": f"lockstep against a synthetic client in this process, both pinned as {head} "
                    f"(CPUs {where[head]}); bursts alternate between ours and the bare responder; "
                    f"ours records its run folder"}


def table(out: dict) -> str:
    lines = [f"{'backend (' + out['placement'] + ')':<34}{'frames/s':>10}{'bare frames/s':>15}{'ratio':>8}"
             f"{'pairs':>14}  target"]
    for (name, ratio), ap_ in zip(out["ratios"].items(), ("ardupilot", "px4")):
        lo, hi = out["ratio_range"][name]
        lines.append(f"{name:<34}{out['frames_per_s'][ap_]:>10.0f}{out['bare_frames_per_s'][ap_]:>15.0f}{ratio:>8.3f}"
                     f"{f'{lo:.2f}..{hi:.2f}':>14}  >= 0.8 ({'met' if ratio >= 0.8 else 'NOT met'})")
    for place, rs in out["other_placements"].items():
        for name, r in rs.items():
            lo, hi = r["ratio_range"]
            lines.append(f"{name + ' (' + place + ')':<34}{r['frames_per_s']:>10.0f}{r['bare_frames_per_s']:>15.0f}"
                         f"{r['ratio']:>8.3f}{f'{lo:.2f}..{hi:.2f}':>14}  information")
    return "\n".join(lines)
