"""`python -m bench autotune [--json]`: paper B's PSO over ArduCopter's gains on the step flight, checked on
unseen wind (FMULINK_ARDUCOPTER set; skipped without it).

`fmulink tune flights/arducopter_steps` of the position and rate gains (PSC_POSXY_P, PSC_VELXY_P,
ATC_RAT_RLL_P, ATC_RAT_PIT_P), 8 particles, 6 iterations, 2 training seeds, on 2 workers, objective
``path_error + altitude_error``; the tuned and the stock gains then fly 8 held-out seeds. Ratios (keys
of the JSON line's ``ratios``):
- ``heldout_vs_stock``: the tuned gains' mean objective over the stock gains' on the held-out seeds
  (target <= 0.8), with ``heldout_failed`` the expectations the tuned gains failed there (target 0);
- ``flights_per_min``: flights flown per wall-clock minute, the first boot and the held-out ones included;
- ``wall_s``: the tune's wall time.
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

PARAMS = ("PSC_POSXY_P=0.3:3:log", "PSC_VELXY_P=0.5:6:log", "ATC_RAT_RLL_P=0.05:0.4:log", "ATC_RAT_PIT_P=0.05:0.4:log")
OBJECTIVE = "path_error + altitude_error"


def run(rounds: int = 1, steps: int | None = None) -> dict:
    result: dict = {"bench": "autotune", "cpu": _cpu(), "ratios": {}, "targets": {}}
    if not os.environ.get("FMULINK_ARDUCOPTER"):
        result["skipped"] = "FMULINK_ARDUCOPTER is not set: this benchmark tunes real ArduCopter"
        return result
    work = Path(tempfile.mkdtemp(prefix="fmulink-bench-autotune-"))
    try:
        args = [sys.executable, "-m", "fmulink", "tune", "flights/arducopter_steps",
                *[a for p in PARAMS for a in ("--param", p)], "--method", "pso", "--swarm", "8", "--iterations", "6",
                "--seeds", "2", "--heldout", "8", "--workers", "2", "--objective", OBJECTIVE, "--out",
                str(work / "tune"), "--json"]
        proc = subprocess.run(args, env=env(), cwd=REPO, capture_output=True, text=True, timeout=6 * 3600)
        try:
            out = json.loads(proc.stdout.strip().splitlines()[-1])
        except (IndexError, ValueError):
            raise RuntimeError(f"fmulink tune wrote no result (exit {proc.returncode}): {proc.stderr[-800:]}") from None
    finally:
        shutil.rmtree(work, ignore_errors=True)
    held = out["heldout"]
    result.update(stock=out["stock"], best=out["best"], history=out["history"], heldout=held,
                  flights=out["flights"], penalised=len(out["penalised"]))
    result["ratios"] = {"heldout_vs_stock": out.get("heldout_vs_stock"),
                        "heldout_failed": float(len(held["tuned"]["failed"]) + len(held["tuned"]["errors"])),
                        "flights_per_min": out["flights_per_min"], "wall_s": out["wall_s"]}
    result["targets"] = {"heldout_vs_stock": "<= 0.8", "heldout_failed": "0", "flights_per_min": "report",
                         "wall_s": "report"}
    return result


def table(r: dict) -> str:
    if r.get("skipped"):
        return f"autotune: skipped: {r['skipped']}"
    lines = [f"autotune of ArduCopter on flights/arducopter_steps on {r['cpu']}: {OBJECTIVE}, 8 particles x 6 "
             f"iterations x 2 seeds, 2 workers; {r['flights']} training flights ({r['penalised']} penalised)"]
    for k, v in r["best"].items():
        lines.append(f"  {k:<16} stock {r['stock'][k]:<8.4g} tuned {v:.4g}")
    for who in ("stock", "tuned"):
        h = r["heldout"][who]
        lines.append(f"  held-out {who}: mean {h['mean']}, p95 {h['p95']}, failed {h['failed'] or 'none'}")
    for k, v in r["ratios"].items():
        lines.append(f"  {k:<20}{'n/a' if v is None else f'{v:10.3f}'}  target {r['targets'][k]}")
    return "\n".join(lines)
