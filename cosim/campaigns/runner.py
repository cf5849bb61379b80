"""Campaigns: many independent runs (Monte Carlo seeds, sweeps, tuning data) through one runner.

``campaign(fn, items)`` calls ``fn(item)`` for every item and returns one :class:`Outcome` per item
(:class:`Runner` does the same for several batches on one cluster),
in order: in this process by default, on a local Dask cluster with ``workers=N`` (N worker processes
of one thread each, on 127.0.0.1), or on an existing Dask cluster with ``scheduler="tcp://HOST:PORT"``.
``fn`` must be picklable (a module-level function, or a ``functools.partial`` of one) and each run
must depend on its item alone (its seed), so results are identical wherever they run. A run that
raises is reported with its item and error while the others complete (``Outcome.error``);
:func:`values` returns the values or raises one :class:`SimulationError` naming every failed item.
:func:`run_seed` is the item of ``fmulink campaign``: one scenario run per seed with its FMUs in a
child process, so an FMU that segfaults, aborts or hangs (``run_timeout``) fails its own run only
(``--no-isolate``: in the worker's own process, at native speed, for FMUs one trusts).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any, Callable, Iterable, Sequence

from base.errors import FmulinkError, Interrupted, SimulationError

CONNECT_TIMEOUT = "10s"  # how long --scheduler waits for the cluster to answer


@dataclass(frozen=True)
class Outcome:
    item: Any
    value: Any = None
    error: str | None = None  # one line: what failed, when the run raised

    @property
    def ok(self) -> bool:
        return self.error is None


def _on_worker(fn: Callable, item) -> Outcome:
    """:func:`_guarded` in a Dask worker, whose exit then skips the last collections over the runs' imports
    (:func:`base.exits.lean_exit`; not in the caller's own process, which a local campaign runs in)."""
    from base.exits import lean_exit

    lean_exit()
    return _guarded(fn, item)


def _guarded(fn: Callable, item) -> Outcome:
    """Run one item; any exception becomes the outcome's error (a worker never dies of a bad run)."""
    import numpy as np

    try:
        with np.errstate(all="ignore"):  # a diverging run raises its own error; no floating-point warnings
            return Outcome(item, fn(item))
    except Interrupted:  # the user stopped the campaign: not this run's failure, and no next run
        raise
    except FmulinkError as e:
        return Outcome(item, error=str(e))
    except Exception as e:  # noqa: BLE001 (a run's failure is data for the campaign, not a crash)
        return Outcome(item, error=f"{type(e).__name__}: {e}")


class Runner:
    """Where a campaign's runs execute, kept open across several :meth:`map` calls (an optimiser
    evaluating one generation after another reuses one cluster): this process (no arguments), a
    local Dask cluster (``workers=N``) or an existing one (``scheduler="tcp://HOST:PORT"``)."""

    def __init__(self, workers: int | None = None, scheduler: str | None = None):
        if workers is not None and scheduler is not None:
            raise SimulationError("campaign: give --workers (a local cluster) or --scheduler (an existing one), "
                                  "not both")
        if workers is not None and (int(workers) != workers or workers < 1):
            raise SimulationError(f"campaign: --workers must be a positive integer, got {workers}")
        self.workers, self.scheduler = workers, scheduler
        self._cluster = self._client = None

    @property
    def local(self) -> bool:
        return self.workers is None and self.scheduler is None

    def __enter__(self) -> "Runner":
        if self.local:
            return self
        try:
            from dask.distributed import Client, LocalCluster
        except ImportError as e:  # pragma: no cover - distributed is a dependency
            raise SimulationError(f"campaign: Dask is not installed ({e})") from None
        if self.scheduler is not None:
            try:
                self._client = Client(self.scheduler, timeout=CONNECT_TIMEOUT)
            except (OSError, TimeoutError) as e:
                raise SimulationError(f"campaign: cannot reach the Dask scheduler at {self.scheduler}: {e}") from None
        else:
            self._cluster = LocalCluster(n_workers=int(self.workers), threads_per_worker=1, processes=True,
                                         host="127.0.0.1", dashboard_address="127.0.0.1:0",  # any free port: no clash
                                         silence_logs=logging.CRITICAL)  # its own shutdown races (a worker's
            # heartbeat to a scheduler already closing) log tracebacks at ERROR; a run's failure is reported
            # by the campaign itself, with its seed
            self._client = Client(self._cluster)
        return self

    def __exit__(self, *exc) -> None:
        if self._client is not None:
            self._client.close()
        if self._cluster is not None:
            self._cluster.close()
        self._client = self._cluster = None

    def map(self, fn: Callable, items: Iterable, progress: Callable[[int, int], None] | None = None) -> list[Outcome]:
        """``fn(item)`` for every item, one :class:`Outcome` each, in order. Stopped by its user (Ctrl-C,
        SIGTERM as the CLI raises it): an :class:`Interrupted` whose ``finished`` holds the outcomes of the
        runs that finished, in order (the runs in progress are stopped: their processes end with them)."""
        items = list(items)
        results: list[Outcome | None] = [None] * len(items)
        try:
            if self.local:
                for i, item in enumerate(items):
                    results[i] = _guarded(fn, item)
                    if progress is not None:
                        progress(i + 1, len(items))
                return results  # type: ignore[return-value]
            if self._client is None:
                raise SimulationError("campaign: a Dask runner is used inside `with Runner(...)`")
            from dask.distributed import as_completed

            futures = self._client.map(_on_worker, [fn] * len(items), items, pure=False)
            index = {f.key: i for i, f in enumerate(futures)}
            for n, fut in enumerate(as_completed(futures), 1):
                i = index[fut.key]
                try:
                    results[i] = fut.result()
                except Exception as e:  # noqa: BLE001 (a lost worker, an unpicklable result)
                    results[i] = Outcome(items[i], error=f"{type(e).__name__}: {e}")
                if progress is not None:
                    progress(n, len(items))
            return results  # type: ignore[return-value]
        except (KeyboardInterrupt, Interrupted):
            finished = [o for o in results if o is not None]
            e = Interrupted(f"interrupted after {len(finished)} of {len(items)} runs")
            e.finished = finished
            raise e from None


def campaign(fn: Callable, items: Iterable, workers: int | None = None, scheduler: str | None = None,
             progress: Callable[[int, int], None] | None = None) -> list[Outcome]:
    """Run ``fn`` over ``items`` once (see the module docstring); ``progress(done, total)`` after each run."""
    with Runner(workers, scheduler) as runner:
        return runner.map(fn, items, progress)


def run_seed(scenario, out_root, seed: int, isolate: bool = True, execute=None) -> dict:
    """One campaign run of ``scenario`` with ``seed`` (its seeded variation drawn again for it), its FMUs
    isolated (:mod:`cosim.isolated`) unless ``isolate`` is False (then in this process, on the compiled
    stepping path when the run allows it), into ``out_root/seed-N``, by ``execute`` (default
    :func:`cosim.run.execute`; a MAVLink run: ``bridge.sitl.execute``); the run's summary (a failed run
    raises, its recording kept). A seed's run draws no plot.png: the campaign's report draws every seed, and
    ``fmulink run SCENARIO --seed N`` (the command the report gives for each) flies one again with its plot;
    drawing one took about as long as flying a short run."""
    from pathlib import Path

    from cosim.run import execute as execute_direct

    sim = scenario.with_simulation(seed=seed, isolate=isolate or scenario.simulation.isolate)
    return (execute or execute_direct)(sim, Path(out_root) / f"seed-{seed}", plot=False).summary


def values(outcomes: Sequence[Outcome], what: str = "run") -> list:
    """The values of a campaign, or one error naming every failed item and its error."""
    failed = [o for o in outcomes if not o.ok]
    if failed:
        lines = "; ".join(f"{what} {o.item!r}: {o.error}" for o in failed[:5])
        more = f" (and {len(failed) - 5} more)" if len(failed) > 5 else ""
        raise SimulationError(f"{len(failed)} of {len(outcomes)} {what}s failed: {lines}{more}")
    return [o.value for o in outcomes]
