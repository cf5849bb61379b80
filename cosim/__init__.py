"""The co-simulation core: FMUs stepped on an integer clock, with no MAVLink in sight.

- ``plant``: one FMU instance (FMI 2.0/3.0 co-simulation through FMPy, or model exchange), with
  ``integrators`` (model exchange over a step: CVode, Euler, RK4) and ``isolated`` (its FMU in a child
  process).
- ``master``: the step loop: plants on the integer clock, connections, events, clocks, multi-rate,
  with ``ordering`` (Jacobi or Gauss-Seidel), ``loops`` (algebraic loops iterated) and ``stepper`` (the
  same loop compiled); it tells observers (``observers``: CSV recorder, PNG plot, in memory; ``floats``:
  doubles as text in C).
- ``scenario``: TOML scenarios into frozen dataclasses (the layers above add their tables as sections),
  with ``variation`` (values drawn per seed) and ``ssp`` (SSP systems as scenarios, and back).
- ``run``: a scenario into a run folder (results.csv, plot.png, scenario.toml, summary.json).

Its rooms: ``verdicts`` below the core (expectations, which the scenario and the run use), ``campaigns``
above it (many runs, their report).

May import: base, fmus (and FMPy); the core imports ``verdicts``, never ``campaigns``.
"""
