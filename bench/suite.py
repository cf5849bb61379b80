"""`python -m bench suite [--json]`: the shipped flight-test suite in one command, as a CI runs it.

With FMULINK_ARDUCOPTER and FMULINK_PX4 set (either or both): the shipped firmware suites
(``flight_tests/arducopter``, ``flight_tests/px4``) on 2 workers, flown ``--repeat 3``. Without them:
the flight tests against fmulink's own vehicle (``flight_tests/*.toml``), the same way.

Ratios (keys of the JSON line's ``ratios``):
- ``suite_speedup``: the simulated flight time of every flight over the suite's wall time (target >= 8 on
  2 cores: ArduPilot's autotest flies its tests in real time, one after another);
- ``flaky``: verdicts that differ between the repeats of one seed (target 0: every flight in lockstep);
- ``wall_s``: the suite's wall time (reported).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from bench._proc import REPO, env as child_env
from bench.flights import _cpu

REPEAT, WORKERS = 3, 2


def _paths() -> tuple[list[str], str]:
    ap, px4 = bool(os.environ.get("FMULINK_ARDUCOPTER")), bool(os.environ.get("FMULINK_PX4"))
    if ap or px4:
        return ([p for p, have in (("flight_tests/arducopter", ap), ("flight_tests/px4", px4)) if have],
                "firmware")
    shipped = REPO / "scenarios" / "flight_tests"
    return [str(p) for p in sorted(shipped.glob("*.toml"))], "fmulink's vehicle"


def run(rounds: int = 1, steps: int | None = None) -> dict:
    paths, kind = _paths()
    work = Path(tempfile.mkdtemp(prefix="fmulink-bench-suite-"))
    try:
        args = [sys.executable, "-m", "fmulink", "test", *paths, "--repeat", str(REPEAT), "--workers", str(WORKERS),
                "--out", str(work / "suite"), "--json"]
        t0 = time.perf_counter()
        proc = subprocess.run(args, env=child_env(), cwd=REPO, capture_output=True, text=True, timeout=4 * 3600)
        wall = time.perf_counter() - t0
        try:
            out = json.loads(proc.stdout.strip().splitlines()[-1])
        except (IndexError, ValueError):
            raise RuntimeError(f"fmulink test wrote no result (exit {proc.returncode}): {proc.stderr[-800:]}") from None
        res = json.loads((work / "suite" / "suite.json").read_text())
    finally:
        shutil.rmtree(work, ignore_errors=True)
    totals = res["totals"]
    status = lambda t: ("skipped" if t["skipped"] else "error" if t["error"] else "failed" if t["failed"]  # noqa: E731
                        else "passed")
    tests = [{"name": t["name"], "status": status(t), "sim_time_s": round(t.get("sim_time_s", 0.0), 1),
              "failed": sorted({e["name"] for f in t["flights"] for e in f.get("expectations") or ()
                                if not e["passed"]} | {f["error"] for f in t["flights"] if f.get("error")})}
             for t in res["tests"]]
    return {"bench": "suite", "cpu": _cpu(), "suite": kind, "paths": paths, "repeat": REPEAT, "workers": WORKERS,
            "exit": proc.returncode, "totals": totals, "tests": tests, "sim_time_s": round(res["sim_time_s"], 1),
            "ratios": {"suite_speedup": res["sim_time_s"] / wall, "flaky": float(len(res["flaky"])),
                       "wall_s": wall},
            "targets": {"suite_speedup": ">= 8", "flaky": "0", "wall_s": "report"},
            "flaky_verdicts": res["flaky"], "status": out.get("status")}


def table(r: dict) -> str:
    t = r["totals"]
    lines = [f"suite ({r['suite']}: {', '.join(Path(p).name if p.endswith('.toml') else p for p in r['paths'])}) "
             f"on {r['cpu']}, {r['workers']} workers, --repeat {r['repeat']}: "
             + ", ".join(f"{v} {k}" for k, v in t.items()) + f"; {r['sim_time_s']:.0f} s flown"]
    for test in r["tests"]:
        why = f"  ({'; '.join(test['failed'])})" if test["failed"] else ""
        lines.append(f"  {test['name']:<40} {test['status']:<8}{test['sim_time_s']:>8.1f} s flown{why}")
    for k, v in r["ratios"].items():
        lines.append(f"  {k:<28}{v:>10.3f}  target {r['targets'][k]}")
    return "\n".join(lines)
