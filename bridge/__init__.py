"""fmulink's bridge: the co-simulation master and its parts.

- ``clock``: integer-nanosecond simulation time.
- ``plant``: one FMU instance (FMI 2.0 CS through FMPy, or ME through a fixed-step solver).
- ``master``: steps plants on the integer clock, connections, events, multi-rate; tells observers.
- ``observers``: CSV recorder (fmpy.util.read_csv format), PNG plot, in-memory recorder.
- ``scenario``: TOML scenarios into frozen dataclasses.
- ``run``: a scenario into a run folder (results.csv, plot.png, scenario.toml, summary.json).
- ``cli``: the ``fmulink`` command.
- ``errors``: the one error hierarchy.
"""
