"""``fmulink vehicle``, ``fmulink stack`` and ``fmulink physics``: the MAVLink sides, one process each (a plant
served as a vehicle, the stack flying one, a plant served as an autopilot's physics)."""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path

from base.errors import ScenarioError

from fmulink.cli.common import finish, junit_arg, link_args, link_options, overrides, single


def add(sub) -> None:
    """The commands of this family on ``sub`` (argparse subparsers)."""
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
    junit_arg(veh)
    veh.add_argument("--resend-timeout", type=float, metavar="S",
                     help="lockstep: wall seconds before a step's telemetry is sent again (default: the [vehicle] "
                     "table's, 0.2; a lossy link wants a few ms)")
    link_args(veh)

    veh.set_defaults(func=_cmd_vehicle)

    st = sub.add_parser("stack", help="run the estimator/controller stack against a MAVLink vehicle")
    st.add_argument("--link", metavar="URL", help="udpin://127.0.0.1:14540, tcpout://..., ... (a [firmware] "
                    "scenario: default its instance's MAVLink port)")
    st.add_argument("--scenario", metavar="S", help="scenario with [vehicle] and [stack] tables (default: default)")
    smode = st.add_mutually_exclusive_group()
    smode.add_argument("--lockstep", action="store_true", help="the vehicle runs in lockstep (answer every frame)")
    smode.add_argument("--realtime", action="store_true", help="the vehicle runs in real time (default)")
    st.add_argument("--system", type=int, metavar="N", help="the MAVLink system id of the vehicle to fly (default: "
                    "the [vehicle] table's, 1; PX4 SITL -i N runs as system N + 1)")
    st.add_argument("--duration", type=float, metavar="S", help="stop after S wall seconds")
    st.add_argument("--until", type=float, metavar="S", help="stop once the vehicle's time reaches S s (its "
                    "telemetry's stamps: in lockstep, the same step of the run on any machine)")
    st.add_argument("--tlog", metavar="FILE", help="log both directions of the stack's link (.tlog)")
    st.add_argument("--json", action="store_true", help="print the summary as one JSON line last")
    link_args(st)

    st.set_defaults(func=_cmd_stack)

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
    junit_arg(ph)

    ph.set_defaults(func=_cmd_physics)


def _cmd_vehicle(args) -> int:
    from bridge import scenario as sc
    from bridge.sitl import Served
    from bridge.vehicle.spec import VehicleSpec
    from cosim.run import execute

    if args.scenario:
        scenario = sc.load(args.scenario)
        if args.plant:
            scenario = scenario.replace_plant(args.plant, Path.cwd())
    elif args.plant:
        scenario = single(args.plant)
    else:
        raise ScenarioError("fmulink vehicle: give --plant FMU|NAME or --scenario S")
    spec = scenario.section("vehicle") or VehicleSpec()
    if args.flavour:
        spec = replace(spec, flavour=args.flavour)
    if args.speed is not None:
        if not (args.speed > 0 and math.isfinite(args.speed)):
            raise ScenarioError(f"--speed must be a factor > 0, got {args.speed}")
        spec = replace(spec, speed=args.speed)
    scenario = overrides(scenario, args).with_section("vehicle", spec)
    options = link_options(args, scenario.simulation.seed)
    log = lambda m: print(f"vehicle: {m}", flush=True)  # noqa: E731
    if scenario.section("fleet") is not None:  # every vehicle of the fleet, on one link or one each
        from bridge.fleet.runs import ServedFleet

        if options.signing_key is not None or options.faults is not None:
            raise ScenarioError("fmulink vehicle: a fleet is served without --signing-key and --link-faults (yet)")
        served = ServedFleet(args.link, realtime=not args.lockstep, log=log)
    else:
        served = Served(args.link, realtime=not args.lockstep, options=options, log=log)
    outcome = execute(scenario, Path(args.out) if args.out else None, served)
    return finish(args, outcome.summary)


def _cmd_stack(args) -> int:
    from bridge import scenario as sc
    from bridge.vehicle.mapping import resolve_profile, vehicle_inputs, vehicle_telemetry
    from bridge.sitl import client
    from cosim.run import open_plants

    scenario = sc.load(args.scenario) if args.scenario else sc.default()
    vspec, stack_spec, fw = scenario.section("vehicle"), scenario.section("stack"), scenario.section("firmware")
    if scenario.section("fleet") is not None:  # one stack per vehicle of the fleet, in this process
        from bridge.firmware.spec import fleet_links
        from bridge.fleet.stacks import client_fleet

        autopilots = fleet_links(fw, len(scenario.section("fleet").vehicles)) if fw is not None else None
        fleet = client_fleet(scenario, realtime=not args.lockstep, url=args.link, autopilots=autopilots,
                             duration=args.duration, until=args.until,
                             log=lambda m: print(f"stack: {m}", flush=True),
                             tlog_path=Path(args.tlog) if args.tlog else None)
        summary = {"status": "ok", "scenario": scenario.name, "frames": fleet.frames,
                   "phase": "landed" if all(s.phase == "landed" for s in fleet.stacks) else
                   ", ".join(sorted({s.phase for s in fleet.stacks})),
                   "vehicles": [{"system": s.target, "phase": s.phase, "frames": s.frames} for s in fleet.stacks]}
        print(json.dumps(summary) if args.json else f"stack: answered {fleet.frames} frames ({summary['phase']})")
        return 0
    if fw is not None:  # a firmware flight's scenario: the vehicle is the autopilot of [firmware]'s instance
        from bridge.firmware.spec import ports, vehicle_of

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
    if args.system is not None:
        if not 1 <= args.system <= 255:
            raise ScenarioError(f"--system must be 1..255, got {args.system}")
        vspec = replace(vspec, system=args.system)
    options = link_options(args, scenario.simulation.seed)
    stack = client(stack_spec, vspec, args.link, profile=profile, telemetry=telemetry, n_inputs=n_inputs,
                   realtime=not args.lockstep, duration=args.duration, until=args.until, options=options,
                   log=lambda m: print(f"stack: {m}", flush=True), tlog_path=Path(args.tlog) if args.tlog else None)
    summary = {"status": "ok", "scenario": scenario.name, **stack.summary()}
    if args.json:
        print(json.dumps(summary))
    else:
        print(f"stack: answered {stack.frames} frames ({'the vehicle ended the run' if stack.done else stack.phase})")
    return 0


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
    scenario = overrides(scenario.with_simulation(transport="direct"), args).with_section("physics", spec)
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
    return finish(args, outcome.summary)
