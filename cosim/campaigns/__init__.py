"""Campaigns: many independent runs of a scenario (seeds, sweeps, tuning data), in this process or on a
Dask cluster, and their report.

- ``runner``: the runner (one call per item, failures isolated) and a campaign's per-seed runs.
- ``report``: a campaign's report (the runs' table, each metric's distribution, the worst seeds, JUnit).

May import: base, fmus, the co-simulation core (cosim) and its verdicts.
"""
