"""What the commands share: their common options, the command line's changes to a scenario, and how a
run's summary is printed and judged (exit 1 when an expectation failed)."""

from __future__ import annotations

import json
from pathlib import Path

from base.errors import ScenarioError

def campaign_args(p) -> None:
    g = p.add_mutually_exclusive_group()
    g.add_argument("--workers", type=int, metavar="N", help="run the campaign's runs on a local Dask cluster of N workers")
    g.add_argument("--scheduler", metavar="tcp://HOST:PORT", help="run them on an existing Dask cluster")


def check_counts(**counts) -> None:
    for name, (value, least) in counts.items():
        if value is not None and value < least:
            raise ScenarioError(f"--{name} must be at least {least}, got {value}")


def junit_arg(p) -> None:
    p.add_argument("--junit", metavar="FILE", help="write the expectations' verdicts as JUnit XML (one testcase each)")


def firmware_arg(p) -> None:
    p.add_argument("--firmware", metavar="PATH", help="a [firmware] scenario: the ArduCopter SITL binary or PX4 SITL "
                   "build folder (default: firmware.path, else FMULINK_ARDUCOPTER / FMULINK_PX4)")


def link_args(p) -> None:
    p.add_argument("--signing-key", metavar="FILE", help="MAVLink 2 signing: 64 hex digits, or a passphrase (SHA-256)")
    p.add_argument("--link-faults", metavar="SPEC", help="inject faults into what this side sends: "
                   "loss=0.1,dup=0.05,reorder=0.05,corrupt=0.01,delay_ms=5")


def link_options(args, seed: int | None):
    from bridge.link.channel import load_signing_key
    from bridge.link.faults import Faults
    from bridge.sitl import LinkOptions

    key = load_signing_key(args.signing_key) if args.signing_key else None
    faults = Faults.parse(args.link_faults) if args.link_faults else None
    resend = getattr(args, "resend_timeout", None)
    if resend is not None and not resend > 0:
        raise ScenarioError(f"--resend-timeout: must be positive, got {resend!r}")
    return LinkOptions(signing_key=key, faults=faults, fault_seed=seed or 0, resend_timeout=resend)


def overrides(scenario, args, times: bool = True):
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


def verdicts(s: dict):
    from cosim.verdicts.expect import Verdict

    return [Verdict.from_dict(v) for v in s.get("expectations") or ()]


def finish(args, s: dict) -> int:
    """Print the summary (and the expectations' table), write --junit; the exit status: 1 if an
    expectation failed, else 0."""
    judged = verdicts(s)
    if getattr(args, "junit", None):
        from cosim.verdicts.expect import junit

        junit(judged, s.get("scenario") or "run", args.junit, s.get("wall_s") or 0.0, s.get("error"))
    print_summary(args, s)
    return 1 if any(not v.passed for v in judged) else 0


def print_summary(args, s: dict) -> None:
    if args.json:
        print(json.dumps(public(s)))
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
        from cosim.verdicts.expect import table

        print(table(verdicts(s)))


def public(summary: dict) -> dict:
    keys = ("status", "scenario", "plant", "steps", "sim_time_s", "wall_s", "results")
    out = {k: summary.get(k) for k in keys}
    out.update({k: v for k, v in summary.items() if k not in out})
    return out


def single(plant: str, interface: str = "auto", solver: str | None = None, start: float | None = None,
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
