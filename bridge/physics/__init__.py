"""Autopilot physics backends: a plant FMU as the simulator behind real autopilot firmware (SITL).

Both autopilots keep the physics outside the firmware behind one narrow interface, and this package
speaks it, so that any plant FMU with the mapped variables (``[physics]``, :mod:`.spec`) can fly
ArduPilot or PX4:

- ``ardupilot``: ArduPilot's JSON backend (``arducopter --model JSON:127.0.0.1``): a servo packet
  in per physics frame over UDP 9002, one JSON state out.
- ``px4``: PX4's ``simulator_mavlink`` (HIL_SENSOR / HIL_GPS out, HIL_ACTUATOR_CONTROLS in, lockstep)
  over TCP 4560.
- ``json_loop``, ``hil_loop``: the same frames and lockstep steps served in C (``native/``), with no
  Python call per frame, whenever the run allows it; the Python loops above stay the reference and
  the fallback, and both give the same bytes on the wire and in results.csv.
- ``spec``: the ``[physics]`` table (which autopilot, which plant variables are motors and sensors).
- ``driver``: either server as ``cosim.run.execute``'s driver (``fmulink physics``, a run folder).

May import: base, cosim, the link room and the fleet room's ``spec``.
"""
