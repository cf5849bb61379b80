"""The MAVLink bridge: a plant as a MAVLink vehicle, the estimator/controller stack as its client, and real
autopilot firmware flown on a plant FMU.

Its rooms, from the floor up:

- ``link``: MAVLink on the wire: transports by URL, the channel, frames, faults, modes, tlogs.
- ``vehicle``: the vehicle endpoint (any plant FMU as a MAVLink vehicle) and its ``[vehicle]`` table.
- ``stack``: the controller stack as a MAVLink client and its ``[stack]`` table.
- ``fleet``: many vehicles on one master, and one stack process flying them.
- ``physics``: a plant FMU as the physics of ArduPilot SITL and PX4 SITL.
- ``firmware``: the autopilot process fmulink owns, and a firmware flight in one command.
- here: ``sitl`` (the vehicle and the stack joined over a transport: ``fmulink run``'s drivers) and
  ``scenario`` (the scenario loader with every section).

May import: base, fmus, cosim, estimators, controllers (and pymavlink); a room imports its own room and
those below it, never one above (tests/test_layers.py).
"""
