"""A suite of flight tests (``fmulink test PATH...``): scenarios whose expectations are their verdict, each
flown on its seeds (and again ``repeat`` times), every flight isolated and run through the campaign runner
(in this process, or on Dask workers), judged, and reported as one JUnit file (a testsuite per scenario)
and a table: passed, failed, errors, skipped (with the reason), wall time.

A flight passes when it ran to its end and every expectation held; it fails when one did not; it is an
error when the run failed (the firmware died, a peer went silent, a bad file); a scenario is skipped when
it cannot fly here (no firmware for it: the variable that names it is said). With ``repeat`` > 1 every
verdict that differs between the repeats of one seed is reported as flaky: in lockstep there must be none.
"""

from __future__ import annotations

import time
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

from base.errors import Interrupted

from cosim.campaigns.runner import campaign, run_seed
from cosim.campaigns.report import flight_cases
from cosim.verdicts.expect import write_junit


@dataclass
class Test:
    """One scenario of the suite: its name, the scenario (None when skipped) and why it is skipped."""

    name: str
    scenario: Any = None
    skipped: str | None = None
    flights: list[dict] = field(default_factory=list)  # one per seed and repeat, in order


def fly(tests: Sequence[Test], out_root: str, item: tuple[int, int, int], isolate: bool = True,
        execute: Callable | None = None) -> dict:
    """The flight ``item`` = (test index, seed, repeat): the summary of its run, in
    ``out_root/NAME/seed-S[-rR]`` (a failed run raises; its recording is kept)."""
    i, seed, repeat = item
    t = tests[i]
    root = Path(out_root) / t.name.replace("/", "-")
    if repeat:
        root = root / f"repeat-{repeat}"
    return run_seed(t.scenario, str(root), seed, isolate=isolate, execute=execute)


def run(tests: Sequence[Test], out: Path, seeds: int = 1, repeat: int = 1, workers: int | None = None,
        scheduler: str | None = None, isolate: Callable[[Any], bool] = lambda s: True,
        execute: Callable | None = None, progress: Callable[[int, int], None] | None = None) -> dict:
    """Fly every test not skipped on ``seeds`` seeds (its scenario's seed, + 1, ...) ``repeat`` times each;
    the suite's result (:func:`result`). Stopped by its user: the result of what finished, ``"complete":
    False`` (see :class:`cosim.campaigns.runner.Runner.map`)."""
    from functools import partial

    items = [(i, t.scenario.simulation.seed + k, r) for i, t in enumerate(tests) if t.skipped is None
             for k in range(seeds) for r in range(repeat)]
    t0 = time.perf_counter()
    groups: dict[bool, list] = {}
    for item in items:
        groups.setdefault(bool(isolate(tests[item[0]].scenario)), []).append(item)
    outcomes, stopped = [], None
    try:
        for iso, its in groups.items():  # (a firmware flight's FMU stays in its own process: no child for it)
            outcomes += campaign(partial(fly, list(tests), str(out.resolve()), isolate=iso, execute=execute), its,
                                 workers, scheduler, progress)
    except Interrupted as e:
        outcomes += getattr(e, "finished", [])
        stopped = e
    wall = time.perf_counter() - t0
    for o in outcomes:
        i, seed, r = o.item
        flight = {"seed": seed, "repeat": r, "status": "ok" if o.ok else "error", "error": o.error}
        if o.ok:
            s = o.value
            flight.update(folder=s.get("folder"), wall_s=s.get("wall_s"), sim_time_s=s.get("sim_time_s"),
                          expectations=s.get("expectations") or [])
            if s.get("events_not_reached"):
                flight["events_not_reached"] = s["events_not_reached"]
            flight["status"] = "failed" if s.get("expectations_failed") else "passed"
        tests[i].flights.append(flight)
    for t in tests:
        t.flights.sort(key=lambda f: (f["seed"], f["repeat"]))
    return result(tests, wall, stopped is None, [it for it in items if it not in {o.item for o in outcomes}])


def result(tests: Sequence[Test], wall_s: float, complete: bool = True, not_run: Sequence = ()) -> dict:
    """The suite's counts per scenario and in all, its flaky verdicts, and every flight."""
    rows = []
    for t in tests:
        counts = {k: sum(f["status"] == k for f in t.flights) for k in ("passed", "failed", "error")}
        rows.append({"name": t.name, "skipped": t.skipped, **counts,
                     "sim_time_s": sum(f.get("sim_time_s") or 0.0 for f in t.flights),
                     "wall_s": sum(f.get("wall_s") or 0.0 for f in t.flights), "flaky": flaky(t),
                     "flights": t.flights})
    total = {k: sum(r[k] for r in rows) for k in ("passed", "failed", "error")}
    total["skipped"] = sum(1 for r in rows if r["skipped"])
    return {"tests": rows, "totals": total, "flaky": [f for r in rows for f in r["flaky"]], "wall_s": wall_s,
            "sim_time_s": sum(r["sim_time_s"] for r in rows), "complete": complete,
            "not_run": [{"test": tests[i].name, "seed": s, "repeat": r} for i, s, r in not_run]}


def flaky(t: Test) -> list[dict]:
    """The verdicts of ``t`` that differ between the repeats of one seed (the flight's status, or an
    expectation's pass or fail)."""
    out = []
    by_seed: dict[int, list[dict]] = {}
    for f in t.flights:
        by_seed.setdefault(f["seed"], []).append(f)
    for seed, flights in sorted(by_seed.items()):
        if len(flights) < 2:
            continue
        statuses = {f["status"] for f in flights}
        if len(statuses) > 1:
            out.append({"test": t.name, "seed": seed, "verdict": "the flight", "seen": sorted(statuses)})
        verdicts: dict[str, set] = {}
        for f in flights:
            for e in f.get("expectations") or ():
                verdicts.setdefault(e["name"], set()).add(e["passed"])
        for name, seen in verdicts.items():
            if len(seen) > 1:
                out.append({"test": t.name, "seed": seed, "verdict": name, "seen": ["passed", "failed"]})
    return out


def table(res: dict) -> str:
    """The suite as a table for a terminal."""
    lines = [f"{'test':<36} {'passed':>6} {'failed':>6} {'errors':>6}  {'wall s':>7}  note"]
    for r in res["tests"]:
        note = f"skipped: {r['skipped']}" if r["skipped"] else (f"flaky: {len(r['flaky'])}" if r["flaky"] else "")
        lines.append(f"{r['name']:<36} {r['passed']:>6} {r['failed']:>6} {r['error']:>6}  {r['wall_s']:>7.1f}  {note}")
    t = res["totals"]
    lines.append(f"{'total':<36} {t['passed']:>6} {t['failed']:>6} {t['error']:>6}  {res['wall_s']:>7.1f}  "
                 f"{t['skipped']} skipped, {len(res['flaky'])} flaky verdicts, "
                 f"{res['sim_time_s']:.0f} s flown" + ("" if res["complete"] else ", INCOMPLETE (stopped)"))
    return "\n".join(lines)


def junit(res: dict, path: str | Path, rerun: Callable[[str, int], str]) -> Path:
    """One JUnit file: a testsuite per scenario; a testcase per flight (``seed S``: its error) and per flight
    and expectation (``seed S: NAME``), each failure with the command that re-flies it; a skipped scenario
    one skipped testcase with its reason."""
    suites = ET.Element("testsuites")
    for r in res["tests"]:
        cases, failures, errors = [], 0, 0
        classname = f"fmulink.{r['name'].replace('/', '.')}"
        if r["skipped"]:
            case = ET.Element("testcase", classname=classname, name="flight", time="0")
            ET.SubElement(case, "skipped", message=r["skipped"])
            cases.append(case)
        for f in r["flights"]:
            label = f"seed {f['seed']}" + (f" repeat {f['repeat']}" if f["repeat"] else "")
            c, fails, errs = flight_cases(classname, label, f.get("wall_s"),
                                          str(f["error"]) if f["status"] == "error" else None, f.get("expectations"),
                                          rerun(r["name"], f["seed"]), verb="re-fly", detail=True)
            cases += c
            failures += fails
            errors += errs
        suite = ET.SubElement(suites, "testsuite", name=classname, tests=str(len(cases)), failures=str(failures),
                              errors=str(errors), skipped=str(int(bool(r["skipped"]))),
                              time=f"{r['wall_s']:.3f}")
        suite.extend(cases)
    return write_junit(suites, path)


def pictures(res: dict, tests: Sequence[Test], out: Path) -> Path:
    """Each test's picture (``NAME/report.png``: its flights' paths on one map, each metric against each drawn
    value, cosim.campaigns.figures) and the suite's ``report.html`` (cosim.campaigns.page); the page's path."""
    import json

    from cosim.campaigns import figures, page, report

    by_name = {t.name: t for t in tests}
    shown = []
    for r in res["tests"]:
        entry = {k: r[k] for k in ("name", "skipped", "passed", "failed", "error", "wall_s")}
        entry["flights"] = r["flights"]
        t = by_name.get(r["name"])
        if not r["skipped"] and r["flights"] and t is not None and t.scenario is not None:
            runs = []
            for f in r["flights"]:
                s = None
                if f.get("folder"):
                    try:
                        s = json.loads((Path(f["folder"]) / "summary.json").read_text())
                    except (OSError, ValueError):
                        s = None
                runs.append({"seed": f["seed"], "status": "failed" if f["status"] == "error" else "ok",
                             "error": f.get("error"), "folder": f.get("folder"), "summary": s})
            rep = report.build(runs, lambda seed: "")
            stack = t.scenario.section("stack")
            folder = out / r["name"].replace("/", "-")
            folder.mkdir(parents=True, exist_ok=True)
            entry["picture"] = figures.draw(rep, folder / "report.png", r["name"], t.scenario.track,
                                            stack.planned_path() if stack is not None else None)
        shown.append(entry)
    t = res["totals"]
    title = (f"fmulink test: {len(res['tests'])} tests, {t['passed']} passed, {t['failed']} failed, {t['error']} "
             f"errors, {t['skipped']} skipped" + ("" if res["complete"] else " (INCOMPLETE: stopped)"))
    return page.write(title, out, shown)
