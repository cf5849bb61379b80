"""loop: the two-link arm at 1 kHz in closed loop over MAVLink, in lockstep, on every transport.

The loop is ``scenarios/two_link_mavlink.toml``: the vehicle sends the measured joints in
DEBUG_FLOAT_ARRAY, the stack answers each frame with HIL_ACTUATOR_CONTROLS from its controller (a
joint PD today; the EKF and FL-SMC-fuzzy controller plug in with the estimator/controller issues).
Measured side by side, rounds interleaved, medians kept:

- ``inproc``: both sides in one thread over an in-memory byte pipe;
- ``loopback``: the same over the thread-safe ``loopback://`` link;
- ``udp1``: both sides in one process over UDP on 127.0.0.1;
- ``udp2``: ``fmulink vehicle --lockstep`` and ``fmulink stack --lockstep`` as two processes over UDP;
- anchor: a bare pymavlink request/response loop between two processes (``bench/_pymavlink_rt.py``,
  mavutil with blocking ``recv_match``), in round trips per second.

Steps per second are taken over the lockstep loop only (the vehicle's ``loop_s``), not start-up.
Ratios: ``udp1_vs_inproc`` (time per step, target <= 1.5) and ``udp2_vs_pymavlink_rt`` (our
steps/s over the anchor's round trips/s, target >= 1.5).
"""

from __future__ import annotations

import json
import socket
import statistics
import subprocess
import sys
import tempfile
import time

from bench._proc import REPO, free_port
from bench._proc import env as child_env

SCENARIO = REPO / "scenarios" / "two_link_mavlink.toml"


def in_process(transport: str, steps: int) -> float:
    from bridge import scenario as sc
    from cosim.run import build_master, checked_plants
    from bridge.sitl import plan, run

    s = sc.load(str(SCENARIO)).with_simulation(stop_ns=steps * 1_000_000)
    with checked_plants(s) as plants:
        name, _, inputs = plan(plants, s)
        master = build_master(s, plants, {name: inputs})
        out = run(master, name, s, transport, [])
        return steps / out.vehicle.stats.loop_s


def _wait_bound(port: int, proc: subprocess.Popen, timeout: float = 30.0) -> None:
    """Until something listens on UDP ``port`` (the other process is ready)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            try:
                s.bind(("127.0.0.1", port))
            except OSError:
                return
        if proc.poll() is not None:
            raise RuntimeError(f"the listening process exited: {proc.communicate()}")
        time.sleep(0.02)
    raise RuntimeError(f"nothing listened on {port} within {timeout} s")


def two_processes(steps: int) -> float:
    port = free_port()
    cli = [sys.executable, "-m", "fmulink"]
    stack = subprocess.Popen(cli + ["stack", "--scenario", str(SCENARIO), "--link", f"udpin://127.0.0.1:{port}",
                                    "--lockstep", "--json"], env=child_env(), stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True)
    try:
        _wait_bound(port, stack)
        with tempfile.TemporaryDirectory() as out:
            v = subprocess.run(cli + ["vehicle", "--scenario", str(SCENARIO), "--link", f"udpout://127.0.0.1:{port}",
                                      "--lockstep", "--stop-time", str(steps / 1000), "--out", out, "--json"],
                               env=child_env(), capture_output=True, text=True, timeout=300)
        if v.returncode != 0:
            raise RuntimeError(f"fmulink vehicle failed: {v.stderr.strip()}")
        summary = json.loads(v.stdout.strip().splitlines()[-1])
        return summary["steps"] / summary["mavlink"]["vehicle"]["loop_s"]
    finally:
        stack.wait(timeout=30) if stack.poll() is None else None


def pymavlink_anchor(n: int) -> float:
    port = free_port()
    script = str(REPO / "bench" / "_pymavlink_rt.py")
    server = subprocess.Popen([sys.executable, script, "serve", str(port), str(n + 50)], env=child_env())
    try:
        _wait_bound(port, server)
        out = subprocess.run([sys.executable, script, "ask", str(port), str(n)], env=child_env(), capture_output=True,
                             text=True, timeout=300)
        if out.returncode != 0:
            raise RuntimeError(f"the pymavlink anchor failed: {out.stderr.strip()}")
        return json.loads(out.stdout.strip().splitlines()[-1])["per_s"]
    finally:
        server.wait(timeout=30)


def run(rounds: int = 5, steps: int = 4000) -> dict:
    rounds = max(1, min(rounds, 5))  # each round starts five processes
    rates: dict[str, list[float]] = {k: [] for k in ("inproc", "loopback", "udp1", "udp2", "pymavlink_rt")}
    in_process("inproc", 200)  # warm up (FMU build, imports)
    for _ in range(rounds):
        rates["inproc"].append(in_process("inproc", steps))
        rates["udp1"].append(in_process("udp", steps))
        rates["pymavlink_rt"].append(pymavlink_anchor(steps))
        rates["udp2"].append(two_processes(steps))
        rates["loopback"].append(in_process("loopback", steps))
    med = {k: statistics.median(v) for k, v in rates.items()}
    return {
        "bench": "loop",
        "ratios": {"udp1_vs_inproc": med["inproc"] / med["udp1"], "udp2_vs_pymavlink_rt": med["udp2"] / med["pymavlink_rt"]},
        "targets": {"udp1_vs_inproc": "<= 1.5", "udp2_vs_pymavlink_rt": ">= 1.5"},
        "steps_per_s": med,
        "rounds": rounds, "steps": steps, "scenario": str(SCENARIO),
        "note": "pymavlink_rt is round trips per second of the anchor; the others are lockstep steps per second",
    }


def table(r: dict) -> str:
    labels = {"inproc": "inproc (one thread)", "loopback": "loopback:// (one thread)", "udp1": "UDP, one process",
              "udp2": "UDP, two processes", "pymavlink_rt": "pymavlink RT, 2 proc (anchor)"}
    lines = [f"loop: two_link 1 kHz lockstep, {r['steps']} steps x {r['rounds']} interleaved rounds (median)",
             f"  {'loop':<32}{'per s':>10}"]
    for k, label in labels.items():
        lines.append(f"  {label:<32}{r['steps_per_s'][k]:>10.0f}")
    for k, v in r["ratios"].items():
        lines.append(f"  {k:<32}{v:>10.3f}  target {r['targets'][k]}")
    return "\n".join(lines)
