"""A campaign's report (``fmulink campaign``): the runs' table, each metric's distribution, the worst
seeds with the one command that re-runs each, and JUnit XML with one testcase per run and expectation.

A metric is a number every run measures: each ``[[expect]]`` entry's measured value (by its name), the
simulated time and the wall-clock time of the run. Written into the campaign folder:

- ``report.json``: ``runs`` (seed, status, drawn values, failed expectations, metrics, folder),
  ``metrics`` (per metric: runs, mean, p50, p95, min, max and the seeds at min and max),
  ``worst`` (the failed seeds, most failures first, each with its ``command``);
- ``report.png``: every flight's path on one map and each metric against each drawn value, with its
  bounds and units (:mod:`cosim.campaigns.figures`);
- ``report.html``: all of it on one self-contained page (:mod:`cosim.campaigns.page`).
"""

from __future__ import annotations

import json
import math
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Callable, Mapping, Sequence

import numpy as np

from base.errors import RecordingError

from cosim.campaigns import figures, page
from cosim.verdicts.expect import failure_message, write_junit

TIMES = ("sim_time_s", "wall_s")  # the metrics every run has beside its expectations


def _number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def metrics_of(summary: Mapping) -> dict[str, float]:
    """One run's metrics: its expectations' measured numbers, by name, and its times."""
    out = {e["name"]: float(e["measured"]) for e in summary.get("expectations") or () if _number(e.get("measured"))}
    out.update({k: float(summary[k]) for k in TIMES if _number(summary.get(k))})
    return out


def distribution(values: Sequence[float], seeds: Sequence[int]) -> dict:
    """mean, p50, p95, min, max of ``values`` and the seeds where the extremes are."""
    x = np.asarray(values, dtype=float)
    return {"runs": int(len(x)), "mean": float(x.mean()), "p50": float(np.percentile(x, 50)),
            "p95": float(np.percentile(x, 95)), "min": float(x.min()), "max": float(x.max()),
            "seed_at_min": int(seeds[int(x.argmin())]), "seed_at_max": int(seeds[int(x.argmax())])}


def build(runs: Sequence[Mapping], rerun: Callable[[int], str]) -> dict:
    """The report of ``runs`` (each: ``seed``, ``status``, optional ``summary``, ``error``); ``rerun(seed)``
    is the command that flies one seed again."""
    table, per_metric = [], {}
    for r in runs:
        s = r.get("summary") or {}
        row = {"seed": r["seed"], "status": r["status"], "folder": r.get("folder")}
        if s.get("drawn"):
            row["drawn"] = dict(s["drawn"])
        if r["status"] != "ok":
            row["error"] = r.get("error")
        failed = [e["name"] for e in s.get("expectations") or () if not e["passed"]]
        row["expectations_failed"] = failed
        row["expectations"] = list(s.get("expectations") or ())
        row["command"] = rerun(r["seed"])
        row["metrics"] = m = metrics_of(s) if s else {}
        for k, v in m.items():
            per_metric.setdefault(k, ([], []))
            per_metric[k][0].append(v)
            per_metric[k][1].append(r["seed"])
        table.append(row)
    metrics = {k: distribution(v, seeds) for k, (v, seeds) in per_metric.items()}
    units: dict[str, str] = {}
    for r in runs:  # each metric's bounds and unit, from its expectation; each drawn value's unit
        s = r.get("summary") or {}
        units.update({k: u for k, u in (s.get("units") or {}).items() if k in (s.get("drawn") or {})})
        for e in s.get("expectations") or ():
            m = metrics.get(e["name"])
            if m is not None and "unit" not in m and e.get("kind") in ("value", "landed", "crash"):
                m.update(min_bound=e.get("min"), max_bound=e.get("max"), unit=e.get("unit"))
    for k in TIMES:
        if k in metrics:
            metrics[k]["unit"] = "s"
    bad = [row for row in table if row["status"] != "ok" or row["expectations_failed"]]
    bad.sort(key=lambda row: (row["status"] == "ok", -len(row["expectations_failed"]), row["seed"]))
    worst = [{"seed": row["seed"], "status": row["status"], "expectations_failed": row["expectations_failed"],
              **({"error": row["error"]} if row.get("error") else {}), "command": rerun(row["seed"])}
             for row in bad[:10]]
    return {"runs": table, "metrics": metrics, "worst": worst, "units": units}


def write(report: dict, folder: Path, title: str, track: Sequence[str] | None = None,
          planned: Sequence | None = None) -> dict[str, str]:
    """``report.json``, ``report.png`` (:mod:`cosim.campaigns.figures`: the map of ``track``'s paths beside
    the ``planned`` one, each metric against each drawn value) and ``report.html`` (:mod:`cosim.campaigns.page`)
    into the campaign ``folder``; their paths."""
    folder = Path(folder)
    out = {"report": str(folder / "report.json")}
    try:
        folder.mkdir(parents=True, exist_ok=True)
        (folder / "report.json").write_text(json.dumps(report, indent=2) + "\n")
    except OSError as e:
        raise RecordingError(f"{folder / 'report.json'}: cannot write: {e.strerror}") from None
    png = figures.draw(report, folder / "report.png", title, track, planned)
    if png is not None:
        out["plot"] = str(png)
    out["html"] = str(page.write(f"{title}: campaign of {len(report['runs'])} flights", folder,
                                 [as_test(report, title, png)]))
    return out


def as_test(report: Mapping, name: str, picture: Path | None) -> dict:
    """A campaign's report as one test of the page (cosim.campaigns.page): each run a flight."""
    flights = [{"seed": r["seed"], "status": "error" if r["status"] != "ok" else
                "failed" if r["expectations_failed"] else "passed", "error": r.get("error"),
                "expectations": r.get("expectations") or [], "folder": r.get("folder"), "command": r.get("command")}
               for r in report["runs"]]
    counts = {k: sum(f["status"] == k for f in flights) for k in ("passed", "failed", "error")}
    wall = sum(r["metrics"].get("wall_s", 0.0) for r in report["runs"])
    return {"name": name, "skipped": None, **counts, "wall_s": wall, "picture": picture, "flights": flights}


def flight_cases(classname: str, label: str, wall_s, error: str | None, expectations, command: str,
                 verb: str = "re-run", detail: bool = False) -> tuple[list, int, int]:
    """One flight's JUnit testcases: ``label`` (its error, if it failed) and ``label: NAME`` per expectation (a
    failure with ``verb: command``; ``detail``: the verdict's detail in the message); with its failures and
    errors counted."""
    case = ET.Element("testcase", classname=classname, name=label, time=f"{float(wall_s or 0.0):.3f}")
    cases, failures, errors = [case], 0, 0
    if error is not None:
        errors += 1
        ET.SubElement(case, "error", message=error[:2000]).text = f"{error}\n{verb}: {command}"
    for e in expectations or ():
        c = ET.Element("testcase", classname=classname, name=f"{label}: {e['name']}", time="0")
        if not e["passed"]:
            failures += 1
            msg = failure_message(e["bound"], e.get("measured"), e.get("time_s"))
            if detail and e.get("detail"):
                msg += f" ({e['detail']})"
            ET.SubElement(c, "failure", message=msg, type="expectation").text = f"{msg}\n{verb}: {command}"
        cases.append(c)
    return cases, failures, errors


def junit(runs: Sequence[Mapping], scenario: str, path: str | Path, rerun: Callable[[int], str]) -> Path:
    """JUnit XML: one testsuite per campaign, a testcase per run (``seed N``: its error, if it failed) and
    per run and expectation (``seed N: NAME``), classname ``fmulink.SCENARIO``."""
    cases, failures, errors = [], 0, 0
    for r in runs:
        s = r.get("summary") or {}
        error = None if r["status"] == "ok" else str(r.get("error") or "failed")
        c, f, e = flight_cases(f"fmulink.{scenario}", f"seed {r['seed']}", s.get("wall_s"), error,
                               s.get("expectations"), rerun(r["seed"]))
        cases += c
        failures += f
        errors += e
    suites = ET.Element("testsuites")
    suite = ET.SubElement(suites, "testsuite", name=f"fmulink.{scenario}.campaign", tests=str(len(cases)),
                          failures=str(failures), errors=str(errors), skipped="0")
    suite.extend(cases)
    return write_junit(suites, path)
