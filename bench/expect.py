"""expect: the cost of a run's verdict, 20 expectations on a 10^6-row results.csv, against reading it.

The file is what a long physics run writes (``cosim.observers.CsvRecorder``): 10^6 rows of 20
columns (a quadrotor's truth and sensors, synthetic but of the same shape). The anchor is how a user
reads it today, ``fmpy.util.read_csv`` (every column); ours is ``cosim.verdicts.expect.evaluate`` with 20
``[[expect]]`` entries of every value kind (always, eventually ... for, at_end, windows, derived
quantities through the expression language, the path distance) reading the 6 columns they name.
Rounds alternate the two; medians.

Ratios: ``expect_vs_read_csv`` (the check's time over read_csv's, target <= 1.5: checking costs barely
more than reading) and ``peak_vs_columns`` (the check's peak traced memory, tracemalloc, over the bytes
of the columns it reads, time included, target < 2).
"""

from __future__ import annotations

import statistics
import tempfile
import time
import tracemalloc
from pathlib import Path

import numpy as np

ROWS = 1_000_000
COLUMNS = ["x", "y", "z", "vx", "vy", "vz", "roll", "pitch", "yaw", "p", "q", "r", "on_ground", "w1", "w2", "w3",
           "w4", "accel_z", "baro_pressure", "m1"]
EXPECT = """
[simulation]
stop_time = 4000.0
step = 0.004
[plants.quad]
fmu = "quadrotor"
[output]
track = ["x", "y", "z"]
""" + "".join(f"[[expect]]\n{e}\n" for e in [
    'value = "altitude"\nmin = 4.0\nmax = 6.0\nduring = [100.0, 3900.0]',
    'value = "altitude"\nmin = 4.9\nwhen = "eventually"\nfor = 10.0',
    'value = "speed"\nmax = 3.0',
    'value = "climb"\nmax = 2.0\nmin = -2.0',
    'value = "path_error"\nmax = 2.0\npath = [[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0], [0.0, 0.0]]',
    'value = "hypot(x - 10, y)"\nmax = 0.5\nwhen = "eventually"',
    'value = "deg(roll)"\nmin = -30.0\nmax = 30.0',
    'value = "deg(pitch)"\nmin = -30.0\nmax = 30.0',
    'value = "abs(deg(wrap(yaw)))"\nmax = 180.0',
    'value = "hypot(vx, vy)"\nmax = 5.0\nduring = [0.0, 2000.0]',
    'value = "x"\nmin = -1.0\nmax = 11.0',
    'value = "y"\nmin = -1.0\nmax = 11.0',
    'value = "-z"\nmin = 4.0\nwhen = "at_end"',
    'value = "x"\nmin = 9.5\nwhen = "eventually"\nby = 1000.0',
    'value = "sqrt(roll^2 + pitch^2)"\nmax = 0.6',
    'value = "rate(x)"\nmax = 3.0\nmin = -3.0',
    'value = "max(abs(roll), abs(pitch))"\nmax = 0.6',
    'value = "altitude"\nmax = 5.5\nwhen = "at_end"',
    'value = "z"\nmax = 0.0',
    'value = "min(x, y)"\nmin = -2.0\nduring = [500.0, 1500.0]',
])


def make_csv(path: Path, rows: int = ROWS) -> None:
    """A quadrotor-shaped results.csv: a 10 m square at 5 m, slowly, with small attitude motion."""
    from cosim.observers import CsvRecorder

    rec = CsvRecorder(path)
    rec.start(COLUMNS)
    rng = np.random.default_rng(1)
    step = 4_000_000
    block = 100_000
    for b0 in range(0, rows, block):
        n = min(block, rows - b0)
        k = np.arange(b0, b0 + n)
        t = k * step / 1e9
        s = (t / 100.0) % 4.0
        x = np.clip(np.where(s < 1, s, np.where(s < 2, 1.0, np.where(s < 3, 3 - s, 0.0))), 0, 1) * 10
        y = np.clip(np.where(s < 1, 0.0, np.where(s < 2, s - 1, np.where(s < 3, 1.0, 4 - s))), 0, 1) * 10
        v = np.empty((n, len(COLUMNS)))
        v[:, 0], v[:, 1], v[:, 2] = x, y, -5.0 + 0.01 * np.sin(t)
        v[:, 3:6] = rng.normal(0, 0.1, (n, 3))
        v[:, 6:9] = rng.normal(0, 0.02, (n, 3))
        v[:, 9:12] = rng.normal(0, 0.05, (n, 3))
        v[:, 12] = 0.0
        v[:, 13:17] = 550.0 + rng.normal(0, 5, (n, 4))
        v[:, 17] = -9.80665 + rng.normal(0, 0.05, n)
        v[:, 18] = 101325.0 - 60.0 + rng.normal(0, 1, n)
        v[:, 19] = 0.5
        rec.samples(k * step, v)
    rec.finish(True)


def ours(csv: Path, scenario) -> float:
    """Seconds of one check."""
    from cosim.verdicts import expect

    t0 = time.perf_counter()
    verdicts = expect.evaluate(scenario.expect, expect.recording(scenario, csv))
    dt = time.perf_counter() - t0
    assert len(verdicts) == 20
    return dt


def memory(csv: Path, scenario) -> tuple[int, int]:
    """(peak traced bytes, bytes of the columns read) of one check, in a pass of its own (tracing
    slows every allocation, so the timed rounds run without it)."""
    from cosim.verdicts import expect

    tracemalloc.start()
    rec = expect.recording(scenario, csv)
    expect.evaluate(scenario.expect, rec)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    return peak, rec.sources[0].bytes_read


def anchor(csv: Path) -> float:
    from fmpy.util import read_csv

    t0 = time.perf_counter()
    r = read_csv(str(csv))
    dt = time.perf_counter() - t0
    assert len(r) == ROWS
    return dt


def run(rounds: int = 3, steps: int | None = None) -> dict:
    from bridge import scenario as sc

    rows = steps or ROWS
    with tempfile.TemporaryDirectory(prefix="fmulink-bench-expect-") as d:
        csv = Path(d) / "results.csv"
        make_csv(csv, rows)
        spec = Path(d) / "expect.toml"
        spec.write_text(EXPECT)
        scenario = sc.load(spec)
        mine, theirs = [], []
        for _ in range(rounds):
            mine.append(ours(csv, scenario))
            if rows == ROWS:
                theirs.append(anchor(csv))
        peak, read = memory(csv, scenario)
        size = csv.stat().st_size
    ours_s = statistics.median(mine)
    anchor_s = statistics.median(theirs) if theirs else float("nan")
    return {
        "bench": "expect",
        "ratios": {"expect_vs_read_csv": ours_s / anchor_s, "peak_vs_columns": peak / read},
        "targets": {"expect_vs_read_csv": "<= 1.5", "peak_vs_columns": "< 2"},
        "seconds": {"expect": ours_s, "fmpy_read_csv": anchor_s},
        "rows": rows, "columns_in_file": len(COLUMNS), "columns_read": read // (8 * rows) if rows else 0,
        "csv_bytes": size, "peak_bytes": peak, "read_bytes": read, "expectations": 20, "rounds": rounds,
    }


def table(r: dict) -> str:
    lines = [f"expect: 20 expectations on a {r['rows']:,}-row results.csv ({r['columns_in_file']} columns, "
             f"{r['csv_bytes'] / 1e6:.0f} MB), {r['rounds']} alternating rounds (medians)",
             f"  check (reads {r['columns_read']} columns)   {r['seconds']['expect']:>8.3f} s",
             f"  fmpy.util.read_csv         {r['seconds']['fmpy_read_csv']:>8.3f} s",
             f"  peak traced memory         {r['peak_bytes'] / 1e6:>8.1f} MB (columns read: "
             f"{r['read_bytes'] / 1e6:.1f} MB)"]
    for k, v in r["ratios"].items():
        lines.append(f"  {k:<24}{v:>10.3f}  target {r['targets'][k]}")
    return "\n".join(lines)
