"""Observers of a run (the :class:`cosim.master.Observer` protocol): CSV recorder, PNG plot, memory.

``CsvRecorder`` writes the FMI cross-check CSV layout that ``fmpy.util.read_csv`` reads: a header of
quoted names starting with ``"time"``, one row per sample, values as shortest round-trip decimals
(``repr``), so reading the file back gives the recorded doubles exactly. Rows are appended to the
file in chunks while the run goes, so a run that fails keeps everything recorded up to the failure,
and a run killed outright (SIGKILL, a power-off of the process) loses at most the rows of the chunk
in hand: a chunk is written when it holds ``chunk`` rows (at most 1000) or spans one second of
simulated time, whichever comes first, as whole lines in one ``os.write``. Every row but the last is
whole; a kill that lands during that write may cut the chunk short (Linux ends a write to a file at a
fatal signal between pages), so the file's last line can be a partial row. Readers of a killed run
read up to the last newline (``fmulink check`` does). A write that fails (a full disk, a file size
limit) raises :class:`RecordingError` naming the file and the reason.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Sequence

import numba
import numpy as np

from base.clock import NS_PER_S
from base.errors import RecordingError

from cosim.floats import CsvText
from cosim.plot_layout import fit_margins

MANY_TRACKS = 12  # past this many paths, a plot draws them as collections, with no legend

MAX_LOST_ROWS = 1000  # a kill loses at most this many rows ...
MAX_LOST_NS = NS_PER_S  # ... or this much simulated time, whichever is less


class CsvRecorder:
    """Writes every sample to ``path`` (see module doc); ``chunk`` rows are buffered between writes."""

    def __init__(self, path: str | Path, chunk: int = 512):
        self.path = Path(path)
        self.chunk = min(chunk, MAX_LOST_ROWS)
        self._fd: int | None = None
        self.rows = 0

    def start(self, columns: Sequence[str]) -> None:
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        except OSError as e:
            raise RecordingError(f"{self.path}: cannot write: {e.strerror}") from None
        self._times = np.empty(self.chunk, dtype=np.int64)
        self._buf = np.empty((self.chunk, len(columns)))
        self._n = 0
        self._size = 0  # bytes of whole rows on disk
        self._text = CsvText(self.chunk, len(columns))
        self._write((",".join(f'"{c}"' for c in ["time", *columns]) + "\n").encode())

    def _write(self, data: bytes | memoryview) -> None:
        whole = len(data)
        try:
            while data:
                data = data[os.write(self._fd, data):]
        except OSError as e:  # EFBIG (a file size limit), ENOSPC, EIO: cut back to the last whole row
            try:
                os.ftruncate(self._fd, self._size)
            except OSError:
                pass
            raise RecordingError(f"{self.path}: cannot write: {e.strerror} (kept: {self.rows} rows)") from None
        self._size += whole

    def sample(self, time_ns: int, values: np.ndarray) -> None:
        self._buf[self._n] = values
        self._times[self._n] = time_ns
        self._n += 1
        if self._n == self.chunk or time_ns - self._times[0] >= MAX_LOST_NS:
            self._flush()

    def samples(self, times_ns: np.ndarray, values: np.ndarray) -> None:
        """Many samples at once (the compiled stepping path hands over blocks it cut by the same rule)."""
        self._flush()
        self._write(self._text.rows(times_ns, values))
        self.rows += len(times_ns)

    def _flush(self) -> None:
        if not self._n:
            return
        n, self._n = self._n, 0
        self._write(self._text.rows(self._times[:n], self._buf[:n]))
        self.rows += n

    def finish(self, complete: bool) -> None:
        if self._fd is None:
            return
        try:
            self._flush()
        except RecordingError:
            if complete:
                raise
            # the run already failed (perhaps on this very file): its error is the one reported
        finally:
            os.close(self._fd)
            self._fd = None


class MemoryRecorder:
    """Keeps every sample in memory; :meth:`result` gives a structured array like ``fmpy.simulate_fmu``."""

    def start(self, columns: Sequence[str]) -> None:
        self.columns = list(columns)
        self.times: list[int] = []
        self._rows: list[np.ndarray] = []
        self.complete = None

    def sample(self, time_ns: int, values: np.ndarray) -> None:
        self.times.append(time_ns)
        self._rows.append(values.copy())

    def samples(self, times_ns: np.ndarray, values: np.ndarray) -> None:
        self.times.extend(times_ns.tolist())
        self._rows.append(values.copy())  # one 2-D block

    def finish(self, complete: bool) -> None:
        self.complete = complete

    @property
    def values(self) -> np.ndarray:
        """Samples as a 2-D array, one row per sample (without the time)."""
        if not self._rows:
            return np.zeros((0, len(self.columns)))
        return np.vstack(self._rows).reshape(len(self.times), len(self.columns))

    def result(self) -> np.ndarray:
        dtype = np.dtype([("time", np.float64)] + [(c, np.float64) for c in self.columns])
        out = np.empty(len(self.times), dtype=dtype)
        out["time"] = np.array(self.times, dtype=np.int64) / NS_PER_S
        vals = self.values
        for i, c in enumerate(self.columns):
            out[c] = vals[:, i]
        return out


class PlotObserver:
    """Writes a PNG at the end of the run (also of a failed run): one panel per chosen column, and with
    ``path`` = (north, east, down) columns a north-east path and the altitude over time beside them.

    It keeps at most ``2 * max_points`` samples in memory however long the run: past that it keeps
    every second one and samples half as often (a plot has far fewer pixels; memory stays flat)."""

    def __init__(self, path: str | Path, variables: Sequence[str] | None = None, title: str = "", max_panels: int = 8,
                 track: Sequence[str] | None = None, max_points: int = 20_000,
                 tracks: Sequence[Sequence[str]] | None = None):
        self.path = Path(path)
        self.variables = list(variables) if variables is not None else None
        self.title = title
        self.max_panels = max_panels
        # the paths drawn (north, east[, down] each): several for a fleet, with their separation
        self.tracks = [list(t) for t in tracks] if tracks else ([list(track)] if track else [])
        self.track = self.tracks[0] if self.tracks else []
        self.max_points = max_points

    def start(self, columns: Sequence[str]) -> None:
        chosen = self.variables if self.variables is not None else list(columns)[: self.max_panels]
        traced = [c for t in self.tracks for c in t]
        missing = [v for v in chosen + traced if v not in columns]
        if missing:
            from base.errors import ScenarioError

            raise ScenarioError(f"plot: not recorded: {', '.join(missing)} (recorded: {', '.join(columns)})")
        self._idx = [list(columns).index(v) for v in chosen + traced]
        self._names = chosen
        self._t = np.empty(2 * self.max_points, dtype=np.int64)  # preallocated: memory stays flat
        self._v = np.empty((2 * self.max_points, len(self._idx)))
        self._n = 0
        self._stride, self._seen = 1, 0

    def sample(self, time_ns: int, values: np.ndarray) -> None:
        self._seen += 1
        if (self._seen - 1) % self._stride:
            return
        n = self._n
        self._t[n] = time_ns
        self._v[n] = values[self._idx]
        self._n = n + 1
        if self._n == len(self._t):
            self._halve()

    def samples(self, times_ns: np.ndarray, values: np.ndarray) -> None:
        """Many samples at once: the same ones kept as by :meth:`sample` one at a time."""
        i, rows = 0, len(times_ns)
        while i < rows:
            keep = np.arange(i + (-self._seen) % self._stride, rows, self._stride)[: len(self._t) - self._n]
            if not len(keep):
                self._seen += rows - i
                return
            n, k = self._n, len(keep)
            self._t[n:n + k] = times_ns[keep]
            self._v[n:n + k] = values[keep][:, self._idx]
            self._n = n + k
            self._seen += int(keep[-1]) + 1 - i
            i = int(keep[-1]) + 1
            if self._n == len(self._t):
                self._halve()

    def _halve(self) -> None:
        """Keep every second sample, sample half as often from now on."""
        n = self._n
        half = n // 2
        self._t[:half] = self._t[:n:2]
        self._v[:half] = self._v[:n:2]
        self._n = half
        self._stride *= 2

    def finish(self, complete: bool) -> None:
        from matplotlib.figure import Figure  # no pyplot: no GUI backend, no global figure registry

        n = max(1, len(self._names))
        t = self._t[: self._n] / NS_PER_S
        v = self._v[: self._n]
        if self.tracks:
            dims = len(self.track)
            below = (dims == 3) + (len(self.tracks) > 1)  # altitude, separation panels under the path
            n_rows = max(n, 2 * below + 1)  # room for them under the path however few the columns beside it
            fig = Figure(figsize=(13, 1.6 + 1.4 * max(n_rows, 4)))
            grid = fig.add_gridspec(n_rows, 2, width_ratios=(1, 1.4))
            top = n_rows if not below else max(1, n_rows - max(1, n_rows // 3) * below)
            path = fig.add_subplot(grid[:top, 0])
            paths, col = [], n
            for tr in self.tracks:
                paths.append(v[:, col:col + len(tr)])
                col += len(tr)
            many = len(paths) > MANY_TRACKS  # a fleet: collections, not three artists a vehicle
            if not many:
                for tr, p in zip(self.tracks, paths):
                    label = tr[0].rpartition(".")[0] or None if len(self.tracks) > 1 else None
                    line, = path.plot(p[:, 1], p[:, 0], lw=1.0, label=label)
                    path.plot(p[:1, 1], p[:1, 0], "o", color=line.get_color(), ms=4)
                    path.plot(p[-1:, 1], p[-1:, 0], "s", color=line.get_color(), ms=4)
            else:  # one collection of paths, one of starts, one of ends
                from matplotlib.collections import LineCollection

                colors = [f"C{k % 10}" for k in range(len(paths))]
                if len(t):
                    path.add_collection(LineCollection([np.column_stack([p[:, 1], p[:, 0]]) for p in paths],
                                                       colors=colors, linewidths=1.0))
                    path.scatter([p[0, 1] for p in paths], [p[0, 0] for p in paths], s=12, c=colors, marker="o")
                    path.scatter([p[-1, 1] for p in paths], [p[-1, 0] for p in paths], s=12, c=colors, marker="s")
                    path.autoscale_view()
            path.set(xlabel="east [m]", ylabel="north [m]", aspect="equal",
                     title="path (north-east; o start, s end)")
            path.grid(True, alpha=0.3)
            if 1 < len(self.tracks) <= MANY_TRACKS:
                path.legend(fontsize=7)
            rows = [top + i * ((n_rows - top) // max(below, 1)) for i in range(below)] + [n_rows]
            panel = 0
            if dims == 3:
                alt = fig.add_subplot(grid[rows[panel]:rows[panel + 1], 0])
                if not many:
                    for p in paths:
                        alt.plot(t, -p[:, 2], lw=1.0)
                else:
                    alt.add_collection(LineCollection([np.column_stack([t, -p[:, 2]]) for p in paths], colors=colors,
                                                      linewidths=1.0))
                    alt.autoscale_view()
                alt.set(xlabel="time [s]", ylabel="altitude [m]")
                alt.grid(True, alpha=0.3)
                panel += 1
            if len(self.tracks) > 1:
                closest, _ = separation(np.stack([p[:, :2] for p in paths], axis=1))
                sep = fig.add_subplot(grid[rows[panel]:rows[panel + 1], 0])
                sep.plot(t, closest, lw=1.0, color="tab:red")
                sep.set(xlabel="time [s]", ylabel="min separation [m]")
                sep.grid(True, alpha=0.3)
            axes = [[fig.add_subplot(grid[i, 1])] for i in range(n)]
        else:
            fig = Figure(figsize=(8, 1.6 + 1.4 * n))
            axes = fig.subplots(n, 1, sharex=True, squeeze=False)
        for i, name in enumerate(self._names):
            ax = axes[i][0]
            ax.plot(t, v[:, i], lw=1.0)
            ax.set_ylabel(name, rotation=0, ha="right", va="center")
            ax.grid(True, alpha=0.3)
        axes[-1][0].set_xlabel("time [s]")
        title = self.title + ("" if complete else "  (INCOMPLETE: the run stopped early)")
        fig.suptitle(title)
        fit_margins(fig)
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            fig.savefig(self.path, dpi=90)
        except OSError as e:
            if complete:
                raise RecordingError(f"{self.path}: cannot write: {e.strerror}") from None


def separation(paths: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per sample, the smallest distance between two vehicles and the pair (i, j), i < j, at it (of equally
    close pairs the first in index order); ``paths`` is (samples, vehicles, 2 or 3), a vehicle's NaN
    samples left out (a sample with no finite pair: inf, pair (0, 0)). Compiled (numba), each sample a sweep
    along its widest axis: a fleet of 1000 costs a sort and each vehicle's near neighbours, not half a
    million pairs."""
    p = np.ascontiguousarray(paths, dtype=np.float64)
    best = np.full(p.shape[0], np.inf)
    pair = np.zeros((p.shape[0], 2), dtype=np.int64)
    _closest_pairs(p, best, pair)
    return best, pair


@numba.njit(cache=True, nogil=True)
def _closest_pairs(p, best, pair):  # pragma: no cover - compiled
    n, dims = p.shape[1], p.shape[2]
    for t in range(p.shape[0]):
        q = p[t]
        ok = np.array([i for i in range(n) if np.isfinite(q[i]).all()], dtype=np.int64)
        if len(ok) < 2:
            continue
        axis, widest = 0, -1.0
        for k in range(dims):
            w = q[ok, k].max() - q[ok, k].min()
            if w > widest:
                axis, widest = k, w
        order = ok[np.argsort(q[ok, axis], kind="mergesort")]
        b, bi, bj = np.inf, 0, 0  # the least squared distance so far, and its pair
        for a in range(len(order) - 1):
            i = order[a]
            for c in range(a + 1, len(order)):
                j = order[c]
                d = q[j, axis] - q[i, axis]
                if d * d > b:
                    break  # every later one is farther along the axis alone
                lo, hi = min(i, j), max(i, j)
                s = 0.0
                for k in range(dims):
                    d = q[hi, k] - q[lo, k]
                    s += d * d
                if s < b or (s == b and (lo < bi or (lo == bi and hi < bj))):
                    b, bi, bj = s, lo, hi
        best[t], pair[t, 0], pair[t, 1] = math.sqrt(b), bi, bj
