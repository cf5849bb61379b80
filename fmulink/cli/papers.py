"""``fmulink reproduce`` and ``fmulink tune``: the papers' experiments and paper B's noise tuning."""

from __future__ import annotations

import json
from pathlib import Path

from base.errors import ScenarioError

from fmulink.cli.common import campaign_args, check_counts


def add(sub) -> None:
    """The commands of this family on ``sub`` (argparse subparsers)."""
    rp = sub.add_parser("reproduce", help="reproduce a paper experiment")
    rsub = rp.add_subparsers(dest="experiment", required=True)
    ck = rsub.add_parser("ckf", help="paper A, experiment A1: CKF, SR-CKF, adaptive CKF and CKF3 (+ predictive control)")
    ck.add_argument("--runs", type=int, default=100, help="Monte Carlo runs (seeds 1..N)")
    ck.add_argument("--matched", action="store_true", help="give the filters the true Qw (no mismatch)")
    ck.add_argument("--json", action="store_true", help="print the result as one JSON line last")
    campaign_args(ck)

    _seeded_args(rsub.add_parser("robot", help="paper B, experiment B: FL, FL+SMC, FL+SMC+fuzzy with an EKF on the arm"),
                 "the plant's noise seed", "write a plot per variant into DIR",
                 "also the fuzzy-vs-SMC ratios on seeds SEED..SEED+N-1")
    _seeded_args(rsub.add_parser("uav", help="paper A, experiments A2-A4: the UAV on three indoor maps, CKF + guidance"),
                 "the plant's noise and wind seed", "write a plot per map into DIR",
                 "fly every map with seeds SEED..SEED+N-1")

    rps = rsub.add_parser("pso", help="paper B, Tables 1, 3, 4: hand-picked, PSO- and GA-tuned EKF noise")
    rps.add_argument("--swarm", type=int, default=20, help="swarm (population) size of both methods (paper B: 20)")
    _tuning_args(rps, "write the convergence plot into DIR")

    rp.set_defaults(func=_cmd_reproduce)

    tu = sub.add_parser("tune", help="paper B's PSO or GA: the arm EKF's Q and R, or (--param) a firmware "
                        "flight's autopilot parameters judged by seeded flights")
    tu.add_argument("scenario", help="an arm scenario (two_link, or a file with the same variables), or a flight "
                    "with a [firmware] table (with --param)")
    tu.add_argument("--param", action="append", default=[], metavar="NAME=LO:HI[:log]",
                    help="a firmware parameter to tune and its range (log: searched on log10); repeat for more "
                    "(ArduCopter ATC_RAT_*, ATC_ANG_*, PSC_*; PX4 MC_*, MPC_*)")
    tu.add_argument("--method", choices=("pso", "ga"), default="pso")
    tu.add_argument("--iterations", type=int, default=None, help="iterations (generations; default 100, with "
                    "--param 6)")
    tu.add_argument("--swarm", type=int, default=None, help="swarm (population) size (default 20, with --param 8)")
    tu.add_argument("--fitness", choices=("offline", "closed-loop"), default="offline",
                    help="the arm: offline: re-filter recorded closed-loop runs (compiled, batched; default); "
                    "closed-loop: fly experiment B with each candidate's EKF in the loop")
    tu.add_argument("--objective", default=None,
                    help="the arm: estimate (the position-estimate MSE, paper B, default) or tracking (with --fitness "
                    "closed-loop); with --param: an expression over the flight's metrics, its expectations' names "
                    "(default path_error)")
    tu.add_argument("--firmware", metavar="PATH", help="with --param: the firmware (else firmware.path or "
                    "FMULINK_ARDUCOPTER / FMULINK_PX4)")
    tu.add_argument("--boot", choices=("each", "once"), default=None, help="with --param: each: every flight boots "
                    "the firmware; once: a firmware that landed and disarmed flies the next candidate, its parameters "
                    "set over MAVLink (ArduPilot); default: the flight's [firmware] boot")
    tu.add_argument("--resume", metavar="DIR", help="with --param: go on with the stopped tune in DIR (the same "
                    "command): what it finished is taken from its journal, the result is the unstopped tune's")
    _tuning_args(tu, "output folder (default: runs/tune-NAME-METHOD-TIMESTAMP)")

    tu.set_defaults(func=_cmd_tune)


def _cmd_reproduce(args) -> int:
    """Each experiment module has ``reproduce(...) -> dict`` and ``table(dict) -> str``."""
    import importlib

    if args.experiment == "ckf":
        check_counts(runs=(args.runs, 1), workers=(args.workers, 1))
        kwargs = {"runs": args.runs, "matched": args.matched, "workers": args.workers, "scheduler": args.scheduler}
    elif args.experiment == "pso":
        check_counts(seeds=(args.seeds, 1), heldout=(args.heldout, 1), swarm=(args.swarm, 2),
                     workers=(args.workers, 1))
        kwargs = {"seeds": args.seeds, "heldout": args.heldout, "swarm": args.swarm, "workers": args.workers,
                  "scheduler": args.scheduler, "plot_dir": Path(args.out) if args.out else None}
    else:  # robot, uav
        check_counts(seeds=(args.seeds, 1), workers=(args.workers, 1))
        kwargs = {"seed": args.seed, "plot_dir": Path(args.out) if args.out else None, "seeds": args.seeds,
                  "workers": args.workers, "scheduler": args.scheduler}
    module = importlib.import_module(f"experiments.{args.experiment}")
    out = module.reproduce(**kwargs)
    print(module.table(out))
    if args.json:
        print(json.dumps(out))
    failed = out.get("failed") or []
    if failed:
        from base.errors import SimulationError

        raise SimulationError(f"{len(failed)} run(s) failed (results above cover the others): "
                              + "; ".join(f"seed {f['seed']}: {f['error']}" for f in failed[:3]))
    return 0


def _cmd_tune(args) -> int:
    import time

    from bridge import scenario as sc
    from experiments import pso as ep

    if args.param:
        return _cmd_autotune(args)
    args.iterations = 100 if args.iterations is None else args.iterations
    args.swarm = 20 if args.swarm is None else args.swarm
    args.objective = args.objective or "estimate"
    if args.objective not in ep.OBJECTIVES:
        raise ScenarioError(f"--objective: the arm's tune measures one of {', '.join(ep.OBJECTIVES)}, got "
                            f"{args.objective!r} (an expression goes with --param, a firmware flight's tune)")
    check_counts(iterations=(args.iterations, 1), swarm=(args.swarm, 2), seeds=(args.seeds, 1),
                  heldout=(args.heldout, 0), workers=(args.workers, 1))
    if args.seeds >= 1000:
        raise ScenarioError(f"--seeds must be below 1000 (held-out seeds start 1000 above), got {args.seeds}")
    scenario = sc.load(args.scenario)
    _check_arm(scenario)
    out = ep.tune(scenario, args.method, args.iterations, args.swarm, args.seeds, args.heldout, args.workers,
                  args.scheduler, fitness=args.fitness, objective=args.objective)
    folder = Path(args.out) if args.out else Path("runs") / f"tune-{scenario.name}-{args.method}-{time.strftime('%Y%m%d-%H%M%S')}"
    command = (f"fmulink tune {args.scenario} --method {args.method} --fitness {args.fitness} --objective "
               f"{args.objective} --iterations "
               f"{args.iterations} --swarm {args.swarm} --seeds {args.seeds} --heldout {args.heldout}")
    out["folder"] = str(folder)
    ep.write_outputs(out, folder, command)
    print(ep.tune_table(out))
    if args.json:
        print(json.dumps(out))
    return 0


def _cmd_autotune(args) -> int:
    """``fmulink tune FLIGHT --param NAME=LO:HI[:log] ...``: experiments.autotune."""
    import shlex
    import time

    from experiments import autotune as at

    iterations = 6 if args.iterations is None else args.iterations
    swarm = 8 if args.swarm is None else args.swarm
    check_counts(iterations=(iterations, 1), swarm=(swarm, 2), seeds=(args.seeds, 1), heldout=(args.heldout, 0),
                 workers=(args.workers, 1))
    if args.fitness != "offline":
        raise ScenarioError("--fitness is the arm's: a firmware flight's candidates are always flown")
    ranges = [at.parse_param(p) for p in args.param]
    flight = at.Flight.load(args.scenario, args.firmware, args.boot)
    if args.resume and args.out and Path(args.out) != Path(args.resume):
        raise ScenarioError("--resume DIR goes on in DIR: give no other --out")
    folder = Path(args.resume or args.out or Path("runs") / f"tune-{flight.name}-{args.method}-{time.strftime('%Y%m%d-%H%M%S')}")
    out = at.tune(flight, ranges, args.method, iterations, swarm, args.seeds, args.heldout,
                  args.objective or "path_error", args.workers, args.scheduler, folder, resume=bool(args.resume))
    command = " ".join(["fmulink tune", shlex.quote(args.scenario), *(f"--param {shlex.quote(p)}" for p in args.param),
                        f"--method {args.method} --iterations {iterations} --swarm {swarm} --seeds {args.seeds}",
                        f"--heldout {args.heldout} --objective {shlex.quote(out['objective'])}",
                        *([f"--boot {args.boot}"] if args.boot else [])])
    out["folder"] = str(folder)
    at.write_outputs(out, folder, command)
    print(at.table(out))
    print(f"wrote {folder}/result.json, convergence.png, {'tuned.parm' if out['autopilot'] == 'ardupilot' else 'tuned.params'}, tuned.toml")
    if args.json:
        print(json.dumps(out))
    return 0


def _check_arm(scenario) -> None:
    """tune works on an arm plant: its FMU needs the two_link variables the recording and filter use."""
    from cosim.run import checked_plants

    with checked_plants(scenario) as plants:
        plant = plants[scenario.main_plant.name]
        roles = [("tau1", "input"), ("tau2", "input")] + [(v, "output") for v in ("q1", "q2", "q1_meas", "q2_meas")]
        problems = [f"{v}: {p}" for v, role in roles if (p := plant.problem(v, role))]
        if problems:
            raise ScenarioError(f"{scenario.source}: fmulink tune tunes the arm's EKF (paper B); plant "
                                f"{scenario.main_plant.name!r}: {'; '.join(problems)}")


def _seeded_args(p, seed_help: str, out_help: str, seeds_help: str) -> None:
    p.add_argument("--seed", type=int, default=1, help=seed_help)
    p.add_argument("--out", metavar="DIR", help=out_help)
    p.add_argument("--seeds", type=int, default=1, help=seeds_help)
    p.add_argument("--json", action="store_true", help="print the result as one JSON line last")
    campaign_args(p)


def _tuning_args(p, out_help: str) -> None:
    p.add_argument("--seeds", type=int, default=3, help="training noise seeds the fitness averages over")
    p.add_argument("--heldout", type=int, default=5, help="held-out seeds the result is checked on")
    p.add_argument("--out", metavar="DIR", help=out_help)
    p.add_argument("--json", action="store_true", help="print the result as one JSON line last")
    campaign_args(p)
