"""Observers of a run (the :class:`cosim.master.Observer` protocol): CSV recorder, PNG plot, memory.

``CsvRecorder`` writes the FMI cross-check CSV layout that ``fmpy.util.read_csv`` reads: a header of
quoted names starting with ``"time"``, one row per sample, values as shortest round-trip decimals
(``repr``), so reading the file back gives the recorded doubles exactly. Rows are appended to the
file in chunks while the run goes, so a run that fails keeps everything recorded up to the failure.
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

from base.clock import NS_PER_S


class CsvRecorder:
    """Writes every sample to ``path`` (see module doc); ``chunk`` rows are buffered between writes."""

    def __init__(self, path: str | Path, chunk: int = 512):
        self.path = Path(path)
        self.chunk = chunk
        self._file = None
        self.rows = 0

    def start(self, columns: Sequence[str]) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = self.path.open("w", newline="\n")
        self._file.write(",".join(f'"{c}"' for c in ["time", *columns]) + "\n")
        self._file.flush()
        self._times: list[int] = []
        self._buf = np.empty((self.chunk, len(columns)))
        self._n = 0

    def sample(self, time_ns: int, values: np.ndarray) -> None:
        self._buf[self._n] = values
        self._times.append(time_ns)
        self._n += 1
        if self._n == self.chunk:
            self._flush()

    def _flush(self) -> None:
        if not self._n:
            return
        lines = [
            repr(t / NS_PER_S) + ("," + ",".join(map(repr, row)) if row else "")
            for t, row in zip(self._times, self._buf[: self._n].tolist())
        ]
        self._file.write("\n".join(lines) + "\n")
        self._file.flush()
        self.rows += self._n
        self._n = 0
        self._times = []

    def finish(self, complete: bool) -> None:
        if self._file is None:
            return
        self._flush()
        self._file.close()
        self._file = None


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

    def finish(self, complete: bool) -> None:
        self.complete = complete

    @property
    def values(self) -> np.ndarray:
        """Samples as a 2-D array, one row per sample (without the time)."""
        return np.array(self._rows).reshape(len(self._rows), len(self.columns))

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
    ``path`` = (north, east, down) columns a north-east path and the altitude over time beside them."""

    def __init__(self, path: str | Path, variables: Sequence[str] | None = None, title: str = "", max_panels: int = 8,
                 track: Sequence[str] | None = None):
        self.path = Path(path)
        self.variables = list(variables) if variables is not None else None
        self.title = title
        self.max_panels = max_panels
        self.track = list(track) if track is not None else []

    def start(self, columns: Sequence[str]) -> None:
        chosen = self.variables if self.variables is not None else list(columns)[: self.max_panels]
        missing = [v for v in chosen + self.track if v not in columns]
        if missing:
            from base.errors import ScenarioError

            raise ScenarioError(f"plot: not recorded: {', '.join(missing)} (recorded: {', '.join(columns)})")
        self._idx = [list(columns).index(v) for v in chosen + self.track]
        self._names = chosen
        self._t: list[int] = []
        self._v: list[np.ndarray] = []

    def sample(self, time_ns: int, values: np.ndarray) -> None:
        self._t.append(time_ns)
        self._v.append(values[self._idx])

    def finish(self, complete: bool) -> None:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        n = max(1, len(self._names))
        t = np.array(self._t, dtype=np.int64) / NS_PER_S
        v = np.array(self._v).reshape(len(self._t), len(self._idx))
        if self.track:
            fig = plt.figure(figsize=(13, 1.6 + 1.4 * max(n, 4)))
            grid = fig.add_gridspec(n, 2, width_ratios=(1, 1.4))
            top = max(1, (2 * n) // 3)
            north, east, down = v[:, n], v[:, n + 1], v[:, n + 2]
            path = fig.add_subplot(grid[:top, 0])
            path.plot(east, north, lw=1.0)
            path.plot(east[:1], north[:1], "go", ms=5, label="start")
            path.plot(east[-1:], north[-1:], "rs", ms=5, label="end")
            path.set(xlabel="east [m]", ylabel="north [m]", aspect="equal", title="path (north-east)")
            path.grid(True, alpha=0.3)
            path.legend(fontsize=8)
            alt = fig.add_subplot(grid[top:, 0])
            alt.plot(t, -down, lw=1.0)
            alt.set(xlabel="time [s]", ylabel="altitude [m]")
            alt.grid(True, alpha=0.3)
            axes = [[fig.add_subplot(grid[i, 1])] for i in range(n)]
        else:
            fig, axes = plt.subplots(n, 1, figsize=(8, 1.6 + 1.4 * n), sharex=True, squeeze=False)
        for i, name in enumerate(self._names):
            ax = axes[i][0]
            ax.plot(t, v[:, i], lw=1.0)
            ax.set_ylabel(name, rotation=0, ha="right", va="center")
            ax.grid(True, alpha=0.3)
        axes[-1][0].set_xlabel("time [s]")
        title = self.title + ("" if complete else "  (INCOMPLETE: the run stopped early)")
        fig.suptitle(title)
        fig.tight_layout()
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(self.path, dpi=90)
        plt.close(fig)
