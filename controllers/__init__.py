"""Controllers: callables of (time, estimate, reference) returning a saturated command, with reset().

- ``waypoints``: ``WaypointMission`` sequences position setpoints through waypoints, for a vehicle
  whose own position loop flies them.
- ``pd``: ``JointPD``, a joint-space PD with torque limits.
- ``robot``: feedback linearization, sliding mode and the fuzzy switching gain for the arm (paper B
  eq. 2-9), and paper B's three variants.
- ``predictive``: multistep chance-constrained predictive control (paper A eq. 24-28).
- ``guidance``: UAV trajectory tracking (Kanayama's law, the air-velocity guidance, a map's reference);
  ``maps``: the indoor maps of A2-A4 and their reference trajectory.
- ``registry``: the controllers the MAVLink stack can fly, by name: where a new one is registered.

May import: base, fmus, cosim, estimators; never pymavlink or the bridge.
"""
