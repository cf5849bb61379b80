"""fleet: uav fleets of N = 1, 10, 100 and 1000 vehicles over MAVLink in lockstep, the vehicles and their
stacks in two processes (``fmulink vehicle`` and ``fmulink stack`` of one ``[fleet]`` scenario, on 127.0.0.1:
shared UDP links, the vehicles told apart by system id: one link to 250 vehicles, the MAVLink system ids), each
vehicle flying its square.

Measured: simulated time over the wall-clock time of the vehicles' stepping (from the first step to the
stop time: the FMUs' loading and the stacks' handshake before it, PX4's offboard pre-stream among them, left
out) at the uav's 20 Hz step, and the cost per vehicle-step. Targets
(issue 24): ``rt_factor_100 >= 5``, ``rt_factor_1000 >= 1``, ``scaling_1000_vs_10 <= 1.25`` (the cost per
vehicle-step at N = 1000 over N = 10: linear growth, nothing per vehicle that could be batched).

With the firmware variables set, also N firmware instances on fmulink's physics on one master: three
ArduCopters (``flights/arducopter_formation``, FMULINK_ARDUCOPTER) and two PX4s (``flights/px4_formation``,
FMULINK_PX4), each flown once: simulated time over the wall-clock time of the physics' stepping (boot
included, at the scenario's ``[firmware] speedup``), reported beside the targets (there is none for them).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

from bench._proc import REPO
from bench._proc import env as child_env

SIZES = (1, 10, 100, 1000)
SIM_S = {1: 30.0, 10: 20.0, 100: 5.0, 1000: 2.0}  # simulated seconds per size (the large ones are slow)

SCENARIO = """
name = "bench_fleet"
[simulation]
stop_time = {stop}
step = 0.05
seed = 1
transport = "udp"
[plants.uav]
fmu = "uav"
[vehicle]
profile = "uav"
flavour = "px4"
[stack]
controller = "waypoints"
waypoints = [[6.0, 0.0], [6.0, 3.0], [0.0, 3.0], [0.0, 0.0]]
acceptance_radius = 0.4
altitude = 2.0
[fleet]
count = {n}
spacing = [0.0, 4.0]
link = "{link}"
[output]
record = ["uav.px", "uav.py"]
plot = ["px", "py"]
track = ["px", "py"]
"""


def _one(n: int, work: Path) -> dict:
    stop = SIM_S[n]
    scenario = work / f"fleet-{n}.toml"
    link = "shared"  # past 250 vehicles (system ids), the next link: ports port..port + N // 250
    scenario.write_text(SCENARIO.format(n=n, stop=stop, link=link))
    port = _free_run(-(-n // 250))
    stack_log = work / f"stack-{n}.log"
    with stack_log.open("w") as out:
        stack = subprocess.Popen([sys.executable, "-m", "fmulink", "stack", "--scenario", str(scenario), "--link",
                                  f"udpin://127.0.0.1:{port}", "--lockstep", "--json"], env=child_env(),
                                 stdout=out, stderr=subprocess.STDOUT, text=True)
    vehicle = subprocess.run([sys.executable, "-m", "fmulink", "vehicle", "--scenario", str(scenario), "--link",
                              f"udpout://127.0.0.1:{port}", "--lockstep", "--out", str(work / f"run-{n}"), "--json"],
                             env=child_env(), capture_output=True, text=True, timeout=7200)
    try:
        stack.wait(60)
    except subprocess.TimeoutExpired:
        stack.kill()
    s = json.loads(vehicle.stdout.strip().splitlines()[-1])
    if s.get("status") != "ok":
        raise RuntimeError(f"fleet of {n}: {s.get('error')}; the stack's log: "
                           + " | ".join(stack_log.read_text().splitlines()[-5:])[-1500:])
    loop = max(v["stepping_s"] for v in s["mavlink"]["vehicles"])  # from the first step: not the handshake
    steps = s["steps"]
    return {"vehicles": n, "link": link, "sim_s": s["sim_time_s"], "stepping_wall_s": round(loop, 3), "run_wall_s": s["wall_s"],
            "rt_factor": s["sim_time_s"] / loop, "us_per_vehicle_step": loop / (steps * n) * 1e6}


def _free_run(n: int) -> int:
    """The first of ``n`` consecutive free UDP ports on 127.0.0.1 (above the ephemeral range's usual start)."""
    import socket

    for base in range(20000, 60000 - n, n + 7):
        socks = []
        try:
            for p in range(base, base + n):
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                socks.append(s)
                s.bind(("127.0.0.1", p))
            return base
        except OSError:
            continue
        finally:
            for s in socks:
                s.close()
    raise RuntimeError(f"no {n} consecutive free UDP ports")


FIRMWARE = {"arducopter": ("FMULINK_ARDUCOPTER", "flights/arducopter_formation"),
            "px4": ("FMULINK_PX4", "flights/px4_formation")}


def _firmware_fleet(kind: str, work: Path) -> dict:
    """One formation flight of firmware instances (the scenario's [firmware] speedup): its stepping rate."""
    var, scenario = FIRMWARE[kind]
    out = work / f"firmware-{kind}"
    proc = subprocess.run([sys.executable, "-m", "fmulink", "run", scenario, "--out", str(out), "--json"], cwd=REPO,
                          env=child_env(), capture_output=True, text=True, timeout=1800)
    s = json.loads(proc.stdout.strip().splitlines()[-1])
    if s.get("status") != "ok":
        raise RuntimeError(f"{scenario}: {s.get('error')}")
    vehicles = s["physics"]["vehicles"]
    loop = max(v["loop_s"] for v in vehicles.values())
    return {"scenario": scenario, "instances": len(vehicles), "sim_s": s["sim_time_s"], "stepping_wall_s": round(loop, 3),
            "rt_factor": s["sim_time_s"] / loop, "speedup": s["firmware"]["vehicles"][next(iter(vehicles))]["speedup"],
            "landed": s["stack"].get("phase") == "landed"}


def run(rounds: int = 1, steps: int | None = None) -> dict:
    result = {"bench": "fleet", "sizes": {}, "ratios": {}, "targets": {}, "firmware": {}}
    with tempfile.TemporaryDirectory(prefix="fmulink-bench-fleet-") as d:
        for n in SIZES:
            result["sizes"][str(n)] = _one(n, Path(d))
        for kind, (var, _) in FIRMWARE.items():
            if os.environ.get(var):
                result["firmware"][kind] = _firmware_fleet(kind, Path(d))
            else:
                result["firmware"][kind] = {"skipped": f"{var} is not set: this part flies real firmware"}
    sz = result["sizes"]
    result["ratios"] = {"rt_factor_100": sz["100"]["rt_factor"], "rt_factor_1000": sz["1000"]["rt_factor"],
                        "scaling_1000_vs_10": sz["1000"]["us_per_vehicle_step"] / sz["10"]["us_per_vehicle_step"]}
    result["targets"] = {"rt_factor_100": ">= 5", "rt_factor_1000": ">= 1", "scaling_1000_vs_10": "<= 1.25"}
    return result


def table(r: dict) -> str:
    lines = ["fleet: uav vehicles flying squares in lockstep over UDP, vehicles and stacks in two processes (shared links, "
             "250 vehicles each)",
             f"  {'N':>5} {'sim s':>7} {'stepping s':>11} {'x real time':>12} {'us/vehicle-step':>16}"]
    for n, v in r["sizes"].items():
        lines.append(f"  {n:>5} {v['sim_s']:>7g} {v['stepping_wall_s']:>11.2f} {v['rt_factor']:>12.2f} "
                     f"{v['us_per_vehicle_step']:>16.0f}")
    for k, v in r["ratios"].items():
        lines.append(f"  {k:<22}{v:>8.3f}  target {r['targets'][k]}")
    for kind, v in r.get("firmware", {}).items():
        if "skipped" in v:
            lines.append(f"  firmware {kind}: skipped ({v['skipped']})")
        else:
            lines.append(f"  firmware {kind}: {v['instances']} instances on one master ({v['scenario']}, speedup "
                         f"{v['speedup']:g}): {v['sim_s']:g} sim s in {v['stepping_wall_s']:.1f} s, "
                         f"{v['rt_factor']:.2f}x real time{'' if v['landed'] else ', NOT all landed'}")
    return "\n".join(lines)
