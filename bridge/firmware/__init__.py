"""Real autopilot firmware (ArduCopter or PX4 SITL) on fmulink's physics, owned by fmulink.

- ``spec``: the ``[firmware]`` table, and each autopilot's instance and port rules.
- ``autopilot``: the firmware process on a claimed instance: started, watched, stopped on every path.
- ``flight``: a firmware flight in one command (``fmulink run`` of a ``[firmware]`` scenario).
- ``observer``: a second MAVLink link to the autopilot that no fault cuts, recorded for expectations.
- ``kept``: booted autopilots kept for the next flight (``boot = "once"``).

May import: base, cosim, every room of the bridge below it (link, vehicle, stack, fleet, physics).
"""
