"""Campaigns: many independent runs of a scenario (seeds, sweeps, tuning data), in this process or on a
Dask cluster, and their report.

- ``runner``: the runner (one call per item, failures isolated) and a campaign's per-seed runs.
- ``report``: a campaign's report (the runs' table, each metric's distribution, the worst seeds, JUnit).
- ``suite``: a suite of flight tests (``fmulink test``).
- ``figures``: the report's picture (every flight's path, each metric against each drawn value).
- ``page``: the report's self-contained HTML page.

May import: base, fmus, the co-simulation core (cosim) and its verdicts.
"""
