"""The controller stack as a MAVLink client: telemetry in, commands out, nothing shared with the vehicle.

- ``client``: the stack (discovery, arming, modes, the mission, the estimator and the controller, events).
- ``spec``: the ``[stack]`` table.

May import: base, cosim, estimators, controllers, the link room and the vehicle room's ``spec``.
"""
