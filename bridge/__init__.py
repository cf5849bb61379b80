"""The MAVLink bridge: a plant as a MAVLink vehicle, the estimator/controller stack as its client.

- ``links``: byte transports by URL (udpin/udpout/tcpin/tcpout/serial/loopback); ``faults``: seeded
  fault injection on a link.
- ``channel``: a MAVLink 2 channel over a link (pymavlink's codec, signing, .tlog recording).
- ``modes``: PX4 / ArduCopter mode encoding.
- ``vehicle_spec`` (the ``[vehicle]`` table), ``mapping`` (plant variables <-> MAVLink),
  ``position_loop`` (the uav's own setpoint loop) and ``vehicle``: the vehicle endpoint.
- ``stack_spec`` (the ``[stack]`` table) and ``stack``: the controller stack as a MAVLink client.
- ``sitl``: vehicle and stack joined over a transport, and the drivers ``cosim.run.execute`` runs.
- ``scenario``: the scenario loader with every section (core, estimator, vehicle, stack).
"""
