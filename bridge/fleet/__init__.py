"""A fleet: many vehicles in one co-simulation, one clock, one master, and one stack process flying them.

- ``spec``: the ``[fleet]`` table and its link and port rules.
- ``vehicles``: the vehicle side, N vehicle endpoints on one master session.
- ``stacks``: the stack side, one stack per vehicle polled in one process (``fmulink stack``).
- ``runs``: a fleet's run as ``cosim.run.execute``'s driver (in this process, or served).
- ``polling``: the fleet's links read by member, timers by tick, the garbage collector kept off.
- ``frames``, ``lanes``: a step's telemetry packed, and its usual datagrams read, for every vehicle at once.
- ``separation``: the separation of every pair, from the recorded paths.

May import: base, fmus (its build cache's locks), cosim, estimators, controllers, the link, vehicle and stack rooms.
"""
