"""``fmulink campaign``: a scenario once per seed, in parallel, with its report."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from base.errors import Interrupted, ScenarioError

from fmulink.cli.common import campaign_args, firmware_arg, junit_arg, overrides


def add(sub) -> None:
    """The commands of this family on ``sub`` (argparse subparsers)."""
    cp = sub.add_parser("campaign", help="run a scenario once per seed, each run's FMUs isolated in a child process "
                        "(unless --no-isolate; a [firmware] flight's FMU runs in its physics loop, the firmware in a "
                        "process of its own)")
    cp.add_argument("scenario", help="scenario TOML file or the name of a shipped scenario (any transport: a MAVLink "
                    "scenario flies its vehicle and stack in lockstep)")
    cp.add_argument("--seeds", type=int, default=10, help="runs, seeds SEED..SEED+N-1 (default 10)")
    cp.add_argument("--seed", type=int, default=1, help="the first seed (default 1)")
    cp.add_argument("--run-timeout", type=float, metavar="S", help="wall seconds before a run is stopped (a hung FMU)")
    cp.add_argument("--no-isolate", action="store_true",
                    help="run each seed's FMUs in the campaign's own processes, not in a child process each: native "
                    "speed (the compiled stepping path), but an FMU that crashes takes its process down")
    cp.add_argument("--out", metavar="DIR", help="campaign folder, one run folder per seed (default: runs/NAME-campaign-"
                    "TIMESTAMP)")
    cp.add_argument("--json", action="store_true", help="print the result as one JSON line last")
    junit_arg(cp)
    firmware_arg(cp)
    campaign_args(cp)

    cp.set_defaults(func=_cmd_campaign)


def _cmd_campaign(args) -> int:
    import shlex
    import time
    from functools import partial

    from bridge import scenario as sc
    from bridge.sitl import execute
    from cosim.campaigns import report
    from cosim.campaigns.runner import campaign, run_seed
    from cosim.verdicts.expect import spread

    if args.seeds < 1:
        raise ScenarioError(f"--seeds must be at least 1, got {args.seeds}")
    scenario = overrides(sc.load(args.scenario), args)
    if args.no_isolate and args.run_timeout is not None:
        raise ScenarioError("campaign: --run-timeout stops a hung FMU in its child process; it needs isolation, "
                            "not --no-isolate")
    out = Path(args.out) if args.out else Path("runs") / f"{scenario.name}-campaign-{time.strftime('%Y%m%d-%H%M%S')}"
    seeds = [args.seed + i for i in range(args.seeds)]
    fly = partial(execute, firmware=args.firmware)
    # a firmware flight serves its plant in the compiled physics loop, in the run's own process (the firmware,
    # the part that may crash, is a process of its own): its FMU is not put in a child process
    isolate = not args.no_isolate and scenario.section("firmware") is None
    try:
        outcomes, stopped = campaign(partial(run_seed, scenario, str(out.resolve()), isolate=isolate, execute=fly),
                                     seeds, args.workers, args.scheduler), None
    except Interrupted as e:  # Ctrl-C or SIGTERM: the flights in progress stopped, what finished reported
        outcomes, stopped = getattr(e, "finished", []), e

    def rerun(seed: int) -> str:
        extra = [f"--firmware {shlex.quote(args.firmware)}"] if args.firmware else []
        return " ".join(["fmulink run", shlex.quote(args.scenario), f"--seed {seed}", *extra,
                         f"--out {shlex.quote(str(out / f'rerun-seed-{seed}'))}"])

    runs = []
    for o in outcomes:
        folder = (out / f"seed-{o.item}").resolve()
        if o.ok:
            s = o.value
            verdict = ""
            if s.get("expectations"):
                verdict = f", expectations: {s['expectations_failed']} of {len(s['expectations'])} failed"
            print(f"seed {o.item}: ok, {s['steps']} steps, {s['sim_time_s']:g} s simulated{verdict}: {s['results']}")
            runs.append({"seed": o.item, "status": "ok", "folder": s["folder"], "summary": s})
        else:
            print(f"seed {o.item}: FAILED: {o.error}")
            on_disk = folder / "summary.json"  # what the failed run recorded (its verdicts too)
            try:
                s = json.loads(on_disk.read_text()) if on_disk.is_file() else None
            except ValueError:
                s = None
            runs.append({"seed": o.item, "status": "failed", "error": o.error, "folder": str(folder), "summary": s})
    failed = [r for r in runs if r["status"] == "failed"]
    judged = [(r["seed"], r["summary"]["expectations"]) for r in runs
              if r["status"] == "ok" and r["summary"].get("expectations")]
    verdicts = spread([e for _, e in judged], [seed for seed, _ in judged])
    for v in verdicts:
        print(f"{v['name']}: passed on {v['passed']} of {v['runs']} seeds"
              + (f" (failed: {', '.join(map(str, v['failed_seeds'][:10]))}"
                 f"{' ...' if len(v['failed_seeds']) > 10 else ''})" if v["failed_seeds"] else "")
              + (f"; measured min {v['min']:.4g}, mean {v['mean']:.4g}, p50 {v['p50']:.4g}, p95 {v['p95']:.4g}, "
                 f"max {v['max']:.4g}" if v.get("median") is not None else ""))
    unmet = sorted({s for v in verdicts for s in v["failed_seeds"]})
    rep = report.build(runs, rerun)
    if stopped is not None:  # the report of what finished, marked incomplete: which seeds never ran
        done = {r["seed"] for r in runs}
        rep.update(complete=False, not_run=[s for s in seeds if s not in done])
    stack = scenario.section("stack")
    files = report.write(rep, out, scenario.name, scenario.track, stack.planned_path() if stack is not None else None)
    for w in rep["worst"][:5]:
        why = w.get("error") or ", ".join(w["expectations_failed"])
        print(f"worst: seed {w['seed']} ({why}): {w['command']}")
    print(f"report:  {files['report']}" + (f"\nplot:    {files['plot']}" if "plot" in files else "")
          + f"\npage:    {files['html']}")
    if args.junit:
        report.junit(runs, scenario.name, args.junit, rerun)
    if args.json:
        table = [{k: v for k, v in r.items() if k != "summary"} | _run_row(r) for r in runs]
        print(json.dumps({"status": "incomplete" if failed or stopped else "ok", "runs": len(runs), "failed": len(failed),
                          "folder": str(out.resolve()), "results": table, "expectations": verdicts,
                          "seeds_failing_expectations": unmet, "metrics": rep["metrics"], "worst": rep["worst"],
                          **files}))
    if stopped is not None:
        print(f"fmulink: {stopped}; the report of those: {files['report']}", file=sys.stderr)
        return 130
    if failed:
        first = "; ".join(f"seed {r['seed']}: {r['error']}" for r in failed[:3])
        print(f"fmulink: error: {len(failed)} of {len(runs)} runs failed: " + " ".join(first.split())
              + (f" (and {len(failed) - 3} more)" if len(failed) > 3 else ""), file=sys.stderr)
        return 2
    return 1 if unmet else 0


def _run_row(r: dict) -> dict:
    """The JSON of one campaign run beside its seed and status: stepping, drawn values, verdict count."""
    s = r.get("summary") or {}
    out = {"stepping": s.get("stepping")} if r["status"] == "ok" else {}
    if s.get("drawn"):
        out["drawn"] = s["drawn"]
    if "expectations_failed" in s:
        out["expectations_failed"] = s["expectations_failed"]
    return out
