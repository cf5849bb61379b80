"""Tune an autopilot on the plant FMU: paper B's swarm search (§2.4, eq. 24-25) over firmware parameters,
each candidate judged by seeded flights of the real firmware, the result checked on unseen wind.

``fmulink tune FLIGHT --param NAME=LO:HI[:log] ... --method pso|ga`` for a scenario with a ``[firmware]``
table. The search runs over the ranges (log10 of the range for ``:log``), with the one PSO and the one GA
of :mod:`estimators.tuning` (paper B's, with their settings). A candidate's parameters are in place from
boot (``[firmware] params``); it flies the scenario on K seeds (its wind and turbulence drawn per seed,
seeds SEED..SEED+K-1), every flight isolated, on the campaign runner (Dask with ``workers``/``scheduler``);
``--boot once``: each worker's booted firmware flies its next candidate, the candidate's parameters set over
MAVLink before it arms (:mod:`bridge.firmware.kept`).

Fitness = the objective averaged over the seeds, the objective being an expression
(:mod:`cosim.verdicts.expr`) over the flight's metrics: each expectation's measured value by its
``name`` (a name that is an identifier: ``path_error``, ``overshoot_n``), and ``sim_time_s``.
Penalties dominate it, and none stops the tune: each failed expectation adds :data:`FAILED` (an
oscillation, a landing off the mark, a crash are expectations of the flight), a flight that did not
end well (the firmware died or never armed, a timeout, an error) adds :data:`BROKEN`; each is recorded
with its seed and parameters (``result.json`` ``"penalised"``).

Before the swarm flies, a first boot: the scenario flown once as it stands, its stack reading every
tuned parameter from the firmware (``[stack] read_params``). A name the firmware does not have stops
the tune there, named; the values read are the stock parameters (the scenario's own ``params`` where
it sets them), which are one member of the first swarm, so the tune never returns worse than them on
its training seeds.

Checked on unseen wind: the best candidate and the stock parameters flown on H held-out seeds
(SEED + 1000, ...), each metric's mean and p95 and the failed expectations side by side. The output
folder holds ``result.json``, ``convergence.png``, the result in the autopilot's own format
(``tuned.parm``: ArduPilot's ``NAME VALUE`` lines, which ``--defaults`` and MAVProxy's ``param load``
read; ``tuned.params``: PX4's ``param set NAME VALUE`` lines for its shell), and ``tuned.toml``, a
``[firmware] params`` table the flight takes. ``journal.jsonl`` records the settings and every finished
batch, from which a stopped tune resumes (:class:`Journal`).
"""

from __future__ import annotations

import copy
import json
import math
import re
import sys
import time
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Sequence

import numpy as np

from base.errors import ScenarioError
from cosim.campaigns.report import metrics_of
from cosim.campaigns.runner import Runner, run_seed
from cosim.verdicts import expr as ex
from estimators.tuning import METHODS

FAILED = 1e3  # added to a flight's objective per failed expectation
BROKEN = 1e6  # added for a flight that did not end well (an error: the firmware died, never armed, ...)
HELDOUT_OFFSET = 1000  # held-out seeds: SEED + 1000, ...
METHOD_STREAM = {"pso": 0, "ga": 1}
FAMILIES = {"ardupilot": ("ATC_RAT_", "ATC_ANG_", "PSC_"), "px4": ("MC_", "MPC_")}
_PARAM = re.compile(r"^([A-Z][A-Z0-9_]{0,15})=([^:]+):([^:]+)(?::(log))?$")


@dataclass(frozen=True)
class ParamRange:
    """One tuned parameter: its name and range, searched linearly or on log10 (``log``)."""

    name: str
    lo: float
    hi: float
    log: bool = False

    @property
    def bounds(self) -> tuple[float, float]:
        return (math.log10(self.lo), math.log10(self.hi)) if self.log else (self.lo, self.hi)

    def value(self, x: float) -> float:
        """The parameter's value at search coordinate ``x``."""
        return float(10.0 ** x) if self.log else float(x)

    def coordinate(self, v: float) -> float:
        return math.log10(v) if self.log else float(v)


def parse_param(text: str) -> ParamRange:
    """``NAME=LO:HI`` or ``NAME=LO:HI:log``; errors name the argument."""
    m = _PARAM.match(text.strip())
    if m is None:
        raise ScenarioError(f"--param {text!r}: expected NAME=LO:HI or NAME=LO:HI:log (NAME: the firmware's, in "
                            "capitals, at most 16 characters)")
    name, lo, hi, log = m.group(1), m.group(2), m.group(3), bool(m.group(4))
    try:
        lo_v, hi_v = float(lo), float(hi)
    except ValueError:
        raise ScenarioError(f"--param {text!r}: LO and HI must be numbers, got {lo!r} and {hi!r}") from None
    if not (math.isfinite(lo_v) and math.isfinite(hi_v)) or not lo_v < hi_v:
        raise ScenarioError(f"--param {name}: the range {lo_v:g}:{hi_v:g} is empty (LO must be below HI)")
    if log and lo_v <= 0:
        raise ScenarioError(f"--param {name}: a :log range must be positive, got {lo_v:g}:{hi_v:g}")
    return ParamRange(name, lo_v, hi_v, log)


def check_ranges(ranges: Sequence[ParamRange], autopilot: str) -> None:
    """The ranges fit the autopilot: each name in its tunable families, none twice, none negative (every
    gain and limit of those families is documented >= 0)."""
    seen = set()
    for p in ranges:
        if p.name in seen:
            raise ScenarioError(f"--param {p.name}: given twice")
        seen.add(p.name)
        if not p.name.startswith(FAMILIES[autopilot]):
            raise ScenarioError(f"--param {p.name}: not a parameter fmulink tunes on {autopilot} (its families: "
                                f"{', '.join(f + '*' for f in FAMILIES[autopilot])})")
        if p.lo < 0:
            raise ScenarioError(f"--param {p.name}: {p.lo:g} is below the parameter's documented minimum (0)")


# where ArduCopter documents its tuned families' ranges (@Range in the source's comments), under the checkout
ARDUPILOT_DOCS = (("ATC_", "libraries/AC_AttitudeControl/AC_AttitudeControl.cpp"),
                  ("ATC_", "libraries/AC_AttitudeControl/AC_AttitudeControl_Multi.cpp"),
                  ("PSC", "libraries/AC_AttitudeControl/AC_PosControl.cpp"))
_DOC_PARAM = re.compile(r"^\s*//\s*@Param(?:\{[^}]*\})?:\s*(\w+)\s*$")
_DOC_RANGE = re.compile(r"^\s*//\s*@Range(?:\{[^}]*\})?:\s*(\S+)\s+(\S+)")


def documented_limits(fw, firmware: str | None) -> tuple[dict[str, tuple[float | None, float | None]], str]:
    """Each parameter's documented (min, max) where the firmware says them, and where: PX4's build folder
    has its parameters.xml; ArduPilot documents them in its source (``// @Range: LO HI`` under each
    ``// @Param:``), read from the checkout the SITL binary was built in (build/sitl/bin/arducopter);
    ({}, why) when neither is there."""
    try:
        where = fw.located(firmware)
    except ScenarioError:
        return {}, "no firmware"
    out: dict[str, tuple[float | None, float | None]] = {}
    if fw.autopilot == "px4":
        xml = where / "parameters.xml"
        if not xml.is_file():
            return {}, f"no {xml}"
        import xml.etree.ElementTree as ET

        for p in ET.parse(xml).getroot().iter("parameter"):
            lo, hi = p.findtext("min"), p.findtext("max")
            try:
                out[p.get("name")] = (float(lo) if lo is not None else None, float(hi) if hi is not None else None)
            except ValueError:
                continue
        return out, str(xml)
    from bridge.firmware.spec import ardupilot_checkout

    checkout = ardupilot_checkout(where)
    for prefix, rel in ARDUPILOT_DOCS:
        try:
            lines = (checkout / rel).read_text(errors="replace").splitlines()
        except OSError:
            continue
        name = None
        for line in lines:
            m = _DOC_PARAM.match(line)
            if m:
                name = prefix + m.group(1)
                continue
            r = _DOC_RANGE.match(line)
            if r and name is not None:
                try:
                    out.setdefault(name, (float(r.group(1)), float(r.group(2))))
                except ValueError:
                    pass
                name = None
    return out, f"the @Range of ArduPilot's source in {checkout}" if out else f"no ArduPilot source in {checkout}"


def check_limits(ranges: Sequence[ParamRange], limits: dict, where: str) -> None:
    """Each range inside its parameter's documented limits (``where`` names the file they come from)."""
    for p in ranges:
        lo, hi = limits.get(p.name, (None, None))
        if (lo is not None and p.lo < lo) or (hi is not None and p.hi > hi):
            raise ScenarioError(f"--param {p.name}: {p.lo:g}:{p.hi:g} is outside its documented range "
                                f"{'' if lo is None else f'{lo:g}'}:{'' if hi is None else f'{hi:g}'} ({where})")


def objective_of(metrics: dict[str, float], objective: ex.Expr) -> float:
    """The objective's value on one flight's metrics (NaN where one it needs is missing)."""
    if not all(n in metrics for n in objective.names):
        return math.nan
    t = np.zeros(1)
    return float(objective.evaluate({n: np.array([metrics[n]]) for n in objective.names}, t)[0])


@dataclass(frozen=True)
class Flight:
    """The tuned flight as its file says (its tables, includes merged): each candidate's scenario is parsed
    from it with the candidate's parameters in ``[firmware] params``, so its wind is drawn per seed as the
    file draws it."""

    raw: dict
    source: str
    base_dir: Path
    name: str
    firmware: str | None = None  # --firmware PATH
    boot: str | None = None  # --boot each|once ([firmware] boot; None: the file's)

    @classmethod
    def load(cls, path: str | Path, firmware: str | None = None, boot: str | None = None) -> "Flight":
        from cosim.scenario import read

        raw, p = read(path)
        return cls(raw, str(p), p.resolve().parent, p.stem, firmware, boot)

    def scenario(self, params: dict[str, float] | None = None, read: Sequence[str] = ()):
        from bridge import scenario as sc

        raw = copy.deepcopy(self.raw)
        if self.boot is not None:
            raw.setdefault("firmware", {})["boot"] = self.boot
        if params:
            raw.setdefault("firmware", {})["params"] = {**raw.get("firmware", {}).get("params", {}), **params}
        if read:
            raw.setdefault("stack", {})["read_params"] = list(read)
        return sc.parse(raw, self.source, self.base_dir, self.name)


def fly(flight: Flight, out_root: str, item: tuple[int, int, tuple]) -> dict:
    """The flight ``item`` = (candidate, seed, its parameters as (name, value) pairs): its summary."""
    from bridge.sitl import execute

    cand, seed, params = item
    return run_seed(flight.scenario(dict(params)), str(Path(out_root) / f"candidate-{cand}"), seed, isolate=False,
                    execute=partial(execute, firmware=flight.firmware))


def judge(outcomes, objective: ex.Expr) -> list[tuple[float, dict]]:
    """Each flight's fitness (its objective plus the penalties) and its record."""
    out = []
    for o in outcomes:
        cand, seed, params = o.item
        rec = {"candidate": cand, "seed": seed, "params": dict(params)}
        if not o.ok:
            out.append((BROKEN, rec | {"error": o.error}))
            continue
        s = o.value
        failed = [e["name"] for e in s.get("expectations") or () if not e["passed"]]
        value = objective_of(metrics_of(s), objective)
        penalty = FAILED * len(failed) + (BROKEN if not math.isfinite(value) else 0.0)
        rec |= {"objective": value if math.isfinite(value) else None, "failed": failed, "folder": s.get("folder")}
        out.append(((value if math.isfinite(value) else 0.0) + penalty, rec))
    return out


class Journal:
    """A tune's record of what it has flown (``journal.jsonl`` in its folder): its settings, then one line per
    finished batch (its tag and index, the candidates' search coordinates, their fitness, their flights).
    A tune resumed from it (``--resume DIR``) runs the same search with the same draws and takes each
    batch the journal holds instead of flying it again (the candidates of a batch are the same bits: the
    draws and every earlier fitness are), so it ends with the result of a tune that was never stopped;
    only what the stopped tune had not finished is flown."""

    NAME = "journal.jsonl"

    def __init__(self, folder: Path, settings: dict, resume: bool = False):
        self.path = Path(folder) / self.NAME
        self.done: dict[tuple[str, int], dict] = {}
        self.stock: dict | None = None
        if resume:
            if not self.path.is_file():
                raise ScenarioError(f"--resume {folder}: no {self.NAME} there (not a tune's folder)")
            lines = [json.loads(line) for line in self.path.read_text().splitlines() if line.strip()]
            if not lines or lines[0].get("settings") != settings:
                was = lines[0].get("settings") if lines else None
                diff = sorted(k for k in settings if (was or {}).get(k) != settings[k])
                raise ScenarioError(f"--resume {folder}: that tune was started with other settings ("
                                    f"{', '.join(diff) or 'none recorded'}): resume it with the same command")
            for e in lines[1:]:
                if "stock" in e:
                    self.stock = e["stock"]
                elif "batch" in e:
                    self.done[(e["tag"], e["batch"])] = e
        else:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self.path.write_text(json.dumps({"settings": settings}) + "\n")

    def add(self, entry: dict) -> None:
        with self.path.open("a") as f:
            f.write(json.dumps(entry) + "\n")

    def batch(self, tag: str, index: int, X: np.ndarray) -> dict | None:
        """The batch the journal holds at (tag, index), if its candidates are ``X`` exactly."""
        e = self.done.get((tag, index))
        if e is None or np.asarray(e["x"], dtype=float).shape != X.shape or not np.array_equal(np.asarray(e["x"]), X):
            return None
        return e


class FlightFitness:
    """Fitness of a batch of candidates (P x D search coordinates): every candidate flown on every seed,
    all at once on the runner; the mean over the seeds of objective + penalties. Each finished batch goes to
    the ``journal``, and a batch it already holds is taken from it."""

    def __init__(self, flight: Flight, ranges: Sequence[ParamRange], seeds: Sequence[int], runner: Runner,
                 objective: ex.Expr, folder: Path, tag: str = "train", journal: Journal | None = None):
        self.flight, self.ranges, self.seeds, self.runner = flight, list(ranges), list(seeds), runner
        self.objective, self.folder, self.tag, self.journal = objective, folder, tag, journal
        self.flights: list[dict] = []  # every flight's record
        self.calls = 0
        self.replayed = self.replayed_flights = 0  # batches (and their flights) taken from the journal

    def params(self, x: np.ndarray) -> dict[str, float]:
        return {p.name: p.value(float(v)) for p, v in zip(self.ranges, x)}

    def __call__(self, X: np.ndarray) -> np.ndarray:
        X = np.atleast_2d(np.asarray(X, dtype=float))
        index = self.calls
        self.calls += 1
        kept = self.journal.batch(self.tag, index, X) if self.journal is not None else None
        if kept is not None:
            self.replayed += 1
            self.replayed_flights += len(kept["flights"])
            self.flights += kept["flights"]
            return np.asarray(kept["f"], dtype=float)
        base = len(self.flights)
        items = [(base // max(1, len(self.seeds)) + i, seed, tuple(sorted(self.params(x).items())))
                 for i, x in enumerate(X) for seed in self.seeds]
        fn = partial(fly, self.flight, str(self.folder / f"{self.tag}-{index}"))
        judged = judge(self.runner.map(fn, items), self.objective)
        records = [rec for _, rec in judged]
        self.flights += records
        f = np.array([v for v, _ in judged], dtype=float).reshape(len(X), len(self.seeds)).mean(axis=1)
        if self.journal is not None:
            self.journal.add({"tag": self.tag, "batch": index, "x": X.tolist(), "f": f.tolist(), "flights": records})
        return f


def first_boot(flight: Flight, scenario, ranges: Sequence[ParamRange], runner: Runner,
               folder: Path) -> dict[str, float]:
    """The stock values of the tuned parameters: the scenario's own, else as the firmware reads them on a
    first boot (one flight whose stack reads them); a name the firmware lacks is an error, named."""
    from bridge.sitl import execute

    fw = scenario.section("firmware")
    wanted = [p.name for p in ranges if p.name not in fw.params]
    stock = {p.name: float(fw.params[p.name]) for p in ranges if p.name in fw.params}
    if not wanted:
        return stock
    probe = flight.scenario({}, wanted)
    seed = scenario.simulation.seed if scenario.simulation.seed is not None else 1
    [o] = runner.map(partial(run_seed, probe, str(folder / "first-boot"), isolate=False,
                             execute=partial(execute, firmware=flight.firmware)), [seed])
    s = o.value if o.ok else None
    if s is None:
        try:
            s = json.loads((folder / "first-boot" / f"seed-{seed}" / "summary.json").read_text())
        except (OSError, ValueError):
            s = {}
    read = (s.get("stack") or {}).get("params")
    if read is None:
        raise ScenarioError(f"tune: the first boot read no parameters from {fw.autopilot}: "
                            f"{o.error or (s.get('stack') or {}).get('error') or 'no stack summary'}")
    missing = [n for n in wanted if n not in read]
    if missing:
        raise ScenarioError(f"--param {missing[0]}: {fw.autopilot} has no parameter of that name (asked on its "
                            f"first boot: PARAM_REQUEST_READ had no answer)" + (
                                f"; also missing: {', '.join(missing[1:])}" if len(missing) > 1 else ""))
    return stock | {n: float(read[n]) for n in wanted}


def optimise(method: str, fitness, bounds, iterations: int, swarm: int, seed: int, start, bar: bool):
    """The one PSO / GA of estimators.tuning, its own stream (seed, method), a progress bar on a terminal."""
    rng = np.random.default_rng([seed, METHOD_STREAM[method]])
    progress, pbar = None, None
    if bar and sys.stderr.isatty():
        from tqdm import tqdm

        pbar = tqdm(total=iterations, desc=f"tune {method}", unit="it", file=sys.stderr, leave=False)

        def advanced(i, best):
            pbar.update(1)
            pbar.set_postfix(best=f"{best:.4g}")
        progress = advanced
    size = {"pso": {"swarm": swarm}, "ga": {"population": swarm}}[method]
    try:
        return METHODS[method](fitness, bounds, iterations=iterations, rng=rng, progress=progress, start=start,
                               **size)
    finally:
        if pbar is not None:
            pbar.close()


def summarise(flights: Sequence[dict], objective: str) -> dict:
    """One candidate's flights: the objective's mean and p95, the failed expectations, the errors."""
    values = [f["objective"] for f in flights if f.get("objective") is not None]
    x = np.asarray(values, dtype=float)
    return {"flights": len(flights), "objective": objective,
            "mean": float(x.mean()) if len(x) else None, "p95": float(np.percentile(x, 95)) if len(x) else None,
            "failed": sorted({n for f in flights for n in f.get("failed") or ()}),
            "errors": [f"seed {f['seed']}: {f['error']}" for f in flights if f.get("error")]}


def tune(flight: Flight, ranges: Sequence[ParamRange], method: str = "pso", iterations: int = 6, swarm: int = 8,
         seeds: int = 2, heldout: int = 8, objective: str = "path_error", workers=None, scheduler=None,
         folder: Path | None = None, bar: bool = True, resume: bool = False) -> dict:
    """``fmulink tune FLIGHT --param ...``: the JSON-ready result (see the module docstring)."""
    scenario = flight.scenario()
    fw = scenario.section("firmware")
    if fw is None:
        raise ScenarioError(f"{scenario.source}: tune --param tunes a firmware flight's parameters: the scenario "
                            "needs a [firmware] table")
    if method not in METHODS:
        raise ScenarioError(f"--method must be one of {', '.join(METHODS)}, got {method!r}")
    if not ranges:
        raise ScenarioError("tune: give at least one --param NAME=LO:HI")
    check_ranges(ranges, fw.autopilot)
    check_limits(ranges, *documented_limits(fw, flight.firmware))
    obj = ex.parse(objective, "--objective")
    names = {e.name for e in scenario.expect} | {"sim_time_s"}
    unknown = sorted(n for n in obj.names if n not in names)
    if unknown:
        raise ScenarioError(f"--objective {objective!r}: {unknown[0]} is no metric of {scenario.name} (its "
                            f"expectations' names and sim_time_s: {', '.join(sorted(names))})")
    folder = Path(folder) if folder is not None else Path("runs") / f"tune-{scenario.name}-{method}"
    t0 = time.perf_counter()
    seed = scenario.simulation.seed if scenario.simulation.seed is not None else 1
    train_seeds = [seed + k for k in range(seeds)]
    held_seeds = [seed + HELDOUT_OFFSET + k for k in range(heldout)]
    bounds = [p.bounds for p in ranges]
    settings = {"scenario": flight.source, "params": [p.__dict__ for p in ranges], "method": method,
                "iterations": iterations, "swarm": swarm, "seeds": seeds, "heldout": heldout, "objective": objective,
                "boot": fw.boot}
    journal = Journal(folder, settings, resume)
    with Runner(workers, scheduler) as runner:
        stock, booted = journal.stock, 0
        if stock is None:
            stock = first_boot(flight, scenario, ranges, runner, folder)
            booted = int(any(p.name not in fw.params for p in ranges))
            journal.add({"stock": stock})
        start = np.array([[p.coordinate(stock[p.name]) for p in ranges]])
        outside = [p.name for p, c in zip(ranges, start[0]) if not p.bounds[0] <= c <= p.bounds[1]]
        train = FlightFitness(flight, ranges, train_seeds, runner, obj, folder, journal=journal)
        res = optimise(method, train, bounds, iterations, swarm, seed, start, bar)
        best = train.params(res.x)
        t1 = time.perf_counter()
        held, held_replayed = {}, 0
        if heldout:
            check = FlightFitness(flight, ranges, held_seeds, runner, obj, folder, tag="heldout", journal=journal)
            check(np.vstack([res.x, np.clip(start[0], [b[0] for b in bounds], [b[1] for b in bounds])]))
            by = {0: [], 1: []}
            for f in check.flights:
                by[f["candidate"] % 2].append(f)
            held = {"tuned": summarise(by[0], objective), "stock": summarise(by[1], objective)}
            held_replayed = check.replayed_flights
    flights = train.flights
    out = {"scenario": scenario.name, "autopilot": fw.autopilot, "boot": fw.boot, "method": method,
           "iterations": iterations,
           "swarm": swarm, "objective": objective, "params": [p.__dict__ for p in ranges],
           "stock": stock, "stock_outside_ranges": outside, "best": best, "best_fitness": res.f,
           "history": res.history, "evaluations": res.evaluations, "seeds": train_seeds,
           "heldout_seeds": held_seeds, "heldout": held, "flights": len(flights),
           "penalised": [f for f in flights if f.get("error") or f.get("failed")],
           "resumed_batches": train.replayed,
           "tune_s": t1 - t0, "wall_s": time.perf_counter() - t0}
    flown = (len(flights) - train.replayed_flights + sum(h["flights"] for h in held.values()) - held_replayed
             + booted)  # this run's own flights (not those taken from the journal)
    out["flights_flown"] = flown
    out["flights_per_min"] = 60.0 * flown / max(out["wall_s"], 1e-9)
    if held and held["tuned"]["mean"] is not None and held["stock"]["mean"]:
        out["heldout_vs_stock"] = held["tuned"]["mean"] / held["stock"]["mean"]
    return out


def write_outputs(out: dict, folder: Path, command: str) -> None:
    """result.json, convergence.png, tuned.parm or tuned.params (the autopilot's own), tuned.toml."""
    from experiments.pso import convergence_plot

    folder.mkdir(parents=True, exist_ok=True)
    (folder / "result.json").write_text(json.dumps(out, indent=1) + "\n")
    convergence_plot(folder / "convergence.png", {out["method"]: out["history"]},
                     f"fmulink tune {out['scenario']}: {out['method']}, swarm {out['swarm']}, "
                     f"{len(out['seeds'])} seeds", ylabel=f"best fitness: mean {out['objective']} + penalties")
    head = f"# written by: {command}\n# training fitness {out['best_fitness']:.4g} on seeds {out['seeds']}\n"
    best = out["best"]
    if out["autopilot"] == "ardupilot":
        (folder / "tuned.parm").write_text(head + "".join(f"{k} {v:.6g}\n" for k, v in best.items()))
    else:
        (folder / "tuned.params").write_text(head + "".join(f"param set {k} {v:.6g}\n" for k, v in best.items()))
    (folder / "tuned.toml").write_text(head + "[firmware]\nparams = { " + ", ".join(
        f"{k} = {v:.6g}" for k, v in best.items()) + " }\n")


def table(out: dict) -> str:
    lines = [f"tune {out['scenario']} ({out['autopilot']}): {out['method']}, {out['iterations']} iterations of "
             f"{out['swarm']}, seeds {out['seeds']}, objective {out['objective']}; {out['flights']} flights, "
             f"{out['flights_per_min']:.1f} per minute, {out['wall_s']:.0f} s"]
    for k, v in out["best"].items():
        lines.append(f"  {k:<18} stock {out['stock'].get(k, float('nan')):<10.4g} tuned {v:.4g}")
    lines.append(f"  training fitness: {out['best_fitness']:.4g} (penalised flights: {len(out['penalised'])})")
    for who in ("stock", "tuned"):
        h = out["heldout"].get(who)
        if h:
            lines.append(f"  held-out {who:<6}: mean {h['mean'] if h['mean'] is None else round(h['mean'], 4)}, "
                         f"p95 {h['p95'] if h['p95'] is None else round(h['p95'], 4)}, failed "
                         f"{', '.join(h['failed']) or 'none'}" + (f", errors {len(h['errors'])}" if h["errors"] else ""))
    if "heldout_vs_stock" in out:
        lines.append(f"  heldout_vs_stock: {out['heldout_vs_stock']:.3f}")
    return "\n".join(lines)
