"""``fmulink test PATH...``: a suite of flight tests, each flight isolated, in parallel, one JUnit file."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from base.errors import ScenarioError

from fmulink.cli.common import campaign_args, check_counts, firmware_arg, junit_arg


def add(sub) -> None:
    """The commands of this family on ``sub`` (argparse subparsers)."""
    ts = sub.add_parser("test", help="fly a suite of flight tests (scenarios with [[expect]]): each flight isolated, "
                        "in parallel, one JUnit file, a table; exit 1 if one failed, 2 on errors")
    ts.add_argument("paths", nargs="+", metavar="PATH", help="scenario files, folders of them, or shipped names "
                    "(flight_tests, flight_tests/gps_loss, flights)")
    ts.add_argument("--seeds", type=int, default=1, help="flights per test, seeds SEED..SEED+N-1 from each "
                    "scenario's own (default 1)")
    ts.add_argument("--repeat", type=int, default=1, help="fly each seed R times and report every verdict that "
                    "differs between them as flaky (in lockstep there must be none)")
    ts.add_argument("--out", metavar="DIR", help="the suite's folder, a run folder per flight (default: "
                    "runs/test-TIMESTAMP)")
    ts.add_argument("--json", action="store_true", help="print the result as one JSON line last")
    junit_arg(ts)
    firmware_arg(ts)
    campaign_args(ts)
    ts.set_defaults(func=_cmd_test)


def collect(paths, firmware: str | None):
    """The suite's tests, by name, in the order given (a folder's in name order): each loaded, or skipped
    with the reason it cannot fly here."""
    from bridge import scenario as sc
    from cosim.campaigns.suite import Test
    from cosim.scenario import builtin_path

    import scenarios

    shipped = Path(scenarios.__file__).parent
    files: list[tuple[str, Path]] = []
    for p in paths:
        path = Path(p)
        if not path.exists() and (shipped / p).is_dir():
            path = shipped / p
        elif not path.exists() and builtin_path(p) is not None:
            path = builtin_path(p)
        if path.is_dir():
            found = sorted(path.rglob("*.toml"))
            if not found:
                raise ScenarioError(f"{p}: no scenario files (*.toml) in this folder")
            files += [(_name(f, shipped), f) for f in found]
        elif path.is_file():
            files.append((_name(path, shipped), path))
        else:
            raise ScenarioError(f"{p}: no such file or folder, and no shipped scenario is named so")
    tests, seen = [], set()
    for name, f in files:
        if name in seen:
            continue
        seen.add(name)
        scenario = sc.load(f)
        if not scenario.expect:
            tests.append(Test(name, skipped="no [[expect]] entries: a scenario, not a flight test"))
            continue
        fw = scenario.section("firmware")
        if fw is not None:
            try:
                fw.located(firmware)
            except ScenarioError as e:
                tests.append(Test(name, skipped=str(e).split(": ", 1)[-1]))
                continue
        tests.append(Test(name, scenario))
    return tests


def _name(path: Path, shipped: Path) -> str:
    path = path.resolve()
    try:
        return path.relative_to(shipped.resolve()).with_suffix("").as_posix()
    except ValueError:
        try:
            return path.relative_to(Path.cwd()).with_suffix("").as_posix()
        except ValueError:
            return path.with_suffix("").as_posix()


def _cmd_test(args) -> int:
    import shlex
    import time
    from functools import partial

    from bridge.sitl import execute
    from cosim.campaigns import suite

    check_counts(seeds=(args.seeds, 1), repeat=(args.repeat, 1), workers=(args.workers, 1))
    tests = collect(args.paths, args.firmware)
    out = Path(args.out) if args.out else Path("runs") / f"test-{time.strftime('%Y%m%d-%H%M%S')}"
    out.mkdir(parents=True, exist_ok=True)
    fly = partial(execute, firmware=args.firmware)
    # a firmware flight serves its plant in the compiled physics loop, in the flight's own process (the firmware,
    # the part that may crash, is a process of its own): its FMU is not put in a child process
    res = suite.run(tests, out, args.seeds, args.repeat, args.workers, args.scheduler,
                    isolate=lambda s: s.section("firmware") is None, execute=fly)

    def rerun(name: str, seed: int) -> str:
        extra = [f"--firmware {shlex.quote(args.firmware)}"] if args.firmware else []
        return " ".join(["fmulink run", shlex.quote(name), f"--seed {seed}", *extra])

    for r in res["tests"]:
        for f in r["flights"]:
            f["command"] = rerun(r["name"], f["seed"])
    (out / "suite.json").write_text(json.dumps(res, indent=1) + "\n")
    if args.junit:
        suite.junit(res, args.junit, rerun)
    html = suite.pictures(res, tests, out)
    print(suite.table(res))
    for fl in res["flaky"]:
        print(f"flaky: {fl['test']} seed {fl['seed']}: {fl['verdict']} was {' and '.join(fl['seen'])} over the repeats")
    for r in res["tests"]:
        for f in r["flights"]:
            if f["status"] != "passed":
                why = f["error"] or ", ".join(e["name"] for e in f["expectations"] if not e["passed"])
                print(f"{f['status'].upper()}: {r['name']} seed {f['seed']} ({why}): {f['command']}")
    print(f"suite:   {out / 'suite.json'}\npage:    {html}")
    if args.json:
        print(json.dumps({"status": "ok" if res["complete"] else "incomplete", "folder": str(out.resolve()),
                          **{k: v for k, v in res.items() if k != "tests"},
                          "tests": [{k: v for k, v in r.items() if k != "flights"} for r in res["tests"]]}))
    if not res["complete"]:
        done = sum(len(r["flights"]) for r in res["tests"])
        print(f"fmulink: interrupted after {done} flights; the suite's report of those: {out / 'suite.json'}",
              file=sys.stderr)
        return 130
    t = res["totals"]
    return 2 if t["error"] else 1 if t["failed"] else 0

