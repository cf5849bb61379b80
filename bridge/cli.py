"""The ``fmulink`` command.

    fmulink run [SCENARIO] [--plant FMU] [--stop-time S] [--step S] [--seed N] [--out DIR] [--json]
    fmulink fmus list [--json]
    fmulink fmus path NAME

Errors a user can cause print one line, ``fmulink: error: ...``, on stderr and exit with status 2
(with ``--json`` the last stdout line is still one JSON object, with ``"status"`` and ``"error"``).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from .errors import FmulinkError, ScenarioError


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="fmulink", description="FMI co-simulation with a MAVLink SITL bridge")
    sub = ap.add_subparsers(dest="command", required=True)

    run = sub.add_parser("run", help="run a co-simulation scenario (default: the embedded default scenario)")
    run.add_argument("scenario", nargs="?", help="scenario TOML file, or the name of a shipped scenario")
    run.add_argument("--plant", metavar="FMU", help="swap the scenario's plant for this FMU (or built-in plant name); "
                     "without a scenario, simulate this FMU alone over its default experiment")
    run.add_argument("--stop-time", type=float, metavar="S", help="override the stop time [s]")
    run.add_argument("--step", type=float, metavar="S", help="override the base communication step [s]")
    run.add_argument("--seed", type=int, metavar="N", help="override the scenario seed")
    run.add_argument("--out", metavar="DIR", help="run folder (default: runs/NAME-TIMESTAMP)")
    run.add_argument("--json", action="store_true", help="print the summary as one JSON line last")

    fm = sub.add_parser("fmus", help="the plant FMUs that ship with fmulink")
    fsub = fm.add_subparsers(dest="fmus_command", required=True)
    ls = fsub.add_parser("list", help="build (if needed) and describe every shipped plant FMU")
    ls.add_argument("--json", action="store_true")
    pth = fsub.add_parser("path", help="print the path of a built plant FMU (building it if needed)")
    pth.add_argument("name")
    return ap


def _cmd_run(args) -> int:
    from . import scenario as sc
    from .clock import to_ns
    from .plant import Plant
    from .run import execute, resolve_fmu

    if args.scenario is None and args.plant is not None:
        path = resolve_fmu(args.plant, Path.cwd())
        probe = Plant(path, name="plant")
        start, stop, step = probe.default_experiment
        if step is None:
            from fmpy.simulation import auto_interval

            step = auto_interval(stop - start)
        scenario = sc.single_fmu(str(path), Path.cwd(), (start, stop, step), Path(path).stem)
    else:
        scenario = sc.load(args.scenario) if args.scenario else sc.default()
        if args.plant is not None:
            scenario = scenario.replace_plant(args.plant, Path.cwd())
    changes = {}
    if args.stop_time is not None:
        changes["stop_ns"] = to_ns(args.stop_time, "--stop-time")
    if args.step is not None:
        changes["step_ns"] = to_ns(args.step, "--step")
        if changes["step_ns"] <= 0:
            raise ScenarioError(f"--step: must be positive, got {args.step!r}")
    if args.seed is not None:
        changes["seed"] = args.seed
    if changes:
        scenario = scenario.with_simulation(**changes)
    sim = scenario.simulation
    if sim.stop_ns < sim.start_ns:
        raise ScenarioError(f"stop time {sim.stop_ns / 1e9!r} s is before the start time {sim.start_ns / 1e9!r} s")
    outcome = execute(scenario, Path(args.out) if args.out else None)
    s = outcome.summary
    if args.json:
        print(json.dumps(_public(s)))
    else:
        print(f"ran {s['scenario']} ({Path(s['plant']).name}): {s['steps']} steps, {s['sim_time_s']:g} s simulated "
              f"in {s['wall_s']:.3f} s")
        print(f"results: {s['results']}")
        print(f"plot:    {s['plot']}")
    return 0


def _public(summary: dict) -> dict:
    keys = ("status", "scenario", "plant", "steps", "sim_time_s", "wall_s", "results")
    out = {k: summary.get(k) for k in keys}
    out.update({k: v for k, v in summary.items() if k not in out})
    return out


def _cmd_fmus(args) -> int:
    import fmpy

    import fmus

    if args.fmus_command == "path":
        if args.name not in fmus.PLANTS:
            raise ScenarioError(f"no plant {args.name!r} (plants: {', '.join(fmus.PLANTS)})")
        print(fmus.path(args.name))
        return 0
    rows = []
    for name in fmus.PLANTS:
        path = fmus.path(name)
        md = fmpy.read_model_description(str(path))
        by = lambda c: [v.name for v in md.modelVariables if v.causality == c]  # noqa: E731
        rows.append({
            "name": name, "path": str(path), "fmi_version": md.fmiVersion,
            "interfaces": [k for k, v in (("cs", md.coSimulation), ("me", md.modelExchange)) if v is not None],
            "description": md.description,
            "inputs": by("input"), "outputs": by("output"),
            "parameters": {v.name: _typed(v) for v in md.modelVariables if v.causality == "parameter"},
            "units": {v.name: v.unit for v in md.modelVariables if v.unit},
        })
    if args.json:
        print(json.dumps({"fmus": rows}))
    else:
        for r in rows:
            print(f"{r['name']}  (FMI {r['fmi_version']}, {'+'.join(r['interfaces'])})  {r['path']}")
            print(f"  inputs:     {', '.join(r['inputs'])}")
            print(f"  outputs:    {', '.join(r['outputs'])}")
            print(f"  parameters: {', '.join(f'{k}={v}' for k, v in r['parameters'].items())}")
    return 0


def _typed(v):
    """A variable's start value as the JSON type of its FMI type (FMPy keeps the XML literal)."""
    if v.start is None:
        return None
    if v.type == "Boolean":
        return str(v.start).lower() in ("true", "1")
    if v.type in ("Integer", "Enumeration"):
        return int(v.start)
    if v.type in ("Real", "Float64", "Float32"):
        return float(v.start)
    return v.start


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        if args.command == "run":
            return _cmd_run(args)
        return _cmd_fmus(args)
    except FmulinkError as e:
        msg = " ".join(str(e).split())  # one line, whatever the message held
        print(f"fmulink: error: {msg}", file=sys.stderr)
        if getattr(args, "json", False):
            outcome = getattr(e, "outcome", None)
            summary = dict(outcome.summary) if outcome is not None else {"status": "error", "error": msg}
            summary["error"] = msg
            print(json.dumps(_public(summary)))
        return 2
    except KeyboardInterrupt:
        print("fmulink: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
