"""The ``fmulink`` command.

    fmulink run [SCENARIO | SYSTEM.ssp] [--plant FMU [--interface auto|cs|me] [--solver cvode|euler|rk4]]
                [--start-time S] [--stop-time S] [--step S] [--seed N] [--out DIR] [--json]
                [--algorithm jacobi|gauss-seidel] [--loops refuse|iterate]
                [--transport direct|inproc|loopback|udp|tcp] [--signing-key FILE] [--link-faults SPEC]
                [--junit FILE] [--firmware PATH]
    fmulink check RUN_DIR [SCENARIO] [--json] [--junit FILE]
    fmulink export-ssp SCENARIO OUT.ssp
    fmulink campaign SCENARIO [--seeds N] [--seed S] [--workers N | --scheduler URL] [--run-timeout S] [--out DIR]
                     [--json] [--junit FILE] [--firmware PATH]
    fmulink vehicle --plant FMU|NAME [--scenario S] --link URL [--lockstep|--realtime] [--flavour px4|ardupilot]
                    [--speed X]
    fmulink stack [--link URL] [--scenario S] [--lockstep|--realtime] [--duration S] [--until S]
    fmulink physics [--autopilot ardupilot|px4] [--plant FMU] [--scenario S] [--port 9002] [--seed N] [--stop-time S]
                    [--speed X]
    fmulink reproduce ckf [--runs N] [--matched] [--workers N | --scheduler tcp://HOST:PORT] [--json]
    fmulink reproduce robot [--seed N] [--seeds K] [--out DIR] [--workers N | --scheduler URL] [--json]
    fmulink reproduce uav [--seed N] [--seeds K] [--out DIR] [--workers N | --scheduler URL] [--json]
    fmulink reproduce pso [--seeds K] [--heldout H] [--out DIR] [--workers N | --scheduler URL] [--json]
    fmulink tune SCENARIO --method pso|ga [--iterations N] [--swarm M] [--seeds K] [--heldout H] [--out DIR]
                 [--fitness offline|closed-loop] [--objective estimate|tracking] [--workers N | --scheduler URL]
                 [--json]
    fmulink fmus list [--json]
    fmulink fmus path NAME

Errors a user can cause print one line, ``fmulink: error: ...``, on stderr and exit with status 2
(with ``--json`` the last stdout line is still one JSON object, with ``"status"`` and ``"error"``).
A run whose scenario's expectations (``[[expect]]``, :mod:`cosim.expect`) fail exits with status 1;
``--junit FILE`` writes them as JUnit XML.
"""

from __future__ import annotations

import argparse
import math
import json
import sys
from dataclasses import replace
from pathlib import Path

from base.errors import FmulinkError, ScenarioError
from cosim.master import STEPPINGS
from cosim.scenario import TRANSPORTS


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="fmulink", description="FMI co-simulation with a MAVLink SITL bridge")
    sub = ap.add_subparsers(dest="command", required=True)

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
    run.add_argument("--transport", choices=TRANSPORTS,
                     help="run the plant as a MAVLink vehicle and the scenario's stack over this transport (lockstep)")
    _junit_arg(run)
    _link_args(run)
    _firmware_arg(run)

    chk = sub.add_parser("check", help="evaluate a scenario's expectations ([[expect]]) on a finished run folder")
    chk.add_argument("run_dir", metavar="RUN_DIR", help="a run folder (results.csv, and mavlink.tlog if it has one)")
    chk.add_argument("scenario", nargs="?", help="the scenario whose expectations to check (default: the run's own "
                     "scenario.toml)")
    chk.add_argument("--json", action="store_true", help="print the result as one JSON line last")
    _junit_arg(chk)

    veh = sub.add_parser("vehicle", help="serve a plant FMU as a MAVLink vehicle (SITL) on a link")
    veh.add_argument("--plant", metavar="FMU", help="plant FMU path or built-in plant name (default: the scenario's)")
    veh.add_argument("--scenario", metavar="S", help="scenario file or shipped name ([vehicle] table, start values)")
    veh.add_argument("--link", required=True, metavar="URL",
                     help="udpout://127.0.0.1:14540, udpin://, tcpin://127.0.0.1:5760, tcpout://, serial:///dev/X:BAUD")
    mode = veh.add_mutually_exclusive_group()
    mode.add_argument("--lockstep", action="store_true", help="step once per command answering the step's stamp")
    mode.add_argument("--realtime", action="store_true", help="pace to the wall clock, latest command held (default)")
    veh.add_argument("--flavour", choices=("px4", "ardupilot"), help="autopilot the vehicle presents itself as")
    veh.add_argument("--speed", type=float, metavar="X", help="real time: simulated seconds per wall-clock second "
                     "(default: the [vehicle] table's, 1; as PX4_SIM_SPEED_FACTOR)")
    veh.add_argument("--stop-time", type=float, metavar="S", help="simulated seconds to run")
    veh.add_argument("--step", type=float, metavar="S", help="plant step [s]")
    veh.add_argument("--seed", type=int, metavar="N", help="plant seed")
    veh.add_argument("--out", metavar="DIR", help="run folder (default: runs/NAME-TIMESTAMP)")
    veh.add_argument("--json", action="store_true", help="print the summary as one JSON line last")
    _junit_arg(veh)
    veh.add_argument("--resend-timeout", type=float, metavar="S",
                     help="lockstep: wall seconds before a step's telemetry is sent again (default: the [vehicle] "
                     "table's, 0.2; a lossy link wants a few ms)")
    _link_args(veh)

    st = sub.add_parser("stack", help="run the estimator/controller stack against a MAVLink vehicle")
    st.add_argument("--link", metavar="URL", help="udpin://127.0.0.1:14540, tcpout://..., ... (a [firmware] "
                    "scenario: default its instance's MAVLink port)")
    st.add_argument("--scenario", metavar="S", help="scenario with [vehicle] and [stack] tables (default: default)")
    smode = st.add_mutually_exclusive_group()
    smode.add_argument("--lockstep", action="store_true", help="the vehicle runs in lockstep (answer every frame)")
    smode.add_argument("--realtime", action="store_true", help="the vehicle runs in real time (default)")
    st.add_argument("--duration", type=float, metavar="S", help="stop after S wall seconds")
    st.add_argument("--until", type=float, metavar="S", help="stop once the vehicle's time reaches S s (its "
                    "telemetry's stamps: in lockstep, the same step of the run on any machine)")
    st.add_argument("--tlog", metavar="FILE", help="log both directions of the stack's link (.tlog)")
    st.add_argument("--json", action="store_true", help="print the summary as one JSON line last")
    _link_args(st)

    ph = sub.add_parser("physics", help="serve a plant FMU as the physics of autopilot SITL firmware")
    ph.add_argument("--autopilot", choices=("ardupilot", "px4"), default="ardupilot",
                    help="ardupilot: the JSON backend (arducopter --model JSON:127.0.0.1); px4: simulator_mavlink "
                    "(PX4_SIM_MODEL=none_iris px4)")
    ph.add_argument("--plant", metavar="FMU", help="plant FMU path or built-in plant name (default: the scenario's)")
    ph.add_argument("--scenario", metavar="S", help="scenario with a [physics] table (default: ardupilot_quadrotor "
                    "or px4_quadrotor)")
    ph.add_argument("--port", type=int, metavar="N", help="port the physics listens on (default: UDP 9002 for "
                    "ArduPilot, TCP 4560 for PX4; a [fleet]: instance i's on the autopilot's rule from it, "
                    "ArduPilot port + 10 i, PX4 port + i)")
    ph.add_argument("--stop-time", type=float, metavar="S", help="simulated seconds to run")
    ph.add_argument("--speed", type=float, metavar="X", help="PX4: simulated seconds per wall-clock second in "
                    "lockstep (default 1, PX4_SIM_SPEED_FACTOR; 0: as fast as PX4 answers)")
    ph.add_argument("--seed", type=int, metavar="N", help="plant seed")
    ph.add_argument("--out", metavar="DIR", help="run folder (default: runs/NAME-TIMESTAMP)")
    ph.add_argument("--json", action="store_true", help="print the summary as one JSON line last")
    _junit_arg(ph)

    rp = sub.add_parser("reproduce", help="reproduce a paper experiment")
    rsub = rp.add_subparsers(dest="experiment", required=True)
    ck = rsub.add_parser("ckf", help="paper A, experiment A1: CKF, SR-CKF, adaptive CKF and CKF3 (+ predictive control)")
    ck.add_argument("--runs", type=int, default=100, help="Monte Carlo runs (seeds 1..N)")
    ck.add_argument("--matched", action="store_true", help="give the filters the true Qw (no mismatch)")
    ck.add_argument("--json", action="store_true", help="print the result as one JSON line last")
    _campaign_args(ck)

    _seeded_args(rsub.add_parser("robot", help="paper B, experiment B: FL, FL+SMC, FL+SMC+fuzzy with an EKF on the arm"),
                 "the plant's noise seed", "write a plot per variant into DIR",
                 "also the fuzzy-vs-SMC ratios on seeds SEED..SEED+N-1")
    _seeded_args(rsub.add_parser("uav", help="paper A, experiments A2-A4: the UAV on three indoor maps, CKF + guidance"),
                 "the plant's noise and wind seed", "write a plot per map into DIR",
                 "fly every map with seeds SEED..SEED+N-1")

    rps = rsub.add_parser("pso", help="paper B, Tables 1, 3, 4: hand-picked, PSO- and GA-tuned EKF noise")
    _tuning_args(rps, "write the convergence plot into DIR")

    tu = sub.add_parser("tune", help="tune the diagonal of the EKF's Q and R by PSO or a GA (paper B)")
    tu.add_argument("scenario", help="an arm scenario (two_link, or a file with the same variables)")
    tu.add_argument("--method", choices=("pso", "ga"), default="pso")
    tu.add_argument("--iterations", type=int, default=100, help="iterations (generations)")
    tu.add_argument("--swarm", type=int, default=20, help="swarm (population) size")
    tu.add_argument("--fitness", choices=("offline", "closed-loop"), default="offline",
                    help="offline: re-filter recorded closed-loop runs (compiled, batched; default); closed-loop: "
                    "fly experiment B with each candidate's EKF in the loop (a co-simulation per candidate and seed)")
    tu.add_argument("--objective", choices=("estimate", "tracking"), default="estimate",
                    help="what the fitness measures: the position-estimate MSE (paper B, default) or, with "
                    "--fitness closed-loop, the arm's tracking MSE after 1 s")
    _tuning_args(tu, "output folder (default: runs/tune-NAME-METHOD-TIMESTAMP)")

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
    _junit_arg(cp)
    _firmware_arg(cp)
    _campaign_args(cp)

    ex = sub.add_parser("export-ssp", help="write a scenario's plants and connections as an SSP system (.ssp)")
    ex.add_argument("scenario", help="scenario TOML file or the name of a shipped scenario")
    ex.add_argument("out", metavar="OUT.ssp", help="the .ssp file to write")

    fm = sub.add_parser("fmus", help="the plant FMUs that ship with fmulink")
    fsub = fm.add_subparsers(dest="fmus_command", required=True)
    ls = fsub.add_parser("list", help="build (if needed) and describe every shipped plant FMU")
    ls.add_argument("--json", action="store_true")
    pth = fsub.add_parser("path", help="print the path of a built plant FMU (building it if needed)")
    pth.add_argument("name")
    return ap


def _seeded_args(p, seed_help: str, out_help: str, seeds_help: str) -> None:
    p.add_argument("--seed", type=int, default=1, help=seed_help)
    p.add_argument("--out", metavar="DIR", help=out_help)
    p.add_argument("--seeds", type=int, default=1, help=seeds_help)
    p.add_argument("--json", action="store_true", help="print the result as one JSON line last")
    _campaign_args(p)


def _tuning_args(p, out_help: str) -> None:
    p.add_argument("--seeds", type=int, default=3, help="training noise seeds the fitness averages over")
    p.add_argument("--heldout", type=int, default=5, help="held-out seeds the result is checked on")
    p.add_argument("--out", metavar="DIR", help=out_help)
    p.add_argument("--json", action="store_true", help="print the result as one JSON line last")
    _campaign_args(p)


def _campaign_args(p) -> None:
    g = p.add_mutually_exclusive_group()
    g.add_argument("--workers", type=int, metavar="N", help="run the campaign's runs on a local Dask cluster of N workers")
    g.add_argument("--scheduler", metavar="tcp://HOST:PORT", help="run them on an existing Dask cluster")


def _check_counts(**counts) -> None:
    for name, (value, least) in counts.items():
        if value is not None and value < least:
            raise ScenarioError(f"--{name} must be at least {least}, got {value}")


def _junit_arg(p) -> None:
    p.add_argument("--junit", metavar="FILE", help="write the expectations' verdicts as JUnit XML (one testcase each)")


def _firmware_arg(p) -> None:
    p.add_argument("--firmware", metavar="PATH", help="a [firmware] scenario: the ArduCopter SITL binary or PX4 SITL "
                   "build folder (default: firmware.path, else FMULINK_ARDUCOPTER / FMULINK_PX4)")


def _link_args(p) -> None:
    p.add_argument("--signing-key", metavar="FILE", help="MAVLink 2 signing: 64 hex digits, or a passphrase (SHA-256)")
    p.add_argument("--link-faults", metavar="SPEC", help="inject faults into what this side sends: "
                   "loss=0.1,dup=0.05,reorder=0.05,corrupt=0.01,delay_ms=5")


def _link_options(args, seed: int | None):
    from bridge.channel import load_signing_key
    from bridge.faults import Faults
    from bridge.sitl import LinkOptions

    key = load_signing_key(args.signing_key) if args.signing_key else None
    faults = Faults.parse(args.link_faults) if args.link_faults else None
    resend = getattr(args, "resend_timeout", None)
    if resend is not None and not resend > 0:
        raise ScenarioError(f"--resend-timeout: must be positive, got {resend!r}")
    return LinkOptions(signing_key=key, faults=faults, fault_seed=seed or 0, resend_timeout=resend)


def _overrides(scenario, args, times: bool = True):
    """The command line's changes to ``scenario`` (``times``: --start-time and --stop-time too; an FMU alone
    took them in its grid already)."""
    from base.clock import to_ns

    changes = {}
    if times and getattr(args, "start_time", None) is not None:
        changes["start_ns"] = to_ns(args.start_time, "--start-time")
    if times and getattr(args, "stop_time", None) is not None:
        changes["stop_ns"] = to_ns(args.stop_time, "--stop-time")
    if getattr(args, "step", None) is not None:
        changes["step_ns"] = to_ns(args.step, "--step")
        if changes["step_ns"] <= 0:
            raise ScenarioError(f"--step: must be positive, got {args.step!r}")
    if getattr(args, "seed", None) is not None:
        changes["seed"] = args.seed
    if getattr(args, "transport", None) is not None:
        changes["transport"] = args.transport
    if getattr(args, "isolate", False):
        changes["isolate"] = True
    if getattr(args, "stepping", None) is not None:
        changes["stepping"] = args.stepping
    for key in ("algorithm", "loops"):
        if getattr(args, key, None) is not None:
            changes[key] = getattr(args, key)
    if getattr(args, "run_timeout", None) is not None:
        if not args.run_timeout > 0:
            raise ScenarioError(f"--run-timeout: must be positive, got {args.run_timeout!r}")
        changes["run_timeout_s"] = float(args.run_timeout)
        if scenario.section("firmware") is None:  # a hung FMU is killed in its child process (a firmware
            changes["isolate"] = True              # flight's limit stops its firmware and its stack instead)
    if changes:
        scenario = scenario.with_simulation(**changes)
    sim = scenario.simulation
    if sim.stop_ns < sim.start_ns:
        raise ScenarioError(f"stop time {sim.stop_ns / 1e9!r} s is before the start time {sim.start_ns / 1e9!r} s")
    if sim.transport != "direct" and scenario.section("stack") is None:
        raise ScenarioError(f"{scenario.source}: --transport {sim.transport} needs a [vehicle] and a [stack] table")
    return scenario


def _verdicts(s: dict):
    from cosim.expect import Verdict

    return [Verdict(**v) for v in s.get("expectations") or ()]


def _finish(args, s: dict) -> int:
    """Print the summary (and the expectations' table), write --junit; the exit status: 1 if an
    expectation failed, else 0."""
    verdicts = _verdicts(s)
    if getattr(args, "junit", None):
        from cosim.expect import junit

        junit(verdicts, s.get("scenario") or "run", args.junit, s.get("wall_s") or 0.0, s.get("error"))
    _print_summary(args, s)
    return 1 if any(not v.passed for v in verdicts) else 0


def _print_summary(args, s: dict) -> None:
    if args.json:
        print(json.dumps(_public(s)))
        return
    print(f"ran {s['scenario']} ({Path(s['plant']).name}): {s['steps']} steps, {s['sim_time_s']:g} s simulated "
          f"in {s['wall_s']:.3f} s" + (f" over {s['transport']}" if s.get("transport") not in (None, "direct") else "")
          + (f", {s['stepping']} stepping" if s.get("stepping") else ""))
    end = s.get("ended_by") or {}
    if end.get("by") == "plant":
        print(f"ended by plant {end['plant']!r} ({end['fmu']}): it requested termination at t = {end['time_s']:g} s")
    print(f"results: {s['results']}")
    print(f"plot:    {s['plot']}")
    if s.get("tlog"):
        print(f"tlog:    {s['tlog']}")
    if s.get("expectations"):
        from cosim.expect import table

        print(table(_verdicts(s)))


def _cmd_vehicle(args) -> int:
    from bridge import scenario as sc
    from bridge.sitl import Served
    from bridge.vehicle_spec import VehicleSpec
    from cosim.run import execute

    if args.scenario:
        scenario = sc.load(args.scenario)
        if args.plant:
            scenario = scenario.replace_plant(args.plant, Path.cwd())
    elif args.plant:
        scenario = _single(args.plant)
    else:
        raise ScenarioError("fmulink vehicle: give --plant FMU|NAME or --scenario S")
    spec = scenario.section("vehicle") or VehicleSpec()
    if args.flavour:
        spec = replace(spec, flavour=args.flavour)
    if args.speed is not None:
        if not (args.speed > 0 and math.isfinite(args.speed)):
            raise ScenarioError(f"--speed must be a factor > 0, got {args.speed}")
        spec = replace(spec, speed=args.speed)
    scenario = _overrides(scenario, args).with_section("vehicle", spec)
    options = _link_options(args, scenario.simulation.seed)
    log = lambda m: print(f"vehicle: {m}", flush=True)  # noqa: E731
    if scenario.section("fleet") is not None:  # every vehicle of the fleet, on one link or one each
        from bridge.fleet import ServedFleet

        if options.signing_key is not None or options.faults is not None:
            raise ScenarioError("fmulink vehicle: a fleet is served without --signing-key and --link-faults (yet)")
        served = ServedFleet(args.link, realtime=not args.lockstep, log=log)
    else:
        served = Served(args.link, realtime=not args.lockstep, options=options, log=log)
    outcome = execute(scenario, Path(args.out) if args.out else None, served)
    return _finish(args, outcome.summary)


def _cmd_physics(args) -> int:
    from bridge import scenario as sc
    from bridge.physics.ardupilot import ArduPilotDriver, JsonFleetDriver
    from bridge.physics.px4 import Px4Driver, Px4FleetDriver
    from bridge.physics.spec import PX4_PORT, PhysicsSpec
    from cosim.run import execute

    scenario = sc.load(args.scenario or f"{args.autopilot}_quadrotor")
    if args.plant:
        scenario = scenario.replace_plant(args.plant, Path.cwd())
    spec = scenario.section("physics") or PhysicsSpec(args.autopilot, port=PX4_PORT if args.autopilot == "px4" else 9002)
    if spec.autopilot != args.autopilot:
        raise ScenarioError(f"{scenario.source}: physics.autopilot is {spec.autopilot!r}, --autopilot {args.autopilot}")
    if args.port is not None:
        if not 0 <= args.port <= 65535:
            raise ScenarioError(f"--port must be 0..65535, got {args.port}")
        spec = replace(spec, port=args.port)
    if args.speed is not None:
        if not (args.speed >= 0 and math.isfinite(args.speed)):
            raise ScenarioError(f"--speed must be a factor >= 0 (0: as fast as PX4 answers), got {args.speed}")
        spec = replace(spec, speed=args.speed)
    scenario = _overrides(scenario.with_simulation(transport="direct"), args).with_section("physics", spec)
    log = lambda m: print(f"physics: {m}", flush=True)  # noqa: E731
    fleet = scenario.section("fleet")
    if fleet is not None:  # every instance of the fleet on one master, each on its instance's port
        stride = 10 if spec.autopilot == "ardupilot" else 1  # ArduPilot -I N: 9002 + 10 N; PX4 -i N: 4560 + N
        ports = [spec.port + stride * i for i in range(len(fleet.vehicles))]
        if ports[-1] > 65535:
            raise ScenarioError(f"--port {spec.port}: a fleet of {len(ports)} needs ports up to {ports[-1]}")
        driver = {"ardupilot": JsonFleetDriver, "px4": Px4FleetDriver}[spec.autopilot](spec, ports, log=log)
    else:
        driver = {"ardupilot": ArduPilotDriver, "px4": Px4Driver}[spec.autopilot](spec, log=log)
    outcome = execute(scenario, Path(args.out) if args.out else None, driver)  # it closes the driver
    return _finish(args, outcome.summary)


def _single(plant: str, interface: str = "auto", solver: str | None = None, start: float | None = None,
            stop: float | None = None):
    """One FMU on the grid ``fmpy.simulate_fmu`` would pick for ``start`` and ``stop`` (default: the FMU's
    DefaultExperiment; model exchange: CVode, fmpy.simulate_fmu's default, unless --solver)."""
    from cosim import scenario as sc
    from cosim.plant import Plant
    from cosim.run import resolve_fmu

    path = resolve_fmu(plant, Path.cwd())
    probe = Plant(path, name="plant", interface=interface)
    start, stop, step, _ = probe.experiment(start, stop)
    if not stop > start:
        raise ScenarioError(f"--stop-time {stop:g} s is not after the start time {start:g} s")
    spec = sc.PlantSpec("plant", str(path), Path.cwd(), interface=probe.interface,
                        solver=solver or ("cvode" if probe.interface == "me" else "rk4"))
    return sc.single_fmu(spec, (start, stop, step), Path(path).stem, variable_step=probe.variable_step)


def _cmd_stack(args) -> int:
    from bridge import scenario as sc
    from bridge.mapping import resolve_profile, vehicle_inputs, vehicle_telemetry
    from bridge.sitl import client
    from cosim.run import open_plants

    scenario = sc.load(args.scenario) if args.scenario else sc.default()
    vspec, stack_spec, fw = scenario.section("vehicle"), scenario.section("stack"), scenario.section("firmware")
    if scenario.section("fleet") is not None:  # one stack per vehicle of the fleet, in this process
        from bridge.fleet import client_fleet

        fleet = client_fleet(scenario, realtime=not args.lockstep, url=args.link, duration=args.duration, until=args.until,
                             log=lambda m: print(f"stack: {m}", flush=True),
                             tlog_path=Path(args.tlog) if args.tlog else None)
        summary = {"status": "ok", "scenario": scenario.name, "frames": fleet.frames,
                   "phase": "landed" if all(s.phase == "landed" for s in fleet.stacks) else
                   ", ".join(sorted({s.phase for s in fleet.stacks})),
                   "vehicles": [{"system": s.target, "phase": s.phase, "frames": s.frames} for s in fleet.stacks]}
        print(json.dumps(summary) if args.json else f"stack: answered {fleet.frames} frames ({summary['phase']})")
        return 0
    if fw is not None:  # a firmware flight's scenario: the vehicle is the autopilot of [firmware]'s instance
        from bridge.firmware import ports, vehicle_of

        instance = fw.instance or 0
        vspec, profile, telemetry, n_inputs = vehicle_of(fw, instance), "uav", None, 2
        if args.link is None:
            args.link = ports(fw.autopilot, instance).stack_url(fw.autopilot)
    elif vspec is None or stack_spec is None:
        raise ScenarioError(f"{scenario.source}: fmulink stack needs [vehicle] and [stack] tables (or [firmware])")
    if fw is None:  # the FMU is read for its variable names only (the mapping's configuration); nothing is stepped
        plants = open_plants(scenario)
        try:
            plant = plants[vspec.plant or scenario.main_plant.name]
            profile = resolve_profile(vspec, plant)
            telemetry = vehicle_telemetry(vspec, plant) if profile == "generic" else None
            n_inputs = len(vehicle_inputs(vspec, plant))
        finally:
            for p in plants.values():
                p.close()
    if args.link is None:
        raise ScenarioError("fmulink stack: --link URL is required (udpin://127.0.0.1:14540, tcpout://127.0.0.1:5760)")
    options = _link_options(args, scenario.simulation.seed)
    stack = client(stack_spec, vspec, args.link, profile=profile, telemetry=telemetry, n_inputs=n_inputs,
                   realtime=not args.lockstep, duration=args.duration, until=args.until, options=options,
                   log=lambda m: print(f"stack: {m}", flush=True), tlog_path=Path(args.tlog) if args.tlog else None)
    summary = {"status": "ok", "scenario": scenario.name, "frames": stack.frames, "phase": stack.phase,
               "vehicle_ended": stack.done, "link": stack.channel.stats.as_dict()}
    if hasattr(stack.channel.link, "counts"):
        summary["faults"] = dict(stack.channel.link.counts)
    if stack.event_log:
        summary["events"] = stack.event_log
    if args.json:
        print(json.dumps(summary))
    else:
        print(f"stack: answered {stack.frames} frames ({'the vehicle ended the run' if stack.done else stack.phase})")
    return 0


def _cmd_reproduce(args) -> int:
    """Each experiment module has ``reproduce(...) -> dict`` and ``table(dict) -> str``."""
    import importlib

    if args.experiment == "ckf":
        _check_counts(runs=(args.runs, 1), workers=(args.workers, 1))
        kwargs = {"runs": args.runs, "matched": args.matched, "workers": args.workers, "scheduler": args.scheduler}
    elif args.experiment == "pso":
        _check_counts(seeds=(args.seeds, 1), heldout=(args.heldout, 1), workers=(args.workers, 1))
        kwargs = {"seeds": args.seeds, "heldout": args.heldout, "workers": args.workers, "scheduler": args.scheduler,
                  "plot_dir": Path(args.out) if args.out else None}
    else:  # robot, uav
        _check_counts(seeds=(args.seeds, 1), workers=(args.workers, 1))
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

    _check_counts(iterations=(args.iterations, 1), swarm=(args.swarm, 2), seeds=(args.seeds, 1),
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


def _cmd_run(args) -> int:
    from bridge import scenario as sc
    from bridge.sitl import execute
    from cosim import ssp

    alone = args.scenario is None and args.plant is not None
    if alone:
        scenario = _single(args.plant, args.interface or "auto", args.solver, args.start_time, args.stop_time)
    elif args.scenario is not None and ssp.is_ssp(args.scenario):
        scenario = ssp.load(args.scenario)
        if args.plant is not None:
            scenario = scenario.replace_plant(args.plant, Path.cwd())
    else:
        scenario = sc.load(args.scenario) if args.scenario else sc.default()
        if args.plant is not None:
            scenario = scenario.replace_plant(args.plant, Path.cwd())
    scenario = _overrides(scenario, args, times=not alone)
    options = _link_options(args, scenario.simulation.seed)
    log = (lambda m: print(f"flight: {m}", flush=True)) if scenario.section("firmware") and not args.json else None
    outcome = execute(scenario, Path(args.out) if args.out else None, options, log=log, firmware=args.firmware)
    return _finish(args, outcome.summary)


def _cmd_campaign(args) -> int:
    import shlex
    import time
    from functools import partial

    from bridge import scenario as sc
    from bridge.sitl import execute
    from cosim import report
    from cosim.campaign import campaign, run_seed
    from cosim.expect import spread

    if args.seeds < 1:
        raise ScenarioError(f"--seeds must be at least 1, got {args.seeds}")
    scenario = _overrides(sc.load(args.scenario), args)
    if args.no_isolate and args.run_timeout is not None:
        raise ScenarioError("campaign: --run-timeout stops a hung FMU in its child process; it needs isolation, "
                            "not --no-isolate")
    out = Path(args.out) if args.out else Path("runs") / f"{scenario.name}-campaign-{time.strftime('%Y%m%d-%H%M%S')}"
    seeds = [args.seed + i for i in range(args.seeds)]
    fly = partial(execute, firmware=args.firmware)
    # a firmware flight serves its plant in the compiled physics loop, in the run's own process (the firmware,
    # the part that may crash, is a process of its own): its FMU is not put in a child process
    isolate = not args.no_isolate and scenario.section("firmware") is None
    outcomes = campaign(partial(run_seed, scenario, str(out.resolve()), isolate=isolate, execute=fly),
                        seeds, args.workers, args.scheduler)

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
    files = report.write(rep, out, scenario.name)
    for w in rep["worst"][:5]:
        why = w.get("error") or ", ".join(w["expectations_failed"])
        print(f"worst: seed {w['seed']} ({why}): {w['command']}")
    print(f"report:  {files['report']}" + (f"\nplot:    {files['plot']}" if "plot" in files else ""))
    if args.junit:
        report.junit(runs, scenario.name, args.junit, rerun)
    if args.json:
        table = [{k: v for k, v in r.items() if k != "summary"} | _run_row(r) for r in runs]
        print(json.dumps({"status": "incomplete" if failed else "ok", "runs": len(runs), "failed": len(failed),
                          "folder": str(out.resolve()), "results": table, "expectations": verdicts,
                          "seeds_failing_expectations": unmet, "metrics": rep["metrics"], "worst": rep["worst"],
                          **files}))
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


def _cmd_check(args) -> int:
    from bridge import scenario as sc
    from bridge.flight_log import run_sources
    from cosim import expect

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


def _sigterm(signum, frame):
    raise KeyboardInterrupt


def main(argv: list[str] | None = None) -> int:
    import signal

    args = _parser().parse_args(argv)
    if args.command in ("vehicle", "stack", "physics", "run"):
        try:
            signal.signal(signal.SIGTERM, _sigterm)  # `kill` stops a served run as Ctrl-C does: data kept
        except ValueError:
            pass  # not the main thread (in-process tests)
    try:
        import numpy as np

        command = {"run": _cmd_run, "vehicle": _cmd_vehicle, "stack": _cmd_stack, "physics": _cmd_physics,
                   "reproduce": _cmd_reproduce, "tune": _cmd_tune, "fmus": _cmd_fmus,
                   "export-ssp": _cmd_export_ssp, "campaign": _cmd_campaign, "check": _cmd_check}[args.command]
        with np.errstate(all="ignore"):  # numerical trouble surfaces as the checks' own one-line errors
            return command(args)
    except FmulinkError as e:
        msg = " ".join(str(e).split())  # one line, whatever the message held
        interrupted = getattr(e, "kind", "") == "interrupted"
        print(f"fmulink: {'' if interrupted else 'error: '}{msg}", file=sys.stderr)
        outcome = getattr(e, "outcome", None)
        summary = dict(outcome.summary) if outcome is not None else {"status": "error", "error": msg}
        summary["error"] = msg
        if getattr(args, "junit", None):
            from cosim.expect import junit

            try:
                junit(_verdicts(summary), summary.get("scenario") or args.command, args.junit,
                      summary.get("wall_s") or 0.0, msg)
            except FmulinkError as je:
                print(f"fmulink: error: {je}", file=sys.stderr)
        if getattr(args, "json", False):
            print(json.dumps(_public(summary)))
        return 130 if interrupted else 2
    except KeyboardInterrupt:
        print("fmulink: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # the reader of our output left (`fmulink run | head -1`): quiet, as a pipe's
        _stdout_gone()  # writer is; what the command wrote on disk is as it left it
        return 141  # 128 + SIGPIPE, what a shell reports for a writer its pipe stopped


def _stdout_gone() -> None:
    """Standard output sent to /dev/null, so the interpreter's last flush does not fail on the closed pipe."""
    import os

    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError):
        pass


if __name__ == "__main__":
    sys.exit(main())
