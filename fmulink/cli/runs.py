"""``fmulink run``, ``fmulink check`` and ``fmulink export-ssp``: a scenario run into a run folder, judged again, or
written as an SSP system."""

from __future__ import annotations

import json
from pathlib import Path

from base.errors import ScenarioError
from cosim.master import STEPPINGS
from cosim.scenario import TRANSPORTS

from fmulink.cli.common import firmware_arg, finish, junit_arg, link_args, link_options, overrides, single


def add(sub) -> None:
    """The commands of this family on ``sub`` (argparse subparsers)."""
    run = sub.add_parser("run", help="run a co-simulation scenario (default: the embedded default scenario)")
    run.add_argument("scenario", nargs="?", help="scenario TOML file, the name of a shipped scenario, or an SSP "
                     "system (.ssp)")
    run.add_argument("--plant", metavar="FMU", help="swap the scenario's plant for this FMU (or built-in plant name); "
                     "without a scenario, simulate this FMU alone over its default experiment")
    run.add_argument("--interface", choices=("auto", "cs", "me"),
                     help="with --plant alone: the FMU's interface (default auto: co-simulation if it has one)")
    run.add_argument("--solver", choices=("cvode", "euler", "rk4"),
                     help="with --plant alone, model exchange: the solver (default cvode, as fmpy.simulate_fmu's)")
    run.add_argument("--isolate", action="store_true",
                     help="run each plant FMU in a child process: an FMU that crashes ends the run with an error, "
                     "the recording kept")
    run.add_argument("--run-timeout", type=float, metavar="S",
                     help="stop the run after S wall seconds (implies --isolate: a hung FMU is killed)")
    run.add_argument("--stepping", choices=STEPPINGS,
                     help="the master's loop: auto (default: compiled when the run allows it, else Python), compiled "
                     "(an error if it cannot), python")
    run.add_argument("--algorithm", choices=("jacobi", "gauss-seidel"),
                     help="the step order (docs/cosimulation.md): jacobi (default: every connection one step late) or "
                     "gauss-seidel (in the order of the connections)")
    run.add_argument("--loops", choices=("refuse", "iterate"),
                     help="algebraic loops: refuse, or iterate at each step with rollback (docs/cosimulation.md)")
    run.add_argument("--start-time", type=float, metavar="S", help="override the start time [s]")
    run.add_argument("--stop-time", type=float, metavar="S", help="override the stop time [s] (an FMU alone: its "
                     "grid picked for the times asked, as fmpy.simulate_fmu does)")
    run.add_argument("--step", type=float, metavar="S", help="override the base communication step [s]")
    run.add_argument("--seed", type=int, metavar="N", help="override the scenario seed")
    run.add_argument("--out", metavar="DIR", help="run folder (default: runs/NAME-TIMESTAMP)")
    run.add_argument("--json", action="store_true", help="print the summary as one JSON line last")
    run.add_argument("--no-plot", action="store_true", help="write no plot.png (a script's many runs; drawing one "
                     "takes about a second)")
    run.add_argument("--transport", choices=TRANSPORTS,
                     help="run the plant as a MAVLink vehicle and the scenario's stack over this transport (lockstep)")
    junit_arg(run)
    link_args(run)
    firmware_arg(run)

    run.set_defaults(func=_cmd_run)

    chk = sub.add_parser("check", help="evaluate a scenario's expectations ([[expect]]) on a finished run folder")
    chk.add_argument("run_dir", metavar="RUN_DIR", help="a run folder (results.csv, and mavlink.tlog if it has one)")
    chk.add_argument("scenario", nargs="?", help="the scenario whose expectations to check (default: the run's own "
                     "scenario.toml)")
    chk.add_argument("--json", action="store_true", help="print the result as one JSON line last")
    junit_arg(chk)

    chk.set_defaults(func=_cmd_check)

    ex = sub.add_parser("export-ssp", help="write a scenario's plants and connections as an SSP system (.ssp)")
    ex.add_argument("scenario", help="scenario TOML file or the name of a shipped scenario")
    ex.add_argument("out", metavar="OUT.ssp", help="the .ssp file to write")

    ex.set_defaults(func=_cmd_export_ssp)


def _cmd_run(args) -> int:
    from bridge import scenario as sc
    from bridge.sitl import execute
    from cosim import ssp

    alone = args.scenario is None and args.plant is not None
    if alone:
        scenario = single(args.plant, args.interface or "auto", args.solver, args.start_time, args.stop_time)
    elif args.scenario is not None and ssp.is_ssp(args.scenario):
        scenario = ssp.load(args.scenario)
        if args.plant is not None:
            scenario = scenario.replace_plant(args.plant, Path.cwd())
    else:
        scenario = sc.load(args.scenario) if args.scenario else sc.default()
        if args.plant is not None:
            scenario = scenario.replace_plant(args.plant, Path.cwd())
    scenario = overrides(scenario, args, times=not alone)
    options = link_options(args, scenario.simulation.seed)
    log = (lambda m: print(f"flight: {m}", flush=True)) if scenario.section("firmware") and not args.json else None
    outcome = execute(scenario, Path(args.out) if args.out else None, options, log=log, firmware=args.firmware,
                      plot=not args.no_plot)
    return finish(args, outcome.summary)


def _cmd_check(args) -> int:
    from bridge import scenario as sc
    from bridge.link.flight_log import run_sources
    from cosim.verdicts import expect

    folder = Path(args.run_dir)
    if not (folder / "results.csv").is_file():
        raise ScenarioError(f"{folder}: not a run folder (no results.csv)")
    scenario = sc.as_recorded(sc.load(args.scenario or folder / "scenario.toml"))
    if not scenario.expect:
        raise ScenarioError(f"{scenario.source}: expect: the scenario has no [[expect]] entries to check")
    verdicts = expect.check_folder(scenario, folder, run_sources(scenario, folder))
    failed = sum(not v.passed for v in verdicts)
    result = {"status": "ok", "scenario": scenario.name, "folder": str(folder.resolve()),
              "expectations": [v.as_dict() for v in verdicts], "expectations_failed": failed}
    if args.junit:
        expect.junit(verdicts, scenario.name, args.junit)
    if args.json:
        print(json.dumps(result))
    else:
        print(expect.table(verdicts))
    return 1 if failed else 0


def _cmd_export_ssp(args) -> int:
    from bridge import scenario as sc
    from cosim import ssp

    if not str(args.out).lower().endswith(".ssp"):
        raise ScenarioError(f"export-ssp: the output must be a .ssp file, got {args.out!r}")
    scenario = sc.load(args.scenario)
    out = ssp.export(scenario, Path(args.out))
    print(f"wrote {out}: {len(scenario.plants)} components, {len(scenario.connections)} connections")
    return 0
