"""Run a scenario: open its FMUs, check it against them, step it, write the run folder.

A run folder holds ``results.csv`` (every recorded column, readable by ``fmpy.util.read_csv``),
``plot.png``, ``scenario.toml`` (the scenario as run, overrides applied, paths resolved) and
``summary.json``. A run that fails part-way keeps what it recorded: the CSV holds every sample up to
the failure, the plot is drawn, and the summary says ``"status": "incomplete"`` with the error. ``"ended_by"`` says
who ended the run and when: the stop time, an error, or a plant FMU that asked to terminate (a normal
end, status ok, its last step recorded, as in ``fmpy.simulate_fmu``).
"""

from __future__ import annotations

import json
import time
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Iterator, Protocol, Sequence, runtime_checkable

import fmus
from base.clock import to_s
from base.errors import FmuError, FmulinkError, Interrupted, RecordingError, ScenarioError

from cosim.verdicts import expect
from cosim.master import Master, Observer, RunResult
from cosim.observers import CsvRecorder, MemoryRecorder, PlotObserver
from cosim.plant import Plant
from cosim.scenario import Scenario, toml_text

Requirement = tuple[str, str, str, str]  # (plant, variable, role as in Plant.problem, the scenario key naming it)


@runtime_checkable
class Requires(Protocol):
    """A section value that names plant variables (the ``[vehicle]`` mapping) lists them for :func:`check`."""

    def requirements(self, scenario: Scenario, plants: dict[str, Plant]) -> Iterable[Requirement]: ...


class Driver(Protocol):
    """Runs a master in place of ``Master.run``, e.g. the plant as a MAVLink vehicle (:mod:`bridge.sitl`)
    or as an autopilot's physics (:mod:`bridge.physics`).

    Call order: ``prepare`` (the scenario as the driver runs it, e.g. with the step its peer asks for),
    ``driven`` and ``reads`` (the inputs it writes and the outputs it reads itself, ``Master.driven``
    and ``Master.read``), ``run`` (steps the master to its end with ``observers``; it may add its own
    entries to ``summary``, kept on failure too). It raises like ``Master.run``, with the partial result
    attached to the error as ``.result``. A driver that holds processes or sockets from ``prepare`` on
    may have ``close()``, called once on every exit path after ``run`` (or after the error that came
    before it), ``sources(scenario, folder)`` (what it records for expectations beside results.csv) and
    ``signals(scenario, plants)`` (values it keeps itself, recorded beside its plants: ``Master.signals``).
    """

    transport: str  # for the summary

    def prepare(self, scenario: Scenario) -> Scenario: ...

    def driven(self, scenario: Scenario, plants: dict[str, Plant]) -> dict[str, list[str]]: ...

    def reads(self, scenario: Scenario, plants: dict[str, Plant]) -> dict[str, list[str]]: ...

    def run(self, master: Master, observers: Sequence[Observer], folder: Path, summary: dict) -> RunResult: ...


def driver_signals(driver, scenario: Scenario, plants: dict[str, Plant]) -> dict[str, list[str]]:
    """The values a driver keeps itself and records beside its plants (Master.signals: a MAVLink vehicle's
    altitude), if any: its optional ``signals(scenario, plants)``."""
    make = getattr(driver, "signals", None)
    return dict(make(scenario, plants)) if make is not None else {}


def recorded_sources(driver, scenario: Scenario, folder: Path) -> list:
    """What a driver records beside results.csv for expectations to read (a MAVLink log), if anything:
    its optional ``sources(scenario, folder)``."""
    make = getattr(driver, "sources", None)
    return list(make(scenario, folder)) if make is not None else []


def resolve_fmu(fmu: str, base_dir: Path) -> Path:
    """A built-in plant name (built on first use) or a path relative to ``base_dir``."""
    if fmu in fmus.PLANTS:
        return fmus.path(fmu)
    return (base_dir / fmu).resolve() if not Path(fmu).is_absolute() else Path(fmu)


def open_plants(scenario: Scenario) -> dict[str, Plant]:
    """Open every plant's FMU (in a child process each with ``simulation.isolate`` or a run timeout,
    :mod:`cosim.isolated`); errors name the scenario key."""
    plants: dict[str, Plant] = {}
    sim = scenario.simulation
    deadline = time.monotonic() + sim.run_timeout_s if sim.run_timeout_s is not None else None
    resolved: dict[tuple[str, Path], Path] = {}  # a fleet's plants name one FMU: found (built) once
    try:
        for spec in scenario.plants:
            key = (spec.fmu, spec.base_dir)
            path = resolved[key] = resolved.get(key) or resolve_fmu(spec.fmu, spec.base_dir)
            try:
                kw = dict(name=spec.name, interface=spec.interface, solver=spec.solver, substeps=spec.substeps,
                          rtol=spec.rtol, atol=spec.atol, max_step=spec.max_step)
                if sim.isolate or deadline is not None:
                    from cosim.isolated import IsolatedPlant

                    plants[spec.name] = IsolatedPlant(path, deadline=deadline, limit_s=sim.run_timeout_s, **kw)
                else:
                    plants[spec.name] = Plant(path, **kw)
            except FmuError as e:
                raise FmuError(f"{scenario.source}: plants.{spec.name}.fmu: {e}") from None
    except BaseException:
        for p in plants.values():
            p.close()
        raise
    return plants


@contextmanager
def checked_plants(scenario: Scenario) -> Iterator[dict[str, Plant]]:
    """The scenario's plants, opened and checked against it (:func:`check`), closed on exit."""
    plants = open_plants(scenario)
    try:
        check(scenario, plants)
        yield plants
    finally:
        for p in plants.values():
            p.close()


@contextmanager
def driven_session(scenario: Scenario, inputs: list[str], plant: str | None = None):
    """A closed loop run by the caller: the scenario's plant (default the main one) with ``inputs``
    written by the caller before each ``session.step()``. Yields ``(session, plant, recorder)``, the
    recorder a :class:`cosim.observers.MemoryRecorder` of every output and driven input; on exit the
    session is finished (marked incomplete if the loop raised) and the plants are closed."""
    name = plant or scenario.main_plant.name
    with checked_plants(scenario) as plants:
        master = build_master(scenario, plants, {name: list(inputs)})
        rec = MemoryRecorder()
        session = master.start([rec])
        try:
            yield session, plants[name], rec
        except BaseException:
            session.finish(False)
            raise
        session.finish(True)


def check(scenario: Scenario, plants: dict[str, Plant], signals: dict[str, list[str]] | None = None) -> None:
    """Every variable the scenario names must exist in its FMU with the right causality and type (a
    recorded column may also be one of the driver's ``signals``, Master.signals).

    All problems are gathered into one error, grouped by plant and variable (with every scenario key
    that names it), so a swapped plant shows at once everything it lacks.
    """
    problems: dict[str, dict[str, tuple[str, list[str]]]] = {}
    signals = signals or {}

    def need(plant: str, var: str, role: str, key: str) -> None:
        if role == "output" and var in signals.get(plant, ()):
            return  # the driver's own, recorded beside the plant (Master.signals)
        p = plants[plant].problem(var, role)
        if p:
            problems.setdefault(plant, {}).setdefault(var, (p, []))[1].append(key)

    for i, c in enumerate(scenario.connections):
        clocks = [getattr(plants[p].variables.get(v), "type", None) == "Clock" for p, v in
                  ((c.src, c.src_var), (c.dst, c.dst_var)) if p in plants]
        if any(clocks):
            continue  # a clock connection: the master checks both ends (cosim.master)
        need(c.src, c.src_var, "source", f"connections[{i}].from")
        need(c.dst, c.dst_var, "input", f"connections[{i}].to")
    for i, e in enumerate(scenario.events):
        need(e.plant, e.variable, "start" if e.time_ns <= scenario.simulation.start_ns else "event",
             f"events[{i}].set")
    for spec in scenario.plants:
        for var in spec.start_values:
            need(spec.name, var, "start", f"plants.{spec.name}.start_values.{var}")
    for i, (p, v) in enumerate(scenario.record or ()):
        need(p, v, "output", f"output.record[{i}]")
    for value in scenario.sections.values():
        if isinstance(value, Requires):
            for req in value.requirements(scenario, plants):
                need(*req)
    single = len(scenario.plants) == 1
    for i, col in enumerate(scenario.plot or ()):
        plant, dot, var = col.partition(".")
        if single and (not dot or plant not in plants):
            plant, var = scenario.plants[0].name, col
        if plant not in plants:
            raise ScenarioError(f"{scenario.source}: output.plot[{i}]: no plant {plant!r} in {col!r}")
        need(plant, var, "output", f"output.plot[{i}]")
    if problems:
        parts = []
        for plant, by_var in problems.items():
            items = [f"{var} [{', '.join(keys)}]: {p}" for var, (p, keys) in by_var.items()]
            parts.append(f"plant {plant!r} ({plants[plant].path.name}) does not fit: " + "; ".join(items))
        raise ScenarioError(f"{scenario.source}: " + " | ".join(parts))


def seeded_start_values(scenario: Scenario, plants: dict[str, Plant]) -> dict[str, dict]:
    """Each plant's start values, with ``seed = simulation.seed + i`` for the i-th plant that has an
    Integer ``seed`` parameter the scenario does not set."""
    sim = scenario.simulation
    start_values = {}
    for i, spec in enumerate(scenario.plants):
        sv = dict(spec.start_values)
        seed_var = plants[spec.name].variables.get("seed")
        if (sim.seed is not None and "seed" not in sv and seed_var is not None
                and seed_var.causality == "parameter" and seed_var.type == "Integer"):
            sv["seed"] = sim.seed + i
        start_values[spec.name] = sv
    return start_values


def build_master(scenario: Scenario, plants: dict[str, Plant], driven: dict[str, list[str]] | None = None,
                 read: dict[str, list[str]] | None = None, signals: dict[str, list[str]] | None = None) -> Master:
    """The scenario's master; ``driven`` inputs are written by the caller (the MAVLink vehicle), ``read``
    outputs read by it, ``signals`` its own values recorded beside a plant's (Master.signals)."""
    sim = scenario.simulation
    driven, signals = driven or {}, signals or {}
    record = list(scenario.record) if scenario.record is not None else None
    if record is None and driven:  # record what the vehicle applied, beside the outputs, and its own signals
        record = [(p, v) for p, plant in plants.items() for v in plant.recordable()]
        record += [(p, v) for p, vs in driven.items() for v in vs]
        record += [(p, v) for p, vs in signals.items() for v in vs]
    start_values = seeded_start_values(scenario, plants)
    try:
        return Master(
            plants=plants, start_ns=sim.start_ns, stop_ns=sim.stop_ns, step_ns=sim.step_ns,
            every={p.name: p.every for p in scenario.plants}, start_values=start_values,
            connections=scenario.connections, events=scenario.events,
            record=record, driven=driven, read=read or {}, signals=signals, stepping=sim.stepping,
            algorithm=sim.algorithm,
            loops=sim.loops, loop_tolerance=sim.loop_tolerance, loop_iterations=sim.loop_iterations,
            last_step=sim.last_step)
    except ScenarioError as e:
        raise ScenarioError(f"{scenario.source}: {e}") from None


@dataclass
class RunOutcome:
    summary: dict
    result: RunResult | None
    folder: Path


def default_out_dir(scenario: Scenario) -> Path:
    return Path("runs") / f"{scenario.name}-{time.strftime('%Y%m%d-%H%M%S')}"


def execute(scenario: Scenario, out_dir: Path | None = None, driver: Driver | None = None,
            plot: bool = True) -> RunOutcome:
    """Run ``scenario`` into ``out_dir`` (by ``driver``, default ``Master.run``); on failure write the
    incomplete run and re-raise the error (with ``.outcome`` attached). ``plot=False``: no plot.png (a
    campaign's seeds: its report draws them all)."""
    if driver is not None and scenario.simulation.stepping == "compiled":
        raise ScenarioError(f"{scenario.source}: simulation.stepping = 'compiled': this run is stepped one step at a "
                            f"time by its driver ({type(driver).__name__}), in Python")
    if driver is None and scenario.simulation.transport != "direct":
        raise ScenarioError(f"{scenario.source}: simulation.transport: {scenario.simulation.transport!r} runs the "
                            "plant as a MAVLink vehicle: run it with bridge.sitl.execute")
    wall0 = time.perf_counter()
    folder = (Path(out_dir) if out_dir is not None else default_out_dir(scenario)).resolve()
    summary = {"status": "error", "complete": False, "scenario": scenario.name, "scenario_file": scenario.source,
               "plant": None, "steps": 0, "sim_time_s": 0.0, "wall_s": 0.0, "results": None, "plot": None,
               "folder": str(folder), "error": None, "stepping": None, "stepping_reason": None}
    if scenario.drawn:  # seeded variation: what this seed drew (cosim.variation)
        summary["drawn"] = dict(scenario.drawn)
    late = [e for e in scenario.events if e.time_ns > scenario.simulation.stop_ns]
    if late:  # the file's events a shorter run (--stop-time) never reaches: said, not silent
        summary["events_not_reached"] = [{"time_s": e.time_ns / 1e9, "set": f"{e.plant}.{e.variable}"} for e in late]
    plants: dict[str, Plant] = {}
    result = None
    started = False
    lock = None
    try:
        if driver is not None:
            scenario = driver.prepare(scenario)
        plants = open_plants(scenario)
        summary["plant"] = str(plants[scenario.main_plant.name].path)
        signals = driver_signals(driver, scenario, plants)
        check(scenario, plants, signals)
        summary["transport"] = driver.transport if driver is not None else "direct"
        if driver is None:
            master = build_master(scenario, plants)
        else:
            master = build_master(scenario, plants, driver.driven(scenario, plants), driver.reads(scenario, plants),
                                  signals)
        summary["coupling"] = master.coupling()  # the step order and the connections still delayed
        summary["units"] = master.units()  # each recorded column's declared unit: the verdicts' and plots' units
        for key in scenario.drawn:  # and each drawn start value's (plants.P.start_values.V)
            parts = key.split(".")
            if len(parts) == 4 and parts[0] == "plants" and parts[2] == "start_values" and parts[1] in plants:
                if u := plants[parts[1]].unit(parts[3]):
                    summary["units"][key] = u
        if scenario.expect:  # before anything flies: every expectation can be evaluated on this run
            expect.recording(scenario, folder / "results.csv", master.columns,
                             recorded_sources(driver, scenario, folder)).check(scenario.expect, scenario.source)
        lock = claim_folder(folder)
        summary["status"] = "running"  # what a run killed outright leaves behind: not complete
        _write(folder / "summary.json", json.dumps(summary, indent=2) + "\n")
        _write(folder / "scenario.toml", toml_text(scenario.to_toml_dict()))
        csv = folder / "results.csv"
        observers = [CsvRecorder(csv)]
        if plot:
            png = folder / "plot.png"
            observers.append(PlotObserver(png, list(scenario.plot) if scenario.plot is not None else None,
                                          title=f"{scenario.name}: {Path(summary['plant']).name}",
                                          track=scenario.track, tracks=scenario.tracks))
            summary["plot"] = str(png)
        started = True
        summary.update(results=str(csv))
        result = master.run(observers) if driver is None else driver.run(master, observers, folder, summary)
        summary.update(status="ok", complete=True)
    except (FmulinkError, KeyboardInterrupt) as e:  # a Ctrl-C outside the session's steps (its FMUs loading,
        if isinstance(e, KeyboardInterrupt):  # ...): said, not left "running"
            e = Interrupted("interrupted before the run had stepped" if not started else "interrupted")
        result = getattr(e, "result", None)
        summary["error"] = str(e)
        if started:
            summary["status"] = "incomplete"
        raise_it = e
    else:
        raise_it = None
    finally:
        for p in plants.values():
            p.close()
        if driver is not None and hasattr(driver, "close"):
            driver.close()
        if result is not None:
            summary.update(steps=result.steps, sim_time_s=to_s(result.end_ns - scenario.simulation.start_ns),
                           ended_by=ended_by(result), stepping=result.stepping,
                           stepping_reason=result.stepping_reason)
            if result.loops and "coupling" in summary:
                summary["coupling"]["iterations"] = result.loops
        refused = {n: p.event_mode_refused for n, p in plants.items() if getattr(p, "event_mode_refused", None)}
        if refused:  # FMUs that declare event mode and refused it: stepped without, as FMPy steps them
            summary["event_mode_refused"] = refused
        ticks = sorted((round(t * 1e9), f"{n}.{clock}") for n, p in plants.items() for t, clock in getattr(p, "ticks", ()))
        if started and ticks:  # FMI 3.0 output clocks: every tick, beside the recording
            _write(folder / "clocks.csv", '"time","clock"\n' + "".join(f"{t / 1e9!r},{c}\n" for t, c in ticks))
            summary["clocks"] = {c: sum(1 for _, k in ticks if k == c) for c in dict.fromkeys(c for _, c in ticks)}
        summary["wall_s"] = round(time.perf_counter() - wall0, 6)
        sources = recorded_sources(driver, scenario, folder) if started else []
        if sources:
            flight = flight_events(scenario, folder, sources)
            if flight is not None:
                summary["flight_events"] = flight
        if started and scenario.expect:
            try:
                judge(scenario, folder, sources, summary)
            except FmulinkError as e:
                summary["expectations_error"] = str(e)
                raise_it = raise_it or e
        if lock is not None:
            try:
                _write(folder / "summary.json", json.dumps(summary, indent=2) + "\n")
            except RecordingError as e:
                if raise_it is None:
                    raise_it = e
            finally:
                release_folder(folder, lock)
    outcome = RunOutcome(summary, result, folder)
    if raise_it is not None:
        raise_it.outcome = outcome
        raise raise_it
    return outcome


def judge(scenario: Scenario, folder: Path, sources: Sequence, summary: dict) -> list[expect.Verdict]:
    """Evaluate the scenario's expectations on the run in ``folder``; the summary gets ``"expectations"``
    (one entry each) and ``"expectations_failed"``."""
    verdicts = expect.evaluate(scenario.expect, expect.recording(scenario, folder / "results.csv", None, sources,
                                                                 summary.get("units")))
    summary["expectations"] = [v.as_dict() for v in verdicts]
    summary["expectations_failed"] = sum(not v.passed for v in verdicts)
    return verdicts


def flight_events(scenario: Scenario, folder: Path, sources: Sequence) -> dict | None:
    """When the vehicle armed, took off, reached each waypoint, entered each mode, landed and disarmed, and
    when each named event fired (cosim.verdicts.moments), from the run's MAVLink log: the vehicle's clock
    (``vehicle_s``) and the simulation's (``sim_s``: the vehicle's clock counts from the run's start; an
    autopilot's follows its physics' frames). None for a log of many vehicles (a fleet's) or none."""
    if any(getattr(s, "fleet", False) for s in sources):
        return None
    try:
        rec = expect.recording(scenario, folder / "results.csv", None, sources)
        times = rec.flight().times
    except FmulinkError:  # a recording cut short: the run's own error is the one reported
        return None
    start = scenario.simulation.start_ns / 1e9
    return {k: {"vehicle_s": t, "sim_s": start + t} for k, t in sorted(times.items(), key=lambda kv: kv[1])}


def claim_folder(folder: Path) -> int:
    """Create the run folder and hold its lock (``.lock``, an exclusive flock, released by the kernel
    if the process dies); a folder another live run holds is a :class:`RecordingError`."""
    import fcntl
    import os

    try:
        folder.mkdir(parents=True, exist_ok=True)
        fd = os.open(folder / ".lock", os.O_RDWR | os.O_CREAT, 0o644)
    except OSError as e:
        raise RecordingError(f"{folder}: cannot write the run folder: {e.strerror}") from None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        holder = os.pread(fd, 32, 0).decode(errors="replace").strip() or "?"
        os.close(fd)
        raise RecordingError(f"{folder}: another run (pid {holder}) is writing this folder; choose another --out") from None
    os.ftruncate(fd, 0)
    os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
    return fd


def release_folder(folder: Path, fd: int) -> None:
    import os

    try:
        os.unlink(folder / ".lock")
    except OSError:
        pass
    os.close(fd)


def _write(path: Path, text: str) -> None:
    try:
        path.write_text(text)
    except OSError as e:
        raise RecordingError(f"{path}: cannot write: {e.strerror}") from None


def ended_by(result: RunResult) -> dict:
    """Who ended the run and when, for the summary: ``{"by": "stop_time" | "plant" | "error", "time_s": ...}``
    (with ``"plant"`` and ``"fmu"`` when a plant asked to terminate)."""
    if result.ended_by is not None:
        return {"by": "plant", **result.ended_by}
    return {"by": "stop_time" if result.complete else "error", "time_s": to_s(result.end_ns)}
