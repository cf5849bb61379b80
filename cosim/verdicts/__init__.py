"""Verdicts: what a run's recording is judged by, knowing nothing of FMUs or of how the run was made.

- ``expect``: expectations (``[[expect]]``): parsed, checked on a run's columns and events, tabled, JUnit.
- ``expr``: the small arithmetic language of their values (``value = "hypot(px - 10, py)"``).

May import: base; nothing else of cosim.
"""
