"""The co-simulation core: FMUs stepped on an integer clock, with no MAVLink in sight.

- ``plant``: one FMU instance (FMI 2.0/3.0 co-simulation through FMPy, or model exchange through a
  fixed-step solver).
- ``master``: the step loop: plants on the integer clock, connections, events, multi-rate;
  tells observers.
- ``observers``: CSV recorder (``fmpy.util.read_csv`` format), PNG plot, in-memory recorder.
- ``scenario``: TOML scenarios into frozen dataclasses (the layers above add their tables as sections).
- ``run``: a scenario into a run folder (results.csv, plot.png, scenario.toml, summary.json).
- ``campaign``: many runs, in this process or on a Dask cluster.
"""
