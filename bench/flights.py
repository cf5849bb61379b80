"""flights: real firmware on fmulink's physics, against the firmware on its own physics and the protocol's floor.

Needs the firmware builds (FMULINK_ARDUCOPTER, FMULINK_PX4); without one its part is skipped, saying so
(without both, the JSON has ``"skipped"``). Measured side by side in one run, interleaved rounds, medians:

- ArduCopter SITL at ``--speedup 50``: its simulated seconds per wall-clock second (the advance of its own
  SYSTEM_TIME.time_boot_ms over a window, read by a MAVLink client on SERIAL0, which it needs before it
  steps) on fmulink's quadrotor physics (``fmulink physics``, compiled JSON loop, recording its run
  folder), on its own ``--model quad`` physics, and on a bare responder in C (``json_bare.c``: a constant
  state, no model: the JSON protocol's floor with this firmware). Ratios ``ap_fmulink_vs_bare`` (target
  >= 0.9) and ``ap_fmulink_vs_own_physics`` (reported; the goal is >= 0.8).
- PX4 SITL on fmulink's physics at speed 0 (as fast as PX4 answers, lockstep) against PX4's SIH at its
  speed factor ``SIH_SPEED`` (``px4_fmulink_vs_sih``, reported; goal >= 1.0).
- A campaign of 8 ArduCopter flights (``flights/arducopter_square``, 8 seeds) on 2 Dask workers against
  the same 8 flown one after another (``campaign_speedup``, target >= 1.6 on a 2-core machine).
"""

from __future__ import annotations

import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from bench._proc import REPO
from bench._proc import env as child_env

SPEEDUP = 50
SIH_SPEED = 20
WINDOW = 12.0  # wall s measured per round, after WARMUP
WARMUP = 4.0
FLIGHTS = 8


def _arducopter_rate(kind: str, work: Path) -> float:
    """ArduCopter's simulated s per wall s at --speedup SPEEDUP on ``kind`` physics (fmulink | own | bare)."""
    from pymavlink import mavutil

    from bridge.firmware.autopilot import Autopilot, claim_instance
    from bridge.firmware.spec import FirmwareSpec

    spec = FirmwareSpec(autopilot="ardupilot", speedup=SPEEDUP, model="quad" if kind == "own" else None)
    binary = spec.located()
    inst = claim_instance("ardupilot")
    work.mkdir(parents=True, exist_ok=True)
    physics = None
    fw = Autopilot(spec, binary, inst, work)
    try:
        port = inst.ports.physics
        if kind == "fmulink":
            physics = subprocess.Popen([sys.executable, "-m", "fmulink", "physics", "--autopilot", "ardupilot", "--port",
                                        str(port), "--stop-time", "100000", "--out", str(work / "run")], env=child_env(),
                                       stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
        elif kind == "bare":
            physics = subprocess.Popen([str(_bare()), str(port), "600"], stdout=subprocess.DEVNULL,
                                       stderr=subprocess.DEVNULL, start_new_session=True)
        time.sleep(1.0)
        fw.start()
        deadline = time.monotonic() + 60
        while not fw.said("Waiting for connection"):
            if time.monotonic() > deadline or not fw.alive():
                raise RuntimeError(f"ArduCopter ({kind}) did not start: {fw.tail()}")
            time.sleep(0.1)
        mav = mavutil.mavlink_connection(f"tcp:127.0.0.1:{inst.ports.mavlink}", source_system=255)
        mav.wait_heartbeat(timeout=30)
        mav.mav.command_long_send(1, 1, 511, 0, 2, 100_000, 0, 0, 0, 0, 0)  # SYSTEM_TIME at 10 Hz (its clock)
        try:
            return _sim_rate(mav, f"ArduCopter ({kind})", "SYSTEM_TIME")
        finally:
            mav.close()
    finally:
        _stop(fw, physics, inst)


def _stop(fw, physics, inst) -> None:
    """The firmware, its physics (if any) and its instance, given back."""
    from base import owned

    fw.stop()
    if physics is not None:
        owned.stop(physics, 10)
    inst.release()


def _sim_rate(mav, who: str, kind: str | None = None) -> float:
    """The autopilot's simulated s per wall s: its messages' ``time_boot_ms`` (of type ``kind``, else any)
    against the wall clock over the last WINDOW s of WARMUP + WINDOW."""
    samples = []
    t_end = time.monotonic() + WARMUP + WINDOW
    while time.monotonic() < t_end:
        m = mav.recv_match(type=kind, blocking=True, timeout=1.0)
        if m is not None and hasattr(m, "time_boot_ms") and time.monotonic() > t_end - WINDOW:
            samples.append((time.monotonic(), m.time_boot_ms / 1000.0))
    if len(samples) < 2:
        raise RuntimeError(f"no {kind or 'timed message'} from {who}")
    (w0, s0), (w1, s1) = samples[0], samples[-1]
    return (s1 - s0) / (w1 - w0)


def _bare() -> Path:
    out = Path(tempfile.gettempdir()) / "fmulink-bench-json_bare"
    src = Path(__file__).with_name("json_bare.c")
    if not out.is_file() or out.stat().st_mtime < src.stat().st_mtime:
        subprocess.run(["gcc", "-O2", "-o", str(out), str(src)], check=True)
    return out


def _px4_rate(kind: str, work: Path) -> float:
    """PX4's simulated s per wall s: on fmulink's physics at speed 0, or SIH at SIH_SPEED."""
    from pymavlink import mavutil

    from bridge.firmware.autopilot import Autopilot, claim_instance
    from bridge.firmware.spec import FirmwareSpec

    spec = FirmwareSpec(autopilot="px4", speedup=0.0 if kind == "fmulink" else SIH_SPEED,
                        model=None if kind == "fmulink" else "sihsim_quadx")
    build = spec.located()
    inst = claim_instance("px4")
    work.mkdir(parents=True, exist_ok=True)
    physics = None
    fw = Autopilot(spec, build, inst, work)
    try:
        mav = mavutil.mavlink_connection(f"udpin:127.0.0.1:{inst.ports.mavlink}", source_system=255)
        if kind == "fmulink":
            physics = subprocess.Popen([sys.executable, "-m", "fmulink", "physics", "--autopilot", "px4", "--port",
                                        str(inst.ports.physics), "--speed", "0", "--stop-time", "100000", "--out",
                                        str(work / "run")], env=child_env(), stdout=subprocess.DEVNULL,
                                       stderr=subprocess.DEVNULL, start_new_session=True)
            time.sleep(1.0)
        fw.start()
        if mav.wait_heartbeat(timeout=60) is None:  # PX4's first messages: it is stepping
            raise RuntimeError(f"PX4 ({kind}) sent nothing: {fw.tail()}")
        try:
            return _sim_rate(mav, f"PX4 ({kind})")
        finally:
            mav.close()
    finally:
        _stop(fw, physics, inst)


def _campaign(work: Path, workers: int | None) -> float:
    args = [sys.executable, "-m", "fmulink", "campaign", "flights/arducopter_square", "--seeds", str(FLIGHTS),
            "--out", str(work), "--json"] + (["--workers", str(workers)] if workers else [])
    t0 = time.perf_counter()
    proc = subprocess.run(args, env=child_env(), cwd=REPO, capture_output=True, text=True, timeout=3600)
    wall = time.perf_counter() - t0
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    if out["failed"]:
        raise RuntimeError(f"campaign: {out['failed']} flights failed: {proc.stderr[-500:]}")
    return wall


def run(rounds: int = 2, steps: int | None = None) -> dict:
    have_ap, have_px4 = bool(os.environ.get("FMULINK_ARDUCOPTER")), bool(os.environ.get("FMULINK_PX4"))
    result: dict = {"bench": "flights", "ratios": {}, "targets": {}, "rates": {}, "cpu": _cpu()}
    if not (have_ap or have_px4):
        result["skipped"] = "FMULINK_ARDUCOPTER and FMULINK_PX4 are not set: this benchmark flies real firmware"
        return result
    work = Path(tempfile.mkdtemp(prefix="fmulink-bench-flights-"))
    try:
        if have_ap:
            rates = {k: [] for k in ("fmulink", "own", "bare")}
            for r in range(rounds):
                for kind in rates:
                    rates[kind].append(_arducopter_rate(kind, work / f"ap-{kind}-{r}"))
            med = {k: statistics.median(v) for k, v in rates.items()}
            result["rates"]["arducopter"] = {"speedup": SPEEDUP, **{k: round(v, 2) for k, v in med.items()},
                                             "rounds": {k: [round(x, 2) for x in v] for k, v in rates.items()}}
            result["ratios"]["ap_fmulink_vs_bare"] = med["fmulink"] / med["bare"]
            result["ratios"]["ap_fmulink_vs_own_physics"] = med["fmulink"] / med["own"]
            result["targets"].update(ap_fmulink_vs_bare=">= 0.9", ap_fmulink_vs_own_physics="report (goal >= 0.8)")
            walls = {"sequential": _campaign(work / "c1", None), "two_workers": _campaign(work / "c2", 2)}
            result["campaign"] = {"flights": FLIGHTS, **{k: round(v, 1) for k, v in walls.items()}}
            result["ratios"]["campaign_speedup"] = walls["sequential"] / walls["two_workers"]
            result["targets"]["campaign_speedup"] = ">= 1.6"
        else:
            result["skipped_arducopter"] = "FMULINK_ARDUCOPTER is not set"
        if have_px4:
            rates = {k: [] for k in ("fmulink", "sih")}
            for r in range(rounds):
                for kind in rates:
                    rates[kind].append(_px4_rate(kind, work / f"px4-{kind}-{r}"))
            med = {k: statistics.median(v) for k, v in rates.items()}
            result["rates"]["px4"] = {"sih_speed_factor": SIH_SPEED, **{k: round(v, 2) for k, v in med.items()},
                                      "rounds": {k: [round(x, 2) for x in v] for k, v in rates.items()}}
            result["ratios"]["px4_fmulink_vs_sih"] = med["fmulink"] / med["sih"]
            result["targets"]["px4_fmulink_vs_sih"] = "report (goal >= 1.0)"
        else:
            result["skipped_px4"] = "FMULINK_PX4 is not set"
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return result


def _cpu() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return "unknown"


def table(r: dict) -> str:
    if r.get("skipped"):
        return f"flights: skipped: {r['skipped']}"
    lines = [f"flights on {r['cpu']} (simulated s per wall-clock s, medians of interleaved rounds)"]
    if "arducopter" in r["rates"]:
        a = r["rates"]["arducopter"]
        lines.append(f"  ArduCopter --speedup {a['speedup']}: fmulink physics {a['fmulink']:.1f}x, own --model quad "
                     f"{a['own']:.1f}x, bare C responder {a['bare']:.1f}x")
        c = r["campaign"]
        lines.append(f"  campaign of {c['flights']} flights: one after another {c['sequential']:.1f} s, on 2 workers "
                     f"{c['two_workers']:.1f} s")
    if "px4" in r["rates"]:
        p = r["rates"]["px4"]
        lines.append(f"  PX4: fmulink physics at speed 0 {p['fmulink']:.1f}x, SIH at speed factor "
                     f"{p['sih_speed_factor']} {p['sih']:.1f}x")
    for k in ("skipped_arducopter", "skipped_px4"):
        if r.get(k):
            lines.append(f"  skipped: {r[k]}")
    for k, v in r["ratios"].items():
        lines.append(f"  {k:<28}{v:>8.3f}  target {r['targets'][k]}")
    return "\n".join(lines)
