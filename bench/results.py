"""Benchmark results kept as data: ``bench/results/NAME.json``, one record per saved run (``python -m bench
NAME --save``): the machine, the date, the commit, the options, the ratios with their targets, and the
whole result. :func:`report` prints the latest record of each benchmark as a Markdown table, each ratio
beside its target and whether it was met.
"""

from __future__ import annotations

import datetime
import json
import os
import platform
import re
import subprocess
from pathlib import Path

RESULTS = Path(__file__).resolve().parent / "results"
REPO = Path(__file__).resolve().parent.parent


def machine() -> dict:
    """What the figures were measured on: the CPU's model, the cores this process may use, Python, the OS."""
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:
        cores = os.cpu_count()
    return {"cpu": cpu, "cores": cores, "python": platform.python_version(), "os": platform.platform()}


def commit() -> str:
    """The checkout's commit (short), ``-dirty`` when it has uncommitted changes; ``unknown`` outside git."""
    try:
        head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=REPO, capture_output=True, text=True,
                              timeout=30).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=REPO,
                               capture_output=True, text=True, timeout=30).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return (head + ("-dirty" if dirty else "")) if head else "unknown"


def save(name: str, result: dict, options: dict | None = None) -> Path:
    """Append ``result`` of benchmark ``name`` to its results file; the file's path."""
    RESULTS.mkdir(exist_ok=True)
    path = RESULTS / f"{name}.json"
    records = json.loads(path.read_text()) if path.is_file() else []
    records.append({"bench": name, "date": datetime.datetime.now().astimezone().isoformat(timespec="seconds"),
                    "commit": commit(), "machine": machine(), "options": options or {},
                    "ratios": result.get("ratios", {}), "targets": result.get("targets", {}), "result": result})
    path.write_text(json.dumps(records, indent=1) + "\n")
    return path


def latest() -> list[dict]:
    """The latest saved record of each benchmark, by name; a figure the latest record lacks (a part of the
    benchmark that did not run there: no firmware of that kind) comes from the latest record that has it,
    as a record of its own, so each row keeps its own machine, date and commit."""
    out = []
    for path in sorted(RESULTS.glob("*.json")):
        records = json.loads(path.read_text())
        if not records:
            continue
        out.append(records[-1])
        have = set(records[-1].get("ratios") or {})
        for r in reversed(records[:-1]):
            older = {k: v for k, v in (r.get("ratios") or {}).items() if k not in have}
            if older:
                out.insert(len(out) - 1, dict(r, ratios=older, targets={k: (r.get("targets") or {}).get(k, "")
                                                                         for k in older}))
                have |= set(older)
    return out


def met(value, target) -> bool | None:
    """Whether ``value`` meets ``target`` ("<= 1.2", ">= 8", "< 2", "0", True), or None if it cannot say."""
    if isinstance(target, bool) or isinstance(value, bool):
        return value == target if isinstance(target, bool) else None
    if not isinstance(value, (int, float)):
        return None
    m = re.fullmatch(r"\s*(<=|>=|<|>|==)?\s*(-?[0-9.eE+-]+)\s*(.*)", str(target))
    if not m:
        return None
    op, bound = m.group(1) or "<=", float(m.group(2))  # a bare number is an upper bound (as the benches write them)
    return {"<=": value <= bound, ">=": value >= bound, "<": value < bound, ">": value > bound,
            "==": value == bound}[op]


# what a benchmark without ratios (a robustness one) is judged by: figures of its result
FIGURES = {"flood": {"crashed": False, "commands.acknowledged_all": True},
           "fuzz": {"crashes": "0", "bad_state_changes": "0"}}


def _figure(result: dict, key: str):
    """``key`` of ``result``, dotted into nested tables; ``commands.acknowledged_all`` is computed."""
    if key == "commands.acknowledged_all":
        c = result.get("commands") or {}
        return c.get("acknowledged") == c.get("sent") if c else None
    v = result
    for part in key.split("."):
        v = v.get(part) if isinstance(v, dict) else None
    return v


def _fmt(v) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def report(records: list[dict] | None = None) -> str:
    """The latest record of each benchmark as a Markdown table (one row per ratio)."""
    records = latest() if records is None else records
    rows = ["| benchmark | figure | measured | target | met | machine | date | commit |",
            "|---|---|---|---|---|---|---|---|"]
    for r in records:
        m = r["machine"]
        where = f"{m['cpu']}, {m['cores']} cores"
        figures = dict(r.get("ratios") or {})
        targets = dict(r.get("targets") or {})
        for key, target in FIGURES.get(r["bench"], {}).items():
            figures.setdefault(key, _figure(r["result"], key))
            targets.setdefault(key, target)
        for key, target in targets.items():  # a target on a figure outside the ratios
            if key not in figures and key in r["result"]:
                figures[key] = r["result"][key]
        if not figures:
            figures = {"(no ratios)": ""}
        for key, value in figures.items():
            target = targets.get(key, "")
            ok = met(value, target) if target != "" else None
            rows.append(f"| {r['bench']} | `{key}` | {_fmt(value)} | {target} | "
                        f"{'yes' if ok else 'no' if ok is False else ''} | {where} | {r['date'][:10]} | {r['commit']} |")
    return "\n".join(rows)
