"""A campaign's or a suite test's picture (``report.png``), from its report (:mod:`cosim.campaigns.report`).

- the map: every flight's path (north up, east right, from each run's ``results.csv`` track columns) on
  one set of axes, the planned path dashed, the failed flights in red over the passed in blue;
- each metric against each value drawn per seed (path error against wind speed, ...), the failed
  flights in red, the expectation's bounds drawn as lines; a metric with no drawn values beside it:
  its histogram with the bounds;
- the unit of every axis: a metric's from its expectation (the columns' declared units,
  :func:`cosim.verdicts.expr.unit_of`), a drawn value's from the FMU that declares it, seconds for the
  times; an axis whose unit nothing declares says so.
"""

from __future__ import annotations

from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from base.errors import FmulinkError, RecordingError

from cosim.verdicts.expect import CsvColumns

MAX_MAP_FLIGHTS = 400  # paths drawn on the map (the failed first): a bigger campaign's map shows a sample
MAX_POINTS = 2000  # samples per path (evenly thinned)
PASSED, FAILED = "tab:blue", "tab:red"


def axis_label(name: str, unit: str | None) -> str:
    """``name (unit)``; a number with no unit ``name (-)``; one whose unit nothing declares says so."""
    if unit is None:
        return f"{name} (unit not declared)"
    return f"{name} ({unit or '-'})"


def paths(runs: Sequence[Mapping], track: Sequence[str]) -> list[tuple[bool, np.ndarray, np.ndarray]]:
    """(failed, north, east) of each run whose results.csv has the ``track`` columns, the failed first."""
    out = []
    for row in sorted(runs, key=lambda r: not failed(r)):
        if len(out) >= MAX_MAP_FLIGHTS or not row.get("folder"):
            continue
        csv = Path(row["folder"]) / "results.csv"
        if not csv.is_file():
            continue
        try:
            src = CsvColumns(csv)
            if not all(src.group(c) for c in track[:2]):
                continue
            _, cols = src.read(CsvColumns.GROUP, list(track[:2]))
        except (FmulinkError, OSError, ValueError):
            continue  # a run cut short beyond reading: it is in the table, not on the map
        n, e = cols[track[0]], cols[track[1]]
        step = max(1, len(n) // MAX_POINTS)
        out.append((failed(row), n[::step], e[::step]))
    return out


def failed(row: Mapping) -> bool:
    return row.get("status") != "ok" or bool(row.get("expectations_failed"))


def draw(report: Mapping, path: Path, title: str, track: Sequence[str] | None = None,
         planned: Sequence[Sequence[float]] | None = None) -> Path | None:
    """``report``'s picture into ``path`` (None if there is nothing to draw)."""
    from matplotlib.figure import Figure  # no pyplot: no GUI backend, no global figure registry

    runs = report["runs"]
    flown = paths(runs, track) if track is not None and len(track) >= 2 else []
    metrics = [m for m in report["metrics"] if m != "wall_s"]  # the wall time is the machine's, not the flight's
    drawn = sorted({k for r in runs for k in (r.get("drawn") or {})})
    if not flown and not metrics:
        return None
    ncols = max(1, len(drawn))
    rows = (1 if flown else 0) + len(metrics)
    fig = Figure(figsize=(max(8.0, 3.6 * ncols), 3.2 * rows + (1.6 if flown else 0)))
    grid = fig.add_gridspec(rows, ncols, height_ratios=([2.0] if flown else []) + [1.0] * len(metrics))
    r0 = 0
    if flown:
        ax = fig.add_subplot(grid[0, :])
        _map(ax, flown, planned, track)
        r0 = 1
    units = report.get("units") or {}
    for i, name in enumerate(metrics):
        info = report["metrics"][name]
        unit = info.get("unit", "s" if name in ("sim_time_s", "wall_s") else None)
        lo, hi = info.get("min_bound"), info.get("max_bound")
        ylabel = axis_label(name, unit)
        if not drawn:
            ax = fig.add_subplot(grid[r0 + i, :])
            _histogram(ax, runs, name, ylabel, lo, hi)
            continue
        for j, key in enumerate(drawn):
            ax = fig.add_subplot(grid[r0 + i, j])
            _scatter(ax, runs, key, name, lo, hi)
            ax.set_xlabel(axis_label(key.rsplit(".", 1)[-1], units.get(key)), fontsize=8)
            if j == 0:
                ax.set_ylabel(ylabel, fontsize=8)
    n_failed = sum(failed(r) for r in runs)
    fig.suptitle(f"{title}: {len(runs)} flights, {n_failed} failed", fontsize=11)
    fig.tight_layout()
    try:
        fig.savefig(path, dpi=80)
    except OSError as e:
        raise RecordingError(f"{path}: cannot write: {e.strerror}") from None
    return path


def _map(ax, flown, planned, track) -> None:
    for bad, n, e in sorted(flown, key=lambda f: f[0]):  # the failed drawn last, on top
        ax.plot(e, n, color=FAILED if bad else PASSED, lw=1.4 if bad else 0.8, alpha=0.9 if bad else 0.5)
        ax.plot(e[:1], n[:1], "o", color="black", ms=3)
    from matplotlib.lines import Line2D

    handles = [Line2D([], [], color=PASSED, label="passed"), Line2D([], [], color=FAILED, label="failed")]
    if planned:
        pts = np.asarray(planned, dtype=float)
        handles += ax.plot(pts[:, 1], pts[:, 0], "--", color="black", lw=1.0, label="planned")
    ax.legend(handles=handles, fontsize=8, loc="best")
    ax.set_xlabel(f"east: {track[1]} (m)", fontsize=8)
    ax.set_ylabel(f"north: {track[0]} (m)", fontsize=8)
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(alpha=0.3)
    ax.set_title("every flight's path", fontsize=9, loc="left")


def _bounds(ax, lo, hi, horizontal: bool) -> None:
    line = ax.axhline if horizontal else ax.axvline
    for b, what in ((lo, "min"), (hi, "max")):
        if b is not None:
            line(b, color="black", ls=":", lw=1.0, label=f"bound ({what} {b:g})")


def _scatter(ax, runs, key, name, lo, hi) -> None:
    for bad in (False, True):
        pts = [(r["drawn"][key], r["metrics"][name]) for r in runs if failed(r) == bad
               and key in (r.get("drawn") or {}) and name in (r.get("metrics") or {})
               and isinstance(r["drawn"][key], (int, float))]
        if pts:
            x, y = zip(*pts)
            ax.scatter(x, y, s=14, color=FAILED if bad else PASSED, label="failed" if bad else "passed", zorder=3)
    _bounds(ax, lo, hi, horizontal=True)
    ax.grid(alpha=0.3)
    ax.tick_params(labelsize=7)
    ax.set_title(name, fontsize=8, loc="left")


def _histogram(ax, runs, name, label, lo, hi) -> None:
    for bad in (False, True):
        x = [r["metrics"][name] for r in runs if failed(r) == bad and name in (r.get("metrics") or {})]
        if x:
            ax.hist(x, bins=min(20, max(5, len(x) // 2)), color=FAILED if bad else PASSED, alpha=0.7,
                    label="failed" if bad else "passed")
    _bounds(ax, lo, hi, horizontal=False)
    ax.set_xlabel(label, fontsize=8)
    ax.set_ylabel("flights", fontsize=8)
    ax.tick_params(labelsize=7)
    ax.grid(alpha=0.3)
    ax.set_title(name, fontsize=8, loc="left")
