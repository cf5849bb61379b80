"""A campaign's report (``fmulink campaign``): the runs' table, each metric's distribution, the worst
seeds with the one command that re-runs each, and JUnit XML with one testcase per run and expectation.

A metric is a number every run measures: each ``[[expect]]`` entry's measured value (by its name), the
simulated time and the wall-clock time of the run. Written into the campaign folder:

- ``report.json``: ``runs`` (seed, status, drawn values, failed expectations, metrics, folder),
  ``metrics`` (per metric: runs, mean, p50, p95, min, max and the seeds at min and max),
  ``worst`` (the failed seeds, most failures first, each with its ``command``);
- ``report.png``: per metric its histogram and its empirical CDF.
"""

from __future__ import annotations

import json
import math
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Callable, Mapping, Sequence

import numpy as np

from base.errors import RecordingError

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
        row["metrics"] = m = metrics_of(s) if s else {}
        for k, v in m.items():
            per_metric.setdefault(k, ([], []))
            per_metric[k][0].append(v)
            per_metric[k][1].append(r["seed"])
        table.append(row)
    metrics = {k: distribution(v, seeds) for k, (v, seeds) in per_metric.items()}
    bad = [row for row in table if row["status"] != "ok" or row["expectations_failed"]]
    bad.sort(key=lambda row: (row["status"] == "ok", -len(row["expectations_failed"]), row["seed"]))
    worst = [{"seed": row["seed"], "status": row["status"], "expectations_failed": row["expectations_failed"],
              **({"error": row["error"]} if row.get("error") else {}), "command": rerun(row["seed"])}
             for row in bad[:10]]
    return {"runs": table, "metrics": metrics, "worst": worst}


def write(report: dict, folder: Path, title: str) -> dict[str, str]:
    """``report.json`` and ``report.png`` into the campaign ``folder``; their paths."""
    folder = Path(folder)
    out = {"report": str(folder / "report.json")}
    try:
        folder.mkdir(parents=True, exist_ok=True)
        (folder / "report.json").write_text(json.dumps(report, indent=2) + "\n")
    except OSError as e:
        raise RecordingError(f"{folder / 'report.json'}: cannot write: {e.strerror}") from None
    values = {k: [row["metrics"][k] for row in report["runs"] if k in row["metrics"]] for k in report["metrics"]}
    if values:
        out["plot"] = str(_plot(values, folder / "report.png", title))
    return out


def _plot(values: Mapping[str, Sequence[float]], path: Path, title: str) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(values)
    fig, axes = plt.subplots(len(names), 2, figsize=(10, 2.4 * len(names)), squeeze=False)
    for (hist, cdf), name in zip(axes, names):
        x = np.sort(np.asarray(values[name], dtype=float))
        hist.hist(x, bins=min(20, max(5, len(x) // 2)), color="tab:blue", alpha=0.8)
        hist.set_title(name, fontsize=9, loc="left")
        hist.set_ylabel("runs")
        cdf.step(x, np.arange(1, len(x) + 1) / len(x), where="post", color="tab:orange")
        cdf.set_ylim(0, 1.02)
        cdf.set_ylabel("fraction of runs")
        cdf.grid(alpha=0.3)
    fig.suptitle(f"{title}: {max(len(v) for v in values.values())} runs", fontsize=11)
    fig.tight_layout()
    try:
        fig.savefig(path, dpi=90)
    except OSError as e:
        raise RecordingError(f"{path}: cannot write: {e.strerror}") from None
    finally:
        plt.close(fig)
    return path


def junit(runs: Sequence[Mapping], scenario: str, path: str | Path, rerun: Callable[[int], str]) -> Path:
    """JUnit XML: one testsuite per campaign, a testcase per run (``seed N``: its error, if it failed) and
    per run and expectation (``seed N: NAME``), classname ``fmulink.SCENARIO``."""
    cases, failures, errors = [], 0, 0
    for r in runs:
        s = r.get("summary") or {}
        classname = f"fmulink.{scenario}"
        case = ET.Element("testcase", classname=classname, name=f"seed {r['seed']}",
                          time=f"{float(s.get('wall_s') or 0.0):.3f}")
        if r["status"] != "ok":
            errors += 1
            msg = str(r.get("error") or "failed")
            ET.SubElement(case, "error", message=msg[:2000]).text = f"{msg}\nre-run: {rerun(r['seed'])}"
        cases.append(case)
        for e in s.get("expectations") or ():
            c = ET.Element("testcase", classname=classname, name=f"seed {r['seed']}: {e['name']}", time="0")
            if not e["passed"]:
                failures += 1
                msg = failure_message(e["bound"], e.get("measured"), e.get("time_s"))
                ET.SubElement(c, "failure", message=msg, type="expectation").text = f"{msg}\nre-run: {rerun(r['seed'])}"
            cases.append(c)
    suites = ET.Element("testsuites")
    suite = ET.SubElement(suites, "testsuite", name=f"fmulink.{scenario}.campaign", tests=str(len(cases)),
                          failures=str(failures), errors=str(errors), skipped="0")
    suite.extend(cases)
    return write_junit(suites, path)
