"""physics: frames per second of the autopilot physics backends stepping the quadrotor FMU.

Each backend runs as a user runs it (``fmulink physics --autopilot ardupilot|px4``, recording its run
folder) against a synthetic autopilot client in this process that does what the firmware does, in
lockstep: ArduPilot's servo packet -> one JSON reply; PX4's HIL_SENSOR (+ HIL_GPS, HIL_STATE_QUATERNION)
-> one HIL_ACTUATOR_CONTROLS. The anchor is a bare responder in its own process speaking the same
protocol with a constant state and no model (the protocol's floor: sockets, framing, the codec).
Rounds interleave backend and anchor; medians are kept.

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
                             "--stop-time", repr(seconds), "--out", str(out), "--json"], env=child_env(),
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, preexec_fn=_pin(cpu))


def _pin(cpu: int | None):
    return None if cpu is None else (lambda: os.sched_setaffinity(0, {cpu}))


def json_client(port: int, frames: int, warmup: int = 200) -> float:
    """ArduPilot's side: a servo packet, wait for the reply; frames per second after ``warmup``."""
    from bridge.physics.ardupilot import servo_packet

    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.settimeout(0.5)
    pkts = [servo_packet(1000, k, [1500] * 4) for k in range(frames)]
    k, t0 = 0, None
    deadline = time.monotonic() + 60
    while k < frames and time.monotonic() < deadline:
        s.sendto(pkts[k], ("127.0.0.1", port))
        try:
            s.recv(65536)
        except TimeoutError:
            continue  # not listening yet: ArduPilot resends too
        k += 1
        if k == warmup:
            t0 = time.perf_counter()
    s.close()
    return (frames - warmup) / (time.perf_counter() - t0)


def hil_client(port: int, frames: int, warmup: int = 200) -> float:
    """PX4's side: connect, HEARTBEAT, answer every HIL_SENSOR with HIL_ACTUATOR_CONTROLS."""
    from pymavlink.dialects.v20 import ardupilotmega as mavlink

    mav = mavlink.MAVLink(None, 1, 1)
    parser = mavlink.MAVLink(None, 1, 1)
    parser.robust_parsing = True
    deadline = time.monotonic() + 30
    while True:
        try:
            c = socket.create_connection(("127.0.0.1", port), timeout=1)
            break
        except OSError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.05)
    c.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    c.sendall(mav.heartbeat_encode(2, 12, 0, 0, 0).pack(mav))
    c.sendall(mav.command_long_encode(1, 51, 511, 0, 115, 5000, 0, 0, 0, 0, 0).pack(mav))  # as PX4 asks
    controls = mav.hil_actuator_controls_encode(0, [0.5] * 4 + [0.0] * 12, 129, 1).pack(mav)
    k, t0 = 0, None
    c.settimeout(10)
    while k < frames:
        data = c.recv(65536)
        if not data:
            break
        for m in parser.parse_buffer(data) or []:
            if m.get_type() == "HIL_SENSOR":
                c.sendall(controls)
                k += 1
                if k == warmup:
                    t0 = time.perf_counter()
    c.close()
    return (k - warmup) / (time.perf_counter() - t0)


def one_round(autopilot: str, frames: int, tmp: Path, cpus: tuple[int, int] | None = None) -> tuple[float, float]:
    """(ours, bare) frames per second; ``cpus``: (client's CPU, responder's CPU), None: unpinned."""
    kind = socket.SOCK_DGRAM if autopilot == "ardupilot" else socket.SOCK_STREAM
    client = json_client if autopilot == "ardupilot" else hil_client
    mask = os.sched_getaffinity(0) if cpus else None
    try:
        if cpus:
            os.sched_setaffinity(0, {cpus[0]})
        port = free_port(kind)
        bare = subprocess.Popen([sys.executable, "-c", BARE_JSON if autopilot == "ardupilot" else BARE_HIL, str(port),
                                 str(frames)], env=child_env(), preexec_fn=_pin(cpus and cpus[1]))
        time.sleep(0.3)
        fps_bare = client(port, frames)
        bare.wait(30)
        port = free_port(kind)
        # ArduPilot: the first packet is answered with the initial state, each later one is a step
        seconds = (frames - 1) * 0.001 if autopilot == "ardupilot" else frames * 0.004
        ours = _ours(autopilot, port, seconds, tmp / f"{autopilot}-run", cpus and cpus[1])
        fps_ours = client(port, frames)
        out, _ = ours.communicate(timeout=120)
    finally:
        if mask:
            os.sched_setaffinity(0, mask)
    summary = json.loads(out.strip().splitlines()[-1]) if out.strip() else {}
    if summary.get("status") != "ok":
        raise RuntimeError(f"bench physics: the {autopilot} run did not end ok: {summary.get('error', out[-300:])}")
    return fps_ours, fps_bare


PLACEMENTS = ("one_cpu", "two_cpus")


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
    """``steps`` frames per round, backend and placement (the first 200 not timed)."""
    where = placements()
    fps: dict = {p: {} for p in where}
    with tempfile.TemporaryDirectory() as d:
        for autopilot in ("ardupilot", "px4"):
            for place, cpus in where.items():
                rs = [one_round(autopilot, steps, Path(d), cpus) for _ in range(rounds)]
                fps[place][autopilot] = (statistics.median(r[0] for r in rs), statistics.median(r[1] for r in rs))
    head = next(iter(where))
    names = {"ardupilot": "ardupilot_json_vs_bare", "px4": "px4_hil_vs_bare"}
    ratios = {names[a]: v[0] / v[1] for a, v in fps[head].items()}
    return {"bench": "physics", "ratios": ratios, "targets": {k: ">= 0.8" for k in ratios}, "placement": head,
            "frames_per_s": {a: v[0] for a, v in fps[head].items()},
            "bare_frames_per_s": {a: v[1] for a, v in fps[head].items()},
            "other_placements": {p: {names[a]: {"ratio": v[0] / v[1], "frames_per_s": v[0], "bare_frames_per_s": v[1]}
                                     for a, v in f.items()} for p, f in fps.items() if p != head},
            "frames": steps, "rounds": rounds,
            "note": f"lockstep against a synthetic client in this process, both pinned as {head} "
                    f"(CPUs {where[head]}); ours records its run folder"}


def table(out: dict) -> str:
    lines = [f"{'backend (' + out['placement'] + ')':<28}{'frames/s':>12}{'bare frames/s':>16}{'ratio':>9}  target"]
    for (name, ratio), ap_ in zip(out["ratios"].items(), ("ardupilot", "px4")):
        lines.append(f"{name:<28}{out['frames_per_s'][ap_]:>12.0f}{out['bare_frames_per_s'][ap_]:>16.0f}"
                     f"{ratio:>9.3f}  >= 0.8 ({'met' if ratio >= 0.8 else 'NOT met'})")
    for place, rs in out["other_placements"].items():
        for name, r in rs.items():
            lines.append(f"{name + ' (' + place + ')':<28}{r['frames_per_s']:>12.0f}{r['bare_frames_per_s']:>16.0f}"
                         f"{r['ratio']:>9.3f}  information")
    return "\n".join(lines)
