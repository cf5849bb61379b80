"""soak: a long lockstep uav run over UDP, two processes, signed, on a faulty link; nothing may drift.

``fmulink vehicle --lockstep`` and ``fmulink stack --lockstep`` (the default scenario, stretched to
``--steps N`` steps, default 10^6) in two processes on 127.0.0.1, with ``--signing-key`` and
``--link-faults loss=0.1,dup=0.05,reorder=0.05,corrupt=0.01`` on both sides and a 2 ms re-request
delay. The reference is the same scenario in one process (``fmulink run --transport inproc``),
which the lockstep protocol promises to reproduce bit for bit.

Figures: steps, faults injected per side, re-requests, ``identical`` (the results' md5 against the
reference), ``rss_growth_mb`` (both processes, from the sample after the first fifth of the run to
the last), ``fd_growth`` (open descriptors, same samples), steps per second. Targets: identical,
RSS growth < 10 MB, no descriptor growth. (Samples are taken once a second; the warm-up sample is
the first one after a fifth of the results were on disk, the last one the last before 95 %.)
"""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from bench._proc import REPO, free_port, open_fds, rss_kb
from bench._proc import env as child_env

FAULTS = "loss=0.1,dup=0.05,reorder=0.05,corrupt=0.01"
STEP_S = 0.05  # the default scenario's step


def _proc_sample(pid: int) -> tuple[int, int] | None:
    rss, fds = rss_kb(pid), open_fds(pid)
    return (rss, fds) if rss and fds is not None else None


def _md5(path: Path) -> str:
    return hashlib.md5(path.read_bytes()).hexdigest()


def run(steps: int = 10**6, faults: str = FAULTS, folder: Path | None = None) -> dict:
    """The soak; its run folders (reported as ``folder``) go under ``folder`` (default: a new temporary one,
    kept for inspection)."""
    work = Path(tempfile.mkdtemp(prefix="fmulink-soak-", dir=folder))
    env = child_env()
    key = work / "key.hex"
    key.write_text(os.urandom(32).hex() + "\n")
    stop = f"{steps * STEP_S!r}"
    fm = [sys.executable, "-m", "fmulink"]
    t0 = time.monotonic()
    ref = subprocess.run(fm + ["run", "default", "--transport", "inproc", "--stop-time", stop, "--out",
                               str(work / "ref"), "--json"], env=env, cwd=REPO, capture_output=True, text=True)
    ref_s = time.monotonic() - t0
    if ref.returncode != 0:
        raise RuntimeError(f"the reference run failed: {ref.stderr.strip()[-300:]}")
    port = free_port()
    common = ["--scenario", "default", "--lockstep", "--signing-key", str(key), "--link-faults", faults]
    t0 = time.monotonic()
    stack = subprocess.Popen(fm + ["stack", "--link", f"udpin://127.0.0.1:{port}", *common, "--json"], env=env,
                             cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    vehicle = subprocess.Popen(fm + ["vehicle", "--link", f"udpout://127.0.0.1:{port}", *common, "--stop-time", stop,
                                     "--resend-timeout", "0.002", "--out", str(work / "soak"), "--json"],
                               env=env, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    samples: list[tuple[int, tuple, tuple]] = []  # (results.csv bytes, vehicle, stack)
    csv = work / "soak" / "results.csv"
    while vehicle.poll() is None:
        v, s = _proc_sample(vehicle.pid), _proc_sample(stack.pid)
        if v and s:
            samples.append((csv.stat().st_size if csv.exists() else 0, v, s))
        try:
            vehicle.wait(timeout=1.0)  # a sample a second, and no waiting once the vehicle has ended
        except subprocess.TimeoutExpired:
            pass
    wall = time.monotonic() - t0
    try:
        stack_out, stack_err = stack.communicate(timeout=30)
    except subprocess.TimeoutExpired:  # its goodbye heartbeat was lost on the faulty link
        stack.kill()
        stack_out, stack_err = stack.communicate()
    v_out, v_err = vehicle.communicate()
    summary = json.loads((work / "soak" / "summary.json").read_text())
    identical = (summary.get("status") == "ok"
                 and _md5(work / "soak" / "results.csv") == _md5(work / "ref" / "results.csv"))
    final = csv.stat().st_size if csv.exists() else 0  # warm: a fifth of the rows recorded
    warm = next((x for x in samples if x[0] >= final / 5), samples[0] if samples else None)
    # the last sample while the run was still going (the very last may catch the vehicle writing its
    # summary, one transient descriptor)
    last = next((x for x in reversed(samples) if x[0] <= 0.95 * final), samples[-1] if samples else None)
    if warm and last:
        rss_growth = (last[1][0] + last[2][0] - warm[1][0] - warm[2][0]) / 1024
        fd_growth = last[1][1] + last[2][1] - warm[1][1] - warm[2][1]
    else:
        rss_growth = fd_growth = None
    stack_json = {}
    for line in reversed(stack_out.strip().splitlines()):
        if line.startswith("{"):
            stack_json = json.loads(line)
            break
    mav = summary.get("mavlink", {})
    return {
        "bench": "soak", "steps": summary.get("steps"), "requested_steps": steps, "faults": faults,
        "identical": identical, "status": summary.get("status"), "error": summary.get("error"),
        "rss_growth_mb": None if rss_growth is None else round(rss_growth, 3), "fd_growth": fd_growth,
        "rss_mb": {"vehicle": [round(warm[1][0] / 1024, 1), round(last[1][0] / 1024, 1)],
                   "stack": [round(warm[2][0] / 1024, 1), round(last[2][0] / 1024, 1)]} if warm and last else None,
        "fds": {"vehicle": [warm[1][1], last[1][1]], "stack": [warm[2][1], last[2][1]]} if warm and last else None,
        "faults_injected": {"vehicle": mav.get("vehicle_faults"), "stack": stack_json.get("faults")},
        "re_requests": (mav.get("vehicle") or {}).get("resends"),
        "rejected": {"vehicle": mav.get("vehicle_link"), "stack": stack_json.get("link")},
        "steps_per_s": round(summary.get("steps", 0) / wall, 1) if wall else None, "wall_s": round(wall, 1),
        "reference_wall_s": round(ref_s, 1), "samples": len(samples),
        "targets": {"identical": True, "rss_growth_mb": "< 10", "fd_growth": "<= 0"},
        "folder": str(work),
    }


def table(r: dict) -> str:
    lines = [f"soak: {r['steps']} lockstep steps over UDP in two processes, signed, faults {r['faults']}",
             f"  identical to the in-process run: {r['identical']}  (status {r['status']}"
             + (f", error: {r['error']}" if r.get("error") else "") + ")",
             f"  steps/s {r['steps_per_s']} ({r['wall_s']} s), re-requests {r['re_requests']}",
             f"  faults injected: vehicle {r['faults_injected']['vehicle']}, stack {r['faults_injected']['stack']}",
             f"  RSS growth after warm-up {r['rss_growth_mb']} MB (target < 10): {r['rss_mb']}",
             f"  open descriptors growth {r['fd_growth']} (target 0): {r['fds']}"]
    return "\n".join(lines)
