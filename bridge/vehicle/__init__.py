"""The vehicle endpoint: any plant FMU served as a MAVLink vehicle (SITL), PX4 or ArduPilot flavoured.

- ``endpoint``: the vehicle (telemetry out, commands in, lockstep or real time) and the loops that serve it.
- ``spec``: the ``[vehicle]`` table.
- ``mapping``: which plant variables a vehicle reports and which it drives.
- ``position_loop``: the uav's own position loop (a setpoint into speed and turn-rate commands).
- ``failsafe``: failure injection and the failsafes firmware takes (GPS, battery, link).

May import: base, cosim, the link room.
"""
