"""Campaigns: many independent runs (Monte Carlo seeds, sweeps, tuning data) through one runner.

``campaign(fn, items)`` calls ``fn(item)`` for every item and returns one :class:`Outcome` per item,
in order: in this process by default, on a local Dask cluster with ``workers=N`` (N worker processes
of one thread each, on 127.0.0.1), or on an existing Dask cluster with ``scheduler="tcp://HOST:PORT"``.
``fn`` must be picklable (a module-level function, or a ``functools.partial`` of one) and each run
must depend on its item alone (its seed), so results are identical wherever they run. A run that
raises is reported with its item and error while the others complete (``Outcome.error``);
:func:`values` returns the values or raises one :class:`SimulationError` naming every failed item.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any, Callable, Iterable, Sequence

from .errors import FmulinkError, SimulationError

CONNECT_TIMEOUT = "10s"  # how long --scheduler waits for the cluster to answer


@dataclass(frozen=True)
class Outcome:
    item: Any
    value: Any = None
    error: str | None = None  # one line: what failed, when the run raised

    @property
    def ok(self) -> bool:
        return self.error is None


def _guarded(fn: Callable, item) -> Outcome:
    """Run one item; any exception becomes the outcome's error (a worker never dies of a bad run)."""
    try:
        return Outcome(item, fn(item))
    except FmulinkError as e:
        return Outcome(item, error=str(e))
    except Exception as e:  # noqa: BLE001 (a run's failure is data for the campaign, not a crash)
        return Outcome(item, error=f"{type(e).__name__}: {e}")


def campaign(fn: Callable, items: Iterable, workers: int | None = None, scheduler: str | None = None,
             progress: Callable[[int, int], None] | None = None) -> list[Outcome]:
    """Run ``fn`` over ``items`` (see the module docstring); ``progress(done, total)`` after each run."""
    items = list(items)
    if workers is not None and scheduler is not None:
        raise SimulationError("campaign: give --workers (a local cluster) or --scheduler (an existing one), not both")
    if workers is not None and (int(workers) != workers or workers < 1):
        raise SimulationError(f"campaign: --workers must be a positive integer, got {workers}")
    if workers is None and scheduler is None:
        out = []
        for i, item in enumerate(items):
            out.append(_guarded(fn, item))
            if progress is not None:
                progress(i + 1, len(items))
        return out
    try:
        from dask.distributed import Client, LocalCluster, as_completed
    except ImportError as e:  # pragma: no cover - dask is a dependency
        raise SimulationError(f"campaign: Dask is not installed ({e})") from None
    cluster = None
    try:
        if scheduler is not None:
            try:
                client = Client(scheduler, timeout=CONNECT_TIMEOUT)
            except (OSError, TimeoutError) as e:
                raise SimulationError(f"campaign: cannot reach the Dask scheduler at {scheduler}: {e}") from None
        else:
            cluster = LocalCluster(n_workers=int(workers), threads_per_worker=1, processes=True,
                                   host="127.0.0.1", dashboard_address=None, silence_logs=logging.ERROR)
            client = Client(cluster)
        with client:
            futures = client.map(_guarded, [fn] * len(items), items, pure=False)
            index = {f.key: i for i, f in enumerate(futures)}
            out: list[Outcome | None] = [None] * len(items)
            for n, fut in enumerate(as_completed(futures), 1):
                i = index[fut.key]
                try:
                    out[i] = fut.result()
                except Exception as e:  # noqa: BLE001 (a lost worker, an unpicklable result)
                    out[i] = Outcome(items[i], error=f"{type(e).__name__}: {e}")
                if progress is not None:
                    progress(n, len(items))
            return out  # type: ignore[return-value]
    finally:
        if cluster is not None:
            cluster.close()


def values(outcomes: Sequence[Outcome], what: str = "run") -> list:
    """The values of a campaign, or one error naming every failed item and its error."""
    failed = [o for o in outcomes if not o.ok]
    if failed:
        lines = "; ".join(f"{what} {o.item!r}: {o.error}" for o in failed[:5])
        more = f" (and {len(failed) - 5} more)" if len(failed) > 5 else ""
        raise SimulationError(f"{len(failed)} of {len(outcomes)} {what}s failed: {lines}{more}")
    return [o.value for o in outcomes]
