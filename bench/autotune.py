"""`python -m bench autotune [--json]`: paper B's PSO over an autopilot's gains on its step flight, checked on
unseen wind (FMULINK_ARDUCOPTER and / or FMULINK_PX4 set; skipped without them).

`fmulink tune flights/arducopter_steps` of ArduCopter's position and rate gains (PSC_POSXY_P, PSC_VELXY_P,
ATC_RAT_RLL_P, ATC_RAT_PIT_P) and `fmulink tune flights/px4_steps` of PX4's (MPC_XY_P, MPC_XY_VEL_P_ACC,
MC_ROLLRATE_P, MC_PITCHRATE_P), 8 particles, 6 iterations, 2 training seeds, on 2 workers, objective
``path_error + altitude_error``; the tuned and the stock gains then fly 8 held-out seeds. Ratios (keys
of the JSON line's ``ratios``; PX4's with a ``px4_`` prefix):
- ``heldout_vs_stock``: the tuned gains' mean objective over the stock gains' on the held-out seeds
  (target <= 0.8), with ``heldout_failed`` the expectations the tuned gains failed there (target 0);
- ``flights_per_min``: flights flown per wall-clock minute, the first boot and the held-out ones included;
- ``wall_s``: the tune's wall time.

ArduCopter's tune is flown both ways, side by side in one run: each flight booting its firmware, and with
``--boot once`` (a worker's booted ArduCopter flies its next candidate, bridge.firmware.kept): its keys with a
``_boot_once`` suffix, and ``boot_once_speedup``, its flights per minute over the fresh boots'.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

from bench._proc import REPO, env
from bench.flights import _cpu

PARAMS = {"ardupilot": ("PSC_POSXY_P=0.5:2:log", "PSC_VELXY_P=0.5:6:log", "ATC_RAT_RLL_P=0.05:0.4:log",
                         "ATC_RAT_PIT_P=0.05:0.4:log"),
          "px4": ("MPC_XY_P=0.3:2:log", "MPC_XY_VEL_P_ACC=1.2:5:log", "MC_ROLLRATE_P=0.05:0.4:log",
                  "MC_PITCHRATE_P=0.05:0.4:log")}  # (inside the documented limits: parameters.xml, @Range)
FLIGHTS = {"ardupilot": "flights/arducopter_steps", "px4": "flights/px4_steps"}
VARIABLES = {"ardupilot": "FMULINK_ARDUCOPTER", "px4": "FMULINK_PX4"}
OBJECTIVE = "path_error + altitude_error"


def _tune(autopilot: str, boot: str = "each") -> dict:
    work = Path(tempfile.mkdtemp(prefix="fmulink-bench-autotune-"))
    try:
        args = [sys.executable, "-m", "fmulink", "tune", FLIGHTS[autopilot],
                *[a for p in PARAMS[autopilot] for a in ("--param", p)], "--method", "pso", "--swarm", "8",
                "--iterations", "6", "--seeds", "2", "--heldout", "8", "--workers", "2", "--objective", OBJECTIVE,
                "--boot", boot, "--out", str(work / "tune"), "--json"]
        proc = subprocess.run(args, env=env(), cwd=REPO, capture_output=True, text=True, timeout=6 * 3600)
        try:
            return json.loads(proc.stdout.strip().splitlines()[-1])
        except (IndexError, ValueError):
            raise RuntimeError(f"fmulink tune wrote no result (exit {proc.returncode}): {proc.stderr[-800:]}") from None
    finally:
        shutil.rmtree(work, ignore_errors=True)


def run(rounds: int = 1, steps: int | None = None) -> dict:
    result: dict = {"bench": "autotune", "cpu": _cpu(), "ratios": {}, "targets": {}, "tunes": {}}
    have = [a for a in ("ardupilot", "px4") if os.environ.get(VARIABLES[a])]
    if not have:
        result["skipped"] = "FMULINK_ARDUCOPTER and FMULINK_PX4 are not set: this benchmark tunes real firmware"
        return result
    for autopilot in have:
        for boot in ("each", "once") if autopilot == "ardupilot" else ("each",):
            out = _tune(autopilot, boot)
            held = out["heldout"]
            name = autopilot if boot == "each" else f"{autopilot} boot once"
            result["tunes"][name] = {"stock": out["stock"], "best": out["best"], "history": out["history"],
                                     "heldout": held, "flights": out["flights"], "penalised": len(out["penalised"])}
            pre = "" if autopilot == "ardupilot" else "px4_"
            post = "" if boot == "each" else "_boot_once"
            result["ratios"].update({
                f"{pre}heldout_vs_stock{post}": out.get("heldout_vs_stock"),
                f"{pre}heldout_failed{post}": float(len(held["tuned"]["failed"]) + len(held["tuned"]["errors"])),
                f"{pre}flights_per_min{post}": out["flights_per_min"], f"{pre}wall_s{post}": out["wall_s"]})
            result["targets"].update({f"{pre}heldout_vs_stock{post}": "<= 0.8", f"{pre}heldout_failed{post}": "0",
                                      f"{pre}flights_per_min{post}": "report", f"{pre}wall_s{post}": "report"})
        if "flights_per_min_boot_once" in result["ratios"] and autopilot == "ardupilot":
            result["ratios"]["boot_once_speedup"] = (result["ratios"]["flights_per_min_boot_once"]
                                                     / result["ratios"]["flights_per_min"])
            result["targets"]["boot_once_speedup"] = "report"
    return result


def table(r: dict) -> str:
    if r.get("skipped"):
        return f"autotune: skipped: {r['skipped']}"
    lines = []
    for autopilot, t in r["tunes"].items():
        lines.append(f"autotune of {autopilot} on {FLIGHTS[autopilot.split()[0]]} on {r['cpu']}: {OBJECTIVE}, 8 particles x 6 "
                     f"iterations x 2 seeds, 2 workers; {t['flights']} training flights ({t['penalised']} penalised)")
        for k, v in t["best"].items():
            lines.append(f"  {k:<18} stock {t['stock'][k]:<8.4g} tuned {v:.4g}")
        for who in ("stock", "tuned"):
            h = t["heldout"][who]
            lines.append(f"  held-out {who}: mean {h['mean']}, p95 {h['p95']}, failed {h['failed'] or 'none'}")
    for k, v in r["ratios"].items():
        lines.append(f"  {k:<24}{'n/a' if v is None else f'{v:10.3f}'}  target {r['targets'][k]}")
    return "\n".join(lines)
